"""NeRF2Mesh (Tang et al. 2023): a volume field, then a textured mesh extracted, refined and baked from it.

Stage 1 trains :class:`~frugal_jax.fields.nerf2mesh.Nerf2MeshField` by volume rendering on an
occupancy grid (the run is :class:`~.waveplanes.PlaneRun`). Defaults are the code's
(``main.py``): Adam at 0.01 (eps 1e-15) decaying as 0.1^(step / steps), 30k steps of 4096
rays, hash-grid TV 1e-8 (on the densely stored levels), diffuse colour only for the first 1000 steps, density threshold 10 for the occupancy
grid and for marching cubes at 512^3, faces culled by visibility from the training cameras and
dilated by 5 rings, components under 8 faces or 5 % of the diagonal dropped, decimation to
3e5 faces. The mesh stages run when training ends (:meth:`Nerf2MeshRun.extra_metrics`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.scene import Scene
from ..export import density_fn, export_run_mesh, mesh_settings, training_cameras
from ..fields.nerf2mesh import Nerf2MeshField
from ..io import write_png
from ..io.rundir import write_json
from ..losses import GridTV, Photometric
from ..mesh import lod_chain, save_mesh
from ..mesh.appearance import BakedMesh, bake, baked_shader, neural_shader, render_views, specular_weights
from ..mesh.bake import sample_texture, save_textured_obj
from ..mesh.pipeline import field_mesh
from ..mesh.refine import RefineSettings, refine_mesh
from ..train.presets import with_preset
from ..metrics import psnr
from ..metrics.geometry import chamfer_distance
from .waveplanes import PlaneRun


@dataclasses.dataclass(frozen=True)
class Nerf2MeshConfig:
    """NeRF2Mesh hyper-parameters; names follow the code, defaults its synthetic-scene settings."""

    steps: int = 30000
    batch_rays: int = 4096
    lr: float = 0.01
    lr_final_ratio: float = 0.1
    adam_eps: float = 1e-15
    lambda_tv: float = 1e-8
    diffuse_steps: int = 1000
    n_levels: int = 16
    log2_table_size: int = 19
    base_resolution: int = 16
    max_resolution: int = 4096
    density_width: int = 32
    color_width: int = 64
    specular_width: int = 32
    n_samples: int = 512
    ndc_samples: int = 128
    occupancy_steps: tuple[int, ...] = (1000, 2000, 4000, 8000, 16000)
    occupancy_resolution: int = 128
    density_threshold: float = 10.0
    weight_threshold: float = 1e-4
    budget_margin: float = 1.3
    eval_chunk: int = 4096
    # mesh extraction (stage 1 -> mesh)
    mcubes_resolution: int = 512
    decimate_target: int = 300000
    visibility_rings: int = 5
    clean_min_faces: int = 8
    clean_min_diameter: float = 0.05
    # stage 2: refinement (vertex offsets + appearance) and baking
    refine_steps: int = 30000
    refine_batch_rays: int = 4096
    lr_vertices: float = 1e-4
    lambda_laplacian: float = 1e-3
    lambda_offsets: float = 0.1
    refine_fractions: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.7)
    refine_min_edge: float = 0.01
    max_faces: int = 100000
    texture_size: int = 0
    lod_fractions: tuple[float, ...] = (1.0, 0.25, 0.0625)
    mesh_supersample: int = 2
    seed: int = 0
    devices: int = 1  # data parallelism: every step's rays split over this many devices (frugal_jax.train.sharding)

    @classmethod
    def for_scene(cls, scene: Scene, steps: int | None = None, preset: str = "paper", **overrides):
        """The code's config scaled to ``steps`` (event steps keep their share of the run);
        ``preset="fast"`` sizes the grids for CPU runs (:meth:`fast_settings`)."""
        base = cls()
        if steps is not None and steps != base.steps:
            scale = steps / base.steps
            base = dataclasses.replace(
                base, steps=steps, diffuse_steps=int(round(base.diffuse_steps * scale)),
                refine_steps=max(1, int(round(base.refine_steps * scale))),
                occupancy_steps=tuple(sorted({max(1, round(s * scale)) for s in base.occupancy_steps})))
        return with_preset(base, cls, scene, preset, overrides)

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """8 levels of 2^15 rows up to 4 cells per pixel, 2048-ray batches, 2 samples per box
        voxel of the image size, occupancy at 64^3, marching cubes at 128^3."""
        side = max(scene.width, scene.height)
        return {"n_levels": 8, "log2_table_size": 15, "max_resolution": 4 * side, "batch_rays": 2048,
                "n_samples": 2 * side, "occupancy_resolution": 64, "mcubes_resolution": 128,
                "refine_steps": max(1, steps // 2), "refine_batch_rays": 2048, "decimate_target": 30000,
                "occupancy_steps": tuple(sorted({max(1, round(f * steps)) for f in (0.1, 0.3, 0.6)}))}

    def objective(self, dynamic: bool) -> dict:
        if dynamic:
            raise ValueError("NeRF2Mesh models static scenes; this scene has capture times")
        terms = {"rgb": Photometric()}
        if self.lambda_tv:
            terms["grid_tv"] = GridTV(weight=self.lambda_tv)
        return terms

    def build_field(self, scene: Scene, key):
        field = Nerf2MeshField(scene.bbox, key=key, n_levels=self.n_levels, log2_table_size=self.log2_table_size,
                               base_resolution=self.base_resolution, max_resolution=self.max_resolution,
                               density_width=self.density_width, color_width=self.color_width,
                               specular_width=self.specular_width)
        return field.with_specular(self.diffuse_steps <= 0)

    def optimizer(self, field) -> optax.GradientTransformation:
        """Adam (eps 1e-15) with the code's 0.1^(step / steps) decay; boxes and the specular switch frozen."""
        schedule = optax.exponential_decay(self.lr, transition_steps=max(self.steps, 1),
                                           decay_rate=self.lr_final_ratio)
        labels = jax.tree_util.tree_map(lambda _: "train", eqx.filter(field, eqx.is_array))
        labels = eqx.tree_at(lambda f: f.frozen_leaves(), labels, ("frozen",) * 3)
        return optax.multi_transform({"train": optax.adam(schedule, eps=self.adam_eps),
                                      "frozen": optax.set_to_zero()}, labels)


