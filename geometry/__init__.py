"""Geometry core: SE(3)/SO(3), pinhole cameras and the Blender boundary, rotation sampling.

Conventions: metres, radians, float64; OpenCV camera (x right, y down, z forward), the
centre of pixel (u, v) at (u, v); poses ``T_a_b`` map frame-b points into frame a.

Layer rule (tests/test_layers.py): ``geometry`` is the lowest layer and imports no other package of the project.
"""

from geometry.camera import (
    backproject,
    blender_to_intrinsics,
    blender_world_to_opencv,
    crop_affine,
    crop_intrinsics,
    depth_to_xyz,
    intrinsics_to_blender,
    look_at,
    opencv_to_blender_world,
    project,
)
from geometry.metrics import (
    add,
    adds,
    bop19_pose_errors,
    mspd,
    mssd,
    rotation_error,
    rotation_error_deg,
    symmetry_transforms,
    translation_error,
    vsd,
)
from geometry.recall import add_recall, auc, bop19_average_recall
from geometry.rotations import (
    cluster_rotations,
    farthest_rotation_selection,
    fibonacci_sphere,
    icosphere_vertices,
    symmetric_distance,
    view_directions,
    viewpoint_rotations,
)
from geometry.se3 import (
    geodesic_distance,
    invert_T,
    rigid_problem,
    make_T,
    orthonormalize,
    perturb_rotation,
    random_rotation,
    random_unit_vectors,
    rotation_about_axis,
    skew,
    so3_exp,
    so3_log,
    transform_points,
)

__all__ = [
    "add", "add_recall", "adds", "auc", "bop19_average_recall", "bop19_pose_errors", "mspd", "mssd",
    "rotation_error", "rotation_error_deg", "symmetry_transforms", "translation_error", "vsd",
    "DEFAULT_GREY",
    "OUTPUTS",
    "MeshRenderer",
    "crop_window_K",
    "backproject",
    "blender_to_intrinsics",
    "blender_world_to_opencv",
    "cluster_rotations",
    "crop_affine",
    "crop_intrinsics",
    "depth_to_xyz",
    "farthest_rotation_selection",
    "fibonacci_sphere",
    "geodesic_distance",
    "icosphere_vertices",
    "intrinsics_to_blender",
    "invert_T",
    "rigid_problem",
    "look_at",
    "make_T",
    "opencv_to_blender_world",
    "orthonormalize",
    "perturb_rotation",
    "project",
    "random_rotation",
    "random_unit_vectors",
    "rotation_about_axis",
    "skew",
    "so3_exp",
    "so3_log",
    "symmetric_distance",
    "transform_points",
    "view_directions",
    "viewpoint_rotations",
]


_RENDER_NAMES = ("DEFAULT_GREY", "OUTPUTS", "MeshRenderer", "crop_window_K")


def __getattr__(name: str):
    """Renderer names load warp on first use only, so the light helpers import fast."""
    if name in _RENDER_NAMES:
        from geometry import render

        return getattr(render, name)
    raise AttributeError(f"module 'geometry' has no attribute {name!r}")
