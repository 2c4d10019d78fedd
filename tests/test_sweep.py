"""experiments/sweep.py: grid expansion and run names, spec errors, and one tiny real local sweep.

The sweep script lives in experiments/ (not a package), so it is imported from its path.
The real sweep trains 2 runs of 3 steps on a 16 x 16 Blender scene, 2 processes at a time.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_sweep():
    spec = importlib.util.spec_from_file_location("sweep", ROOT / "experiments" / "sweep.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["sweep"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


sweep = _load_sweep()


def _spec(**changes) -> dict:
    data = {"name": "t", "methods": {"tensorf": {"base": {"batch_rays": 256}},
                                     "frugalnerf": {"base": {"patch_size": 3},
                                                    "grid": {"geo_weight": [0.0, 0.1], "patch_size": [5, 7]}}},
            "scenes": ["forward", "object"], "seeds": [0, 1],
            "train": {"steps": 3, "preset": "fast", "width": 16, "height": 16}}
    data.update(changes)
    return data


def _write(tmp_path: Path, data, name: str = "spec.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _error(tmp_path: Path, data, name: str = "spec.json") -> str:
    path = _write(tmp_path, data, name)
    with pytest.raises(sweep.SpecError) as info:
        sweep.expand(sweep.load_spec(path), tmp_path / "out")
    message = str(info.value)
    assert message.startswith(str(path)), message
    return message


# ----------------------------------------------------------------------------- expansion


def test_grid_points_is_the_cartesian_product_in_key_order():
    assert sweep.grid_points({}) == [{}]
    points = sweep.grid_points({"b": [1, 2, 3], "a": ["x", "y"]})
    assert len(points) == 6 and points[0] == {"a": "x", "b": 1} and points[-1] == {"a": "y", "b": 3}


def test_tags_are_readable_stable_and_short():
    assert sweep.tag_of({}) == "base"
    assert sweep.tag_of({"geo_weight": 0.1, "downsample": "bilinear"}) == "downsample=bilinear+geo_weight=0.1"
    assert sweep.tag_of({"scale_factors": [1, 4], "geo_novel": False}) == "geo_novel=false+scale_factors=1,4"
    long = {f"key_{i}": 1234567 for i in range(10)}
    assert len(sweep.tag_of(long)) == sweep.MAX_TAG and sweep.tag_of(long) == sweep.tag_of(dict(long))
    assert sweep.tag_of(long) != sweep.tag_of({**long, "key_9": 7654321})


def test_expansion_counts_names_and_merged_overrides(tmp_path):
    runs = sweep.expand(sweep.parse_spec(_spec(), "spec.json"), tmp_path)
    # tensorf: 1 point x 2 scenes x 2 seeds; frugalnerf: 4 points x 2 scenes x 2 seeds
    assert len(runs) == 4 + 16 and len({r.name for r in runs}) == 20
    names = [r.name for r in runs]
    assert names[:4] == ["tensorf-forward-base-s0", "tensorf-forward-base-s1", "tensorf-object-base-s0",
                         "tensorf-object-base-s1"]
    assert "frugalnerf-object-geo_weight=0.1+patch_size=7-s1" in names
    fr = next(r for r in runs if r.name == "frugalnerf-forward-geo_weight=0.0+patch_size=5-s0")
    assert fr.overrides == {"patch_size": 5, "geo_weight": 0.0} and fr.out == tmp_path / "runs" / fr.name
    assert runs[0].overrides == {"batch_rays": 256}


def test_command_line_of_a_run(tmp_path, monkeypatch):
    """A built-in scene becomes one cached folder (scene seed 0) shared by every seed's run."""
    monkeypatch.setenv("FRUGAL_JAX_CACHE", str(tmp_path / "cache"))
    runs = sweep.expand(sweep.parse_spec(_spec(), "spec.json"), tmp_path)
    run, other_seed = runs[-1], runs[-2]
    train = {"steps": 3, "eval_every": 2, "width": 16, "height": 16}
    cmd = sweep.train_command(run, train, python="py")
    folder = tmp_path / "cache" / "scenes" / "object-blender-16x16-v100-s0"
    assert cmd[:9] == ["py", "-m", "frugal_jax.cli", "train", "frugalnerf", "--data", str(folder), "--seed", "1"]
    assert (folder / "transforms_train.json").is_file()
    assert (other_seed.seed, sweep.train_command(other_seed, train, python="py")[6]) == (0, str(folder))
    assert cmd[9:17] == ["--steps", "3", "--eval-every", "2", "--width", "16", "--height", "16"]
    assert "geo_weight=0.1" in cmd and "patch_size=7" in cmd
    assert cmd[-4:] == ["--out", str(run.out), "--overwrite", "--no-progress"]


