"""The mesh toolkit every builder shares: revolved profiles, swept rings and tubes as seam-split,
UV-mapped triangle grids (``_grid_mesh``), the 2D outlines they are made of, and what a builder returns
(``_Shape``). Units: metres and radians."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.visual import TextureVisuals

_N_REVOLVE = 64      # segments around a revolved object without booleans
_N_BOOLEAN = 48      # segments for parts that go through a boolean (xatlas time grows with faces)
_POLE_TOL = 1e-12    # m; a ring smaller than this is a pole (one point)


@dataclass(frozen=True)
class _Shape:
    """What a category builder returns: the uncentred textured mesh and its symmetry description."""

    mesh: trimesh.Trimesh
    params: dict
    continuous_z: bool
    discrete: tuple[np.ndarray, ...]   # 3x3 rotations, identity excluded


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    """One uniform draw in [lo, hi) as a plain float."""
    return float(rng.uniform(lo, hi))


def _grid_mesh(rings: np.ndarray, u_cols: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangulate stacked closed rings into a closed surface with seam-split UVs.

    rings: (m, n, 3) points in metres; ring i is closed (point n-1 connects to point 0). The first
        and/or last ring may be a pole (all n points equal), which closes that end with a fan; a
        closed stack (torus) repeats ring 0 as its last ring. Interior rings must not be poles.
    u_cols: (n + 1,) u coordinate of each column with u_cols[0] = 0 and u_cols[n] = 1; uniform when None.
    Returns vertices (V, 3), faces (F, 3) with outward winding (flipped when the enclosed volume came
    out negative), uv (V, 2) with v = normalized mean distance travelled from ring to ring.
    """
    m, n, _ = rings.shape
    is_pole = np.array([np.ptp(rings[i], axis=0).max() < _POLE_TOL for i in range(m)])
    if is_pole[1:-1].any():
        raise ValueError("procedural: only the first and last ring may collapse to a pole")
    u = np.linspace(0.0, 1.0, n + 1) if u_cols is None else np.asarray(u_cols, float)
    step = np.linalg.norm(np.diff(rings, axis=0), axis=2).mean(axis=1)
    if (step <= 0).any():
        raise ValueError("procedural: two consecutive rings coincide")
    v = np.concatenate([[0.0], np.cumsum(step)])
    v /= v[-1]

    verts, uvs, rows = [], [], []
    count = 0
    for i in range(m):
        if is_pole[i]:
            verts.append(np.repeat(rings[i, :1], n, axis=0))
            uvs.append(np.column_stack([0.5 * (u[:-1] + u[1:]), np.full(n, v[i])]))
            rows.append(count + np.arange(n))
            count += n
        else:
            cols = np.arange(n + 1) % n
            verts.append(rings[i, cols])   # seam column n is an exact copy of column 0
            uvs.append(np.column_stack([u, np.full(n + 1, v[i])]))
            rows.append(count + np.arange(n + 1))
            count += n + 1
    faces = []
    j = np.arange(n)
    for i in range(m - 1):
        a, b = rows[i], rows[i + 1]
        if is_pole[i]:
            faces.append(np.column_stack([a[j], b[j + 1], b[j]]))
        elif is_pole[i + 1]:
            faces.append(np.column_stack([a[j], a[j + 1], b[j]]))
        else:
            faces.append(np.column_stack([a[j], a[j + 1], b[j + 1]]))
            faces.append(np.column_stack([a[j], b[j + 1], b[j]]))
    vertices = np.concatenate(verts)
    faces = np.concatenate(faces)
    if _signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1]
    return vertices, faces, np.clip(np.concatenate(uvs), 0.0, 1.0)


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh (m^3); negative for inward winding."""
    t = vertices[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def _revolve_rings(profile: np.ndarray, n_seg: int, phase: float = 0.0) -> np.ndarray:
    """Rings (m, n_seg, 3) of a (m, 2) profile of (r, z) points swept about +z; r = 0 gives a pole.

    phase: angular offset in segments; parts that meet in a boolean use different phases so their
    vertices and edges do not line up exactly (which leaves degenerate slivers). Any phase keeps
    the 180-deg symmetry about z for even n_seg.
    """
    profile = np.asarray(profile, float)
    if (profile[:, 0] < 0).any():
        raise ValueError("procedural: a revolve profile has negative radius")
    theta = 2.0 * np.pi * (np.arange(n_seg) + phase) / n_seg
    r = profile[:, :1]
    return np.stack([r * np.cos(theta), r * np.sin(theta),
                     np.broadcast_to(profile[:, 1:], (len(profile), n_seg))], axis=2)


def _revolve(profile: np.ndarray, n_seg: int = _N_REVOLVE) -> trimesh.Trimesh:
    """Textured mesh of a profile revolved about +z: u = angle / 2pi, v = normalized arc length."""
    return _textured(*_grid_mesh(_revolve_rings(profile, n_seg)))


def _boolean_revolve(profile: np.ndarray, phase: float = 0.5, max_step: float = 0.01
                     ) -> trimesh.Trimesh:
    """Geometry-only revolve for booleans: long profile segments split to <= max_step (m), so
    two distant attachments never share one long planar facet, and rings offset by ``phase``."""
    profile = np.asarray(profile, float)
    pieces = []
    for p, q in zip(profile[:-1], profile[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(q - p) / max_step)))
        pieces.append(p + (q - p) * np.linspace(0.0, 1.0, k + 1)[:-1, None])
    dense = np.vstack(pieces + [profile[-1:]])
    return _solid(*_grid_mesh(_revolve_rings(dense, _N_BOOLEAN, phase))[:2])


def _textured(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> trimesh.Trimesh:
    """A Trimesh that keeps the seam-split vertices and carries ``uv`` as TextureVisuals."""
    return trimesh.Trimesh(vertices, faces, visual=TextureVisuals(uv=uv), process=False)


def _solid(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """Geometry only, vertices merged by position: a closed manifold input for booleans."""
    return trimesh.Trimesh(vertices, faces, process=True)


def _arc(center: tuple[float, float], radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """(n + 1, 2) points of a circular arc from angle a0 to a1 (radians) in a 2D plane."""
    a = np.linspace(a0, a1, n + 1)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def _polyline(*pieces) -> np.ndarray:
    """Concatenate point pieces, dropping points that repeat the previous one."""
    pts = np.concatenate([np.atleast_2d(np.asarray(p, float)) for p in pieces])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
    return pts[keep]


def _offset_curve(curve: np.ndarray, distance: float) -> np.ndarray:
    """Offset a 2D (r, z) polyline by ``distance`` along its left normal (-dz, dr)."""
    t = np.gradient(curve, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return curve + distance * np.column_stack([-t[:, 1], t[:, 0]])


def _check_simple_wall(inner: np.ndarray) -> None:
    """Inner wall of a hollow revolve: positive radius and strictly monotonic height (no fold)."""
    if (inner[:, 0] <= 0).any() or not (np.all(np.diff(inner[:, 1]) > 0)
                                         or np.all(np.diff(inner[:, 1]) < 0)):
        raise RuntimeError("procedural: inner wall offset folded; shape parameters out of range")


def _rounded_rect(hx: float, hy: float, rc: float, n_side: int = 4, n_arc: int = 4) -> np.ndarray:
    """(4 * (n_side + n_arc), 2) counter-clockwise rounded rectangle centred at the origin.

    Half-extents hx, hy and corner radius rc in metres (0 < rc < min(hx, hy)). Every side and corner
    has the same point count, so rings of different sizes line up and the point set has the
    rectangle's symmetries (and the square's when hx == hy).
    """
    if not 0 < rc < min(hx, hy):
        raise ValueError(f"procedural: corner radius {rc} must lie in (0, {min(hx, hy)})")
    cx, cy = hx - rc, hy - rc
    corners = [(cx, cy), (-cx, cy), (-cx, -cy), (cx, -cy)]
    side_start = [(hx, -cy), (cx, hy), (-hx, cy), (-cx, -hy)]
    side_end = [(hx, cy), (-cx, hy), (-hx, -cy), (cx, -hy)]
    pts = []
    for k in range(4):
        s = np.linspace(0.0, 1.0, n_side + 1)[:-1, None]
        pts.append((1 - s) * np.array(side_start[k]) + s * np.array(side_end[k]))
        pts.append(_arc(corners[k], rc, k * np.pi / 2, (k + 1) * np.pi / 2, n_arc)[:-1])
    return np.concatenate(pts)


def _perimeter_u(ring: np.ndarray) -> np.ndarray:
    """(n + 1,) arc-length fraction around a closed 2D/3D ring, 0 at point 0 and 1 back at it."""
    seg = np.linalg.norm(np.diff(np.vstack([ring, ring[:1]]), axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    return u / u[-1]


def _sweep(rows: list[tuple[np.ndarray, float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack 2D rings (each (n, 2), same n) at heights z into a closed mesh (see ``_grid_mesh``).

    u follows the arc length of the largest ring.
    """
    rings = np.stack([np.column_stack([xy, np.full(len(xy), z)]) for xy, z in rows])
    widest = max(rows, key=lambda r: np.ptp(r[0], axis=0).sum())[0]
    return _grid_mesh(rings, _perimeter_u(widest))


