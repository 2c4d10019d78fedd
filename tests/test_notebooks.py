"""The notebooks in ``notebooks/``: stored without outputs, and run end to end at tiny settings.

Each notebook is executed with nbclient in a fresh kernel (FRUGAL_JAX_NOTEBOOK_TINY=1, CPU, the
repository's persistent compilation cache) in a temporary working directory, where it writes
``runs/notebooks/<name>/results.json``; the numbers in it are checked against the truth or a baseline.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

import ipykernel  # noqa: F401  (the kernel nbclient starts; a test dependency, so a missing one fails here)
import nbclient
import nbformat

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
NAMES = ("quickstart", "custom_loss", "transients", "dynamic", "meshes")


def read(name: str):
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


def test_every_notebook_is_tested():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_stored_without_outputs(name):
    nb = read(name)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and nb.cells[0].cell_type == "markdown"
    for cell in code:
        assert cell.outputs == [], f"{name}: a cell holds outputs"
        assert cell.execution_count is None, f"{name}: a cell holds an execution count"
    assert 'os.environ.get("FRUGAL_JAX_NOTEBOOK_TINY") == "1"' in code[0].source, f"{name}: no settings cell first"


@pytest.fixture(scope="module")
def scene_cache(tmp_path_factory):
    """One FRUGAL_JAX_CACHE for every notebook, so built-in scenes never land in the home folder."""
    return tmp_path_factory.mktemp("scenes")


def execute(name: str, workdir: Path, scene_cache: Path, monkeypatch) -> dict:
    """Run notebook ``name`` in ``workdir`` (the kernel inherits this environment); its results.json."""
    monkeypatch.setenv("FRUGAL_JAX_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", os.environ["FRUGAL_JAX_TEST_CACHE"])
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # small programs too: most of a tiny run
    monkeypatch.setenv("FRUGAL_JAX_CACHE", str(scene_cache))
    nb = read(name)
    client = nbclient.NotebookClient(nb, timeout=600, startup_timeout=120, kernel_name="python3",
                                     resources={"metadata": {"path": str(workdir)}})
    client.execute()  # raises CellExecutionError, naming the cell, on the first error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, errors
    return json.loads((workdir / "runs" / "notebooks" / name / "results.json").read_text())


def mean_colour_psnr(scene, view: int) -> float:
    """PSNR of an image of the training views' mean colour: the floor a trained field must beat."""
    from frugal_jax.metrics import psnr
    truth = scene.images[view]
    mean = scene.images[scene.train_ids].mean(axis=(0, 1, 2))
    return float(psnr(np.broadcast_to(mean, truth.shape), truth))


def forward_floor(results: dict) -> float:
    """Mean-colour PSNR of the test view of the notebook's 2-view forward scene (read from the scene cache)."""
    from frugal_jax.data import resolve_data
    width, height = results["size"]
    return mean_colour_psnr(resolve_data("forward", views=2, width=width, height=height), results["view"])


def test_quickstart(tmp_path, scene_cache, monkeypatch):
    results = execute("quickstart", tmp_path, scene_cache, monkeypatch)
    floor = forward_floor(results)
    assert set(results["psnr"]) == {"TensoRF", "FrugalNeRF"}
    for name, value in results["psnr"].items():
        assert math.isfinite(value) and value > floor, (name, value, floor)


def test_custom_loss(tmp_path, scene_cache, monkeypatch):
    results = execute("custom_loss", tmp_path, scene_cache, monkeypatch)
    assert {"entropy", "entropy_hit_fraction"} <= set(results["curve_columns"])
    floor = forward_floor(results)
    for name, value in results["psnr"].items():
        assert math.isfinite(value) and value > floor, (name, value, floor)
    entropy = results["final_entropy"]
    assert 0 < entropy["FrugalNeRF + entropy"] < entropy["FrugalNeRF"]  # the weighted term lowers what it measures
    focal = results["focal"]
    assert set(focal) == {"true", "optimistix", "jaxopt"}
    for solver in ("optimistix", "jaxopt"):  # both start 5 % off the truth the target was rendered at
        assert abs(focal[solver] / focal["true"] - 1) < 2e-3, (solver, focal)


def test_transients(tmp_path, scene_cache, monkeypatch):
    results = execute("transients", tmp_path, scene_cache, monkeypatch)
    truth, fits = results["truth"], results["fits"]
    bin_depth = 0.05 / 2  # one time bin of path length, in depth
    for name, fit in fits.items():
        assert abs(fit["depth"] - truth["depth"]) < 0.25 * bin_depth, (name, fit)
    assert abs(fits["Poisson NLL"]["albedo"] - truth["albedo"]) < 0.1 * truth["albedo"]
    iou = [results["iou"][k] for k in sorted(results["iou"], key=float)]
    assert all(0 < a < b <= 1 for a, b in zip(iou, iou[1:]))  # more photons, closer to the clean transient


def test_dynamic(tmp_path, scene_cache, monkeypatch):
    results = execute("dynamic", tmp_path, scene_cache, monkeypatch)
    assert results["dwt_error"] < 1e-5
    assert math.isfinite(results["psnr"]) and results["psnr"] > 5
    assert abs(results["psnr_compressed"] - results["psnr"]) < 0.5
    assert results["compression_ratio"] > 1
    assert (tmp_path / "runs" / "notebooks" / "dynamic" / "coefficients.png").stat().st_size > 0


def test_meshes(tmp_path, scene_cache, monkeypatch):
    results = execute("meshes", tmp_path, scene_cache, monkeypatch)
    faces, to_level0 = results["faces"], results["chamfer_to_level0"]
    assert len(faces) == 3 and all(a > b for a, b in zip(faces, faces[1:]))
    assert to_level0[0] == 0 and all(a < b for a, b in zip(to_level0, to_level0[1:]))
    assert results["chamfer_to_gt"][0] < 0.3  # GT scaled to extent 10: within 3 % of the object's size
    assert results["bake_psnr"] > 30
    out = tmp_path / "runs" / "notebooks" / "meshes"
    assert all((out / f).is_file() for f in ("mesh_lod0.ply", "textured/mesh.obj", "textured/diffuse.png"))
