"""The ``frugal-jax`` command line: train, eval, render, export-mesh, bench, make-scene."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

EPILOG = """examples:
  frugal-jax train tensorf --data object --width 64 --height 64 --steps 300 --preset fast --out runs/tensorf-object
  frugal-jax eval runs/tensorf-object
  frugal-jax render runs/tensorf-object --trajectory spiral --frames 60
  frugal-jax train waveplanes --data dynamic --width 64 --height 64 --steps 300 --preset fast --fusion zam
  frugal-jax render runs/waveplanes-dynamic --trajectory time --frames 30
  frugal-jax export-mesh runs/tensorf-object --format ply,glb --lod 0,1,2
  frugal-jax train transientangelo --data transient --views 2 --width 32 --height 32 --steps 2000 --preset fast
  frugal-jax train transientnerf --data transient --views 2 --photons 10 --width 32 --height 32 --preset fast
  frugal-jax make-scene transient --format transient --out scenes/transient --width 64 --height 64 --views 5
  frugal-jax make-scene forward --format llff --out scenes/forward --width 64 --height 48
  frugal-jax make-scene dynamic --format dnerf --out scenes/dynamic --width 64 --height 64 --views 50
  frugal-jax make-scene dynamic --format dynerf --out scenes/dynamic-rig --views 6 --frames 30
