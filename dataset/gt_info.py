"""BOP's per-instance statistics (``scene_gt_info.json``), exactly as the BOP toolkit defines them.

The definitions are those of ``bop_toolkit/scripts/calc_gt_info.py`` (with ``misc.calc_2d_bbox``,
``misc.depth_im_to_dist_im_fast`` and ``visibility.estimate_visib_mask_gt`` in ``visib_mode="bop19"``):

* the object is rendered alone at its ground-truth pose on a canvas **larger than the image**: the toolkit's
  is 3W x 3H with the image in its middle, i.e. image pixel columns -W .. 2W-1 and rows -H .. 2H-1
  (:data:`CANVAS_SCALE`). Pixels of that canvas are the image's pixel grid continued (centres at integer
  coordinates), so a render of any window of it is the same rays as the image's own pixels;
* ``px_count_all``: pixels of the whole silhouette on the canvas, **the part beyond the image border too**;
* ``px_count_valid``: silhouette pixels inside the image where the scene depth is valid (> 0);
* visible mask (``mask_visib``): silhouette pixels inside the image where the object's rendered distance is at
  most ``delta`` (:data:`VISIB_DELTA`, 15 mm) behind the scene's distance, or where the scene has no depth
  (bop19). Distances are along the ray (planar depth times ``|K^-1 (u, v, 1)|``), as the toolkit compares them;
* ``px_count_visib`` = the visible mask's pixel count; ``visib_fract = px_count_visib / px_count_all``
  (0 when ``px_count_all`` is 0). So ``px_count_visib <= px_count_all`` always, and an object half outside
  the image has ``visib_fract`` <= 0.5;
* boxes ``[x, y, w, h]`` by ``calc_2d_bbox``: ``x, y`` the smallest pixel column and row, ``w = max - min`` and
  ``h = max - min`` (not ``+ 1``; a one-pixel object has w = h = 0), in image coordinates (``bbox_obj`` may start
  left of or above the image, or reach past it). ``bbox_obj`` is of the whole silhouette, ``bbox_visib`` of the
  visible mask; **both are [-1, -1, -1, -1] when px_count_visib is 0**, as the toolkit writes them (it computes
  neither box for a hidden object).

Everything here is numpy on arrays given by the caller (``datagen.labels`` renders them with
``geometry.render``); metres in, pixels out.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from geometry.camera import project

VISIB_DELTA = 0.015
"""Tolerance of the visibility test, metres: ``calc_gt_info.py``'s ``delta`` (15 mm)."""
CANVAS_SCALE = 3
"""The toolkit's silhouette canvas is CANVAS_SCALE x the image in each direction, the image in its middle."""
NO_BOX = (-1, -1, -1, -1)
"""A box that does not exist (BOP's convention)."""

__all__ = ["CANVAS_SCALE", "NO_BOX", "VISIB_DELTA", "GtInfo", "Window", "calc_2d_bbox", "canvas", "distance_factor",
           "gt_info", "mask_bbox", "silhouette_window", "visib_mask"]


