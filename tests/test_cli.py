"""The ``frugal-jax`` command line, called in-process: exit codes and the one-line messages users see.

Bad input must end in exit status 2 and one ``frugal-jax: error: ...`` line naming
the path or setting at fault, never a traceback, and must leave existing files alone.
One tiny real run (16 x 16 pixels, 3 steps) is trained once and shared.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from frugal_jax.cli import main
from frugal_jax.data import detect_format, load_scene, make_scene, write_scene
from frugal_jax.methods.tensorf import TensoRFConfig

ERROR = "frugal-jax: error: "


pytestmark = pytest.mark.usefixtures("cache_dir")  # built-in scenes render into a temporary cache


@pytest.fixture(scope="module")
def scene_dir(cache_dir, tmp_path_factory):
    """A tiny Blender scene: 4 training views and 1 test view of 16 x 16 pixels."""
    out = tmp_path_factory.mktemp("scene") / "tiny"
    return write_scene(make_scene("object", width=16, height=16, views=4, test_views=1), "blender", out)


#: the user's loss terms of tests/user_terms.py, as the command line names them
USER_TERMS = Path(__file__).resolve().parent / "user_terms.py"
LOSS_FLAGS = ("--loss", f"{USER_TERMS}:OpacityPrior", "--loss", f"probe={USER_TERMS}:RandomProbe",
              "--set", "opacity_prior.weight=0.01", "--set", "probe.probes=2")


@pytest.fixture(scope="module")
def trained(scene_dir, tmp_path_factory):
    """(run folder, exit status, stdout) of a 3-step TensoRF run on the tiny scene, with two of a user's
    loss terms added on the command line (so eval, render and bench are checked on such a run)."""
    out = tmp_path_factory.mktemp("runs") / "tiny-run"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):  # capsys is function-scoped
        rc = main(["train", "tensorf", "--data", str(scene_dir), "--steps", "3", "--preset", "fast",
                   "--no-progress", "--out", str(out), *LOSS_FLAGS])
    return out, rc, stdout.getvalue()


def _snapshot(folder: Path) -> dict:
    """{relative path: bytes} of every file under ``folder``."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _train(scene_dir, out, *extra):
    return main(["train", "tensorf", "--data", str(scene_dir), "--steps", "3", "--preset", "fast",
                 "--no-progress", "--out", str(out), *extra])


def _one_error_line(capsys) -> str:
    """The captured stderr, checked to be exactly one error line (no traceback); returns the message."""
    err = capsys.readouterr().err
    assert err.startswith(ERROR) and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err[len(ERROR):-1]


# ----------------------------------------------------------------------------- train: arguments