def test_labels_name_a_method_and_fewshot_spec_expands():
    spec = sweep.parse_spec({"methods": {"frugal-mono": {"method": "frugalnerf", "base": {"mono_weight": 0.05}}},
                             "scenes": ["forward"]}, "x/mono.json")
    (run,) = sweep.expand(spec, "o")
    assert (spec.name, run.name, run.method, run.seed) == ("mono", "frugal-mono-forward-base-s0", "frugalnerf", 0)
    fewshot = sweep.load_spec(ROOT / "experiments" / "sweeps" / "fewshot.json")
    runs = sweep.expand(fewshot, "o")
    assert len(runs) == 2 * 1 + 2 * 2 and {r.seed for r in runs} == {0, 1}
    assert {r.overrides.get("geo_weight") for r in runs if r.method == "frugalnerf"} == {0.01, 0.1}
    assert fewshot.train == {"steps": 300, "width": 64, "height": 48, "views": 2, "preset": "fast"}


def test_toml_spec(tmp_path):
    text = 'scenes = ["forward"]\nseeds = [3]\n[methods.tensorf.grid]\nlr_grid = [0.01, 0.02]\n'
    runs = sweep.expand(sweep.load_spec(_write(tmp_path, text, "s.toml")), tmp_path)
    assert [r.name for r in runs] == ["tensorf-forward-lr_grid=0.01-s3", "tensorf-forward-lr_grid=0.02-s3"]


# ----------------------------------------------------------------------------- spec errors


def test_bad_json_names_the_file_and_line(tmp_path):
    assert "not valid JSON" in _error(tmp_path, '{"methods": {,}}') and "line 1" in _error(tmp_path, "{,")


def test_bad_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in _error(tmp_path, "methods = [", "s.toml")
    with pytest.raises(sweep.SpecError, match="nothing.json: cannot read"):
        sweep.load_spec(tmp_path / "nothing.json")


def test_unknown_method(tmp_path):
    msg = _error(tmp_path, _spec(methods={"tensorff": {}}))
    assert "methods.tensorff" in msg and "unknown method 'tensorff'" in msg and "tensorf" in msg


def test_unknown_config_key_in_base_and_grid(tmp_path):
    msg = _error(tmp_path, _spec(methods={"tensorf": {"base": {"batch_ray": 5}}}))
    assert "methods.tensorf.base" in msg and "unknown config key 'batch_ray'" in msg and "TensoRFConfig" in msg
    msg = _error(tmp_path, _spec(methods={"tensorf": {"grid": {"geo_weight": [0.1]}}}))  # a FrugalNeRF key
    assert "methods.tensorf.grid" in msg and "'geo_weight'" in msg


@pytest.mark.parametrize("change, problem", [
    ({"methods": {"tensorf": {"grid": {"batch_rays": 5}}}}, "grid.batch_rays: must be a non-empty list"),
    ({"methods": {"tensorf": {"grid": {"batch_rays": ["many"]}}}}, "tensorf.grid.batch_rays"),
    ({"methods": {"tensorf": {"grids": {}}}}, "unknown key 'grids'"),
    ({"methods": {"tensorf": {"base": {"seed": 1}}}}, "top-level 'seeds'"),
    ({"methods": {}}, "'methods' is missing or empty"),
    ({"scenes": ["no-such-scene"]}, "'no-such-scene' is neither a built-in scene"),
    ({"seeds": [0, "1"]}, "'seeds' must be a non-empty list of integers"),
    ({"train": {"step": 3}}, "train: unknown key 'step'"),
    ({"train": {"steps": "3"}}, "train.steps must be int"),
    ({"train": {"preset": "quick"}}, "train.preset must be 'paper' or 'fast'"),
    ({"sceens": []}, "unknown top-level key 'sceens'"),
    ({"scenes": ["forward", "forward"]}, "two runs are both named"),
])
def test_spec_errors_name_the_bad_key(change, problem, tmp_path):
    assert problem in _error(tmp_path, _spec(**change))


