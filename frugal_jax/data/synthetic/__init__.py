"""Exact procedural scenes: analytic ray casting, GT meshes, writers to Blender / LLFF / DTU / RE10K /
D-NeRF / DyNeRF layouts, synthetic monocular depth files, a dynamic scene exact at every time."""

from .dynamic import (
    MOVING_LABELS as MOVING_LABELS,
    dynamic_cameras as dynamic_cameras,
    dynamic_spec as dynamic_spec,
    make_dynamic_rig as make_dynamic_rig,
    make_dynamic_scene as make_dynamic_scene,
    rig_cameras as rig_cameras,
)
from .make import make_scene as make_scene
from .mesh import primitive_mesh as primitive_mesh, scene_mesh as scene_mesh
from .mono import mono_depth_map as mono_depth_map, write_mono_depth as write_mono_depth
from .primitives import (
    Box as Box,
    Hit as Hit,
    Plane as Plane,
    Rectangle as Rectangle,
    Sphere as Sphere,
    Torus as Torus,
    random_rotation as random_rotation,
    rotation_matrix as rotation_matrix,
)
from .render import (
    RayHits as RayHits,
    render_view as render_view,
    render_views as render_views,
    shade as shade,
    shade_surface as shade_surface,
    trace as trace,
)
from .scenes import (
    BUILTIN_SCENES as BUILTIN_SCENES,
    Light as Light,
    Material as Material,
    SceneSpec as SceneSpec,
    forward_cameras as forward_cameras,
    forward_spec as forward_spec,
    make_static_scene as make_static_scene,
    object_cameras as object_cameras,
    object_spec as object_spec,
)
from .textures import Texture as Texture, sample_texture as sample_texture
from .writers import (
    WRITER_FORMATS as WRITER_FORMATS,
    image_files as image_files,
    write_dnerf as write_dnerf,
    write_dynerf as write_dynerf,
    write_scene as write_scene,
)