def test_unknown_method_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["train", "nerfacto", "--data", "object"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument method: invalid choice: 'nerfacto'" in err
    assert "tensorf" in err


def test_unknown_set_key_names_it_and_lists_settings(scene_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(scene_dir, out, "--set", "learning_rate=0.1") == 2
    msg = _one_error_line(capsys)
    head, listed = msg.split("; settings: ")
    assert head == "TensoRFConfig has no setting 'learning_rate' (an added loss term's is <term>.<field>)"
    assert listed == str(sorted(f.name for f in dataclasses.fields(TensoRFConfig)))
    assert "'lr_grid'" in listed and "'steps'" in listed
    assert not out.exists()


@pytest.mark.parametrize("pair, problem", [
    ("steps=abc", "setting steps: cannot read 'abc' as int"),
    ("steps=1.5", "setting steps: cannot read '1.5' as int"),
    ("lr_grid=fast", "setting lr_grid: cannot read 'fast' as float"),
    ("lr_upsample_reset=maybe", "setting lr_upsample_reset: cannot read 'maybe' as bool"),
    ("upsample_steps=10,x", "setting upsample_steps: cannot read '10,x' as tuple"),
    ("steps", "override 'steps' is not key=value"),
])
def test_set_value_of_the_wrong_type(pair, problem, scene_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(scene_dir, out, "--set", pair) == 2
    assert _one_error_line(capsys) == problem
    assert not out.exists()


def test_data_folder_that_does_not_exist(tmp_path, capsys):
    missing = tmp_path / "no-such-scene"
    assert _train(missing, tmp_path / "run") == 2
    assert _one_error_line(capsys) == f"{missing}: scene folder does not exist"
    assert not (tmp_path / "run").exists()


def test_data_folder_without_scene_files(tmp_path, capsys):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "IMG_0001.jpg").write_bytes(b"\xff\xd8")
    assert _train(folder, tmp_path / "run") == 2
    assert _one_error_line(capsys) == (
        f"{folder}: no known scene format: looked for transforms_train.json (blender), "
        "poses_bounds.npy (llff), cameras.npz (dtu), frames/ + <sequence_id>.txt (re10k)")


def test_bounds_for_data_that_records_its_own_are_refused(scene_dir, tmp_path, capsys):
    assert _train(scene_dir, tmp_path / "run", "--bounds", "1", "5") == 2
    assert _one_error_line(capsys) == (
        f"bounds are for RE10K scenes, which record none; blender scenes carry their own ({scene_dir})")
    assert not (tmp_path / "run").exists()


def test_seed_leaves_the_built_in_scene_alone(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "tensorf", "--data", "object", "--width", "12", "--height", "12", "--steps", "1",
                 "--preset", "fast", "--no-progress", "--seed", "3", "--out", str(out)]) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["request"]["seed"] == 3 and saved["data_args"]["seed"] == 0


# ----------------------------------------------------------------------------- train: output folder


@pytest.mark.parametrize("flags", [[], ["--overwrite"], ["--resume"]])
def test_out_folder_with_other_files_is_refused(flags, scene_dir, tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_bytes(b"\\section{Intro}\n")
    before = _snapshot(out)
    assert _train(scene_dir, out, *flags) == 2
    assert _one_error_line(capsys) == (
        f"{out}: folder holds files but no run (run.json / config.json); refusing to use it")
    assert _snapshot(out) == before


def test_existing_run_needs_resume_or_overwrite(trained, scene_dir, capsys):
    run, _, _ = trained
    before = _snapshot(run)
    assert _train(scene_dir, run) == 2
    assert _one_error_line(capsys) == (
        f"{run}: already holds a run; pass --resume to continue it or --overwrite to replace it")
    assert _snapshot(run) == before


def test_resume_and_overwrite_together_are_refused(trained, scene_dir, capsys):
    run, _, _ = trained
    before = _snapshot(run)
    assert _train(scene_dir, run, "--resume", "--overwrite") == 2
    assert _one_error_line(capsys) == f"{run}: choose --resume or --overwrite, not both"
    assert _snapshot(run) == before


def test_out_under_a_regular_file(scene_dir, tmp_path, capsys):
    blocker = tmp_path / "results"
    blocker.write_text("not a folder")
    assert _train(scene_dir, blocker / "run") == 2
    assert _one_error_line(capsys) == f"cannot create folder {blocker / 'run'}: {blocker} is a file, not a folder"
    assert blocker.read_text() == "not a folder"


def test_trained_run_layout(trained, scene_dir):
    run, rc, stdout = trained
    assert rc == 0
    assert f"results in {run}/" in stdout
    for name in ("run.json", "config.json", "metrics.json", "curve.csv", "checkpoints/ckpt.eqx"):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["steps"] == 3 and metrics["method"] == "tensorf"
    assert np.isfinite(metrics["psnr"])
    summary = json.loads(stdout[: stdout.index("\nresults in")])
    assert summary["steps"] == 3 and summary["psnr"] == metrics["psnr"]
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == "tensorf" and config["data"] == str(scene_dir)
    assert config["request"]["steps"] == 3 and config["request"]["preset"] == "fast"
    assert config["request"]["terms"] == {"opacity_prior": f"{USER_TERMS}:OpacityPrior",
                                          "probe": f"{USER_TERMS}:RandomProbe"}
    assert config["request"]["opacity_prior.weight"] == "0.01" and config["request"]["probe.probes"] == "2"
    header = (run / "curve.csv").read_text().splitlines()[0].split(",")
    assert {"opacity_prior", "probe", "opacity_prior_weights_gap", "probe_draw"} <= set(header)


@pytest.mark.parametrize("flags, problem", [
    (("--loss", "no_such_module_here:Term"), "cannot import 'no_such_module_here'"),
    (("--loss", f"{USER_TERMS}:NoSuchTerm"), "has no 'NoSuchTerm'"),
    (("--loss", "missing_file.py:Term"), "missing_file.py: no such file"),
    (("--loss", "Term"), "expected [name=]module:Class"),
    (("--loss", f"{USER_TERMS}:OpacityPrior", "--set", "opacity_prior.strength=2"), "has no field ['strength']"),
    (("--loss", f"{USER_TERMS}:OpacityPrior", "--set", "opacity_prior.weight=heavy"),
     "opacity_prior.weight: cannot read 'heavy' as a number"),
    (("--set", "other.weight=1"), "settings for loss terms ['other']"),
    (("--set", "rgb.weight=2"), "own terms are weighted by its config"),
    (("--loss", f"rgb={USER_TERMS}:OpacityPrior"), "already has terms named ['rgb']"),
    (("--loss", f"{USER_TERMS}:OldStyleTerm", "--set", "old_style_term.weight=1"),
     "__call__ must take (out, batch, params, key)"),
])
def test_bad_loss_terms_are_one_line_and_make_no_run(flags, problem, scene_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(scene_dir, out, *flags) == 2
    assert problem in _one_error_line(capsys)
    assert not out.exists()


# ----------------------------------------------------------------------------- eval


def test_eval_and_render_a_run_with_unlimited_budgets(trained, tmp_path, capsys):
    """3 steps: no alpha mask yet, so the budgets are unlimited (stored as null in the checkpoint)."""
    run, _, _ = trained
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    before = json.loads((copy / "metrics.json").read_text())
    assert main(["eval", str(copy)]) == 0
    after = json.loads((copy / "metrics.json").read_text())
    assert after["psnr"] == pytest.approx(before["psnr"], abs=1e-6)
    assert main(["render", str(copy), "--trajectory", "spiral", "--frames", "3"]) == 0
    assert (copy / "videos" / "spiral.mp4").stat().st_size > 0
    assert len(list((copy / "videos" / "spiral").glob("*.png"))) == 3


def test_eval_on_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    assert main(["eval", str(tmp_path)]) == 2
    assert _one_error_line(capsys) == f"{tmp_path}: not a run directory (no config.json)"
    assert (tmp_path / "notes.txt").read_text() == "hello"


def _flip_last_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))


def _bad_magic(path: Path) -> None:
    path.write_bytes(b"XXXXXXXX" + path.read_bytes()[8:])


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:20])