@dataclass(frozen=True)
class Window:
    """A window of the image's pixel grid (continued beyond the image): columns x0 .. x0+width-1 and rows
    y0 .. y0+height-1 of the image, any of them possibly outside it."""

    x0: int
    y0: int
    width: int
    height: int

    def K(self, K: ArrayLike) -> np.ndarray:
        """The intrinsics of a render of this window (the principal point moved by the integer offset)."""
        Kw = np.array(K, dtype=np.float64)
        Kw[0, 2] -= self.x0
        Kw[1, 2] -= self.y0
        return Kw

    def overlaps(self, width: int, height: int) -> bool:
        """Whether any pixel of the window lies inside a ``width`` x ``height`` image."""
        return self.x0 < width and self.y0 < height and self.x0 + self.width > 0 and self.y0 + self.height > 0

    def image_slices(self, width: int, height: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
        """((rows, cols) of the window, (rows, cols) of the image) of their overlap; empty slices when none."""
        c0, c1 = max(self.x0, 0), min(self.x0 + self.width, width)
        r0, r1 = max(self.y0, 0), min(self.y0 + self.height, height)
        c1, r1 = max(c1, c0), max(r1, r0)
        return ((slice(r0 - self.y0, r1 - self.y0), slice(c0 - self.x0, c1 - self.x0)),
                (slice(r0, r1), slice(c0, c1)))


def canvas(width: int, height: int) -> Window:
    """The toolkit's whole canvas for a ``width`` x ``height`` image (:data:`CANVAS_SCALE` times its size)."""
    pad = (CANVAS_SCALE - 1) // 2
    return Window(-pad * width, -pad * height, CANVAS_SCALE * width, CANVAS_SCALE * height)


def silhouette_window(points_cam: ArrayLike, K: ArrayLike, width: int, height: int, margin: int = 1) -> Window | None:
    """The part of the toolkit's canvas that holds the silhouette of a convex set of camera-frame points.

    ``points_cam`` (P, 3), metres: points whose convex hull contains the object (its convex-hull vertices, or
    its vertices). Only the part of the hull in front of the camera (z > 0) can be seen. With every point in
    front, the silhouette lies inside the box of their projections. With some at or behind the camera plane,
    the projection of the part in front is unbounded: it is the hull of the front points' projections plus the
    cone of the directions (x, y) of the hull's section by the plane z = 0 (a point in front is a convex
    combination of hull vertices in front and of that section's points; dividing by its z splits it so), so
    the box runs to the canvas border on each side that some section direction points to. A section point is
    where a segment between a point in front (f) and one behind (b) crosses the plane; its x has the sign of
    ``z_f x_b - z_b x_f``, positive for some pair exactly when ``max x_b / -z_b + max x_f / z_f > 0`` (both
    divisors positive), so no pair need be formed. That box plus ``margin`` pixels, clipped to the canvas, is
    returned; None when it misses the canvas or no point is in front (wholly behind the camera: no pixel's ray
    reaches it).
    """
    pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    full = canvas(width, height)
    front = pts[:, 2] > 1e-9
    if not front.any():
        return None
    K = np.asarray(K, dtype=np.float64)
    uv = project(K, pts[front])
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    if not front.all():
        pix = pts @ K.T  # (u z, v z, z): the section's directions in pixels are those of (u - cx, v - cy) z
        rel = pix[:, :2] - K[:2, 2] * pts[:, 2:3]
        ahead = rel[front] / pts[front, 2:3]  # u - cx, v - cy of the points in front
        back = pts[~front, 2]
        behind, on = rel[~front][back < -1e-9] / -back[back < -1e-9, None], rel[~front][back >= -1e-9]
        for axis in (0, 1):
            towards_plus = ((len(behind) and behind[:, axis].max() + ahead[:, axis].max() > 0)
                            or (on[:, axis] > 0).any())
            towards_minus = ((len(behind) and behind[:, axis].min() + ahead[:, axis].min() < 0)
                             or (on[:, axis] < 0).any())
            hi[axis] = np.inf if towards_plus else hi[axis]
            lo[axis] = -np.inf if towards_minus else lo[axis]
    edge_lo = np.array([full.x0, full.y0], float) - margin - 1
    edge_hi = np.array([full.x0 + full.width, full.y0 + full.height], float) + margin
    lo, hi = np.clip(lo, edge_lo, edge_hi), np.clip(hi, edge_lo, edge_hi)
    x0 = max(int(np.floor(lo[0])) - margin, full.x0)
    y0 = max(int(np.floor(lo[1])) - margin, full.y0)
    x1 = min(int(np.ceil(hi[0])) + margin, full.x0 + full.width - 1)
    y1 = min(int(np.ceil(hi[1])) + margin, full.y0 + full.height - 1)
    if x1 < x0 or y1 < y0:
        return None
    return Window(x0, y0, x1 - x0 + 1, y1 - y0 + 1)


def calc_2d_bbox(xs: ArrayLike, ys: ArrayLike) -> list[int]:
    """``[min x, min y, max x - min x, max y - min y]`` of pixel coordinates (``misc.calc_2d_bbox``, no clipping);
    [-1, -1, -1, -1] when there are none."""
    xs, ys = np.asarray(xs), np.asarray(ys)
    if xs.size == 0:
        return list(NO_BOX)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def mask_bbox(mask: np.ndarray, x0: int = 0, y0: int = 0) -> list[int]:
    """:func:`calc_2d_bbox` of a boolean mask whose pixel [0, 0] is image pixel (x0, y0)."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return list(NO_BOX)
    cols = np.flatnonzero(mask.any(axis=0))
    return [int(cols[0] + x0), int(rows[0] + y0), int(cols[-1] - cols[0]), int(rows[-1] - rows[0])]


def distance_factor(K: ArrayLike, width: int, height: int) -> np.ndarray:
    """(H, W) ``|K^-1 (u, v, 1)|`` of every pixel: planar depth times this is the distance along the ray
    (``misc.depth_im_to_dist_im_fast``; zero skew)."""
    K = np.asarray(K, dtype=np.float64)
    xs = (np.arange(width) - K[0, 2]) / K[0, 0]
    ys = (np.arange(height) - K[1, 2]) / K[1, 1]
    return np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)


def visib_mask(dist_scene: np.ndarray, dist_model: np.ndarray, delta: float = VISIB_DELTA) -> np.ndarray:
    """bop19 visible mask: ``dist_model > 0`` and (``dist_model - dist_scene <= delta`` or ``dist_scene == 0``);
    distances in metres, (H, W) each (``visibility._estimate_visib_mask``, float32 difference as there)."""
    diff = dist_model.astype(np.float32) - dist_scene.astype(np.float32)
    return ((diff <= np.float32(delta)) | (dist_scene == 0)) & (dist_model > 0)


@dataclass(frozen=True)
class GtInfo:
    """One instance's ``scene_gt_info.json`` entry plus its image-sized masks (bool (H, W): ``mask`` = the
    silhouette inside the image, ``mask_visib`` = its visible part)."""

    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float
    bbox_obj: list[int]
    bbox_visib: list[int]
    mask: np.ndarray
    mask_visib: np.ndarray

    def record(self) -> dict[str, Any]:
        """The ``scene_gt_info.json`` fields."""
        return {"bbox_obj": list(self.bbox_obj), "bbox_visib": list(self.bbox_visib),
                "px_count_all": self.px_count_all, "px_count_valid": self.px_count_valid,
                "px_count_visib": self.px_count_visib, "visib_fract": self.visib_fract}


def gt_info(model_depth: np.ndarray, window: Window, scene_depth: np.ndarray, K: ArrayLike,
            delta: float = VISIB_DELTA, dist_factor: np.ndarray | None = None) -> GtInfo:
    """The statistics of one instance (module docstring).

    Args:
        model_depth: (h, w) planar depth in metres of the object rendered alone at its pose over ``window``
            (0 where it is not); the window must hold the whole silhouette (:func:`silhouette_window`).
        window: where ``model_depth`` lies on the image's pixel grid.
        scene_depth: (H, W) planar depth of the rendered scene, metres (0 = no hit).
        K: (3, 3) intrinsics of the image.
        delta: visibility tolerance, metres.
        dist_factor: :func:`distance_factor` of the image, when the caller has it (one per view).
    """
    H, W = scene_depth.shape
    if model_depth.shape != (window.height, window.width):
        raise ValueError(f"gt_info: model_depth is {model_depth.shape}, the window is "
                         f"{(window.height, window.width)} (H, W)")
    f = distance_factor(K, W, H) if dist_factor is None else dist_factor
    silhouette = model_depth > 0
    (wr, wc), (ir, ic) = window.image_slices(W, H)  # only the overlap with the image can be visible
    dist_model = model_depth[wr, wc] * f[ir, ic]
    dist_scene = scene_depth[ir, ic] * f[ir, ic]
    inside = dist_model > 0
    visible = visib_mask(dist_scene, dist_model, delta)
    mask, mask_visib = np.zeros((H, W), bool), np.zeros((H, W), bool)
    mask[ir, ic], mask_visib[ir, ic] = inside, visible
    px_all, px_visib = int(silhouette.sum()), int(visible.sum())
    hidden = px_visib == 0
    return GtInfo(
        px_count_all=px_all, px_count_valid=int((dist_scene[inside] > 0).sum()), px_count_visib=px_visib,
        visib_fract=px_visib / float(px_all) if px_all > 0 else 0.0,
        bbox_obj=list(NO_BOX) if hidden else mask_bbox(silhouette, window.x0, window.y0),
        bbox_visib=list(NO_BOX) if hidden else mask_bbox(visible, ic.start, ir.start),
        mask=mask, mask_visib=mask_visib)
