"""Argument checks shared by the modules of ``geometry`` (private to the package): one wording per check."""
from __future__ import annotations

import numpy as np


def check_last(a: np.ndarray, shape: tuple[int, ...], name: str) -> None:
    """Raise ValueError unless the trailing dims of ``a`` equal ``shape``."""
    if a.ndim < len(shape) or a.shape[len(a.shape) - len(shape):] != shape:
        want = "(..., " + ", ".join(str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")


def check_size(size: tuple[int, int], name: str) -> tuple[int, int]:
    """An image size ``(w, h)`` as two positive ints; ValueError naming ``name`` otherwise."""
    w, h = (int(s) for s in size)
    if w <= 0 or h <= 0 or (w, h) != tuple(size):
        raise ValueError(f"{name} must be two positive integers (w, h), got {size}")
    return w, h
