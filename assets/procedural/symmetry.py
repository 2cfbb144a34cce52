"""Symmetry groups of the procedural objects in the BOP convention (proper rotations, axes through the origin)."""
from __future__ import annotations

import itertools

import numpy as np


def _half_turn(axis: str) -> np.ndarray:
    """3x3 rotation by 180 deg about the coordinate axis "x", "y" or "z" (exact entries)."""
    r = -np.eye(3)
    r["xyz".index(axis), "xyz".index(axis)] = 1.0
    return r


def _signed_permutations() -> list[np.ndarray]:
    """The 23 non-identity proper rotations that map a cube onto itself (signed permutation matrices)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            r = np.zeros((3, 3))
            r[range(3), perm] = signs
            if np.linalg.det(r) > 0 and not np.allclose(r, np.eye(3)):
                out.append(r)
    return out


def _box_group(extents: np.ndarray, flip_z: bool) -> tuple[np.ndarray, ...]:
    """Rotations of an axis-aligned box of ``extents`` that keep it in place.

    flip_z: whether top and bottom of the object match (otherwise +z must stay +z). Extents are
    compared exactly: builders make them either equal by construction or clearly different.
    """
    keep = []
    for r in _signed_permutations():
        if not np.array_equal(np.abs(r) @ extents, extents):
            continue
        if not flip_z and r[2, 2] != 1.0:
            continue
        keep.append(r)
    return tuple(keep)


def _symmetry_dict(continuous_z: bool, discrete: tuple[np.ndarray, ...]) -> dict:
    """BOP symmetry entry; every axis passes through the origin (the bounding-box centre)."""
    cont = [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}] if continuous_z else []
    disc = []
    for r in discrete:
        t = np.eye(4)
        t[:3, :3] = r
        disc.append([float(x) + 0.0 for x in t.reshape(-1)])
    return {"symmetries_continuous": cont, "symmetries_discrete": disc}


_FLIP_X = (_half_turn("x"),)
