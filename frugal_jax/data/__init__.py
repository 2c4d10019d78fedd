"""Scenes: the Scene container, format loaders, built-in synthetic scenes and their writers."""

from .builtin import builtin_scene_dir as builtin_scene_dir, resolve_data as resolve_data
from .dtu import DTU_TEST_IDS as DTU_TEST_IDS, DTU_TRAIN_IDS as DTU_TRAIN_IDS
from .errors import SceneFormatError as SceneFormatError
from .load import detect_format as detect_format, load_scene as load_scene
from .scene import Scene as Scene
from .synthetic import (
    BUILTIN_SCENES as BUILTIN_SCENES,
    make_dynamic_rig as make_dynamic_rig,
    make_scene as make_scene,
    write_mono_depth as write_mono_depth,
    write_scene as write_scene,
)

__all__ = ["Scene", "SceneFormatError", "load_scene", "detect_format", "resolve_data", "builtin_scene_dir",
           "make_scene", "make_dynamic_rig", "write_scene", "write_mono_depth", "BUILTIN_SCENES", "DTU_TRAIN_IDS",
           "DTU_TEST_IDS"]
