"""From the field to a coloured mesh in the reference frame (metres), and how far it is from another mesh.

* :func:`extract_mesh`: the SDF on a grid of ``voxel`` metres over the normalised cube, forced positive wherever
  the views see empty space (so nothing lies outside the carved hull), marching cubes at the zero level
  (scikit-image ``measure.marching_cubes``), outward-facing triangles, the largest connected piece kept.
* :func:`color_vertices`: each vertex coloured from the reference images that see it: projected into every view,
  kept where the mesh itself does not hide it (its own depth rendered by ``geometry.render.MeshRenderer``) and
  the view's mask covers it, averaged with weights cos^2 of the angle between normal and line of sight; vertices
  no view sees take the field's appearance network's colour.
* :func:`surface_distances` / :func:`chamfer`: symmetric Chamfer distance between two meshes by surface sampling.
"""
from __future__ import annotations

import numpy as np
import torch

from dataset.ply import vertex_normals
from geometry.render import MeshRenderer
from geometry.se3 import invert_T, transform_points
from posenet.modelfree.field import ObjectField
from posenet.modelfree.normalize import EMPTY, Normaliser, carve, device_views
from posenet.modelfree.references import References

__all__ = ["MAX_GRID", "chamfer", "color_vertices", "extract_mesh", "surface_distances"]

MAX_GRID = 384
"""Most grid points per axis of the marching-cubes grid; a finer voxel than the cube allows is coarsened to it."""


def extract_mesh(field: ObjectField, norm: Normaliser, refs: References | None, voxel: float,
                 truncation: float = 0.01, chunk: int = 1 << 17) -> tuple[np.ndarray, np.ndarray, float]:
    """``(vertices (V, 3) metres in the reference frame, faces (F, 3) int64, voxel used (metres))``.

    ``voxel``: marching-cubes cell size in metres (coarsened when the cube would need more than :data:`MAX_GRID`
    points per axis). ``refs``: carve with these views (None: no carving). Raises ValueError when the field has
    no zero crossing.
    """
    from skimage import measure

    dev = next(field.parameters()).device
    n = int(np.ceil(2.0 * norm.scale / voxel)) + 1
    n = min(max(n, 8), MAX_GRID)
    step = 2.0 / (n - 1)
    axis = torch.linspace(-1.0, 1.0, n, device=dev)
    sdf = field.sdf_grid((axis, axis, axis))
    if refs is not None:
        views = device_views(refs, dev)
        pts = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
        empty = torch.cat([carve(views, pts[i:i + chunk], norm, truncation) == EMPTY
                           for i in range(0, len(pts), chunk)]).reshape(sdf.shape)
        sdf = torch.where(empty, sdf.clamp(min=step), sdf)
    vol = np.pad(sdf.cpu().numpy().astype(np.float32), 1, constant_values=1.0)  # closed at the cube's faces
    if not (vol.min() < 0 < vol.max()):
        raise ValueError("the field has no surface (its SDF does not change sign in the cube)")
    verts, faces, _, _ = measure.marching_cubes(vol, level=0.0, spacing=(step, step, step))
    verts = verts - step - 1.0  # the pad cell, then the cube's corner at -1
    faces = _largest_piece(verts, faces.astype(np.int64))
    used = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    verts, faces = verts[used], remap[faces]
    if _signed_volume(verts, faces) < 0:  # outward normals (the SDF is positive outside)
        faces = faces[:, ::-1].copy()
    return norm.to_ref(verts), faces, step * norm.scale