@pytest.mark.parametrize("damage, problem", [
    (_flip_last_byte, "payload checksum mismatch (file is corrupted)"),
    (_bad_magic, "not a frugal_jax checkpoint (bad magic bytes)"),
    (_truncate, "truncated: 20 bytes, shorter than the 48-byte prefix"),
    (Path.unlink, "no such checkpoint"),
])
def test_eval_on_a_corrupted_checkpoint(damage, problem, trained, tmp_path, capsys):
    run = Path(shutil.copytree(trained[0], tmp_path / "run"))
    ckpt = run / "checkpoints" / "ckpt.eqx"
    assert not (run / "checkpoints" / "ckpt.prev.eqx").exists()  # 3 steps: no fallback to hide the damage
    damage(ckpt)
    metrics_before = (run / "metrics.json").read_bytes()
    assert main(["eval", str(run)]) == 2
    assert _one_error_line(capsys) == f"{ckpt}: {problem}"
    assert (run / "metrics.json").read_bytes() == metrics_before


# ----------------------------------------------------------------------------- make-scene


@pytest.mark.parametrize("scene, fmt, marker", [
    ("object", "blender", "transforms_train.json"),
    ("forward", "llff", "poses_bounds.npy"),
    ("object", "dtu", "cameras.npz"),
])
def test_make_scene_writes_each_format(scene, fmt, marker, tmp_path, capsys):
    out = tmp_path / fmt
    rc = main(["make-scene", scene, "--format", fmt, "--out", str(out), "--width", "16", "--height", "16",
               "--views", "3"])
    assert rc == 0
    assert capsys.readouterr().out == f"wrote {out}\n"
    assert (out / marker).is_file() and (out / "gt_mesh.ply").is_file()
    assert detect_format(out) == fmt
    loaded = load_scene(out)
    assert (loaded.height, loaded.width) == (16, 16)
    assert loaded.n_views == {"blender": 3 + 25 + 25, "llff": 3, "dtu": 3 + 25}[fmt]  # object: 25 test views