class Nerf2MeshRun(PlaneRun):
    """A NeRF2Mesh run: stage 1 by volume rendering, then the mesh stages when training ends."""

    name = "nerf2mesh"

    @property
    def occupancy_alpha(self) -> float:
        """Alpha of one sample step at the density threshold: the occupancy grid's cut."""
        return 1.0 - math.exp(-self.cfg.density_threshold * self.sample_step)

    def train_step(self) -> dict:
        if self.step == self.cfg.diffuse_steps and self.cfg.diffuse_steps > 0:  # end of the diffuse warm-up
            self.state = eqx.tree_at(lambda s: s.params, self.state, self.state.params.with_specular(True))
        return super().train_step()

    def extra_renders(self, rundir, views) -> None:
        return None

    def extra_metrics(self, rundir, views) -> dict:
        """The mesh stages (:func:`mesh_stages`) into ``mesh/``; their scores go to metrics.json.

        Forward-facing (NDC) scenes get the geometry only (``export-mesh``'s), as refinement and
        baking shade the mesh in the cameras' frame, where an NDC field has no colour to give."""
        if self.scene.ndc:
            note = "NDC scene: mesh geometry only (no refinement or baking)"
            try:
                report = export_run_mesh(self, rundir.path / "mesh", lods=(0, 1, 2))
            except ValueError as err:  # e.g. the density never reaches the level: keep the trained run
                return {"mesh_note": f"{note}; no mesh: {err}"}
            return {"mesh_faces": report["faces"], "lods": report["levels"], "mesh_note": note}
        return mesh_stages(self, rundir.path / "mesh", views)


def refine_settings(cfg: Nerf2MeshConfig) -> RefineSettings:
    return RefineSettings(steps=cfg.refine_steps, batch_rays=cfg.refine_batch_rays, lr=cfg.lr,
                          lr_final_ratio=cfg.lr_final_ratio, lr_vertices=cfg.lr_vertices,
                          lambda_laplacian=cfg.lambda_laplacian, lambda_offsets=cfg.lambda_offsets,
                          refine_fractions=cfg.refine_fractions, min_edge=cfg.refine_min_edge,
                          max_faces=cfg.max_faces, seed=cfg.seed)


def _psnr(images, scene, views) -> float:
    return float(np.mean([psnr(img, scene.images[v]) for img, v in zip(images, views)]))


def relight(baked: BakedMesh, scene, view: int, light_offset=(0.0, 0.0, 0.0), ambient: float = 0.2) -> np.ndarray:
    """The diffuse texture under a point light at the camera centre (plus ``light_offset``), Lambertian."""
    from ..mesh.raster import interpolate, vertex_normals
    light = scene.c2w[view][:3, 3] + np.asarray(light_offset)

    def shade(tri_id, bary, points, d):
        uv = np.asarray(interpolate(jnp.asarray(baked.uvs, jnp.float32), jnp.asarray(baked.faces), tri_id, bary))
        normals = interpolate(vertex_normals(jnp.asarray(baked.vertices, jnp.float32), jnp.asarray(baked.faces)),
                              jnp.asarray(baked.faces), tri_id, bary)
        n = np.asarray(normals) / np.maximum(np.linalg.norm(np.asarray(normals), axis=-1, keepdims=True), 1e-9)
        to_light = light - np.asarray(points)
        to_light /= np.maximum(np.linalg.norm(to_light, axis=-1, keepdims=True), 1e-9)
        lambert = np.abs(np.sum(n * to_light, axis=-1, keepdims=True))
        return sample_texture(baked.diffuse / 255.0, uv) * (ambient + (1.0 - ambient) * lambert)

    return render_views(baked.vertices, baked.faces, scene, [view], shade, scene.background, 2)[0]


