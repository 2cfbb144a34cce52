"""Pinhole cameras: projection, back-projection, crops, and the Blender <-> OpenCV boundary.

Conventions (see DESIGN.md), used by every function here:

* Camera frame: OpenCV, x right, y down, z forward; metres.
* Pixels: the centre of pixel (u, v) is at (u, v); pixel (u, v) covers the
  continuous square [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]. u is the column, v the row.
* Intrinsics: ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
* Depth: planar z in metres, 0 where nothing was hit.

Blender's camera looks down its local -z with y up. This module is the one place
that converts between the two (``blender_world_to_opencv`` / ``opencv_to_blender_world``
for poses, ``intrinsics_to_blender`` / ``blender_to_intrinsics`` for K); it needs
no ``bpy`` and works on plain numbers. Measured with bpy 5.0.1 (Cycles) by
``tests/geometry/test_blender_camera.py`` (sphere centroids within ~0.03 px of ``project``):

* the principal point without lens shift is at (W/2 - 0.5, H/2 - 0.5); the test uses
  the default symmetric 1.5 px Blackman-Harris filter, and a one-off render with
  filter width 0.01 put it there too (within 0.01 px);
* ``fx = fy = lens / sensor * viewfac``, where ``viewfac`` is the image dimension the
  sensor is fitted to: W for 'HORIZONTAL', H for 'VERTICAL' (sensor = sensor_height),
  max(W, H) for 'AUTO' (sensor = sensor_width);
* lens shift is in units of the same ``viewfac``: ``cx = W/2 - 0.5 - shift_x * viewfac``
  and ``cy = H/2 - 0.5 + shift_y * viewfac`` (a positive shift_x moves the view
  right, so the image content and the principal point move left; a positive
  shift_y moves the view up, so they move down, i.e. to larger v).

Square pixels only (render pixel_aspect_x == pixel_aspect_y) and zero skew.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from geometry._checks import check_last, check_size
from geometry.se3 import make_T, rigid_problem, rotation_about_axis

SensorFit = Literal["HORIZONTAL", "VERTICAL", "AUTO"]

# Blender camera axes (x right, y up, z backward) -> OpenCV axes (x right, y down, z forward).
_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])


def project(K: ArrayLike, pts_cam: ArrayLike) -> np.ndarray:
    """Pixel coordinates of camera-frame points: K (..., 3, 3), pts (..., 3) metres -> uv (..., 2).

    Batch dims follow matmul rules: K (3, 3) with pts (N, 3), or K (B, 3, 3) with
    pts (B, N, 3). Points with z <= 0 give meaningless (or inf) coordinates; mask them first.
    """
    K = _as_K(K, "project")
    pts = np.asarray(pts_cam, dtype=np.float64)
    check_last(pts, (3,), "project: pts_cam")
    h = pts @ np.swapaxes(K, -1, -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[..., :2] / h[..., 2:3]


def backproject(K: ArrayLike, uv: ArrayLike, z: ArrayLike) -> np.ndarray:
    """Camera-frame points at planar depth ``z`` (metres, (...)) seen at pixels uv (..., 2) -> (..., 3).

    Inverse of ``project`` for z > 0. Batch dims follow matmul rules as in ``project``.
    """
    K = _as_K(K, "backproject")
    uv = np.asarray(uv, dtype=np.float64)
    check_last(uv, (2,), "backproject: uv")
    z = np.asarray(z, dtype=np.float64)
    uv1 = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    rays = uv1 @ np.swapaxes(np.linalg.inv(K), -1, -2)  # rays with z == 1
    return rays * z[..., None]


def depth_to_xyz(depth: ArrayLike, K: ArrayLike) -> np.ndarray:
    """Camera-frame points for a planar depth map: depth (H, W) metres, K (3, 3) -> (H, W, 3) float64.

    Pixel (u, v) = (column, row) back-projects through its centre. Where depth is 0
    (no hit), negative or not finite, the point is (0, 0, 0).
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth_to_xyz: depth must have shape (H, W), got {depth.shape}")
    K = _as_K(K, "depth_to_xyz")
    if K.shape != (3, 3):
        raise ValueError(f"depth_to_xyz: K must have shape (3, 3), got {K.shape}")
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    valid = np.isfinite(depth) & (depth > 0.0)
    z = np.where(valid, depth, 0.0)
    xyz = backproject(K, np.stack([u, v], axis=-1), z)
    xyz[~valid] = 0.0
    return xyz


