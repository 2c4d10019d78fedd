"""The bad-input catalogue, driven through the real command line (``frugal_jax.cli.main`` in-process).

Every case breaks one thing (a scene file of some format, a run's checkpoint or config, an
argument, an output folder) and checks that the command ends with exit status 2 and one
``frugal-jax: error: ...`` line naming the file (or option) and the fault, no traceback, and
that nothing is lost: a refused ``train`` creates no run folder, and a command run on an
existing run leaves every file of it byte-identical (SHA-256 of each file before and after).

Scene cases reach the loaders of every format (D-NeRF, DyNeRF, RE10K, the transient HDF5 layout,
Blender, LLFF, DTU) through ``train``; run cases damage a copy of one tiny trained run (TensoRF,
16 x 16 pixels, 12 steps, checkpoints at steps 6 and 12) and call ``train --resume``, ``eval``,
``render`` and ``export-mesh`` on it. The loader-level catalogue is in tests/data/test_bad_input.py,
tests/data/test_dynamic.py, tests/data/test_re10k.py and tests/data/test_transient_data.py.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import hashlib
import io
import json
import os
import shutil
import stat
from pathlib import Path

import h5py
import imageio.v3 as iio
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.cli import main
from frugal_jax.data import make_dynamic_rig, make_scene, write_scene
from frugal_jax.data.synthetic.transient import make_transient_scene
from frugal_jax.data.transient import write_transient_scene
from frugal_jax.io import inspect_checkpoint, save_checkpoint
from frugal_jax.methods import METHODS

ERROR = "frugal-jax: error: "
#: Short TensoRF runs: no grid upsampling within the run (one compilation), small ray batches.
FAST = ["--preset", "fast", "--no-progress", "--set", "upsample_steps=1000,2000", "--set", "batch_rays=256"]


# ----------------------------------------------------------------------------- fixtures and helpers


pytestmark = pytest.mark.usefixtures("cache_dir")  # built-in scenes render into a temporary cache


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """One tiny valid scene per on-disk format: {format: folder}."""
    root = tmp_path_factory.mktemp("scenes")
    small = {"width": 8, "height": 8, "views": 3, "test_views": 1}
    return {
        "dnerf": write_scene(make_scene("dynamic", **small), "dnerf", root / "dnerf"),
        "dynerf": write_scene(make_dynamic_rig(width=8, height=8, cameras=2, frames=3), "dynerf", root / "dynerf"),
        "re10k": write_scene(make_scene("forward", width=8, height=8, views=12, test_views=1), "re10k",
                             root / "re10k"),
        "transient": write_transient_scene(make_transient_scene(**small, n_bins=16, bin_width=0.3, t0=4.0,
                                                                sigma_bins=1.0, samples_per_pixel=1, seed=0),
                                           root / "transient"),
        "blender": write_scene(make_scene("object", **small), "blender", root / "blender"),
        "llff": write_scene(make_scene("forward", **small), "llff", root / "llff"),
        "dtu": write_scene(make_scene("object", **small), "dtu", root / "dtu"),
    }


@pytest.fixture(scope="module")
def trained(cache_dir, tmp_path_factory):
    """A finished 12-step TensoRF run on a 16 x 16 Blender scene: (run folder, scene folder)."""
    root = tmp_path_factory.mktemp("trained")
    scene = write_scene(make_scene("object", width=16, height=16, views=3, test_views=1), "blender", root / "scene")
    run = root / "run"
    with contextlib.redirect_stdout(io.StringIO()):  # capsys is function-scoped
        rc = main(["train", "tensorf", "--data", str(scene), "--steps", "12", "--ckpt-every", "6", *FAST,
                   "--out", str(run)])
    assert rc == 0
    return run, scene


@pytest.fixture()
def run(trained, tmp_path) -> Path:
    """A private copy of the trained run, to damage."""
    return Path(shutil.copytree(trained[0], tmp_path / "run"))


def _hashes(folder: Path) -> dict:
    """{relative path: SHA-256} of every file under ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _error(capsys) -> str:
    """The captured stderr, checked to be exactly one error line (no traceback); returns the message."""
    err = capsys.readouterr().err
    assert err.startswith(ERROR) and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err[len(ERROR):-1]