def test_make_scene_llff_size_not_divisible_by_4(tmp_path, capsys):
    rc = main(["make-scene", "forward", "--format", "llff", "--out", str(tmp_path / "ll"),
               "--width", "18", "--height", "16", "--views", "3"])
    assert rc == 2
    assert _one_error_line(capsys) == ("llff writer needs height and width divisible by 4 for images_4; "
                                       "got 16x18 (HxW)")


def _make_blender(out) -> int:
    return main(["make-scene", "object", "--format", "blender", "--out", str(out), "--width", "16",
                 "--height", "16", "--views", "2"])


def test_make_scene_under_a_regular_file(tmp_path, capsys):
    blocker = tmp_path / "scenes"
    blocker.write_bytes(b"I am a file")
    assert _make_blender(blocker / "object") == 2
    assert _one_error_line(capsys) == f"cannot create folder {blocker / 'object'}: {blocker} is a file, not a folder"
    assert blocker.read_bytes() == b"I am a file"


def test_make_scene_onto_a_regular_file(tmp_path, capsys):
    target = tmp_path / "object"
    target.write_bytes(b"I am a file")
    assert _make_blender(target) == 2
    assert _one_error_line(capsys) == f"{target}: exists and is not a folder"
    assert target.read_bytes() == b"I am a file"


def test_make_scene_os_error_while_writing(tmp_path, capsys):
    out = tmp_path / "object"
    out.mkdir()
    (out / "train").write_bytes(b"")  # the writer needs a folder train/ here
    assert _make_blender(out) == 2
    assert _one_error_line(capsys) == f"{out / 'train'}: file exists"


def test_make_scene_permission_denied(tmp_path, capsys, monkeypatch):
    # Tests may run as root, where chmod does not stop writes; raise what the OS would.
    import frugal_jax.data.synthetic as synthetic

    def denied(scene, fmt, out_dir):
        raise PermissionError(13, "Permission denied", str(Path(out_dir) / "transforms_train.json"))

    monkeypatch.setattr(synthetic, "write_scene", denied)
    out = tmp_path / "object"
    assert _make_blender(out) == 2
    assert _one_error_line(capsys) == f"{out / 'transforms_train.json'}: permission denied"


def test_pareto_front_against_brute_force():
    from frugal_jax.runs import pareto_front
    rng = np.random.default_rng(0)
    for _ in range(20):
        c, q = rng.integers(0, 6, 12).astype(float), rng.integers(0, 6, 12).astype(float)
        front = set(pareto_front(c, q).tolist())
        for i in range(12):
            dominated = any(c[j] <= c[i] and q[j] >= q[i] and (c[j] < c[i] or q[j] > q[i]) for j in range(12))
            assert (i in front) == (not dominated)
    np.testing.assert_array_equal(pareto_front([3.0, 1.0, 2.0], [3.0, 1.0, 2.0]), [1, 2, 0])


def test_bench_tables_and_plots_finished_runs(trained, tmp_path, capsys):
    run, _, _ = trained
    copy = tmp_path / "second"
    shutil.copytree(run, copy)
    m = json.loads((copy / "metrics.json").read_text())
    m.update(psnr=m["psnr"] + 1.5, train_seconds=2 * m["train_seconds"])
    (copy / "metrics.json").write_text(json.dumps(m))
    table, plot = tmp_path / "t.md", tmp_path / "p.png"
    assert main(["bench", str(run), str(copy), "--out", str(table), "--plot", str(plot)]) == 0
    lines = table.read_text().splitlines()
    assert len(lines) == 4 and "| +1.50 | 2.00 |" in lines[3] and "| +0.00 | 1.00 |" in lines[2]
    assert plot.stat().st_size > 0
    capsys.readouterr()
    assert main(["bench", str(tmp_path / "nothing")]) == 2
    assert "no metrics.json" in _one_error_line(capsys)


def test_optional_settings_read_none_or_their_type():
    from frugal_jax.methods.waveplanes import WavePlanesConfig
    from frugal_jax.settings import parse_overrides

    assert parse_overrides(WavePlanesConfig, ["refit_agree_mse=none"]) == {"refit_agree_mse": None}
    assert parse_overrides(WavePlanesConfig, ["refit_agree_mse=2e-3"]) == {"refit_agree_mse": 0.002}
    with pytest.raises(ValueError, match="setting refit_agree_mse: cannot read 'low' as float"):
        parse_overrides(WavePlanesConfig, ["refit_agree_mse=low"])
