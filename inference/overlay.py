"""Overlay images: model contours at estimated and ground-truth poses drawn on the RGB image."""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy import ndimage

GT_COLOR = (40, 220, 60)
"""Ground-truth contours: green."""

ESTIMATE_COLOR = (255, 40, 200)
"""Estimate contours: magenta."""


def contour(mask: np.ndarray, thickness: int = 1) -> np.ndarray:
    """(H, W) bool outline of a silhouette: mask pixels within ``thickness`` pixels of its border (inner side)."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return mask
    inner = ndimage.binary_erosion(mask, iterations=max(1, thickness), border_value=0)
    return mask & ~inner


def draw_contours(rgb: np.ndarray, masks: Sequence[np.ndarray], colors: Sequence[tuple[int, int, int]],
                  thickness: int = 2, dim: float = 0.6) -> np.ndarray:
    """Copy of ``rgb`` (H, W, 3) uint8, dimmed by ``dim`` so the lines stand out, with each mask's contour in its colour
    (later masks drawn over earlier ones)."""
    out = (np.asarray(rgb, dtype=np.float32) * dim).astype(np.uint8)
    for m, c in zip(masks, colors):
        out[contour(m, thickness)] = c
    return out