def _rounded_box_rows(hx: float, hy: float, h: float, rc: float, bevel: float,
                      z0: float = 0.0, n_bevel: int = 3) -> list[tuple[np.ndarray, float]]:
    """Rings of a box with rounded vertical edges (radius rc) and bevelled top/bottom edges.

    Half-extents hx, hy, height h, from z0 to z0 + h; bevel < rc. Symmetric top to bottom.
    """
    def ring(o: float) -> np.ndarray:
        return _rounded_rect(hx + o, hy + o, rc + o)

    a = np.linspace(0.0, np.pi / 2, n_bevel + 1)
    up = [(ring(-bevel + bevel * np.sin(t)), z0 + bevel - bevel * np.cos(t)) for t in a]
    down = [(ring(-bevel + bevel * np.sin(t)), z0 + h - bevel + bevel * np.cos(t)) for t in a[::-1]]
    base = ring(-bevel)
    return ([(0.0 * base, z0), (0.5 * base, z0)] + up + down
            + [(0.5 * base, z0 + h), (0.0 * base, z0 + h)])


def _planar_tube(path_xz: np.ndarray, ra: float, rb: float, n: int = 24) -> trimesh.Trimesh:
    """Closed tube along a polyline in the y = 0 plane, elliptical section, flat ends.

    path_xz: (k, 2) points (x, z) in metres; ra: half-size of the section in the path's plane,
    rb: half-size along y. The path's curvature radius must exceed ra. Section vertices sit half a
    step off the path's plane (no vertex line in y = 0, where other parts have theirs); the section
    keeps its mirror symmetries.
    """
    p = np.column_stack([path_xz[:, 0], np.zeros(len(path_xz)), path_xz[:, 1]])
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    normal = np.column_stack([-t[:, 2], np.zeros(len(t)), t[:, 0]])
    binormal = np.array([0.0, 1.0, 0.0])
    psi = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    rings = (p[:, None, :] + ra * np.cos(psi)[None, :, None] * normal[:, None, :]
             + rb * np.sin(psi)[None, :, None] * binormal[None, None, :])
    rings = np.concatenate([np.repeat(p[:1, None], n, axis=1), rings,
                            np.repeat(p[-1:, None], n, axis=1)])
    return _solid(*_grid_mesh(rings)[:2])


_AXIS_FROM_Z = {   # proper rotations taking +z to the named axis
    "x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "z": np.eye(3),
}


def _cylinder(axis: str, centre, length: float, r1: float, r2: float | None = None,
              n: int = 32) -> trimesh.Trimesh:
    """Closed (elliptic) cylinder, geometry only, along a coordinate axis through ``centre`` (m).

    r1, r2: semi-axes of the section before rotation (along x and y of a z-cylinder; r2 = r1 when
    None). Vertices sit half a step off the section's axes, so no vertex line lies in a coordinate
    plane through the axis (where other parts keep theirs) while the section stays mirror-symmetric.
    """
    r2 = r1 if r2 is None else r2
    profile = np.array([[0.0, -length / 2], [1.0, -length / 2], [1.0, length / 2], [0.0, length / 2]])
    v, f, _ = _grid_mesh(_revolve_rings(profile, n, phase=0.5))
    v = (v * [r1, r2, 1.0]) @ _AXIS_FROM_Z[axis].T + np.asarray(centre, float)
    return _solid(v, f)