"""


def _parser() -> argparse.ArgumentParser:
    from .data.synthetic import BUILTIN_SCENES, WRITER_FORMATS
    from .methods import METHODS

    p = argparse.ArgumentParser(prog="frugal-jax", description="Few-view scene reconstruction in JAX.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a method into a run directory")
    t.add_argument("method", choices=sorted(METHODS))
    t.add_argument("--data", required=True, help=f"scene folder or built-in scene {list(BUILTIN_SCENES)}")
    t.add_argument("--views", type=int, default=None, help="training views to keep (default all)")
    t.add_argument("--protocol", choices=("dtu",), default=None, help="few-shot split of DTU data (train ids "
                   "25, 22, 28, ..., the 25 standard test ids)")
    t.add_argument("--bounds", type=float, nargs=2, default=None, metavar=("NEAR", "FAR"),
                   help="ray distance bounds for RE10K data, which records none (default 1 100, pixelSplat's)")
    t.add_argument("--steps", type=int, default=None, help="training steps (default: the paper's)")
    t.add_argument("--seed", type=int, default=0, help="initialisation and ray-sampling seed")
    t.add_argument("--scene-seed", type=int, default=0, help="layout seed of a built-in scene (default 0)")
    t.add_argument("--out", default=None, help="run directory (default runs/<method>-<data>)")
    t.add_argument("--width", type=int, default=100, help="built-in scene width")
    t.add_argument("--height", type=int, default=100, help="built-in scene height")
    t.add_argument("--preset", choices=("paper", "fast"), default="paper",
                   help="paper: the method's published settings; fast: sized to the images for CPU runs")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config setting, or set a field of an added loss term (NAME.FIELD=VALUE)")
    t.add_argument("--loss", action="append", default=[], metavar="[NAME=]MODULE:CLASS",
                   help="add your own loss term (an equinox Module from an importable module or a .py file; "
                        "NAME defaults to the class name in snake case); set its weight with --set NAME.weight=W")
    t.add_argument("--fusion", choices=("hp", "zmm", "zam"), default=None,
                   help="waveplanes: plane feature fusion (Hadamard product, zero-masked, zero-averaged)")
    t.add_argument("--devices", type=int, default=None, metavar="N",
                   help="split every step's rays over N devices (data parallelism; N must divide batch_rays; "
                        "multi-host: set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID)")
    t.add_argument("--photons", type=float, default=None, metavar="PPP",
                   help="transient methods: simulate this many mean photons per pixel (e.g. 10, 50, 150, 300; "
                        "default clean)")
    t.add_argument("--eval-every", type=int, default=0, help="test-PSNR interval for curve.csv")
    t.add_argument("--ckpt-every", type=int, default=1000)
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    t.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--lpips-weights", default=None, metavar="PATH", help=LPIPS_HELP)

    e = sub.add_parser("eval", help="recompute a run's metrics from its checkpoint")
    e.add_argument("run")
    e.add_argument("--lpips-weights", default=None, metavar="PATH", help=LPIPS_HELP)

    r = sub.add_parser("render", help="render a trajectory of a trained run to PNGs and an mp4")
    r.add_argument("run")
    r.add_argument("--trajectory", choices=("test", "spiral", "time"), default="spiral",
                   help="time: dynamic runs, the first test camera while time runs from 0 to 1")
    r.add_argument("--frames", type=int, default=60)
    r.add_argument("--time", type=float, default=None, help="dynamic runs: render every frame at this time in "
                   "[0, 1] (default: spiral sweeps time, test uses each view's time)")

    x = sub.add_parser("export-mesh", help="mesh a run's field (any method) into RUN/mesh/: culled, cleaned, LODs")
    x.add_argument("run")
    x.add_argument("--format", default="ply", help="comma-separated: ply, obj, glb (default ply)")
    x.add_argument("--lod", default="0", help="levels of detail, e.g. 0,1,2: level k keeps 4^-k of the faces")
    x.add_argument("--resolution", type=int, default=None,
                   help="marching-cubes grid per axis (default: the method's, else 256)")
    x.add_argument("--faces", type=int, default=None, help="face budget of level 0 (default: the method's, 3e5)")
    x.add_argument("--level", type=float, default=None,
                   help="iso-level: density (default 10, NeRF2Mesh's) or SDF (default 0)")
    x.add_argument("--time", type=float, default=None, help="dynamic runs: the time in [0, 1] to mesh (default 0)")

    b = sub.add_parser("bench", help="one Markdown table of finished runs (PSNR, time, cost; ratios to the first)")
    b.add_argument("runs", nargs="+")
    b.add_argument("--out", default=None, help="also write the table to this .md file")
    b.add_argument("--plot", default=None, help="also write a Pareto plot (PSNR vs seconds, vs model MB) to this PNG")

    m = sub.add_parser("make-scene", help="write a built-in procedural scene in a real on-disk format")
    m.add_argument("scene", choices=BUILTIN_SCENES)
    m.add_argument("--format", choices=WRITER_FORMATS, required=True)
    m.add_argument("--out", required=True)
    m.add_argument("--width", type=int, default=100)
    m.add_argument("--height", type=int, default=100)
    m.add_argument("--views", type=int, default=None,
                   help="training views (dynamic in dynerf: rig cameras, default 6; cam00 is the test camera)")
    m.add_argument("--test-views", type=int, default=None, help="test views (object, forward, dynamic)")
    m.add_argument("--frames", type=int, default=None, help="frames per camera of a dynerf rig (default 30)")
    m.add_argument("--seed", type=int, default=0)
    return p


def _make_scene(args):
    """The Scene ``make-scene`` writes: the dynamic rig for --format dynerf, else :func:`make_scene`."""
    from .data.synthetic import make_dynamic_rig, make_scene

    if args.format == "dynerf":
        if args.scene != "dynamic":
            raise ValueError(f"dynerf format stores multi-view videos of the dynamic scene, not {args.scene!r}")
        if args.test_views is not None:
            raise ValueError("dynerf's test views are cam00's frames; set --views (cameras) and --frames instead")
        rig = {k: v for k, v in (("cameras", args.views), ("frames", args.frames)) if v is not None}
        return make_dynamic_rig(width=args.width, height=args.height, seed=args.seed, **rig)
    if args.frames is not None:
        raise ValueError("--frames is for --format dynerf (frames per rig camera)")
    kwargs = {k: v for k, v in (("views", args.views), ("test_views", args.test_views)) if v is not None}
    if args.scene == "transient" and args.views is None:  # a few lidar views, not make_scene's 100
        from .data.builtin import DEFAULT_VIEWS
        kwargs["views"] = DEFAULT_VIEWS["transient"]
    return make_scene(args.scene, width=args.width, height=args.height, seed=args.seed, **kwargs)


LPIPS_HELP = ("LPIPS weights: a folder with torchvision's alexnet-owt-7be5be79.pth and lpips' alex.pth, or an "
              ".npz (default: $FRUGAL_JAX_LPIPS_WEIGHTS; without weights metrics.json has lpips null)")


def _summary(metrics: dict) -> str:
    keys = ("psnr", "ssim", "lpips", "depth_l1", "train_seconds", "steps", "samples_per_ray", "flops_per_pixel", "n_params")
    return json.dumps({k: metrics.get(k) for k in keys}, indent=1)


def _check_folder_target(out: Path, error=ValueError) -> None:
    """Refuse an output folder that cannot be created: it, or its nearest existing ancestor, is a file."""
    if out.exists():
        if not out.is_dir():
            raise error(f"{out}: exists and is not a folder")
        return
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"cannot create folder {out}: {parent} is a file, not a folder")
            return


def _check_run_out(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse a train ``--out`` early, before any data is loaded, in the CLI's words.

    Mirrors :meth:`frugal_jax.io.RunDir.create` (which still checks again): a folder with
    files but no run is never used; one with a run needs --resume or --overwrite.
    """
    from .io import RunDirError
    from .io.rundir import RUN_MARKER

    if resume and overwrite:
        raise RunDirError(f"{out}: choose --resume or --overwrite, not both")
    _check_folder_target(out, RunDirError)
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not ((out / RUN_MARKER).is_file() or (out / "config.json").is_file()):
        raise RunDirError(f"{out}: folder holds files but no run ({RUN_MARKER} / config.json); refusing to use it")
    if not (resume or overwrite):
        raise RunDirError(f"{out}: already holds a run; pass --resume to continue it or --overwrite to replace it")
    if resume:
        _check_saved_run(out)
        from .io import CHECKPOINT_NAME, previous_path
        ckpt = out / "checkpoints" / CHECKPOINT_NAME
        if (out / "metrics.json").is_file() and not (ckpt.is_file() or previous_path(ckpt).is_file()):
            raise RunDirError(f"{ckpt.parent}: no checkpoint ({ckpt.name} or {previous_path(ckpt).name}) to resume "
                              "the finished run from; --resume would retrain it over its metrics.json and curve.csv "
                              "(pass --overwrite to retrain it)")