def _refused(capsys, argv, *needles) -> str:
    """Run the CLI; it must exit 2 with one error line holding every needle. Returns the message."""
    assert main([str(a) for a in argv]) == 2
    msg = _error(capsys)
    for needle in needles:
        assert str(needle) in msg, f"{needle!r} not in: {msg}"
    return msg


def _edit_json(path: Path, edit) -> Path:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    return path


def _edit_npy(path: Path, edit) -> Path:
    np.save(path, edit(np.load(path)))
    return path


def _edit_npz(path: Path, edit) -> Path:
    arrays = dict(np.load(path))
    edit(arrays)
    np.savez(path, **arrays)
    return path


def _cut(path: Path, keep: int | None = None) -> Path:
    """Truncate a file to ``keep`` bytes (default half)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 if keep is None else keep])
    return path


def _nan_in_pose(frame: int):
    def edit(doc):
        doc["frames"][frame]["transform_matrix"][1][3] = float("nan")
    return edit


def _camera_file(root: Path) -> Path:
    (txt,) = root.glob("*.txt")
    return txt


def _edit_camera_line(root: Path, lineno: int, edit) -> Path:
    path = _camera_file(root)
    lines = path.read_text().splitlines()
    lines[lineno - 1] = edit(lines[lineno - 1].split())
    path.write_text("\n".join(lines) + "\n")
    return path


def _nth_frame(root: Path, n: int) -> Path:
    return sorted((root / "frames").iterdir(), key=lambda p: int(p.stem))[n]


def _zero_transient(root: Path) -> Path:
    path = root / "train" / "train_001.h5"
    with h5py.File(path, "r+") as f:
        f["data"][...] = 0.0
    return path


def _rename_dataset(root: Path) -> Path:
    path = root / "test" / "test_000.h5"
    with h5py.File(path, "r+") as f:
        f.move("data", "transients")
    return path


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _unlink(path: Path) -> Path:
    path.unlink()
    return path


def _grey_image(root: Path) -> Path:
    path = root / "images" / "image001.png"
    iio.imwrite(path, np.zeros((8, 8), np.uint8))
    return path


def _set_row(a, row, col, value):
    a = a.copy()
    a[row, col] = value
    return a


# ----------------------------------------------------------------------------- scene files, every format

#: id: (format, damage(root) -> the file the message must name, the fault it must state, extra train args)
SCENE_CASES = {
    # D-NeRF: a Blender layout whose frames carry "time"
    "dnerf-missing-time": ("dnerf", lambda r: _edit_json(r / "transforms_test.json",
                                                         lambda d: d["frames"][0].pop("time")),
                           "missing key 'time' in frame 0", []),
    "dnerf-null-time": ("dnerf", lambda r: _edit_json(r / "transforms_val.json",
                                                      lambda d: d["frames"][0].__setitem__("time", None)),
                        "must be a number in [0, 1], found None", []),
    "dnerf-nan-time": ("dnerf", lambda r: _edit_json(r / "transforms_train.json",
                                                     lambda d: d["frames"][2].__setitem__("time", float("nan"))),
                       "'time' of frame 2 (./train/r_2) is not finite", []),
    "dnerf-nan-pose": ("dnerf", lambda r: _edit_json(r / "transforms_train.json", _nan_in_pose(1)),
                       "transform_matrix holds a non-finite value (nan)", []),
    "dnerf-missing-frame": ("dnerf", lambda r: _unlink(r / "train/r_2.png"),
                            "missing image file", []),
    "dnerf-corrupt-png": ("dnerf", lambda r: _write(r / "test/r_0.png", b"\x89PNG\r\n\x1a\njunk"),
                           "cannot be read as an image", []),
    "dnerf-too-many-views": ("dnerf", lambda r: r / "transforms_train.json",
                             "asked for 5 training views but only 3 exist", ["--views", "5"]),
    # DyNeRF: LLFF's poses_bounds.npy beside one camNN.mp4 per camera
    "dynerf-poses-wrong-shape": ("dynerf", lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: a[:, :16]),
                                 "poses_bounds array has shape (2, 16), expected (N, 17)", []),
    "dynerf-poses-3d": ("dynerf", lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: a[..., None]),
                        "has shape (2, 17, 1), expected (N, 17)", []),
    "dynerf-poses-strings": ("dynerf", lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: a.astype(str)),
                             "does not hold a numeric array", []),
    "dynerf-nan-pose": ("dynerf", lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: _set_row(a, 1, 3, np.nan)),
                        "holds a non-finite value (nan) at index (1, 3)", []),
    "dynerf-truncated-npy": ("dynerf", lambda r: _cut(r / "poses_bounds.npy", 100), "cannot be read as a .npy", []),
    "dynerf-missing-video": ("dynerf", lambda r: _unlink(r / "cam00.mp4").with_name("poses_bounds.npy"),
                             "has 2 camera rows but the folder holds 1 videos", []),
    "dynerf-corrupt-video": ("dynerf", lambda r: _write(r / "cam01.mp4", b"\0\0\0\x18ftypmp42" + b"x" * 64),
                             "cannot be decoded as a video", []),
    "dynerf-truncated-video": ("dynerf", lambda r: _cut(r / "cam00.mp4"), "cannot be decoded as a video", []),
    # RE10K: <sequence>.txt camera lines beside frames/<timestamp>.png
    "re10k-malformed-line": ("re10k", lambda r: _edit_camera_line(r, 4, lambda f: " ".join(f[:10])),
                             "line 4 has 10 fields, expected 19", []),
    "re10k-non-numeric": ("re10k", lambda r: _edit_camera_line(r, 3, lambda f: " ".join(f[:5] + ["x"] + f[6:])),
                          "line 3, field 6: 'x' is not a number", []),
    "re10k-nan-pose": ("re10k", lambda r: _edit_camera_line(r, 2, lambda f: " ".join(f[:10] + ["nan"] + f[11:])),
                       "line 2, field 11: non-finite value nan", []),
    "re10k-missing-frame": ("re10k", lambda r: _unlink(_nth_frame(r, 4)),
                            "missing frame image for timestamp", []),
    "re10k-truncated-frame": ("re10k", lambda r: _cut(_nth_frame(r, 1), 30), "cannot be read as an image", []),
    # TransientNeRF's simulated lidar layout: <split>/<split>_NNN.h5, dataset "data" (H, W, T, 4)
    "transient-empty": ("transient", _zero_transient, "transient is empty", []),
    "transient-truncated-h5": ("transient", lambda r: _cut(r / "train/train_000.h5", 600),
                               "cannot be read as an HDF5 file", []),
    "transient-wrong-dataset": ("transient", _rename_dataset, "has no dataset 'data' (found ['transients'])", []),
    "transient-nan-pose": ("transient", lambda r: _edit_json(r / "transforms_test.json", _nan_in_pose(0)),
                           "transform_matrix holds a non-finite value (nan)", []),
    "transient-too-many-views": ("transient", lambda r: r / "transforms_train_v3.json",
                                 "asked for 7 training views but only 3 exist", ["--views", "7"]),
    # the static formats: NaN poses and wrong dtypes
    "blender-nan-pose": ("blender", lambda r: _edit_json(r / "transforms_test.json", _nan_in_pose(0)),
                         "transform_matrix holds a non-finite value (nan)", []),
    "llff-nan-pose": ("llff", lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: _set_row(a, 1, 7, np.nan)),
                      "holds a non-finite value (nan) at index (1, 7)", []),
    "dtu-nan-pose": ("dtu", lambda r: _edit_npz(r / "cameras.npz",
                                                lambda c: c.__setitem__("world_mat_1", c["world_mat_1"] * np.nan)),
                     "world_mat_1 holds a non-finite value (nan)", []),
    "dtu-string-matrix": ("dtu", lambda r: _edit_npz(r / "cameras.npz",
                                                     lambda c: c.__setitem__("world_mat_0",
                                                                             c["world_mat_0"].astype(str))),
                          "world_mat_0 is not numeric", []),
    "llff-grey-image": ("llff", _grey_image, "has 1 channels, expected 3 or 4", []),
}


@pytest.mark.parametrize("case", sorted(SCENE_CASES))
def test_bad_scene_file_is_refused_naming_it(case, scenes, tmp_path, capsys):
    fmt, damage, fault, extra = SCENE_CASES[case]
    root = Path(shutil.copytree(scenes[fmt], tmp_path / "scene"))
    named = damage(root)
    before = _hashes(root)
    out = tmp_path / "run"
    msg = _refused(capsys, ["train", "tensorf", "--data", root, "--out", out, "--steps", "2", *FAST, *extra],
                   named, fault)
    assert msg.startswith(f"{named}: ")
    assert not out.exists()  # refused before the run folder was made
    assert _hashes(root) == before  # the loader never writes into the scene


def test_catalogue_fixtures_are_valid(scenes):
    """Each undamaged scene loads, so every refusal above is its damage's doing."""
    from frugal_jax.data import load_scene

    expected = {"dnerf": 4, "dynerf": 6, "re10k": 13, "transient": 4, "blender": 5, "llff": 4, "dtu": 4}
    for fmt, root in scenes.items():
        scene = load_scene(root)
        assert scene.fmt == fmt and scene.n_views == expected[fmt], (fmt, scene.n_views)


