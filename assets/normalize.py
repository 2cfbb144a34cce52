"""Mesh normalization: clean, keep one connected part, centre, scale to unit diameter, decimate, decompose.

Why: every later stage (physics, Blender, the training renderer, BOP models) assumes one solid part whose
origin is its bounding-box centre and whose size is known exactly, so sizes can be set per dataset.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from assets.decompose import HullBudget
from dataset.models import mesh_diameter


class MeshRejected(ValueError):
    """The mesh cannot be used; ``reason`` says why (recorded in rejected.json)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class NormalizeOptions:
    """Knobs of :func:`normalize_mesh`. ``face_budget`` bounds the decimated (collision/training) copy."""

    face_budget: int = 20_000
    decomposition_faces: int = 3_000     # faces of the coarse copy that convex decomposition works on
    max_faces: int = 2_000_000          # larger inputs are rejected as absurd
    max_abs_coordinate: float = 1e6     # in source units
    merge_overlapping_parts: bool = True  # union watertight parts that overlap (e.g. hull-built models) first
    fuse_parts: bool = False            # alpha-wrap fragmented meshes into one solid (loses UVs) instead of dropping parts
    fuse_min_area_fraction: float = 0.97  # fuse only when the largest part has less than this share of the area
    fuse_alpha: float = 0.015           # alpha-wrap ball size, as a fraction of the diameter
    convex_threshold: float = 0.95      # volume / hull volume above which the hull is a faithful collider
    hull_budget: HullBudget = field(default_factory=HullBudget)  # convex decomposition of the others
    keep_model: bool = False            # a dataset's reference model (BOP): keep its frame (no centring) and all
                                        # its parts, since labels and evaluation use that very model; only scale


@dataclass
class NormalizedMesh:
    """Result of normalization: the full mesh for Blender, a decimated copy, and facts about the shape."""

    visual: trimesh.Trimesh
    collision: trimesh.Trimesh
    scale_to_unit: float
    diameter: float
    extents: list[float]
    watertight: bool
    convex: bool
    notes: list[str] = field(default_factory=list)


