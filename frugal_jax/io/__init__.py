"""Files: PNG / EXR / mp4, run directories with their JSON and CSV, checkpoints."""

from .checkpoint import (
    CHECKPOINT_NAME as CHECKPOINT_NAME,
    CheckpointError as CheckpointError,
    inspect_checkpoint as inspect_checkpoint,
    inspect_latest as inspect_latest,
    load_checkpoint as load_checkpoint,
    load_latest as load_latest,
    previous_path as previous_path,
    save_checkpoint as save_checkpoint,
)
from .images import (
    read_exr as read_exr,
    read_png as read_png,
    to_uint8 as to_uint8,
    write_exr as write_exr,
    write_png as write_png,
    write_video as write_video,
)
from .rundir import (
    CurveWriter as CurveWriter,
    RunDir as RunDir,
    RunDirError as RunDirError,
    atomic_write_bytes as atomic_write_bytes,
    read_curve as read_curve,
    read_json as read_json,
    to_jsonable as to_jsonable,
    write_json as write_json,
)

__all__ = [
    "CHECKPOINT_NAME",
    "CheckpointError",
    "CurveWriter",
    "RunDir",
    "RunDirError",
    "atomic_write_bytes",
    "inspect_checkpoint",
    "inspect_latest",
    "load_checkpoint",
    "load_latest",
    "previous_path",
    "read_curve",
    "read_exr",
    "read_json",
    "read_png",
    "save_checkpoint",
    "to_jsonable",
    "to_uint8",
    "write_exr",
    "write_json",
    "write_png",
    "write_video",
]
