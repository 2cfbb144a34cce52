"""The camera convention of the whole project, checked against real Cycles renders.

Tiny emissive spheres at known world points are rendered by a Blender camera set up
with ``opencv_to_blender_world(look_at(...))`` and ``intrinsics_to_blender(K, ...)``;
the intensity-weighted centroid of each sphere must land where ``project(K, T_cam_world @ p)``
says, within 0.25 px. Cases cover a landscape and a portrait image, lens shift
(non-centred principal point) and the 'AUTO' and 'VERTICAL' sensor fits.

The pixel filter is Cycles' default Blackman-Harris (1.5 px): it is symmetric about
the pixel centre, so it leaves the principal point where filter width 0 puts it,
and its anti-aliasing makes a centroid of a 1-2 px disk accurate to ~0.02 px
(a point-sampled disk of that size is off by up to ~0.3 px).
"""

from pathlib import Path

import numpy as np
import pytest

try:
    import bpy  # first: bmesh and mathutils come with it

    import bmesh
    import mathutils
except Exception:  # bpy missing or broken: the datagen extra is not installed
    pytest.skip("bpy not installed (pip install -e '.[datagen]')", allow_module_level=True)

from PIL import Image
from scipy import ndimage

from geometry.camera import (
    backproject,
    blender_to_intrinsics,
    blender_world_to_opencv,
    intrinsics_to_blender,
    look_at,
    opencv_to_blender_world,
    project,
)
from geometry.se3 import invert_T, transform_points

pytestmark = pytest.mark.blender

SPHERE_RADIUS = 0.002  # m, at about 0.5 m: 1.6 px radius at fx = 400 px
TOLERANCE_PX = 0.25


def _new_scene(width: int, height: int):
    bpy.ops.wm.read_factory_settings(use_empty=True)  # no world: black background
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 64
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 0
    scene.cycles.pixel_filter_type = "BLACKMAN_HARRIS"
    scene.cycles.filter_width = 1.5
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.view_settings.view_transform = "Raw"  # linear values in the PNG
    settings = scene.render.image_settings
    settings.file_format = "PNG"
    settings.color_depth = "16"
    settings.color_mode = "BW"
    return scene


def _add_camera(scene, matrix_world: np.ndarray, **data):
    cam_data = bpy.data.cameras.new("cam")
    for key, value in data.items():
        setattr(cam_data, key, value)
    cam_data.clip_start = 0.01
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.matrix_world = mathutils.Matrix(matrix_world.tolist())
    return cam


def _add_spheres(scene, points_world: np.ndarray) -> None:
    mat = bpy.data.materials.new("emit")
    nodes = mat.node_tree.nodes
    nodes.clear()
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    for i, p in enumerate(points_world):
        mesh = bpy.data.meshes.new(f"sphere{i}")
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=SPHERE_RADIUS)
        bm.to_mesh(mesh)
        bm.free()
        mesh.materials.append(mat)
        obj = bpy.data.objects.new(f"sphere{i}", mesh)
        obj.location = tuple(float(x) for x in p)
        scene.collection.objects.link(obj)


def _render(scene, path: Path) -> np.ndarray:
    """Render to a 16-bit PNG and read it back top row first: (H, W) float in [0, 1]."""
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return np.asarray(Image.open(path), dtype=np.float64) / 65535.0


def _centroids(img: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroid (u, v) of each blob, in OpenCV pixel coordinates (M, 2)."""
    labels, n = ndimage.label(img > 1e-3)
    com = ndimage.center_of_mass(img, labels, range(1, n + 1))  # (row, col)
    return np.asarray(com, dtype=np.float64).reshape(-1, 2)[:, ::-1]


def _sphere_points(K, T_world_cam, width, height, depth=0.5):
    """World points that project well inside the image (away from the border) and to its centre."""
    uv = np.array([[0.5, 0.5], [0.2, 0.25], [0.8, 0.3], [0.25, 0.8], [0.75, 0.75]]) * [width, height]
    z = depth + np.array([0.0, 0.02, -0.03, 0.04, -0.01])
    return transform_points(T_world_cam, backproject(K, uv, z))


def _check_render(tmp_path, name, width, height, K, cam_data):
    T_world_cam = look_at(np.array([0.31, -0.36, 0.22]), np.array([0.02, 0.01, 0.03]), roll=0.3)
    scene = _new_scene(width, height)
    cam = _add_camera(scene, opencv_to_blender_world(T_world_cam), **cam_data)
    # The pose read back from Blender (float32) converts to the same OpenCV pose.
    np.testing.assert_allclose(blender_world_to_opencv(np.array(cam.matrix_world)), T_world_cam, atol=1e-6)
    points = _sphere_points(K, T_world_cam, width, height)
    _add_spheres(scene, points)
    img = _render(scene, tmp_path / f"{name}.png")
    assert img.shape == (height, width)
    expected = project(K, transform_points(invert_T(T_world_cam), points))
    measured = _centroids(img)
    assert len(measured) == len(expected), f"{name}: found {len(measured)} blobs, expected {len(expected)}"
    nearest = np.linalg.norm(expected[:, None] - measured[None], axis=-1).min(axis=1)
    assert nearest.max() < TOLERANCE_PX, f"{name}: centroid errors {nearest} px\n{expected}\n{measured}"


@pytest.mark.parametrize(
    "width, height, dcx, dcy",
    [
        (64, 48, 0.0, 0.0),  # no shift: principal point at (W/2 - 0.5, H/2 - 0.5)
        (64, 48, -6.2, 4.4),  # shift x and y
        (48, 64, 5.3, -5.1),  # portrait, HORIZONTAL fit: shift in units of W (not max(W, H))
    ],
)
def test_intrinsics_to_blender_render_matches_projection(tmp_path, width, height, dcx, dcy):
    f = 400.0
    K = np.array([[f, 0.0, width / 2 - 0.5 + dcx], [0.0, f, height / 2 - 0.5 + dcy], [0.0, 0.0, 1.0]])
    cam = intrinsics_to_blender(K, width, height)
    data = {
        "lens": cam["lens_mm"],
        "sensor_width": cam["sensor_width_mm"],
        "sensor_fit": cam["sensor_fit"],
        "shift_x": cam["shift_x"],
        "shift_y": cam["shift_y"],
    }
    _check_render(tmp_path, f"k_{width}x{height}_{dcx}", width, height, K, data)


@pytest.mark.parametrize(
    "width, height, fit",
    [
        (48, 64, "AUTO"),  # fits sensor_width to the larger dimension (H here)
        (64, 48, "VERTICAL"),  # fits sensor_height to H
    ],
)
def test_blender_to_intrinsics_render_matches_projection(tmp_path, width, height, fit):
    data = {"lens": 250.0, "sensor_width": 36.0, "sensor_height": 30.0, "sensor_fit": fit,
            "shift_x": 0.07, "shift_y": -0.05}
    K = blender_to_intrinsics(data["lens"], data["sensor_width"], width, height, data["shift_x"], data["shift_y"],
                              sensor_fit=fit, sensor_height_mm=data["sensor_height"])
    _check_render(tmp_path, f"b_{fit}", width, height, K, data)