# ----------------------------------------------------------------------------- train arguments


@pytest.mark.parametrize("method", sorted(METHODS))
def test_unknown_set_key_for_each_method(method, tmp_path, capsys):
    out = tmp_path / "run"
    config_cls = METHODS[method][0]
    _refused(capsys, ["train", method, "--data", "object", "--out", out, "--set", "no_such_key=1"],
             f"{config_cls.__name__} has no setting 'no_such_key' (an added loss term's is <term>.<field>); "
             "settings: ")
    assert not out.exists()


@pytest.mark.parametrize("flag, value, fault", [
    ("--steps", "0", "--steps must be >= 1, got 0"),
    ("--steps", "-5", "--steps must be >= 1, got -5"),
    ("--ckpt-every", "0", "--ckpt-every must be >= 1, got 0"),
    ("--views", "0", "views must be a positive integer, got 0"),
    ("--photons", "10", "--photons is a setting of the transient methods; tensorf has none"),
])
def test_bad_train_option(flag, value, fault, scenes, tmp_path, capsys):
    out = tmp_path / "run"
    _refused(capsys, ["train", "tensorf", "--data", scenes["blender"], "--out", out, *FAST, flag, value], fault)
    assert not out.exists()


def test_negative_photons_for_a_transient_method(scenes, tmp_path, capsys):
    transient_methods = sorted(m for m, (cfg, _) in METHODS.items() if "photons" in cfg.__dataclass_fields__)
    if not transient_methods:
        pytest.skip("no method takes --photons")
    out = tmp_path / "run"
    _refused(capsys, ["train", transient_methods[0], "--data", scenes["transient"], "--out", out, "--preset", "fast",
                      "--steps", "2", "--no-progress", "--photons", "-5"], "photons must be >= 0", "-5")
    assert not out.exists()