def crop_affine(boxes: ArrayLike, out_size: tuple[int, int]) -> np.ndarray:
    """Pixel map from an image to its crop: boxes (..., 4) as (x0, y0, x1, y1) -> A (..., 3, 3).

    The box is a continuous region in the image's pixel coordinates (pixel (u, v)
    covers [u-0.5, u+0.5] x [v-0.5, v+0.5]); it is resampled to ``out_size = (w, h)``
    pixels, and output pixel j has its centre at ``x0 + (j + 0.5) * (x1 - x0) / w``
    (rows likewise). So ``uv_crop = A @ [u, v, 1]`` with
    ``A = [[w/(x1-x0), 0, -x0*w/(x1-x0) - 0.5], [0, h/(y1-y0), -y0*h/(y1-y0) - 0.5], [0, 0, 1]]``.
    Both sides use pixel centres at integers, as cv2.warpAffine and kornia's warp_affine
    (align_corners=True sampling) expect, so ``A[..., :2, :]`` can warp the image directly.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    check_last(boxes, (4,), "crop_affine: boxes")
    w, h = check_size(out_size, "crop_affine: out_size")
    x0, y0, x1, y1 = np.moveaxis(boxes, -1, 0)
    if np.any(x1 <= x0) or np.any(y1 <= y0):
        raise ValueError("crop_affine: boxes must satisfy x1 > x0 and y1 > y0 (x0, y0, x1, y1 order)")
    sx = w / (x1 - x0)
    sy = h / (y1 - y0)
    A = np.zeros(boxes.shape[:-1] + (3, 3), dtype=np.float64)
    A[..., 0, 0] = sx
    A[..., 0, 2] = -x0 * sx - 0.5
    A[..., 1, 1] = sy
    A[..., 1, 2] = -y0 * sy - 0.5
    A[..., 2, 2] = 1.0
    return A


def crop_intrinsics(K: ArrayLike, boxes: ArrayLike, out_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics of a crop resized to ``out_size = (w, h)``: K (..., 3, 3), boxes (..., 4) -> (..., 3, 3).

    ``K_crop = crop_affine(boxes, out_size) @ K``; see ``crop_affine`` for the pixel
    convention (boxes are continuous (x0, y0, x1, y1) regions, pixel centres at integers).
    """
    return crop_affine(boxes, out_size) @ _as_K(K, "crop_intrinsics")


def look_at(
    eye: ArrayLike,
    target: ArrayLike,
    up: ArrayLike = (0.0, 0.0, 1.0),
    roll: float = 0.0,
) -> np.ndarray:
    """OpenCV camera pose ``T_world_cam`` (4, 4) at ``eye`` (3,) looking at ``target`` (3,), metres.

    The camera z axis points from eye to target; its y axis (image down) points
    away from ``up`` (projected onto the image plane), so ``up`` appears up in the
    image. When the view direction is parallel to ``up`` (e.g. eye straight above
    target), world +y is used as up instead (world +x if the view is along y too),
    so a top-down view with up = +z shows world +x to the right and +y up.
    ``roll`` (rad) then turns the camera about its own z axis:
    ``R_world_cam = R_aim @ Rz(roll)``; a positive roll turns the camera x axis
    toward its y axis, so the scene appears rotated counter-clockwise in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    for name, a in (("eye", eye), ("target", target), ("up", up)):
        if a.shape != (3,):
            raise ValueError(f"look_at: {name} must have shape (3,), got {a.shape}")
    if np.linalg.norm(up) < 1e-12:
        raise ValueError("look_at: up must be a non-zero vector, got (0, 0, 0)")
    forward = target - eye
    dist = np.linalg.norm(forward)
    if dist < 1e-12:
        raise ValueError("look_at: eye and target coincide; the view direction is undefined")
    z = forward / dist
    x = _right_vector(z, up)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1) @ rotation_about_axis((0.0, 0.0, 1.0), roll)
    return make_T(R, eye)


def blender_world_to_opencv(matrix_world: ArrayLike) -> np.ndarray:
    """OpenCV ``T_world_cam`` (4, 4) from a Blender camera object's ``matrix_world`` (4, 4).

    ``T_world_cam = matrix_world @ diag(1, -1, -1, 1)``: same centre, camera y and z
    flipped. The rotation part must be orthonormal (no object scale on the camera);
    mathutils stores float32, so a tolerance of 1e-5 is used.
    """
    M = np.asarray(matrix_world, dtype=np.float64)
    _check_rigid(M, "blender_world_to_opencv: matrix_world")
    return M @ _FLIP_YZ


def opencv_to_blender_world(T_world_cam: ArrayLike) -> np.ndarray:
    """Blender camera ``matrix_world`` (4, 4) for an OpenCV pose ``T_world_cam`` (4, 4).

    Inverse of ``blender_world_to_opencv`` (the flip is its own inverse).
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    _check_rigid(T, "opencv_to_blender_world: T_world_cam")
    return T @ _FLIP_YZ


