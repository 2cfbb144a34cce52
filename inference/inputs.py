"""Checks and conversions of what a user hands to the estimator: frames, detections, meshes, symmetries.

Every check raises :class:`InputError` (a ``ValueError``) whose message names the argument, what
was expected and what was given, so a wrong unit or a swapped argument is caught before any
network runs.

Conventions (DESIGN.md): metres, OpenCV pinhole ``K`` (pixel (u, v) centred at (u, v)), planar
depth with 0 where unknown. A box is ``[x, y, w, h]`` in pixels by default (BOP's ``bbox_visib`` /
COCO convention: the top-left pixel and the size); pass ``box_format="xyxy"`` for
``[x0, y0, x1, y1]`` (x1, y1 exclusive).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np
from numpy.typing import ArrayLike

BoxFormat = Literal["xywh", "xyxy"]

MIN_DIAMETER_M: float = 0.005
"""Smallest mesh diameter accepted (5 mm); below it the mesh is probably not in metres."""

MAX_DIAMETER_M: float = 3.0
"""Largest mesh diameter accepted (3 m); above it the mesh is probably in millimetres."""

MAX_PLAUSIBLE_DEPTH_M: float = 20.0
"""A median valid depth above this (metres) means the depth map is probably in millimetres."""


class InputError(ValueError):
    """A user input with the wrong shape, unit or content; the message says which and what was expected."""


# ------------------------------------------------------------------------------------------ frames


def check_frame(rgb: ArrayLike, depth: ArrayLike, K: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated ``(rgb (H, W, 3) uint8, depth (H, W) float32 metres, K (3, 3) float64)``.

    Non-finite or negative depth values are treated as unknown (set to 0).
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
    return rgb, depth, check_K(K)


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


# -------------------------------------------------------------------------------------- detections


def detection_mask(mask_or_bbox: ArrayLike, shape: tuple[int, int], box_format: BoxFormat = "xywh") -> np.ndarray:
    """(H, W) bool mask of a detection: a boolean mask as it is, or the pixels inside a box.

    ``mask_or_bbox`` is an (H, W) mask (bool, or 0/1 / 0/255 integers) or 4 numbers: ``[x, y, w, h]``
    (``box_format="xywh"``, the default) or ``[x0, y0, x1, y1]`` (``"xyxy"``), pixels; a box is
    clipped to the image. Raises :class:`InputError` when the mask is empty, the box has no area
    inside the image, or the mask's size differs from ``shape``.
    """
    a = np.asarray(mask_or_bbox)
    h, w = shape
    if a.ndim == 2:
        if a.shape != (h, w):
            raise InputError(f"mask is {a.shape[0]}x{a.shape[1]} (HxW) but the image is {h}x{w}")
        mask = a.astype(bool) if a.dtype == bool else a > 0
        if not mask.any():
            raise InputError("mask_or_bbox: the mask is empty (no pixel set); nothing to estimate a pose from")
        return mask
    if a.shape != (4,):
        raise InputError(f"mask_or_bbox must be an (H, W) mask or a box of 4 numbers ({box_format}), got shape {a.shape}")
    x0, y0, x1, y1 = box_to_xyxy(a, box_format)
    c0, r0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
    c1, r1 = min(w, int(np.ceil(x1))), min(h, int(np.ceil(y1)))
    if c1 <= c0 or r1 <= r0:
        raise InputError(f"mask_or_bbox: box {a.tolist()} ({box_format}) has no area inside the {w}x{h} (WxH) image")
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


# ------------------------------------------------------------------------------------------ meshes


@dataclass(frozen=True, eq=False)
class MeshModel:
    """An object model ready to render, in metres (object frame = the mesh's frame).

    Attributes:
        vertices: (V, 3) float64 metres.
        faces: (F, 3) int64.
        uv: (V, 2) texture coordinates (OBJ convention, v = 1 at the texture's top row) or None.
        texture: (H, W, 3) uint8 or None (needs ``uv``).
        vertex_colors: (V, 3) uint8 or None (ignored when a texture is given).
        diameter: largest vertex distance, metres.
        key: content hash; two models with the same geometry and appearance share a key.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    diameter: float = field(default=0.0)
    key: str = ""

    @property
    def radius(self) -> float:
        """Half the diameter, metres (the unit of normalised xyz maps and of the refiner's ``dt``)."""
        return 0.5 * self.diameter


def mesh_model(vertices: ArrayLike, faces: ArrayLike, uv: ArrayLike | None = None, texture: ArrayLike | None = None,
               vertex_colors: ArrayLike | None = None, check_scale: bool = True, where: str = "mesh") -> MeshModel:
    """A :class:`MeshModel` from arrays in metres; with ``check_scale`` the diameter must lie in [5 mm, 3 m]."""
    from datagen.writers.models import mesh_diameter

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: vertices must be finite (V >= 3, 3) metres, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 1 or not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"{where}: faces must be an integer (F >= 1, 3) array of triangles, got {f.dtype} {f.shape}")
    f = f.astype(np.int64)
    tex = uvs = None
    if texture is not None and uv is not None:  # a texture without coordinates cannot be sampled
        tex = np.ascontiguousarray(np.asarray(texture, dtype=np.uint8)[..., :3])
        uvs = np.asarray(uv, dtype=np.float64)
    cols = None
    if vertex_colors is not None and tex is None:
        c = np.asarray(vertex_colors)
        if c.shape[0] == len(v) and c.ndim == 2 and c.shape[1] in (3, 4):
            cols = (np.clip(c[:, :3], 0, 1) * 255).round().astype(np.uint8) if c.dtype.kind == "f" else c[:, :3].astype(np.uint8)
    diameter = mesh_diameter(v)
    if check_scale:
        check_diameter(diameter, where)
    h = hashlib.sha1()
    for a in (v, f, uvs, tex, cols):
        h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
    return MeshModel(v, f, uvs, tex, cols, float(diameter), h.hexdigest()[:16])


def check_diameter(diameter: float, where: str = "mesh") -> None:
    """Raise :class:`InputError` unless the diameter (metres) lies in [MIN_DIAMETER_M, MAX_DIAMETER_M]."""
    if diameter > MAX_DIAMETER_M:
        raise InputError(f"{where}: mesh diameter is {diameter:.4g} m — is it in millimetres? scale it by 0.001 "
                         f"(trimesh: mesh.apply_scale(0.001)); meshes must be in metres (accepted diameters "
                         f"{MIN_DIAMETER_M} .. {MAX_DIAMETER_M} m)")
    if diameter < MIN_DIAMETER_M:
        raise InputError(f"{where}: mesh diameter is {diameter:.4g} m — meshes must be in metres (accepted diameters "
                         f"{MIN_DIAMETER_M} .. {MAX_DIAMETER_M} m); is it in another unit, or degenerate?")


def load_mesh(mesh: Any, check_scale: bool = True) -> MeshModel:
    """A :class:`MeshModel` from a ``trimesh.Trimesh`` (metres), a mesh file path (any format trimesh reads),
    or a :class:`MeshModel` (returned as it is). Textures and vertex colours are kept.

    A file holds no unit: a BOP ``.ply`` in millimetres fails the scale check with a message saying
    so (read BOP models with :func:`inference.bop.load_bop_model`, which converts).
    """
    if isinstance(mesh, MeshModel):
        if check_scale:
            check_diameter(mesh.diameter)
        return mesh
    import trimesh

    where = "mesh"
    if isinstance(mesh, (str, os.PathLike)):
        path = Path(mesh)
        if not path.is_file():
            raise InputError(f"mesh file not found: {path}")
        where = f"mesh {path}"
        mesh = trimesh.load(path, force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"mesh must be a trimesh.Trimesh (metres), a file path or an inference.MeshModel, "
                         f"got {type(mesh).__name__}")
    uv = texture = colors = None
    visual = mesh.visual
    if getattr(visual, "kind", None) == "texture" and getattr(visual, "uv", None) is not None:
        image = getattr(visual.material, "image", None) or getattr(visual.material, "baseColorTexture", None)
        if image is not None:
            uv, texture = np.asarray(visual.uv), np.asarray(image.convert("RGB"))
    elif getattr(visual, "kind", None) in ("vertex", "face"):
        colors = np.asarray(visual.vertex_colors)
    return mesh_model(mesh.vertices, mesh.faces, uv, texture, colors, check_scale, where)


# -------------------------------------------------------------------------------------- symmetries


def symmetry_rotations(symmetries: Any, diameter: float, continuous_steps: int = 36) -> np.ndarray | None:
    """Object-frame symmetry rotations (S, 3, 3), identity included, or None when there are none.

    ``symmetries`` is a BOP ``models_info.json`` entry (or any mapping with its
    ``symmetries_discrete`` / ``symmetries_continuous`` keys, translations and offsets in mm), or
    an array of rotations (S, 3, 3) or rigid transforms (S, 4, 4). Continuous symmetries are
    sampled every ``360 / continuous_steps`` degrees. Only rotations matter for clustering
    hypotheses (offsets of a symmetry axis move points, not orientations).
    """
    if symmetries is None:
        return None
    if isinstance(symmetries, Mapping):
        from geometry.metrics import symmetry_transforms

        entry = dict(symmetries)
        entry.setdefault("diameter", diameter * 1000.0)
        if not (entry.get("symmetries_discrete") or entry.get("symmetries_continuous")):
            return None
        step = np.pi / continuous_steps
        try:
            S = symmetry_transforms(entry, max_sym_disc_step=step)[:, :3, :3]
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
