"""A real SIGINT / SIGTERM stops training with a checkpoint; --resume finishes the run from it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from frugal_jax.data import make_scene, write_scene
from frugal_jax.io import inspect_checkpoint, read_curve

STEPS = 100


def _cli(*args):
    # every program cached, small ones too: the second parameter's two processes then load rather than compile
    # the few hundred small programs of a tiny run (both tests: 90 s instead of 100 s)
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=os.environ["FRUGAL_JAX_TEST_CACHE"],
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return subprocess.Popen([sys.executable, "-m", "frugal_jax.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for_rows(curve: Path, timeout: float = 240.0):
    start = time.time()
    while time.time() - start < timeout:
        if curve.is_file() and len(curve.read_text().splitlines()) >= 2:
            return
        time.sleep(0.2)
    raise TimeoutError(f"no curve rows in {curve} after {timeout} s")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_writes_a_checkpoint_and_resume_completes(signum, tmp_path):
    scene = write_scene(make_scene("object", width=16, height=16, views=6, test_views=1, seed=2), "blender",
                        tmp_path / "scene")
    out = tmp_path / "run"
    train = ["train", "tensorf", "--data", str(scene), "--steps", str(STEPS), "--preset", "fast",
             "--no-progress", "--out", str(out), "--set", "batch_rays=256"]
    proc = _cli(*train)
    _wait_for_rows(out / "curve.csv")
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped at step" in err and "--resume" in err
    header = inspect_checkpoint(out / "checkpoints" / "ckpt.eqx")
    stopped = header["step"]
    assert 50 <= stopped < STEPS
    assert not (out / "metrics.json").exists()
    proc = _cli(*train, "--resume")
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == STEPS
    curve = read_curve(out / "curve.csv")
    assert list(curve["step"]) == [50, 100]  # rows after the stop were truncated, none duplicated