def test_data_path_is_a_file(scenes, tmp_path, capsys):
    data = scenes["blender"] / "transforms_train.json"
    _refused(capsys, ["train", "tensorf", "--data", data, "--out", tmp_path / "run", *FAST],
             f"{data}: is a file; expected a scene folder")
    assert not (tmp_path / "run").exists()


def test_unknown_method_is_an_argparse_error_for_train(capsys):
    with pytest.raises(SystemExit) as info:
        main(["train", "instant-ngp", "--data", "object"])
    assert info.value.code == 2
    assert "invalid choice: 'instant-ngp'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- output folders


def test_train_out_is_a_regular_file(scenes, tmp_path, capsys):
    out = tmp_path / "run"
    out.write_bytes(b"precious")
    _refused(capsys, ["train", "tensorf", "--data", scenes["blender"], "--out", out, *FAST],
             f"{out}: exists and is not a folder")
    assert out.read_bytes() == b"precious"


def test_bench_out_under_a_regular_file(trained, tmp_path, capsys):
    blocker = tmp_path / "tables"
    blocker.write_bytes(b"precious")
    before = _hashes(trained[0])
    _refused(capsys, ["bench", trained[0], "--out", blocker / "t.md"], blocker / "t.md", "not a directory")
    assert blocker.read_bytes() == b"precious" and _hashes(trained[0]) == before


