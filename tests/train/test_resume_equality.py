"""Every method resumes exactly: a run stopped by a real SIGTERM mid-way and resumed into the same run
directory writes the curve and metrics of the uninterrupted run, bit for bit.

The resumed run repeats the first STOP steps from scratch with the same config and seed, so its
curve rows before the stop and its final metrics also check that training is deterministic. The
tiny configs put grid events (upsampling, alpha masks, occupancy updates, NeRF2Mesh's specular
switch) on both sides of the stop, so the checkpoint must carry the state they leave behind.
NeRF2Mesh runs on the forward-facing scene, where its mesh stage is the geometry only (cheap).
A method added to the registry needs an entry in TINY: without one its tests fail, they are not skipped.

Every run also carries a user's three loss terms (``tests/user_terms.py``: one on the standard outputs,
one on per-ray arrays the user added, one drawing from its key), plugged in through ``runs.train``: their
columns reach the curve, their random draws resume bit for bit, and the loss is their weighted sum with
the method's own terms.
"""

import json
import math
import signal

import numpy as np
import pytest

from frugal_jax import runs
from frugal_jax.data import make_scene, write_scene
from frugal_jax.io import inspect_checkpoint, read_curve
from frugal_jax.methods import METHODS
from frugal_jax.methods.transientangelo import SAME_RUN_AS
from frugal_jax.train.loop import Interrupted, fit

STEPS, STOP, EVAL_EVERY, SIZE = 8, 5, 4, 16
#: built-in scene -> (writer format, make_scene arguments)
SCENES = {"object": ("blender", {"views": 4, "test_views": 1}), "forward": ("llff", {"views": 6, "test_views": 1}),
          "dynamic": ("dnerf", {"views": 4, "test_views": 1}),
          "transient": ("transient", {"views": 2, "test_views": 1})}
#: one grid event before the stop (its shapes, grid and budgets must come back from the checkpoint)
#: and one after it (the schedule must go on from the restored step)
TENSORF = {"batch_rays": 64, "n_voxel_init": 8 ** 3, "n_voxel_final": 10 ** 3, "upsample_steps": (3,),
           "alpha_mask_steps": (6,), "alpha_mask_threshold": 1e-6, "eval_chunk": 256}
PLANES = {"batch_rays": 64, "n_samples": 16, "occupancy_resolution": 8, "occupancy_steps": (3, 6),
          "eval_chunk": 256}
#: method -> (scene, training views or None for all, config overrides)
TINY = {"tensorf": ("object", None, TENSORF),
        "frugalnerf": ("forward", 2, {**TENSORF, "novel_rays": 16, "ndc_samples": 16, "novel_poses": 8,
                                      "patch_size": 3, "scale_factors": (1, 4)}),
        "waveplanes": ("dynamic", None, {**PLANES, "resolution": (8, 8, 8, 4), "occupancy_times": 2,
                                         "wavelet": "db2"}),
        "kplanes": ("dynamic", None, {**PLANES, "resolution": (4, 4, 4, 4), "occupancy_times": 2}),
        "nerf2mesh": ("forward", None, {**PLANES, "ndc_samples": 16, "n_levels": 4, "log2_table_size": 10,
                                        "max_resolution": 32, "diffuse_steps": 6, "mcubes_resolution": 16,
                                        "decimate_target": 500})}
#: the transient / surface methods: their schedules (hash levels, RegNeRF's annealing, cosine annealing)
#: are functions of the restored step; progressive levels switch on at steps 2, 4, 6 on both sides of the stop
SURFACE = {"batch_rays": 64, "n_samples": 16, "n_patches": 1, "unseen_poses": 4, "n_levels": 4, "log2_table_size": 10,
           "max_resolution": 32, "start_level": 1, "level_update_steps": 2, "anneal_steps": 6, "eval_chunk": 256,
           "mcubes_resolution": 16}
TINY.update({name: ("transient", None, SURFACE)
             for name in ("transientangelo", "neuralangelo", "regnerf", "monosdf", "transientnerf")})
#: wall-clock entries, and what a process compiles (a resumed process compiles its step again)
TIMING_KEYS = ("train_seconds", "mesh_seconds", "compile_seconds", "train_programs", "compiled_programs")


def tiny_setup(method: str):
    """(scene, views, overrides) of a method's tiny run; an unknown method is an error, not a skip."""
    if method not in TINY:
        pytest.fail(f"no tiny run for method {method!r}: add it to TINY in {__file__}")
    return TINY[method]


@pytest.fixture(scope="module")
def scene_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    return {kind: write_scene(make_scene(kind, width=SIZE, height=SIZE, seed=0, **args), fmt, root / kind)
            for kind, (fmt, args) in SCENES.items()}


def train(method: str, scene_dirs, out, user_terms, **kwargs) -> dict:
    scene, views, overrides = tiny_setup(method)
    return runs.train(method, str(scene_dirs[scene]), out, views=views, steps=STEPS, preset="fast",
                      overrides=overrides, progress=False, eval_every=EVAL_EVERY, ckpt_every=STEPS,
                      terms=user_terms.terms(), rays=user_terms.user_rays, **kwargs)