def intrinsics_to_blender(K: ArrayLike, width: int, height: int, sensor_width_mm: float = 36.0) -> dict:
    """Blender camera settings that reproduce ``K`` (3, 3) for a ``width`` x ``height`` render.

    Returns ``dict(lens_mm, sensor_width_mm, sensor_fit='HORIZONTAL', shift_x, shift_y)``:
    set ``cam.data.lens``, ``sensor_width``, ``sensor_fit``, ``shift_x``, ``shift_y``
    and keep the render's pixel aspect at 1. Raises ValueError unless fx == fy
    (square pixels) and the skew is 0.
    """
    K = _as_K(K, "intrinsics_to_blender")
    w, h = check_size((width, height), "intrinsics_to_blender: (width, height)")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not np.isclose(fx, fy, rtol=1e-9, atol=0.0):
        raise ValueError(f"intrinsics_to_blender: Blender needs square pixels, fx == fy; got fx={fx}, fy={fy}")
    if abs(K[0, 1]) > 1e-12 * abs(fx) or np.any(K[2] != (0.0, 0.0, 1.0)) or K[1, 0] != 0.0:
        raise ValueError(f"intrinsics_to_blender: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if fx <= 0:
        raise ValueError(f"intrinsics_to_blender: fx must be > 0 pixels, got fx={fx}")
    viewfac = float(w)  # HORIZONTAL fit: the sensor width spans the image width
    return {
        "lens_mm": float(fx * sensor_width_mm / viewfac),
        "sensor_width_mm": float(sensor_width_mm),
        "sensor_fit": "HORIZONTAL",
        "shift_x": float(-(cx - (w / 2.0 - 0.5)) / viewfac),
        "shift_y": float((cy - (h / 2.0 - 0.5)) / viewfac),
    }


def blender_to_intrinsics(
    lens_mm: float,
    sensor_width_mm: float,
    width: int,
    height: int,
    shift_x: float = 0.0,
    shift_y: float = 0.0,
    sensor_fit: SensorFit = "HORIZONTAL",
    sensor_height_mm: float | None = None,
) -> np.ndarray:
    """OpenCV ``K`` (3, 3) of a Blender perspective camera rendered at ``width`` x ``height``.

    ``sensor_fit`` as in Blender: 'HORIZONTAL' fits ``sensor_width_mm`` to the width,
    'AUTO' fits it to the larger dimension, 'VERTICAL' fits ``sensor_height_mm``
    (required then) to the height. Shifts are Blender's ``shift_x``/``shift_y``
    (fractions of the fitted dimension). Assumes pixel aspect 1.
    """
    w, h = check_size((width, height), "blender_to_intrinsics: (width, height)")
    if sensor_fit == "HORIZONTAL":
        sensor, viewfac = sensor_width_mm, float(w)
    elif sensor_fit == "AUTO":
        sensor, viewfac = sensor_width_mm, float(max(w, h))
    elif sensor_fit == "VERTICAL":
        if sensor_height_mm is None:
            raise ValueError("blender_to_intrinsics: sensor_fit='VERTICAL' needs sensor_height_mm")
        sensor, viewfac = sensor_height_mm, float(h)
    else:
        raise ValueError(f"blender_to_intrinsics: sensor_fit must be HORIZONTAL, VERTICAL or AUTO, got {sensor_fit!r}")
    if lens_mm <= 0 or sensor <= 0:
        raise ValueError(f"blender_to_intrinsics: lens_mm and sensor size must be > 0, got {lens_mm}, {sensor}")
    f = lens_mm / sensor * viewfac
    cx = w / 2.0 - 0.5 - shift_x * viewfac
    cy = h / 2.0 - 0.5 + shift_y * viewfac
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def _right_vector(z: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Unit camera x axis for view direction ``z``: z x up, with a fallback when z is parallel to up."""
    for candidate in (up, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])):
        x = np.cross(z, candidate)
        n = np.linalg.norm(x)
        if n > 1e-6 * np.linalg.norm(candidate):
            return x / n
    raise AssertionError("unreachable: z cannot be parallel to both world x and y")


def _as_K(K: ArrayLike, name: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.ndim < 2 or K.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: K must have shape (..., 3, 3), got {K.shape}")
    return K


def _check_rigid(T: np.ndarray, name: str, tol: float = 1e-5) -> None:
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if rigid_problem(T, tol) is not None:
        raise ValueError(f"{name} must be a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1; "
                         f"remove any object scale from the camera); got {T.tolist()}")