def _largest_piece(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces of the connected component (by shared vertices) with the most faces."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nv = len(verts)
    a = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    b = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    _, label = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(nv, nv)), directed=False)
    face_label = label[faces[:, 0]]
    return faces[face_label == np.bincount(face_label).argmax()]


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def color_vertices(vertices: np.ndarray, faces: np.ndarray, refs: References, field: ObjectField | None = None,
                   norm: Normaliser | None = None, tolerance: float | None = None, device: str = "cpu"
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(colours (V, 3) uint8, seen (V,) bool)`` of a mesh in the reference frame (module docstring).

    ``tolerance``: how far (metres) a vertex may lie behind the mesh's own rendered depth and still count as
    seen; None: 1 % of the mesh's bounding-box diagonal, at least 1 mm. Unseen vertices take the colour of
    ``field`` (with ``norm``) when given, else the mean colour of the seen ones.
    """
    from scipy.ndimage import binary_erosion

    v = np.asarray(vertices, dtype=np.float64)
    normals = vertex_normals(v, faces)
    if tolerance is None:
        tolerance = max(0.001, 0.01 * float(np.linalg.norm(v.max(0) - v.min(0))))
    h, w = refs.shape
    renderer = MeshRenderer(device)
    renderer.add_mesh("recon", v, faces)
    acc = np.zeros((len(v), 3))
    wsum = np.zeros(len(v))
    for n in range(len(refs)):
        depth = renderer.render(["recon"], refs.T_cam_ref[n][None], refs.K[n], w, h, outputs=("depth",))["depth"][0]
        p = transform_points(refs.T_cam_ref[n], v)
        z = p[:, 2]
        front = z > 1e-6
        uv = (refs.K[n] @ p.T).T
        uv = uv[:, :2] / np.where(front, z, 1.0)[:, None]
        ui, vi = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
        inside = front & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        ui, vi = np.where(inside, ui, 0), np.where(inside, vi, 0)
        d = depth[vi, ui]
        mask = binary_erosion(refs.mask[n], iterations=1)
        visible = inside & mask[vi, ui] & (d > 0) & (z <= d + tolerance)
        centre = invert_T(refs.T_cam_ref[n])[:3, 3]
        to_cam = centre - v
        cos = np.einsum("ij,ij->i", normals, to_cam) / np.linalg.norm(to_cam, axis=1).clip(1e-9)
        weight = np.where(visible, np.clip(cos, 0.0, 1.0) ** 2, 0.0)
        acc += weight[:, None] * _bilinear(refs.rgb[n], uv)
        wsum += weight
    seen = wsum > 1e-6
    colours = np.zeros((len(v), 3))
    colours[seen] = acc[seen] / wsum[seen, None]
    if (~seen).any():
        if field is not None and norm is not None:
            colours[~seen] = 255.0 * field_colors(field, norm, v[~seen], normals[~seen])
        elif seen.any():
            colours[~seen] = colours[seen].mean(0)
    return np.clip(np.rint(colours), 0, 255).astype(np.uint8), seen


@torch.no_grad()
def field_colors(field: ObjectField, norm: Normaliser, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(P, 3) colours in [0, 1] the appearance network gives points (metres, reference frame) seen head-on along
    their ``normals`` (P, 3)."""
    dev = next(field.parameters()).device
    x = torch.as_tensor(norm.to_norm(points), dtype=torch.float32, device=dev)
    n = torch.as_tensor(normals, dtype=torch.float32, device=dev)
    _, feat = field.geometry_features(x)
    return field.color(feat, n, -n).cpu().numpy().astype(np.float64)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(P, 3) float values of ``img`` (H, W, 3) at pixel coordinates ``uv`` (P, 2) (centres at integers, clamped)."""
    h, w = img.shape[:2]
    x = np.clip(uv[:, 0], 0, w - 1)
    y = np.clip(uv[:, 1], 0, h - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    im = img.astype(np.float64)
    top = im[y0, x0] * (1 - fx) + im[y0, x1] * fx
    bottom = im[y1, x0] * (1 - fx) + im[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def surface_distances(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray, n: int = 20000,
                      seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Distances (metres) from ``n`` points sampled uniformly on mesh A's surface to mesh B's surface, and from
    ``n`` on B to A (both (n,))."""
    import trimesh

    a = trimesh.Trimesh(va, fa, process=False)
    b = trimesh.Trimesh(vb, fb, process=False)
    pa = trimesh.sample.sample_surface(a, n, seed=seed)[0]
    pb = trimesh.sample.sample_surface(b, n, seed=seed + 1)[0]
    return _to_surface(b, pa), _to_surface(a, pb)


def _to_surface(mesh, pts: np.ndarray) -> np.ndarray:
    from trimesh.proximity import closest_point

    _, d, _ = closest_point(mesh, pts)
    return np.asarray(d)


def chamfer(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray, n: int = 20000) -> float:
    """Symmetric Chamfer distance (metres): the mean of the two directions' mean surface distances
    (:func:`surface_distances`)."""
    ab, ba = surface_distances(va, fa, vb, fb, n)
    return 0.5 * (float(ab.mean()) + float(ba.mean()))
