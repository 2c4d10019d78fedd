"""Run directories, atomic JSON and the curve CSV."""

import dataclasses
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.io import CurveWriter, RunDir, RunDirError, read_curve, read_json, to_jsonable, write_json


def test_to_jsonable_converts_numpy_jax_and_friends():
    @dataclasses.dataclass
    class Cfg:
        lr: float
        steps: tuple

    obj = {
        "a": np.float32(0.5),
        "b": jnp.int32(3),
        "c": jnp.arange(3),
        "d": Cfg(1e-3, (1, 2)),
        "e": Path("x/y"),
        "f": np.bool_(True),
        "g": float("nan"),
        "h": np.array([[1.5, np.inf]]),
        1: None,
    }
    out = to_jsonable(obj)
    assert out == {
        "a": 0.5, "b": 3, "c": [0, 1, 2], "d": {"lr": 1e-3, "steps": [1, 2]}, "e": "x/y",
        "f": True, "g": None, "h": [[1.5, None]], "1": None,
    }
    assert type(out["b"]) is int and type(out["f"]) is bool
    with pytest.raises(TypeError):
        to_jsonable({"f": print})


def test_write_json_is_atomic_and_leaves_no_temp(tmp_path):
    p = tmp_path / "m.json"
    write_json(p, {"psnr": np.float64(31.5)})
    write_json(p, {"psnr": np.float64(32.0)})
    assert read_json(p) == {"psnr": 32.0}
    assert os.listdir(tmp_path) == ["m.json"]
    with pytest.raises(TypeError):
        write_json(p, {"bad": object()})
    assert read_json(p) == {"psnr": 32.0}  # the old file survives a failed write
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="broken.json"):
        read_json(tmp_path / "broken.json")


def test_rundir_refuses_to_clobber(tmp_path):
    run = RunDir.create(tmp_path / "r", config={"lr": 1e-2})
    assert not run.resumed and run.read_config() == {"lr": 0.01}
    (run.path / "keep.txt").write_text("x")
    with pytest.raises(RunDirError, match="resume=True"):
        RunDir.create(tmp_path / "r")
    resumed = RunDir.create(tmp_path / "r", resume=True)
    assert resumed.resumed and (resumed.path / "keep.txt").exists()
    fresh = RunDir.create(tmp_path / "r", overwrite=True)
    assert not fresh.resumed and not (fresh.path / "keep.txt").exists()
    with pytest.raises(RunDirError, match="not both"):
        RunDir.create(tmp_path / "r", resume=True, overwrite=True)


def test_rundir_never_deletes_a_non_run_folder(tmp_path):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "holiday.jpg").write_bytes(b"x")
    for kw in ({}, {"overwrite": True}, {"resume": True}):
        with pytest.raises(RunDirError, match="no run"):
            RunDir.create(other, **kw)
    assert (other / "holiday.jpg").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert not RunDir.create(empty, resume=True).resumed


def test_rundir_files(tmp_path):
    run = RunDir.create(tmp_path / "r")
    p = run.file("renders", "000.png")
    assert p.parent.is_dir() and p == run.path / "renders" / "000.png"
    run.write_metrics({"psnr": jnp.float32(25.0)})
    assert json.loads((run.path / "metrics.json").read_text()) == {"psnr": 25.0}


def test_run_marker_records_the_environment(tmp_path):
    import jax
    import platform

    env = json.loads((RunDir.create(tmp_path / "r").path / "run.json").read_text())["environment"]
    assert env["packages"]["jax"] == jax.__version__ and env["packages"]["numpy"] == np.__version__
    assert env["python"] == platform.python_version() and env["cores"] == os.cpu_count()
    assert env["backend"] == jax.default_backend() and isinstance(env["cpu"], str)


def test_curve_writes_fixed_header_and_empty_cells(tmp_path):
    run = RunDir.create(tmp_path / "r")
    with run.curve(["total", "rgb"]) as curve:
        curve.write(step=0, seconds=0.0, total=np.float32(1.0), rgb=0.5)
        curve.write(step=10, seconds=1.25, total=0.25, test_psnr=jnp.float32(20.5))
        with pytest.raises(KeyError, match="nope"):
            curve.write(step=11, nope=1.0)
    lines = (run.path / "curve.csv").read_text().splitlines()
    assert lines == ["step,seconds,total,rgb,test_psnr", "0,0.0,1.0,0.5,", "10,1.25,0.25,,20.5"]
    cols = read_curve(run.path / "curve.csv")
    np.testing.assert_array_equal(cols["step"], [0, 10])
    assert np.isnan(cols["rgb"][1]) and cols["test_psnr"][1] == 20.5


def test_curve_resume_truncates_later_rows(tmp_path):
    path = tmp_path / "curve.csv"
    with CurveWriter(path, ["loss"]) as curve:
        for s in range(0, 50, 10):
            curve.write(step=s, seconds=s / 10, loss=1.0 / (s + 1))
    with open(path, "a") as f:
        f.write("50,5.0,0.0")  # a row cut short by a crash (missing a cell)
    with pytest.raises(RunDirError, match="resume_step"):
        CurveWriter(path, ["loss"])
    with pytest.raises(RunDirError, match="header"):
        CurveWriter(path, ["other"], resume_step=20)
    with CurveWriter(path, ["loss"], resume_step=20) as curve:
        curve.write(step=30, seconds=3.5, loss=0.1)
    cols = read_curve(path)
    np.testing.assert_array_equal(cols["step"], [0, 10, 20, 30])
    assert cols["seconds"][-1] == 3.5