def load_asset_mesh(path: str | Path) -> trimesh.Trimesh:
    """A source or library asset's mesh file (any format trimesh reads, any unit) as one Trimesh, exactly as
    stored (no merging, so UV seams survive); raise MeshRejected with the reason.

    For models in metres that are to be rendered (the estimator's input, a dataset's BOP models), see
    :func:`dataset.mesh.load_mesh`, which checks the scale and returns a :class:`dataset.mesh.MeshModel`.
    """
    path = Path(path)
    if not path.exists():
        raise MeshRejected(f"file not found: {path}")
    if path.stat().st_size == 0:
        raise MeshRejected(f"empty file: {path}")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshRejected(f"unreadable mesh {path.name}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshRejected(f"{path.name} holds no triangle mesh (got {type(loaded).__name__})")
    if len(loaded.faces) == 0:
        raise MeshRejected(f"{path.name} holds no faces (not a triangle mesh)")
    return loaded


def geometry_only(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy with vertices merged by position only (ignoring UV seams), to judge topology."""
    g = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False)
    g.merge_vertices(merge_tex=True, merge_norm=True)
    return g


def _validate(mesh: trimesh.Trimesh, opts: NormalizeOptions) -> None:
    v = np.asarray(mesh.vertices)
    if len(mesh.faces) == 0 or len(v) == 0:
        raise MeshRejected("mesh has no faces")
    if len(mesh.faces) > opts.max_faces:
        raise MeshRejected(f"mesh has {len(mesh.faces)} faces, more than max_faces={opts.max_faces}")
    if not np.all(np.isfinite(v)):
        raise MeshRejected("mesh has NaN or infinite vertex coordinates")
    if np.abs(v).max() > opts.max_abs_coordinate:
        raise MeshRejected(f"coordinates up to {np.abs(v).max():.3g}, above max_abs_coordinate={opts.max_abs_coordinate:g}")
    if not mesh.area > 0:
        raise MeshRejected("mesh has zero surface area")


def _clean(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge duplicate vertices (UV seams kept), drop degenerate/duplicate faces and unused vertices."""
    mesh = mesh.copy()
    mesh.merge_vertices(merge_tex=False, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-12))
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshRejected("mesh has only degenerate faces")
    return mesh


def _union_overlapping_parts(mesh: trimesh.Trimesh, notes: list[str]) -> trimesh.Trimesh:
    """Union watertight parts when there are several (models built from overlapping hulls or primitives).

    The boolean loses UVs, so textured meshes are left alone.
    """
    has_uv = getattr(mesh.visual, "uv", None) is not None
    if has_uv:
        return mesh
    parts = geometry_only(mesh).split(only_watertight=False)
    if len(parts) < 2 or not all(p.is_watertight and p.is_volume for p in parts):
        return mesh
    try:
        merged = trimesh.boolean.union(parts, engine="manifold")
    except Exception as exc:
        notes.append(f"union of {len(parts)} parts failed ({exc}); kept the largest")
        return mesh
    notes.append(f"united {len(parts)} overlapping parts")
    return merged


def _component_areas(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Per-face labels of edge-connected components and the area of each component."""
    g = geometry_only(mesh)
    labels = trimesh.graph.connected_component_labels(g.face_adjacency, node_count=len(g.faces))
    return labels, np.bincount(labels, weights=g.area_faces, minlength=int(labels.max()) + 1)


def _alpha_wrap(mesh: trimesh.Trimesh, alpha_fraction: float, notes: list[str]) -> trimesh.Trimesh:
    """Wrap all parts in one watertight surface (CGAL alpha wrap through pymeshlab)."""
    import pymeshlab

    g = geometry_only(mesh)
    d = mesh_diameter(g.vertices)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=g.vertices, face_matrix=np.asarray(g.faces, dtype=np.int32)))
    ms.generate_alpha_wrap(alpha=pymeshlab.PureValue(alpha_fraction * d), offset=pymeshlab.PureValue(alpha_fraction * d / 8))
    m = ms.current_mesh()
    notes.append(f"fused parts with alpha wrap (alpha={alpha_fraction:g} x diameter; UVs dropped)")
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)


def _largest_component(mesh: trimesh.Trimesh, notes: list[str]) -> trimesh.Trimesh:
    """Keep the edge-connected component with the largest area (the paper's rule)."""
    labels, areas = _component_areas(mesh)
    n = len(areas)
    if n <= 1:
        return mesh
    keep = labels == int(np.argmax(areas))
    notes.append(f"kept largest of {n} components ({areas.max() / areas.sum():.1%} of the area)")
    out = mesh.copy()
    out.update_faces(keep)
    out.remove_unreferenced_vertices()
    return out


def decimate(mesh: trimesh.Trimesh, face_budget: int, keep_uv: bool = True) -> trimesh.Trimesh:
    """Quadric edge-collapse to at most ``face_budget`` faces with pymeshlab (UVs kept when present and asked)."""
    if len(mesh.faces) <= face_budget:
        return mesh.copy()
    import pymeshlab

    uv = getattr(mesh.visual, "uv", None) if keep_uv else None
    ms = pymeshlab.MeshSet()
    if uv is not None:
        wedge = np.asarray(uv, dtype=np.float64)[mesh.faces].reshape(-1, 2)
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh.vertices, dtype=np.float64),
                                   face_matrix=np.asarray(mesh.faces, dtype=np.int32),
                                   w_tex_coords_matrix=wedge))
        try:
            ms.meshing_decimation_quadric_edge_collapse_with_texture(targetfacenum=face_budget, preserveboundary=True)
        except pymeshlab.PyMeshLabException:  # inconsistent UVs: decimate the geometry alone
            return decimate(mesh, face_budget, keep_uv=False)
    else:
        g = geometry_only(mesh)
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=g.vertices, face_matrix=np.asarray(g.faces, dtype=np.int32)))
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=face_budget, preservenormal=True,
                                                    preservetopology=True, optimalplacement=True)
    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    if uv is not None and m.has_wedge_tex_coord():
        wedge = m.wedge_tex_coord_matrix().reshape(-1, 3, 2)
        # one vertex per face corner, then merge corners that agree in position and UV
        corner_v = verts[faces].reshape(-1, 3)
        out = trimesh.Trimesh(corner_v, np.arange(len(corner_v)).reshape(-1, 3), process=False,
                              visual=trimesh.visual.TextureVisuals(uv=wedge.reshape(-1, 2), material=mesh.visual.material))
        out.merge_vertices(merge_tex=False, merge_norm=True)
        return out
    return trimesh.Trimesh(verts, faces, process=False)


def normalize_mesh(mesh: trimesh.Trimesh, opts: NormalizeOptions | None = None) -> NormalizedMesh:
    """Clean, keep the largest part, centre at the bounding-box centre and scale to unit diameter
    (``opts.keep_model``: clean and scale only).

    Raises MeshRejected for unusable input (empty, NaN, zero area, absurdly large).
    """
    opts = opts or NormalizeOptions()
    _validate(mesh, opts)
    notes: list[str] = []
    mesh = _clean(mesh)
    if not opts.keep_model:
        if opts.merge_overlapping_parts:
            mesh = _union_overlapping_parts(mesh, notes)
        if opts.fuse_parts:
            _, areas = _component_areas(mesh)
            if len(areas) > 1 and areas.max() / areas.sum() < opts.fuse_min_area_fraction:
                mesh = _alpha_wrap(mesh, opts.fuse_alpha, notes)
        mesh = _largest_component(mesh, notes)
    if not mesh.area > 0:
        raise MeshRejected("largest component has zero area")
    center = np.zeros(3) if opts.keep_model else mesh.bounds.mean(axis=0)
    diameter = mesh_diameter(mesh.vertices - center)
    if not diameter > 0 or not np.isfinite(diameter):
        raise MeshRejected("mesh has zero extent")
    scale = 1.0 / diameter
    mesh.apply_translation(-center)
    mesh.apply_scale(scale)
    g = geometry_only(mesh)
    watertight = bool(g.is_watertight)
    convex = False
    if watertight and g.is_volume:
        hull_volume = g.convex_hull.volume
        convex = bool(hull_volume > 0 and g.volume / hull_volume >= opts.convex_threshold)
    collision = decimate(mesh, opts.face_budget)
    return NormalizedMesh(visual=mesh, collision=collision, scale_to_unit=scale, diameter=mesh_diameter(mesh.vertices),
                          extents=[float(x) for x in mesh.extents], watertight=watertight, convex=convex, notes=notes)