class _ReadOnly:
    """Make ``folder`` unwritable: chmod 0o500 on it and every folder below (files 0o400).

    Root ignores permission bits, so when a probe file can still be created the OS's refusal is
    simulated instead: creating, opening for writing or making a folder under ``folder`` raises
    the PermissionError (errno EACCES, the path) the OS would raise.
    """

    def __init__(self, folder: Path, monkeypatch):
        self.folder = Path(folder).resolve()
        self.modes = {p: p.stat().st_mode for p in [self.folder, *self.folder.rglob("*")]}
        for p in self.modes:
            p.chmod(0o500 if p.is_dir() else 0o400)
        probe = self.folder / ".probe"
        try:
            probe.write_bytes(b"")
        except PermissionError:
            self.simulated = False
            return
        probe.unlink()
        self.simulated = True
        self._patch(monkeypatch)

    def _denied(self, path) -> bool:
        try:
            return Path(os.fspath(path)).resolve().is_relative_to(self.folder)
        except TypeError:  # a file descriptor
            return False

    def _refuse(self, path):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fspath(path))

    def _patch(self, monkeypatch):
        real_open, real_os_open, real_mkdir = builtins.open, os.open, os.mkdir
        writes = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC

        def open_(file, mode="r", *args, **kwargs):
            if any(c in mode for c in "wax+") and self._denied(file):
                self._refuse(file)
            return real_open(file, mode, *args, **kwargs)

        def os_open(path, flags, *args, **kwargs):
            if flags & writes and self._denied(path):
                self._refuse(path)
            return real_os_open(path, flags, *args, **kwargs)

        def mkdir(path, *args, **kwargs):
            if self._denied(path):
                self._refuse(path)
            return real_mkdir(path, *args, **kwargs)

        monkeypatch.setattr(builtins, "open", open_)
        monkeypatch.setattr(io, "open", open_)
        monkeypatch.setattr(os, "open", os_open)
        monkeypatch.setattr(os, "mkdir", mkdir)

    def restore(self):
        for p, mode in sorted(self.modes.items(), key=lambda kv: len(kv[0].parts)):
            p.chmod(stat.S_IMODE(mode))


@pytest.fixture()
def read_only(monkeypatch):
    made = []

    def make(folder):
        made.append(_ReadOnly(folder, monkeypatch))
        return made[-1]

    yield make
    for r in made:
        r.restore()


def test_train_out_under_an_unwritable_folder(scenes, tmp_path, capsys, read_only):
    parent = tmp_path / "locked"
    parent.mkdir()
    read_only(parent)
    out = parent / "run"
    _refused(capsys, ["train", "tensorf", "--data", scenes["blender"], "--out", out, *FAST],
             f"{out}: permission denied")
    assert not out.exists()


@pytest.mark.parametrize("command", [["eval"], ["render", "--frames", "2"]])
def test_command_on_an_unwritable_run(command, run, capsys, read_only):
    before = _hashes(run)
    read_only(run)
    msg = _refused(capsys, [command[0], run, *command[1:]], "permission denied")
    assert msg.startswith(str(run))  # the file it could not write, inside the run
    assert _hashes(run) == before


# ----------------------------------------------------------------------------- damaged runs


def _overwrite_checkpoint(path: Path, tree, meta) -> Path:
    """A valid checkpoint file (checksums right) holding ``tree`` and ``meta``."""
    tmp = save_checkpoint(path.with_name("scratch.eqx"), tree, 12, meta)
    os.replace(tmp, path)
    return path


def _flip_byte(path: Path) -> Path:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    return path


def _ckpt(run: Path, name="ckpt.eqx") -> Path:
    return run / "checkpoints" / name


def _damage_both(run: Path) -> Path:
    _cut(_ckpt(run, "ckpt.prev.eqx"), 20)
    return _flip_byte(_ckpt(run))


