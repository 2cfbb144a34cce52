"""One reconstruction, start to finish: views -> normalised cube -> field -> mesh -> colours.

:func:`reconstruct` is what ``pipelines/reconstruct.py`` and ``inference.ModelFreeObject.build`` run; it returns
a :class:`Reconstruction` (plain arrays plus the trained field) and writes nothing.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field

import numpy as np

from posenet.modelfree.field import ObjectField
from posenet.modelfree.mesh import color_vertices, extract_mesh
from posenet.modelfree.normalize import Normaliser, fused_points, normaliser
from posenet.modelfree.references import References, select_views
from posenet.modelfree.train import FieldSettings, Progress, fit_field

__all__ = ["MAX_VIEWS", "Reconstruction", "reconstruct"]

MAX_VIEWS = 16
"""Reference views used (FoundationPose: 16, chosen by farthest rotation when there are more)."""


@dataclass
class Reconstruction:
    """A reconstructed object in the references' frame.

    Attributes:
        vertices: (V, 3) float64 metres, reference frame. faces: (F, 3) int64 (outward).
        colors: (V, 3) uint8. seen: (V,) bool, vertices some reference view saw (the rest: the field's colour).
        voxel: marching-cubes cell, metres.
        normaliser: the cube the field lives in. field: the trained field (eval mode).
        settings: the field's training settings. history: loss records (``fit_field``).
        view_ids: the reference views used. timings: seconds per stage (``normalise``, ``fit``, ``mesh``,
        ``color``, ``total``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    seen: np.ndarray
    voxel: float
    normaliser: Normaliser
    field: ObjectField
    settings: FieldSettings
    history: list[dict]
    view_ids: tuple[int, ...]
    timings: dict[str, float] = dc_field(default_factory=dict)


def reconstruct(refs: References, settings: FieldSettings = FieldSettings(), voxel: float = 0.002,
                max_views: int = MAX_VIEWS, device: str = "cpu", progress: Progress | None = None,
                log=None) -> Reconstruction:
    """Reconstruct the object of ``refs``: up to ``max_views`` views by farthest rotation, the cube from their
    fused masked depth, the field (``settings``), marching cubes at ``voxel`` metres, colours from the views.
    ``log``: called with a line per stage."""
    say = log or (lambda _m: None)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    used = select_views(refs, max_views)
    if len(used) < len(refs):
        say(f"{len(used)} of {len(refs)} views chosen by farthest rotation: {list(used.view_ids)}")
    t0 = time.perf_counter()
    pts = fused_points(used)
    norm = normaliser(pts)
    timings["normalise"] = time.perf_counter() - t0
    say(f"object cube: centre {np.round(norm.centre, 4).tolist()} m, half-side {norm.scale:.4f} m "
        f"({len(pts)} fused depth points)")
    t0 = time.perf_counter()
    fld, history = fit_field(used, norm, settings, device, progress)
    timings["fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    v, f, used_voxel = extract_mesh(fld, norm, used, voxel, settings.truncation)
    timings["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    colors, seen = color_vertices(v, f, used, fld, norm)
    timings["color"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    say(f"mesh: {len(v)} vertices, {len(f)} faces at {1000 * used_voxel:.2f} mm voxels; "
        f"{100 * seen.mean():.0f} % of the vertices coloured from the views")
    return Reconstruction(v, f, colors, seen, used_voxel, norm, fld, settings, history, used.view_ids, timings)