def mesh_stages(run: Nerf2MeshRun, out_dir: Path, views) -> dict:
    """Extract, refine, bake and level the mesh of a trained run; write it to ``out_dir``.

    Writes ``mesh_extracted.ply``, the textured ``mesh.obj`` / ``.mtl`` / ``.glb`` with
    ``diffuse.png``, ``specular.png`` and ``specular_mlp.json``, ``mesh_lod{k}.ply``, baked renders
    and relit images of the test views. Returns the scores: mesh PSNR before and after refinement
    and after baking, faces and vertices, Chamfer distances to the GT mesh, the LOD table and the
    seconds of every stage.
    """
    cfg, scene = run.cfg, run.scene
    if scene.ndc:
        raise ValueError("NeRF2Mesh's refinement and baking need a bounded (non-NDC) scene; "
                         "mesh NDC runs with export-mesh")
    views = [int(v) for v in views]
    (out_dir / "renders").mkdir(parents=True, exist_ok=True)
    field, bg, ss = run.state.params, scene.background, cfg.mesh_supersample
    gt = scene.meta.get("mesh") if isinstance(scene.meta, dict) else None
    m, seconds = {}, {}

    t0 = time.perf_counter()
    mesh, stats = field_mesh(density_fn(run), np.asarray(scene.bbox), mesh_settings(run), training_cameras(scene))
    seconds["extract"] = time.perf_counter() - t0
    save_mesh(mesh, out_dir / "mesh_extracted.ply")
    m["mesh_faces_extracted"] = stats["faces"]
    m["mesh_psnr_extracted"] = _psnr(render_views(mesh.vertices, mesh.faces, scene, views, neural_shader(field), bg,
                                                  ss), scene, views)

    t0 = time.perf_counter()
    refined, field, log = refine_mesh(mesh, field, run.rays, bg, refine_settings(cfg))
    seconds["refine"] = time.perf_counter() - t0
    m["mesh_psnr_refined"] = _psnr(render_views(refined.vertices, refined.faces, scene, views,
                                                neural_shader(field), bg, ss), scene, views)
    m["refine_face_counts"] = [int(n) for _, n in log["faces"]]

    t0 = time.perf_counter()
    baked = bake(refined.vertices, refined.faces, field, size=cfg.texture_size or None)
    save_textured_obj(out_dir, baked.vertices, baked.faces, baked.uvs, baked.diffuse, baked.specular,
                      specular_weights(field))
    seconds["bake"] = time.perf_counter() - t0
    images = render_views(baked.vertices, baked.faces, scene, views, baked_shader(baked, field), bg, ss)
    for v, img in zip(views, images):
        write_png(out_dir / "renders" / f"test_{v:03d}.png", np.clip(img, 0, 1))
    for v in views[:3]:
        write_png(out_dir / "renders" / f"relit_{v:03d}.png", np.clip(relight(baked, scene, v), 0, 1))
    m["mesh_psnr_baked"] = _psnr(images, scene, views)
    m.update(mesh_faces=len(refined.faces), mesh_vertices=len(refined.vertices),
             texture_size=int(baked.diffuse.shape[0]))
    if gt is not None:
        m["chamfer_extracted"] = chamfer_distance(mesh, gt)
        m["chamfer_refined"] = chamfer_distance(refined, gt)

    t0 = time.perf_counter()
    lods = []
    for k, level in enumerate(lod_chain(refined, cfg.lod_fractions)):
        save_mesh(level["mesh"], out_dir / f"mesh_lod{k}.ply")
        lm = level["mesh"]
        entry = {"lod": k, "faces": level["faces"], "vertices": level["vertices"],
                 "chamfer_to_lod0": level["chamfer_to_level0"],
                 "psnr": _psnr(render_views(lm.vertices, lm.faces, scene, views, neural_shader(field), bg, ss),
                               scene, views)}
        if gt is not None:
            entry["chamfer_to_gt"] = chamfer_distance(lm, gt)
        lods.append(entry)
    seconds["lod"] = time.perf_counter() - t0
    m["lods"] = lods
    m["mesh_seconds"] = seconds
    write_json(out_dir / "mesh.json", m)
    return m