def _foreign_structure(run: Path) -> Path:
    meta = inspect_checkpoint(_ckpt(run))["meta"]
    for name in ("ckpt.eqx", "ckpt.prev.eqx"):
        _overwrite_checkpoint(_ckpt(run, name), {"weights": jnp.zeros(3)}, dict(meta))
    return _ckpt(run)


def _foreign_meta(run: Path) -> Path:
    return _overwrite_checkpoint(_ckpt(run), {"weights": jnp.zeros(3)}, {"method": "nerfacto"})


def _truncate_newest_only(run: Path) -> Path:
    _unlink(_ckpt(run, "ckpt.prev.eqx"))
    return _cut(_ckpt(run))


def _edit_config(edit):
    return lambda run: _edit_json(run / "config.json", edit)


def _broken_scene_config(trained_scene: Path):
    """A run whose scene (a copy) has lost one image."""
    def damage(run):
        scene = Path(shutil.copytree(trained_scene, run.parent / "scene-copy"))
        (scene / "train" / "r_1.png").unlink()
        _edit_json(run / "config.json", lambda c: c.__setitem__("data", str(scene)))
        return scene / "train" / "r_1.png"
    return damage


def _garbage_curve(run: Path) -> Path:
    path = run / "curve.csv"
    path.write_bytes(b"\x00\xff\xfe garbage \x00")
    return path


RESUME = ["train", "tensorf", "--data", "{scene}", "--out", "{run}", "--resume", "--no-progress"]
EVAL, RENDER = ["eval", "{run}"], ["render", "{run}", "--frames", "2"]
MESH = ["export-mesh", "{run}", "--resolution", "16"]

#: id: (damage(run) -> the path the message must name, the fault, the command)
RUN_CASES = {
    # checkpoints: corrupt, truncated, of another model, of another method
    "resume-both-checkpoints-damaged": (_damage_both, "no loadable checkpoint", RESUME),  # both named, as render
    "resume-foreign-structure": (_foreign_structure, "structure differs from like_pytree", RESUME),
    "resume-foreign-meta": (_foreign_meta, "meta has no key 'aabb'", RESUME),
    "resume-finished-run-without-checkpoints": (lambda r: shutil.rmtree(r / "checkpoints") or r / "checkpoints",
                                                "no checkpoint (ckpt.eqx or ckpt.prev.eqx)", RESUME),
    "resume-garbage-curve": (_garbage_curve, "cannot be read as a CSV curve", RESUME),
    "resume-curve-of-another-run": (lambda r: _write(r / "curve.csv", b"step,seconds,total\n1,0.1,0.5\n"),
                                    "differs from the expected", RESUME),
    "resume-other-method": (lambda r: r, "holds a tensorf run, not frugalnerf",
                            [a.replace("tensorf", "frugalnerf") for a in RESUME]),
    "resume-config-unknown-setting": (_edit_config(lambda c: c["request"].__setitem__("learning_rate", 0.1)),
                                      "'request' has unknown setting 'learning_rate' for tensorf", RESUME),
    "eval-foreign-structure": (_foreign_structure, "structure differs from like_pytree", EVAL),
    "eval-foreign-meta": (_foreign_meta, "meta has no key 'aabb'", EVAL),
    "eval-corrupt-config": (lambda r: _write(r / "config.json", b'{"method": "tensorf",'),
                            "invalid JSON", EVAL),
    "eval-config-missing-key": (_edit_config(lambda c: c.pop("data_args")), "missing key 'data_args'", EVAL),
    "eval-config-unknown-data-arg": (_edit_config(lambda c: c["data_args"].__setitem__("zoom", 2)),
                                     "'data_args' has unknown setting 'zoom'", EVAL),
    "eval-corrupt-metrics": (lambda r: _write(r / "metrics.json", b"{"),
                             "invalid JSON", EVAL),
    "eval-unknown-method": (_edit_config(lambda c: c.__setitem__("method", "nerfacto")),
                            "unknown method 'nerfacto'", EVAL),
    "render-unknown-method": (_edit_config(lambda c: c.__setitem__("method", "nerfacto")),
                              "unknown method 'nerfacto'", RENDER),
    "export-mesh-unknown-method": (_edit_config(lambda c: c.__setitem__("method", "nerfacto")),
                                   "unknown method 'nerfacto'", MESH),
    "render-both-checkpoints-damaged": (_damage_both, "no loadable checkpoint", RENDER),
    "render-no-checkpoints": (lambda r: shutil.rmtree(r / "checkpoints") or _ckpt(r), "no such checkpoint", RENDER),
    "render-frames-0": (lambda r: "--frames", "--frames must be >= 1, got 0", ["render", "{run}", "--frames", "0"]),
    "render-time-on-static-run": (lambda r: r, "--time is for dynamic runs", RENDER + ["--time", "0.5"]),
    "render-videos-is-a-file": (lambda r: _write(r / "videos", b"x"), "not a directory",
                                RENDER),
    "export-mesh-truncated-checkpoint": (_truncate_newest_only, "truncated", MESH),
    "export-mesh-mesh-is-a-file": (lambda r: _write(r / "mesh", b"x"),
                                   "exists and is not a folder", MESH),
    "export-mesh-unknown-format": (lambda r: "stl", "unknown mesh format 'stl'", MESH + ["--format", "stl"]),
    "export-mesh-resolution-0": (lambda r: "--resolution", "--resolution must be >= 2, got 0",
                                 ["export-mesh", "{run}", "--resolution", "0"]),
    "export-mesh-bad-lod": (lambda r: "--lod", "give comma-separated integers", MESH + ["--lod", "0,x"]),
    "eval-scene-image-missing": (None, "missing image file", EVAL),  # damage set in the test (needs the scene)
}