def _check_saved_run(run: Path) -> None:
    """Refuse a run whose config.json cannot rebuild it, naming the file and the key at fault.

    (A missing config.json is left to the command, which says the folder is not a run.)
    """
    import dataclasses

    from .data import load_scene, resolve_data
    from .io import RunDirError
    from .io.rundir import read_json
    from .methods import METHODS
    from .runs import USER_ENTRIES

    path = run / "config.json"
    if not path.is_file():
        return
    saved = read_json(path)
    need = ("method", "data", "data_args", "request")
    if not isinstance(saved, dict) or any(k not in saved for k in need):
        missing = [k for k in need if not isinstance(saved, dict) or k not in saved]
        raise RunDirError(f"{path}: missing key {missing[0]!r} (a run's config.json holds {list(need)})")
    if saved["method"] not in METHODS:
        raise RunDirError(f"{path}: unknown method {saved['method']!r}; available: {sorted(METHODS)}")
    config_cls = METHODS[saved["method"]][0]
    allowed = {"request": {f.name for f in dataclasses.fields(config_cls)} | _named_params(config_cls.for_scene),
               "data_args": _named_params(resolve_data) | _named_params(load_scene)}
    for key, names in allowed.items():
        if not isinstance(saved[key], dict):
            raise RunDirError(f"{path}: '{key}' must be a JSON object, found {type(saved[key]).__name__}")
        unknown = sorted(k for k in set(saved[key]) - names
                         if not (key == "request" and (k in USER_ENTRIES or "." in k)))  # the user's terms
        if unknown:
            raise RunDirError(f"{path}: '{key}' has unknown setting {unknown[0]!r} for {saved['method']}")


