"""A small orthographic z-buffer rasteriser in numpy, for previews (contact sheets), not for training data.

The camera looks at the object's bounding-box centre from direction ``view_dir`` (object frame, pointing from the
object to the camera) with ``up`` roughly up in the image; the object's bounding sphere fills ``fill`` of the
image. Pixel (col, row) has its centre at (col + 0.5, row + 0.5) in the continuous image coordinates used here.
Shading: two-sided Lambert with a key and a fill light plus a Blinn-Phong highlight set by roughness/metallic.
"""
from __future__ import annotations

import numpy as np


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _camera(view_dir, up) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    back = _unit(view_dir)                 # towards the camera
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-8:
        right = np.cross([0.0, 1.0, 0.0], back)
    right = _unit(right)
    return right, np.cross(back, right), back


def rasterize(points: np.ndarray, depth: np.ndarray, faces: np.ndarray, size: int,
              max_pairs: int = 4_000_000) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer of triangles given in pixel coordinates.

    points (N, 2) continuous pixel coordinates (x right, y down), depth (N,) larger = closer to the camera,
    faces (F, 3). Returns face_id (size, size) int64 (-1 = background) and barycentrics (size, size, 3).
    """
    tri = points[faces]                                  # (F, 3, 2)
    lo = np.floor(tri.min(axis=1) - 0.5).astype(np.int64) + 1
    hi = np.floor(tri.max(axis=1) - 0.5).astype(np.int64)
    lo = np.clip(lo, 0, size - 1)
    hi = np.clip(hi, 0, size - 1)
    wh = hi - lo + 1
    valid = np.all(wh > 0, axis=1) & np.all(tri.max(axis=1) >= 0.5, axis=1) & \
        np.all(tri.min(axis=1) <= size - 0.5, axis=1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    valid &= np.abs(area) > 1e-12
    idx_all = np.nonzero(valid)[0]
    best = np.full(size * size, -np.inf)
    face_id = np.full(size * size, -1, dtype=np.int64)
    bary = np.zeros((size * size, 3))
    counts_all = wh[idx_all, 0] * wh[idx_all, 1]
    start = 0
    while start < len(idx_all):
        csum = np.cumsum(counts_all[start:])
        stop = start + max(1, int(np.searchsorted(csum, max_pairs, side="right")))
        idx, counts = idx_all[start:stop], counts_all[start:stop]
        start = stop
        t = np.repeat(np.arange(len(idx)), counts)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        local = np.arange(counts.sum()) - np.repeat(offsets, counts)
        f = idx[t]
        w = wh[f, 0]
        px = lo[f, 0] + local % w
        py = lo[f, 1] + local // w
        x, y = px + 0.5, py + 0.5
        ax, ay, bx, by, cx, cy = a[f, 0], a[f, 1], b[f, 0], b[f, 1], c[f, 0], c[f, 1]
        # barycentric weight of a vertex = signed area of the opposite edge and the pixel / triangle area
        wa = ((cx - bx) * (y - by) - (cy - by) * (x - bx)) / area[f]
        wb = ((ax - cx) * (y - cy) - (ay - cy) * (x - cx)) / area[f]
        wc = 1.0 - wa - wb
        inside = (wa >= -1e-9) & (wb >= -1e-9) & (wc >= -1e-9)
        if not inside.any():
            continue
        f, px, py, wa, wb, wc = f[inside], px[inside], py[inside], wa[inside], wb[inside], wc[inside]
        z = wa * depth[faces[f, 0]] + wb * depth[faces[f, 1]] + wc * depth[faces[f, 2]]
        pid = py * size + px
        order = np.lexsort((-z, pid))
        first = np.unique(pid[order], return_index=True)[1]
        sel = order[first]
        pid, z = pid[sel], z[sel]
        closer = z > best[pid]
        pid, sel = pid[closer], sel[closer]
        best[pid] = z[closer]
        face_id[pid] = f[sel]
        bary[pid] = np.stack([wa[sel], wb[sel], wc[sel]], axis=1)
    return face_id.reshape(size, size), bary.reshape(size, size, 3)


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Colours (M, 3) float in [0, 1] of an (H, W, 3) uint8 texture at uv (M, 2), wrapping (textures tile)."""
    h, w = image.shape[:2]
    img = image.astype(np.float64) / 255.0
    x = (uv[:, 0] % 1.0) * w - 0.5
    y = (1.0 - uv[:, 1] % 1.0) * h - 0.5          # v up -> row down
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, x1, y0, y1 = x0 % w, (x0 + 1) % w, y0 % h, (y0 + 1) % h
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def render_mesh(vertices: np.ndarray, faces: np.ndarray, *, uv: np.ndarray | None = None,
                texture: np.ndarray | None = None, normals: np.ndarray | None = None,
                colour=(0.72, 0.72, 0.72), roughness: float = 0.5, metallic: float = 0.0, size: int = 256,
                view_dir=(1.0, -1.3, 0.9), up=(0.0, 0.0, 1.0), fill: float = 0.92,
                background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """RGB (size, size, 3) uint8 preview of a mesh; textured when ``uv`` (N, 2) and ``texture`` are given."""
    v = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    p = v - centre
    radius = max(float(np.linalg.norm(p, axis=1).max()), 1e-12)
    right, cam_up, back = _camera(view_dir, up)
    scale = 0.5 * size * fill / radius
    pts = np.stack([size / 2 + scale * (p @ right), size / 2 - scale * (p @ cam_up)], axis=1)
    face_id, bary = rasterize(pts, p @ back, faces, size)
    out = np.empty((size, size, 3))
    out[:] = background
    hit = face_id >= 0
    if not hit.any():
        return (out * 255).astype(np.uint8)
    f = face_id[hit]
    w = bary[hit]
    if normals is None or len(normals) != len(v):
        fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        n = fn[f]
    else:
        n = np.einsum("mk,mkj->mj", w, np.asarray(normals, dtype=np.float64)[faces[f]])
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n = np.where((n @ back)[:, None] < 0, -n, n)          # two-sided
    if uv is not None and texture is not None:
        uvs = np.einsum("mk,mkj->mj", w, np.asarray(uv, dtype=np.float64)[faces[f]])
        albedo = sample_bilinear(np.asarray(texture), uvs)
    else:
        albedo = np.broadcast_to(np.asarray(colour, dtype=np.float64), (len(f), 3))
    key = _unit(0.6 * back + 0.5 * cam_up + 0.4 * right)
    fill_l = _unit(back - 0.8 * right)
    diffuse = 0.28 + 0.62 * np.clip(n @ key, 0, None) + 0.2 * np.clip(n @ fill_l, 0, None)
    half = _unit(key + back)
    gloss = (1.0 - roughness) ** 2
    spec = gloss * np.clip(n @ half, 0, None) ** (4 + 120 * gloss)
    spec_colour = metallic * albedo + (1 - metallic) * 0.35
    col = albedo * diffuse[:, None] * (1 - 0.35 * metallic) + spec[:, None] * spec_colour
    out[hit] = np.clip(col, 0, 1)
    return (out * 255 + 0.5).astype(np.uint8)