@pytest.mark.parametrize("case", sorted(RUN_CASES))
def test_damaged_run_is_refused_and_kept(case, run, trained, capsys):
    damage, fault, command = RUN_CASES[case]
    named = (damage or _broken_scene_config(trained[1]))(run)
    before = _hashes(run)
    argv = [a.format(run=run, scene=trained[1]) for a in command]
    msg = _refused(capsys, argv, named, fault)
    if isinstance(named, Path):
        assert msg.startswith(str(named))
    assert _hashes(run) == before  # every file kept, byte for byte, and none added


def test_resume_falls_back_to_the_previous_checkpoint(run, trained, capsys):
    """The newest checkpoint corrupt: --resume continues from step 6 and loses nothing but the damaged file."""
    prev = _ckpt(run, "ckpt.prev.eqx")
    prev_bytes = prev.read_bytes()
    _flip_byte(_ckpt(run))
    before = _hashes(run)
    with pytest.warns(UserWarning) as caught:
        rc = main(["train", "tensorf", "--data", str(trained[1]), "--out", str(run), "--resume", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    notes = [str(w.message) for w in caught]
    assert any(n.startswith(f"falling back to ckpt.prev.eqx: {_ckpt(run)}: payload checksum mismatch") for n in notes)
    after = _hashes(run)
    assert set(before) <= set(after)  # curve.csv, metrics.json, config.json, renders: all still there
    for name in ("run.json", "config.json"):
        assert after[name] == before[name]
    assert prev.read_bytes() == prev_bytes  # the good checkpoint kept as the fallback
    assert inspect_checkpoint(_ckpt(run))["step"] == 12  # the damaged newest replaced by a good one
    curve = (run / "curve.csv").read_text().splitlines()
    assert curve[0].startswith("step,seconds,") and curve[-1].startswith("12,")
    assert json.loads((run / "metrics.json").read_text())["steps"] == 12


def test_eval_falls_back_to_the_previous_checkpoint(run, capsys):
    _flip_byte(_ckpt(run))
    before = _hashes(run)
    with pytest.warns(UserWarning, match=r"falling back to ckpt.prev.eqx: .*ckpt.eqx: payload checksum mismatch"):
        assert main(["eval", str(run)]) == 0
    after = _hashes(run)
    assert set(after) == set(before)
    for name, digest in before.items():  # eval rewrites metrics and renders only
        if not (name == "metrics.json" or name.startswith(("renders", "depth"))):
            assert after[name] == digest, name