def _named_params(fn) -> set:
    """The keyword-passable parameter names of ``fn`` but its first (the scene or its path)."""
    import inspect

    params = list(inspect.signature(fn).parameters.values())[1:]
    return {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def _at_least(flag: str, value, low: int) -> None:
    """Refuse an integer option below ``low`` (None, the default, passes)."""
    if value is not None and value < low:
        raise ValueError(f"{flag} must be >= {low}, got {value}")


def _os_error_message(err: OSError) -> str:
    """One line naming the path of a failed file operation (``err.filename``) and why."""
    if err.filename is None or err.strerror is None:
        return str(err)
    where = f"{err.filename} -> {err.filename2}" if err.filename2 else f"{err.filename}"
    return f"{where}: {err.strerror.lower()}"


def main(argv=None) -> int:
    """Entry point; returns the exit status (errors are printed as one line, status 2)."""
    args = _parser().parse_args(argv)
    from . import runs
    from .data import SceneFormatError
    from .io import CheckpointError, RunDirError
    from .train.loop import Interrupted

    if getattr(args, "lpips_weights", None):
        from .metrics.lpips import WEIGHTS_ENV
        os.environ[WEIGHTS_ENV] = args.lpips_weights
    try:
        if args.command == "train":
            from .losses.plugins import parse_loss
            from .methods import get_method
            from .settings import parse_overrides
            config_cls, _ = get_method(args.method)
            _at_least("--steps", args.steps, 1)
            _at_least("--ckpt-every", args.ckpt_every, 1)
            out = args.out or f"runs/{args.method}-{Path(args.data).name}"
            overrides = parse_overrides(config_cls, args.set)
            if args.fusion is not None:
                if args.method != "waveplanes":
                    raise ValueError(f"--fusion is a waveplanes setting; {args.method} has none")
                overrides["fusion"] = args.fusion
            if args.photons is not None:
                if "photons" not in getattr(config_cls, "__dataclass_fields__", {}):
                    raise ValueError(f"--photons is a setting of the transient methods; {args.method} has none")
                overrides["photons"] = args.photons
            if args.devices is not None:
                overrides.update(parse_overrides(config_cls, [f"devices={args.devices}"]))
            terms = {}
            for text in args.loss:
                name, spec = parse_loss(text)
                if name in terms:
                    raise ValueError(f"--loss: two terms named {name!r}; name one NAME=MODULE:CLASS")
                terms[name] = spec
            _check_run_out(Path(out), args.resume, args.overwrite)
            from .train.sharding import distributed_init
            distributed_init()  # a no-op unless JAX_NUM_PROCESSES > 1 (multi-host runs)
            metrics = runs.train(args.method, args.data, out, views=args.views, steps=args.steps, seed=args.seed,
                                 scene_seed=args.scene_seed,
                                 width=args.width, height=args.height, preset=args.preset,
                                 overrides=overrides, protocol=args.protocol, bounds=args.bounds,
                                 resume=args.resume,
                                 overwrite=args.overwrite, progress=not args.no_progress,
                                 eval_every=args.eval_every, ckpt_every=args.ckpt_every, terms=terms)
            print(_summary(metrics))
            print(f"results in {out}/ (metrics.json, curve.csv, renders/, depth/, checkpoints/)")
        elif args.command == "eval":
            _check_saved_run(Path(args.run))
            print(_summary(runs.evaluate(args.run)))
        elif args.command == "render":
            _at_least("--frames", args.frames, 1)
            _check_saved_run(Path(args.run))
            print(f"wrote {runs.render(args.run, args.trajectory, args.frames, time=args.time)}")
        elif args.command == "export-mesh":
            from .export import parse_lods
            formats = tuple(f.strip() for f in args.format.split(",") if f.strip())
            _at_least("--resolution", args.resolution, 2)
            _at_least("--faces", args.faces, 1)
            _check_saved_run(Path(args.run))
            _check_folder_target(Path(args.run) / "mesh")
            report = runs.export_mesh(args.run, formats, parse_lods(args.lod), args.resolution, args.time, args.faces,
                                      args.level)
            for level in report["levels"]:
                gt = f", Chamfer to GT {level['chamfer_to_gt']:.4f}" if "chamfer_to_gt" in level else ""
                print(f"LOD {level['lod']}: {level['faces']} faces{gt} -> {', '.join(level['files'])}")
        elif args.command == "bench":
            rows = runs.summarise(args.runs)
            table = runs.summary_markdown(rows)
            print(table, end="")
            if args.out:
                Path(args.out).write_text(table)
            if args.plot:
                print(f"wrote {runs.pareto_plot(rows, args.plot)}")
        elif args.command == "make-scene":
            from .data.synthetic import write_scene
            _check_folder_target(Path(args.out))
            print(f"wrote {write_scene(_make_scene(args), args.format, args.out)}")
    except Interrupted as err:
        print(f"frugal-jax: {err}", file=sys.stderr)
        return 130
    except (SceneFormatError, CheckpointError, RunDirError, ValueError, KeyError) as err:
        print(f"frugal-jax: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # unwritable or missing paths, a file where a folder should be, a full disk, ...
        print(f"frugal-jax: error: {_os_error_message(err)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
