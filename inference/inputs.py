"""Checks and conversions of what a user hands to the estimator: frames, detections, meshes, symmetries.

Every check raises :class:`InputError` (a ``ValueError``) whose message names the argument, what
was expected and what was given, so a wrong unit or a swapped argument is caught before any
network runs.

Conventions (DESIGN.md): metres, OpenCV pinhole ``K`` (pixel (u, v) centred at (u, v)), planar
depth with 0 where unknown. A box is ``[x, y, w, h]`` in pixels by default (BOP's ``bbox_visib`` /
COCO convention: the top-left pixel and the size); pass ``box_format="xyxy"`` for
``[x0, y0, x1, y1]`` (x1, y1 exclusive). A mask must be binary (see :func:`check_detection`): a
probability map is refused with a hint to threshold it, never read as ``mask > 0``. A pose is
``T_cam_obj`` (4, 4), rigid, in front of the camera (see :func:`check_pose`).
"""
from __future__ import annotations

from typing import Any, Literal, Mapping

import numpy as np
from numpy.typing import ArrayLike

from dataset.mesh import (MAX_DIAMETER_M, MIN_DIAMETER_M, check_diameter, check_mesh_read, load_mesh, mesh_model,
                          reading_mesh_file)
from dataset.models import CLUSTER_SYMMETRY_STEPS, symmetry_rotations
from geometry.errors import InputError

__all__ = ["BoxFormat", "InputError", "MAX_DIAMETER_M", "MAX_FIELD_OF_VIEW_DEG", "MAX_PLAUSIBLE_DEPTH_M",
           "MIN_DIAMETER_M", "ROTATION_TOL", "box_to_xyxy", "check_K", "check_K_fits",
           "check_detection", "check_device", "check_diameter", "check_frame", "check_int", "check_mesh_read",
           "check_pose", "check_symmetries", "detection_mask", "load_mesh", "mask_box", "mesh_model",
           "reading_mesh_file"]

BoxFormat = Literal["xywh", "xyxy"]

MAX_PLAUSIBLE_DEPTH_M: float = 20.0
"""A median valid depth above this (metres) means the depth map is probably in millimetres; a pose
whose ``t_z`` exceeds it is probably in millimetres too."""

ROTATION_TOL: float = 1e-4
"""Largest ``|R^T R - I|`` entry accepted in a given pose (float32 round-off passes, a folded-in scale does not)."""

MAX_FIELD_OF_VIEW_DEG: float = 170.0
"""Widest field of view (degrees) a pinhole ``K`` may give its image; beyond it K is probably normalised."""


# ------------------------------------------------------------------------------------------ frames