def signal_at(run_cls, step: int, signum: int):
    """A train_step for ``run_cls`` that sends this process ``signum`` right after step ``step``."""
    original = run_cls.train_step

    def train_step(self):
        logs = original(self)
        if self.step == step:
            signal.raise_signal(signum)  # handled by the training loop's handler, as a kill would be
        return logs

    return train_step


def without_timings(metrics):
    """metrics.json without the wall-clock entries (at any depth)."""
    if isinstance(metrics, dict):
        return {k: without_timings(v) for k, v in metrics.items() if k not in TIMING_KEYS}
    if isinstance(metrics, list):
        return [without_timings(v) for v in metrics]
    return metrics


def test_methods_not_run_share_a_tested_run_class():
    """The methods left out run a tested method's step and checkpoint code unchanged (other loss weights)."""
    for name, other in SAME_RUN_AS.items():
        a, b = METHODS[name][1], METHODS[other][1]
        for attr in ("train_step", "checkpoint_tree", "checkpoint_meta", "like_tree", "restore"):
            assert getattr(a, attr) is getattr(b, attr), (name, attr)


@pytest.fixture(scope="module", params=sorted(set(METHODS) - set(SAME_RUN_AS)))
def runs_of(request, scene_dirs, tmp_path_factory, user_terms):
    """One method's uninterrupted run and its stopped-then-resumed twin: their folders, the stop, and
    the logs of one more step of the uninterrupted run with the objective it evaluated."""
    method = request.param
    root = tmp_path_factory.mktemp(method)
    trained = []
    with pytest.MonkeyPatch.context() as patch:  # keep the run object (its step is compiled already)
        patch.setattr(runs, "fit", lambda run, *a, **k: trained.append(run) or fit(run, *a, **k))
        train(method, scene_dirs, root / "full", user_terms)
    run = trained[0]
    objective = run.step_objective()
    extra_step = (run.train_step(), objective)
    _, run_cls = METHODS[method]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(run_cls, "train_step", signal_at(run_cls, STOP, signal.SIGTERM))
        with pytest.raises(Interrupted) as stopped:
            train(method, scene_dirs, root / "resumed", user_terms)
    header = inspect_checkpoint(root / "resumed" / "checkpoints" / "ckpt.eqx")
    stop = {"message": str(stopped.value), "step": header["step"],
            "metrics_before_resume": (root / "resumed" / "metrics.json").exists()}
    train(method, scene_dirs, root / "resumed", user_terms, resume=True)
    return method, root / "full", root / "resumed", stop, extra_step


def test_signal_stops_the_run_with_a_checkpoint(runs_of):
    method, _, _, stop, _ = runs_of
    assert stop["step"] == STOP, method
    assert f"stopped at step {STOP}" in stop["message"] and "--resume" in stop["message"]
    assert not stop["metrics_before_resume"]


def test_resumed_curve_equals_uninterrupted_curve(runs_of):
    method, full, resumed, _, _ = runs_of
    a, b = read_curve(full / "curve.csv"), read_curve(resumed / "curve.csv")
    assert list(a) == list(b), method
    assert list(a["step"]) == [*range(EVAL_EVERY, STEPS, EVAL_EVERY), STEPS]
    for column in a:
        if column != "seconds":
            np.testing.assert_array_equal(a[column], b[column], err_msg=f"{method}: {column}")
    assert np.isfinite(a["loss"]).all() and np.isfinite(a["test_psnr"][0])


def test_resumed_metrics_equal_uninterrupted_metrics(runs_of):
    method, full, resumed, _, _ = runs_of
    a = json.loads((full / "metrics.json").read_text())
    b = json.loads((resumed / "metrics.json").read_text())
    assert a["steps"] == b["steps"] == STEPS
    assert math.isfinite(a["psnr"])
    assert without_timings(a) == without_timings(b), method


def test_user_terms_reach_the_curve_and_sum_into_the_loss(runs_of, user_terms):
    method, full, _, _, (logs, objective) = runs_of
    user_terms.check_curve(full / "curve.csv")
    assert set(user_terms.terms()) <= set(objective), method
    user_terms.check_logs(logs, objective)
    config = json.loads((full / "config.json").read_text())
    assert set(config["request"]["python_terms"]) == set(user_terms.terms())
    assert config["request"]["rays"] is None  # made by a function of the ray table


def test_resuming_without_the_users_terms_is_refused(runs_of, scene_dirs):
    method, _, resumed, _, _ = runs_of
    scene, views, overrides = tiny_setup(method)
    with pytest.raises(ValueError, match="loss terms given in Python.*pass them again"):
        runs.train(method, str(scene_dirs[scene]), resumed, views=views, steps=STEPS, preset="fast",
                   overrides=overrides, progress=False, resume=True)