def test_cli_reports_a_bad_spec_in_one_line_before_running(tmp_path, capsys):
    path = _write(tmp_path, _spec(methods={"tensorf": {"base": {"nope": 1}}}))
    assert sweep.main([str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"sweep: error: {path}") and "'nope'" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_missing_backend_package_says_how_to_install(tmp_path, capsys):
    for name in ("submitit", "ray"):
        if importlib.util.find_spec(name) is not None:
            continue
        assert sweep.main([str(_write(tmp_path, _spec())), "--backend", name, "--out", str(tmp_path / "o")]) == 2
        assert f"pip install {name}" in capsys.readouterr().err


def test_dry_run_prints_every_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FRUGAL_JAX_CACHE", str(tmp_path / "cache"))  # built-in scenes are rendered there
    assert sweep.main([str(_write(tmp_path, _spec())), "--dry-run", "--out", str(tmp_path / "o")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 20 and all(" -m frugal_jax.cli train " in line for line in lines)
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- a real sweep


def test_tiny_local_sweep_trains_tabulates_and_resumes(tmp_path, monkeypatch, capsys):
    from frugal_jax.data import make_scene, write_scene

    write_scene(make_scene("object", width=16, height=16, views=4, test_views=1), "blender", tmp_path / "tiny")
    # the training processes: CPU JAX (conftest), the tests' compilation cache, no home-folder scene cache
    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", os.environ["FRUGAL_JAX_TEST_CACHE"])
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.setenv("FRUGAL_JAX_CACHE", str(tmp_path / "cache"))
    spec = _write(tmp_path, {"name": "tiny", "methods": {"tensorf": {}}, "scenes": ["tiny"], "seeds": [0, 1],
                             "train": {"steps": 3, "preset": "fast"}})
    out = tmp_path / "out"
    assert sweep.main([str(spec), "--out", str(out), "--workers", "2"]) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    names = ["tensorf-tiny-base-s0", "tensorf-tiny-base-s1"]
    for name in names:
        assert (out / "runs" / name / "metrics.json").is_file()
        assert f"[ok] {name}" in printed and (out / "logs" / f"{name}.log").is_file()
    table = (out / "sweep.md").read_text()
    assert "| tensorf | tiny | base | 0 |" in table and "| tensorf | tiny | base | 1 |" in table
    assert "| tensorf | tiny | base | 2 |" in table and " ± " in table  # the group over both seeds
    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[0].startswith("name,label,scene,tag,seed")
    assert (out / "pareto.png").stat().st_size > 0
    stamps = {n: (out / "runs" / n / "metrics.json").stat().st_mtime_ns for n in names}

    assert sweep.main([str(spec), "--out", str(out), "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    assert all(f"[skip] {n}" in printed for n in names) and "0 trained, 2 skipped, 0 failed" in printed
    assert stamps == {n: (out / "runs" / n / "metrics.json").stat().st_mtime_ns for n in names}


def test_a_failed_run_is_reported_and_the_sweep_goes_on(tmp_path, monkeypatch, capsys):
    """Fake the training command: one run fails, the other writes metrics.json; exit status 1."""
    metrics = {"method": "tensorf", "psnr": 20.0, "ssim": 0.5, "lpips": None, "train_seconds": 1.0, "steps": 3,
               "flops_per_pixel": 1e6, "samples_per_ray": 8.0, "model_bytes": 2 ** 20}
    code = ("import json, pathlib, sys; out = pathlib.Path(sys.argv[sys.argv.index('--out') + 1]); "
            "seed = sys.argv[sys.argv.index('--seed') + 1]\n"
            "if seed == '1': print('boom: seed 1 diverged', file=sys.stderr); sys.exit(3)\n"
            f"out.mkdir(parents=True); (out / 'metrics.json').write_text(json.dumps({metrics!r}))")
    monkeypatch.setattr(sweep, "train_command", lambda run, train, python=sys.executable:
                        [python, "-c", code, "--seed", str(run.seed), "--out", str(run.out)])
    spec = _write(tmp_path, {"methods": {"tensorf": {}}, "scenes": ["object"], "seeds": [0, 1]})
    out = tmp_path / "out"
    assert sweep.main([str(spec), "--out", str(out), "--workers", "2"]) == 1
    captured = capsys.readouterr()
    assert "[FAILED] tensorf-object-base-s1: exit status 3" in captured.err and "boom" in captured.err
    assert "boom: seed 1 diverged" in (out / "logs" / "tensorf-object-base-s1.log").read_text()
    assert "1 trained, 0 skipped, 1 failed" in captured.out
    assert "| tensorf | object | base | 1 | 20.00 ± 0.00 |" in (out / "sweep.md").read_text()


def _fake_metrics_command(monkeypatch):
    """Replace the training command by one that writes a metrics.json at once."""
    code = ("import json, pathlib, sys; out = pathlib.Path(sys.argv[-1]); out.mkdir(parents=True); "
            "(out / 'metrics.json').write_text(json.dumps({'method': 'tensorf', 'psnr': 20.0, 'ssim': 0.5, "
            "'train_seconds': 1.0, 'flops_per_pixel': 1.0, 'model_bytes': 1}))")
    monkeypatch.setattr(sweep, "train_command", lambda run, train, python=sys.executable:
                        [python, "-c", code, str(run.out)])


def _fake_module(name: str, **attrs):
    module = type(sys)(name)
    module.__spec__ = importlib.machinery.ModuleSpec(name, None)
    module.__dict__.update(attrs)
    return module


def test_submitit_backend_submits_the_same_commands(tmp_path, monkeypatch, capsys):
    """A stand-in for submitit (not installed here) that runs each submitted function at once."""
    import contextlib
    import types

    submitted, params = [], {}

    class AutoExecutor:
        def __init__(self, folder):
            params["folder"] = folder

        def update_parameters(self, **kw):
            params.update(kw)

        def batch(self):
            return contextlib.nullcontext()

        def submit(self, fn, *args):
            submitted.append(args[0])
            return types.SimpleNamespace(job_id=len(submitted), result=lambda: fn(*args))

    monkeypatch.setitem(sys.modules, "submitit", _fake_module("submitit", AutoExecutor=AutoExecutor))
    _fake_metrics_command(monkeypatch)
    spec = _write(tmp_path, {"methods": {"tensorf": {}}, "scenes": ["object"], "seeds": [0, 1],
                             "slurm": {"timeout_min": 5}})
    assert sweep.main([str(spec), "--out", str(tmp_path / "o"), "--backend", "submitit"]) == 0
    assert len(submitted) == 2 and params["timeout_min"] == 5 and params["folder"].endswith("submitit")
    assert "2 trained, 0 skipped, 0 failed" in capsys.readouterr().out


def test_ray_backend_submits_the_same_commands(tmp_path, monkeypatch, capsys):
    """A stand-in for ray (not installed here) whose tasks run when submitted."""
    options = {}

    def remote(*args, **kw):
        if not kw:  # ray.remote(fn)
            return _Task(args[0])
        options.update(kw)
        return _Task

    class _Task:
        def __init__(self, fn):
            self.fn = fn

        def remote(self, *args):
            return _Ref(self.fn(*args))

    class _Ref:  # a unique, hashable object reference
        def __init__(self, value):
            self.value = value

    ray = _fake_module("ray", init=lambda: None, remote=remote, get=lambda ref: ref.value,
                       wait=lambda refs, num_returns: (refs[:1], refs[1:]))
    monkeypatch.setitem(sys.modules, "ray", ray)
    _fake_metrics_command(monkeypatch)
    spec = _write(tmp_path, {"methods": {"tensorf": {}}, "scenes": ["object", "forward"], "ray": {"num_cpus": 2}})
    assert sweep.main([str(spec), "--out", str(tmp_path / "o"), "--backend", "ray"]) == 0
    assert options == {"num_cpus": 2} and "2 trained, 0 skipped, 0 failed" in capsys.readouterr().out