def check_frame(rgb: ArrayLike, depth: ArrayLike, K: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated ``(rgb (H, W, 3) uint8, depth (H, W) float32 metres, K (3, 3) float64)``.

    Non-finite or negative depth values are treated as unknown (set to 0). ``K`` must fit the image
    (see :func:`check_K_fits`).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"rgb must be an (H, W, 3) image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise InputError(f"rgb must be uint8 (0..255), got dtype {rgb.dtype}")
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must be an (H, W) map of planar depth in metres, got shape {depth.shape}")
    if depth.shape != rgb.shape[:2]:
        raise InputError(f"rgb is {rgb.shape[0]}x{rgb.shape[1]} (HxW) but depth is {depth.shape[0]}x{depth.shape[1]}: "
                         "they must be registered images of the same size")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    if not depth.any():
        raise InputError("depth is 0 (unknown) everywhere: expected planar depth in metres, 0 only where unknown")
    sample = depth[::4, ::4]  # a unit check needs no exact median
    sample = sample[sample > 0] if (sample > 0).any() else depth[depth > 0]
    med = float(np.median(sample))
    if med > MAX_PLAUSIBLE_DEPTH_M:
        raise InputError(f"depth has median {med:.4g} over valid pixels: is it in millimetres? "
                         "pass metres (depth * 0.001, or uint16 value * depth_scale / 1000 for BOP files)")
    K = check_K(K)
    check_K_fits(K, depth.shape)
    return rgb, depth, K


def check_K(K: ArrayLike) -> np.ndarray:
    """Validated pinhole intrinsics (3, 3) float64: positive focal lengths, last row (0, 0, 1)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f"K must be the (3, 3) camera intrinsics, got shape {K.shape}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"K needs finite values and positive focal lengths fx = K[0, 0], fy = K[1, 1]; got {K.tolist()}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(f"K must be upper triangular with K[2] == (0, 0, 1), got {K.tolist()}")
    return K


def check_K_fits(K: np.ndarray, shape: tuple[int, int]) -> None:
    """Raise :class:`InputError` unless the pinhole ``K`` belongs to an (H, W) = ``shape`` image.

    The principal point ``(cx, cy)`` must lie on the image (within ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``,
    the pixels' extent with pixel centres at integers): a K outside it was made for another
    resolution or another camera (a cropped frame whose principal point falls off the image is
    refused too). The field of view may not exceed :data:`MAX_FIELD_OF_VIEW_DEG` in x or y (a K
    with focal lengths of about 1 is normalised, not in pixels).
    """
    h, w = shape
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise InputError(f"K's principal point (cx, cy) = ({cx:.6g}, {cy:.6g}) px lies outside the {w}x{h} (WxH) image: "
                         "is K for another resolution? scale fx, fy, cx, cy with the image (for a half-size image "
                         "K[:2] *= 0.5); K must be in pixels of this image")
    f_min = 0.5 * np.array([w, h]) / np.tan(np.radians(MAX_FIELD_OF_VIEW_DEG) / 2)
    if K[0, 0] < f_min[0] or K[1, 1] < f_min[1]:
        raise InputError(f"K's focal lengths (fx, fy) = ({K[0, 0]:.6g}, {K[1, 1]:.6g}) px give a {w}x{h} (WxH) image "
                         f"a field of view over {MAX_FIELD_OF_VIEW_DEG:g} degrees: is K normalised (divided by the "
                         "image size)? K must be in pixels")


# -------------------------------------------------------------------------------------- detections


def check_detection(mask_or_bbox: ArrayLike, box_format: BoxFormat = "xywh", where: str = "mask_or_bbox") -> np.ndarray:
    """A detection checked without the image: an (H, W) bool mask, or the box as 4 float64 numbers.

    Masks must be binary, so that no soft mask is read as nearly the whole image:

    * bool: as it is;
    * integers: 0 for the background and one positive foreground value (0/1, 0/255, or ``k`` of
      an instance-id image holding only instance ``k``); several foreground values (an id map) or
      negative values are refused;
    * floats: only 0.0 and 1.0; anything else (a probability map, 0/255 floats) is refused with a
      hint to threshold it (``mask > 0.5``), and so is NaN.

    Boxes: see :func:`box_to_xyxy`. Raises :class:`InputError` for any other shape, dtype or content.
    """
    a = np.asarray(mask_or_bbox)
    if a.shape == (1, 4):  # not read as a 1x4 mask: that is one box in a batch of boxes
        raise InputError(f"{where}: got shape (1, 4): one box of a batch? pass its 4 numbers, e.g. boxes[0]")
    if a.ndim == 2:
        if a.dtype == bool:
            mask = a.copy()
        elif np.issubdtype(a.dtype, np.integer):
            fg = a[a != 0]
            lo, hi = (int(fg.min()), int(fg.max())) if fg.size else (0, 0)
            if lo < 0 or lo != hi:
                raise InputError(f"{where}: an integer mask must hold 0 (background) and one positive value (0/1 or 0/255); "
                                 f"got values {_value_summary(a)} — an instance-id image? pass (ids == k) for one object")
            mask = a != 0
        elif np.issubdtype(a.dtype, np.floating):
            if np.isnan(a).any():
                raise InputError(f"{where}: the float mask holds {int(np.isnan(a).sum())} NaN values; "
                                 "a mask must be binary: bool, or floats that are only 0.0 and 1.0")
            if not ((a == 0) | (a == 1)).all():
                raise InputError(f"{where}: a float mask must be binary (only 0.0 and 1.0), got values {_value_summary(a)}: "
                                 "a soft mask / probability map? threshold it first, e.g. mask > 0.5")
            mask = a == 1
        else:
            raise InputError(f"{where}: a mask must be bool, integer or float, got dtype {a.dtype}")
        if not mask.any():
            raise InputError(f"{where}: the mask is empty (no pixel set); nothing to estimate a pose from")
        return mask
    if a.shape != (4,):
        raise InputError(f"{where} must be an (H, W) mask or a box of 4 numbers ({box_format}), got shape {a.shape}")
    box_to_xyxy(a, box_format)
    return a.astype(np.float64)


def _value_summary(a: np.ndarray) -> str:
    """Range and (up to 6) distinct values of an array, for error messages."""
    finite = a[np.isfinite(a)] if np.issubdtype(a.dtype, np.floating) else a
    values = np.unique(finite)
    shown = ", ".join(f"{v:.4g}" for v in values[:6].tolist()) + (", ..." if len(values) > 6 else "")
    return f"in [{values.min():.4g}, {values.max():.4g}] ({len(values)} distinct: {shown})" if len(values) else "none finite"


def detection_mask(mask_or_bbox: ArrayLike, shape: tuple[int, int], box_format: BoxFormat = "xywh",
                   where: str = "mask_or_bbox") -> np.ndarray:
    """(H, W) bool mask of a detection: a binary mask as it is, or the pixels inside a box.

    ``mask_or_bbox`` is an (H, W) binary mask (bool; integers 0 and one positive value such as
    0/1 or 0/255; floats only 0.0 and 1.0: threshold a soft mask first, e.g. ``mask > 0.5``; see
    :func:`check_detection`) or 4 numbers: ``[x, y, w, h]`` (``box_format="xywh"``, the default)
    or ``[x0, y0, x1, y1]`` (``"xyxy"``), pixels; a box is clipped to the image. Raises
    :class:`InputError` when the mask is empty or not binary, the box has no area inside the
    image, or the mask's size differs from ``shape``.
    """
    a = check_detection(mask_or_bbox, box_format, where)
    h, w = shape
    if a.ndim == 2:
        if a.shape != (h, w):
            raise InputError(f"{where}: mask is {a.shape[0]}x{a.shape[1]} (HxW) but the image is {h}x{w}")
        return a
    x0, y0, x1, y1 = box_to_xyxy(a, box_format)
    c0, r0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
    c1, r1 = min(w, int(np.ceil(x1))), min(h, int(np.ceil(y1)))
    if c1 <= c0 or r1 <= r0:
        raise InputError(f"{where}: box {a.tolist()} ({box_format}) has no area inside the {w}x{h} (WxH) image")
    mask = np.zeros((h, w), dtype=bool)
    mask[r0:r1, c0:c1] = True
    return mask


def box_to_xyxy(box: ArrayLike, box_format: BoxFormat = "xywh") -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` from a box in ``box_format`` (see :func:`detection_mask`)."""
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise InputError(f"a box is 4 finite numbers, got {np.asarray(box).tolist()}")
    if box_format == "xywh":
        x, y, bw, bh = b
        if bw <= 0 or bh <= 0:
            raise InputError(f"box [x, y, w, h] = {b.tolist()} needs w > 0 and h > 0 "
                             "(for [x0, y0, x1, y1] boxes pass box_format='xyxy')")
        return float(x), float(y), float(x + bw), float(y + bh)
    if box_format == "xyxy":
        x0, y0, x1, y1 = b
        if x1 <= x0 or y1 <= y0:
            raise InputError(f"box [x0, y0, x1, y1] = {b.tolist()} needs x1 > x0 and y1 > y0")
        return float(x0), float(y0), float(x1), float(y1)
    raise InputError(f"box_format must be 'xywh' or 'xyxy', got {box_format!r}")


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Tight box ``(x0, y0, x1, y1)`` (x1, y1 exclusive) of a non-empty (H, W) mask, pixels."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)


# ------------------------------------------------------------------------------------------ options


def check_int(value: Any, name: str, minimum: int) -> int:
    """``value`` as an int, or :class:`InputError` unless it is an integer (not a bool) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_device(device: Any, where: str = "device") -> str:
    """``device`` as a string, or :class:`InputError` unless it is ``"cpu"``, ``"cuda"`` or ``"cuda:N"``
    (a ``torch.device`` of those is fine) and, for CUDA, that GPU exists for torch."""
    import re

    import torch

    name = str(device)
    m = re.fullmatch(r"cpu|cuda(?::(\d+))?", name)
    if m is None:
        raise InputError(f"{where} must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError(f"{where} is {name!r} but torch sees no CUDA GPU (torch.cuda.is_available() is False); "
                             "use device='cpu'")
        index = int(m.group(1) or 0)
        if index >= torch.cuda.device_count():
            raise InputError(f"{where} is {name!r} but torch sees {torch.cuda.device_count()} CUDA GPU(s) "
                             f"(cuda:0 .. cuda:{torch.cuda.device_count() - 1})")
    return name


# ------------------------------------------------------------------------------------------- poses


def check_pose(T: ArrayLike, where: str = "pose", max_tz: float | None = MAX_PLAUSIBLE_DEPTH_M) -> np.ndarray:
    """A validated ``T_cam_obj`` (4, 4) float64 (a copy), metres.

    Checks: shape (4, 4); finite; last row (0, 0, 0, 1); R = T[:3, :3] orthonormal, every entry of
    ``R^T R - I`` within :data:`ROTATION_TOL` (1e-4; scale is never folded into R), with
    det(R) = +1 (no reflection); the object in front of the camera, ``0 < t_z <= max_tz`` metres
    (default :data:`MAX_PLAUSIBLE_DEPTH_M`: more is probably millimetres; None: no upper bound).
    Raises :class:`InputError` whose message starts with ``where``.
    """
    a = np.asarray(T)
    if a.shape != (4, 4):
        raise InputError(f"{where} must be a (4, 4) T_cam_obj, got shape {a.shape}")
    try:
        T = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where} must be a (4, 4) array of numbers, got dtype {a.dtype}") from exc
    if not np.all(np.isfinite(T)):
        raise InputError(f"{where} must be finite, got {T.tolist()}")
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"{where}: the last row of a T_cam_obj must be (0, 0, 0, 1), got {T[3].tolist()}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOL:
        sv = np.linalg.svd(R, compute_uv=False)
        raise InputError(f"{where}: R = T[:3, :3] must be orthonormal (|R^T R - I| <= {ROTATION_TOL:g}), got deviation "
                         f"{err:.3g} and singular values {np.round(sv, 6).tolist()} — is a scale folded into R? "
                         "scale the mesh instead and pass the rotation alone")
    if np.linalg.det(R) < 0:
        raise InputError(f"{where}: R = T[:3, :3] has det -1 (a reflection, e.g. a mirrored axis); a rotation has det +1")
    tz = float(T[2, 3])
    if tz <= 0:
        raise InputError(f"{where}: t_z = T[2, 3] = {tz:.6g} m puts the object on or behind the camera plane; "
                         "T_cam_obj must have t_z > 0 (metres, OpenCV camera: z forward)")
    if max_tz is not None and tz > max_tz:
        raise InputError(f"{where}: t_z = T[2, 3] = {tz:.6g} m — is the translation in millimetres? "
                         f"pass metres (t * 0.001); accepted 0 < t_z <= {max_tz:g} m")
    return T


# ------------------------------------------------------------------------------------------ meshes


# The mesh type and its loaders live in the dataset layer (dataset.mesh), shared with training and evaluation;
# imported here so that the estimator's inputs are checked in one module.


# -------------------------------------------------------------------------------------- symmetries


def check_symmetries(symmetries: Any, continuous_steps: int = CLUSTER_SYMMETRY_STEPS) -> np.ndarray | None:
    """Object-frame symmetry rotations (S, 3, 3), identity included, or None when there are none.

    ``symmetries`` is a BOP ``models_info.json`` entry (or any mapping with its
    ``symmetries_discrete`` / ``symmetries_continuous`` keys, translations and offsets in mm), expanded by
    :func:`dataset.models.symmetry_rotations` (continuous symmetries every ``360 / continuous_steps``
    degrees; the sampling needs no diameter), or an array of rotations (S, 3, 3) or rigid transforms (S, 4, 4).
    Only rotations matter for clustering hypotheses (offsets of a symmetry axis move points, not orientations).
    """
    if symmetries is None:
        return None
    if isinstance(symmetries, Mapping):
        entry = dict(symmetries)
        if not (entry.get("symmetries_discrete") or entry.get("symmetries_continuous")):
            return None
        try:
            S = symmetry_rotations(entry, continuous_steps)
        except ValueError as exc:
            raise InputError(f"symmetries: {exc}") from exc
    else:
        S = np.asarray(symmetries, dtype=np.float64)
        if S.ndim != 3 or S.shape[1:] not in ((3, 3), (4, 4)):
            raise InputError(f"symmetries must be a BOP models_info entry or an (S, 3, 3) / (S, 4, 4) array, got {S.shape}")
        S = S[:, :3, :3]
        if not np.allclose(S @ np.swapaxes(S, 1, 2), np.eye(3), atol=1e-4):
            raise InputError("symmetries: every rotation must be orthonormal")
    if not np.any(np.all(np.abs(S - np.eye(3)) < 1e-9, axis=(1, 2))):
        S = np.concatenate([np.eye(3)[None], S])
    return S if len(S) > 1 else None
