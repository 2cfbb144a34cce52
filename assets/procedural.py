"""Procedural generator of everyday objects: seeded, watertight, UV-mapped meshes in metres.

``generate(category, seed)`` draws a few continuous shape parameters from
``np.random.default_rng(seed)`` and builds one closed mesh of plausible real-world size
(largest extent 3-40 cm). Three techniques are used:

* revolved profiles (can, bottle, bowl, cup, plate, vase, wine glass, ball, donut, and the bodies of
  mug, jar, bucket, spray can): a polyline in the (r, z) half-plane swept about +z; the mesh keeps a
  seam-split UV column, u = angle / 2pi and v = normalized arc length along the profile;
* swept rings (box, tray, toothpaste tube, the boards of a book, block bodies): a stack of closed
  2D outlines (rounded rectangles, ellipses) with the same vertex count, u = arc-length fraction
  around the outline, v = normalized arc length along the stack;
* boolean unions for parts that meet (mug handle, jar lid, toy-block studs, bucket bail and lugs,
  spray-can actuator and nozzle, book covers + spine + pages) with manifold3d, the engine behind
  ``trimesh.boolean.union(..., engine="manifold")``, called directly in float64 (trimesh's wrapper
  rounds to float32) and simplified to 1 um so no sliver triangles survive; their UVs come from
  xatlas (``Trimesh.unwrap``).

Hollow containers (cup, bowl, mug, bucket, vase, wine glass, tray) are one closed surface: outer
wall, rim, inner wall, with a real wall thickness (``params["wall"]``); a plate is a closed slab.
Closed containers (jar, bottle, can, spray can) are solid, so every object is a single connected,
watertight component.

Frame: the origin is the axis-aligned bounding-box centre; revolved objects have their axis on +z
(through the origin). Symmetries follow the BOP convention (proper rotations only, 4x4 row-major,
translations in metres; all symmetry axes here pass through the origin, so translations are 0):

* continuous about z for revolved objects whose handle/nozzle does not break it. A ball is
  invariant under every rotation, which BOP cannot express: it is listed as continuous about z
  plus the 180-deg flip about x (the most a BOP entry can say; a consumer that knows the category
  may treat it as fully symmetric). The donut is listed the same way, since its cross-section is
  symmetric in z;
* discrete: the proper rotations of the bounding box that map the mesh onto itself, without the
  identity (box: 180 deg about x, y, z; square-based block: 90/180/270 deg about z, and the flips
  when top and bottom match; bucket and toothpaste tube: 180 deg about z; book: 180 deg about the
  axis across the spine);
* none for the mug and the spray can (handle / nozzle).

Shapes are sized so that unequal extents differ by at least ~8 %, so a near-symmetry never passes
for a symmetry that is not listed.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import manifold3d
import numpy as np
import trimesh
from trimesh.visual import TextureVisuals

CATEGORIES: tuple[str, ...] = (
    "can", "box", "bottle", "bowl", "mug", "cup", "plate", "jar", "ball", "tube",
    "block", "vase", "wine_glass", "bucket", "tray", "donut", "book", "spray_can",
)

_N_REVOLVE = 64      # segments around a revolved object without booleans
_N_BOOLEAN = 48      # segments for parts that go through a boolean (xatlas time grows with faces)
_POLE_TOL = 1e-12    # m; a ring smaller than this is a pole (one point)
_SLIVER_TOL = 1e-6   # m; boolean results are simplified so no surface moves more than this


@dataclass(frozen=True)
class ProceduralObject:
    """One generated object.

    mesh: vertices in metres, origin at the bounding-box centre, outward winding; per-vertex UVs in
        ``mesh.visual.uv`` (N, 2) in [0, 1]; vertices are split along UV seams, so merge by
        position to get the watertight geometry.
    category, seed: what ``generate`` was called with.
    params: the sampled shape parameters (floats in metres/radians, ints), JSON-serialisable.
    symmetries: BOP convention, object frame, metres: ``{"symmetries_continuous": [{"axis", "offset"}],
        "symmetries_discrete": [[16 floats, row-major 4x4], ...]}`` (identity not listed).
    name: ``f"{category}_{seed:04d}"``.
    """

    mesh: trimesh.Trimesh
    category: str
    seed: int
    params: dict
    symmetries: dict
    name: str


@dataclass(frozen=True)
class _Shape:
    """What a category builder returns: the uncentred textured mesh and its symmetry description."""

    mesh: trimesh.Trimesh
    params: dict
    continuous_z: bool
    discrete: tuple[np.ndarray, ...]   # 3x3 rotations, identity excluded


# ---------------------------------------------------------------------------------------------
# Low-level builders: a grid of rings -> triangles with seam-split UVs
# ---------------------------------------------------------------------------------------------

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


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union of closed parts with manifold3d in float64, slivers removed, xatlas UVs.

    This is the engine behind ``trimesh.boolean.union(..., engine="manifold")``, called directly
    because trimesh's wrapper rounds vertices to float32, and followed by ``simplify`` so that no
    sliver triangle (height < _SLIVER_TOL) from near-coincident intersections survives.
    """
    solids = []
    for part in parts:
        solid = manifold3d.Manifold(manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(part.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(part.faces, dtype=np.uint64)))
        if solid.status() != manifold3d.Error.NoError:
            raise RuntimeError(f"procedural: boolean input is not a closed manifold ({solid.status()})")
        solids.append(solid)
    merged = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add)
    # as_original() lets simplify collapse edges along the seams between the input parts.
    merged = merged.as_original().simplify(_SLIVER_TOL)
    out = merged.to_mesh64()
    vertices, faces = _remove_slivers(np.asarray(out.vert_properties)[:, :3],
                                      np.asarray(out.tri_verts, dtype=np.int64), _SLIVER_TOL)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("procedural: boolean union did not give a closed, outward mesh")
    return mesh.unwrap()


def _remove_slivers(vertices: np.ndarray, faces: np.ndarray, tol: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges shorter than ``tol`` (m) and flip the long edge of triangles flatter than tol.

    Manifold's own simplify leaves a few needles where an intersection curve passes within
    nanometres of an input vertex. Collapses keep the mesh a closed 2-manifold (link condition);
    vertices move by less than ``tol``. Unused vertices are dropped.
    """
    faces = faces.copy()
    for _ in range(20):
        tri = vertices[faces]
        edge_len = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)   # edge k: corner k -> k+1
        longest = edge_len.max(axis=1)
        area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        bad = np.flatnonzero((edge_len.min(axis=1) < tol) | (area2 < tol * longest))
        if len(bad) == 0:
            break
        alive = np.ones(len(faces), bool)
        touched: set[int] = set()
        for fi in bad:
            if not alive[fi] or touched & set(faces[fi].tolist()):
                continue
            k = int(np.argmin(edge_len[fi])) if edge_len[fi].min() < tol else int(np.argmax(edge_len[fi]))
            a, b = int(faces[fi, k]), int(faces[fi, (k + 1) % 3])
            shared = np.flatnonzero(alive & (faces == a).any(axis=1) & (faces == b).any(axis=1))
            if len(shared) != 2:
                continue
            opposite = [int(next(x for x in faces[g] if x != a and x != b)) for g in shared]
            if edge_len[fi].min() < tol:
                ring_a = set(faces[alive & (faces == a).any(axis=1)].ravel().tolist())
                ring_b = set(faces[alive & (faces == b).any(axis=1)].ravel().tolist())
                if (ring_a & ring_b) - {a, b} != set(opposite):
                    continue                     # collapsing would pinch the surface
                alive[shared] = False
                faces[faces == b] = a
                touched |= ring_a | ring_b
            else:
                c, d = opposite                  # flip edge a-b to c-d
                if ((faces == c).any(axis=1) & (faces == d).any(axis=1) & alive).any():
                    continue
                f0, f1 = shared
                # Keep orientation: the face holding a -> b in order gets (c, ..) replaced consistently.
                for g, apex in ((f0, opposite[0]), (f1, opposite[1])):
                    row = faces[g].tolist()
                    i = row.index(apex)
                    row = row[i:] + row[:i]      # apex first: (apex, p, q)
                    faces[g] = row
                p, q = faces[f0, 1], faces[f0, 2]
                ap0, ap1 = faces[f0, 0], faces[f1, 0]
                faces[f0] = [ap0, p, ap1]
                faces[f1] = [ap1, q, ap0]
                touched |= {a, b, c, d}
        faces = faces[alive]
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape)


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


# ---------------------------------------------------------------------------------------------
# Symmetry helpers
# ---------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------
# Category builders: rng -> _Shape (units: metres)
# ---------------------------------------------------------------------------------------------

def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    """One uniform draw in [lo, hi) as a plain float."""
    return float(rng.uniform(lo, hi))


def _build_can(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.026, 0.045)
    h = float(np.clip(r * _u(rng, 1.3, 4.8), 0.05, 0.2))
    dome = _u(rng, 0.003, 0.008)
    rim = _u(rng, 0.88, 0.94) * r
    dr = np.linspace(0.0, 1.0, 6)
    bottom = np.column_stack([0.78 * r * dr, dome - (dome - 0.0015) * dr ** 2])
    profile = _polyline(
        bottom, [0.82 * r, 0.0], [0.88 * r, 0.0], [0.95 * r, 0.004], [r, 0.010],
        [r, h - 0.010], [rim + 0.002, h - 0.004], [rim, h - 0.002], [rim, h],
        [rim - 0.002, h], [rim - 0.003, h - 0.004], [0.0, h - 0.0035])
    params = {"radius": r, "height": h, "dome_depth": dome, "rim_radius": rim}
    return _Shape(_revolve(profile), params, True, ())


def _build_bottle(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.025, 0.045)
    h = _u(rng, 0.15, 0.32)
    rn = _u(rng, 0.011, 0.016)
    cap_h = _u(rng, 0.012, 0.022)
    neck_len = _u(rng, 0.015, 0.04)
    shoulder_len = _u(rng, 0.25, 0.45) * (h - cap_h - neck_len)
    push = _u(rng, 0.003, 0.012)
    warp = _u(rng, 0.6, 1.6)
    f = 0.15 * r
    z_cap = h - cap_h
    z_neck = z_cap - neck_len
    z_sh = z_neck - shoulder_len
    rc = rn + 0.002
    tau = np.linspace(0.0, 1.0, 14) ** warp
    shoulder = np.column_stack([rn + (r - rn) * 0.5 * (1 + np.cos(np.pi * tau)),
                                z_sh + shoulder_len * np.linspace(0.0, 1.0, 14)])
    z_ring = z_neck + 0.35 * neck_len
    profile = _polyline(
        [[0.0, push], [0.35 * r, 0.8 * push], [0.6 * r, 0.35 * push], [0.8 * r, 0.0]],
        _arc((r - f, f), f, -np.pi / 2, 0.0, 4), shoulder,
        [rn, z_ring], [rn + 0.0015, z_ring], [rn + 0.0015, z_ring + 0.002], [rn, z_ring + 0.002],
        [rn, z_cap], [rc, z_cap], _arc((rc - 0.0015, h - 0.0015), 0.0015, 0.0, np.pi / 2, 3),
        [0.0, h])
    params = {"radius": r, "height": h, "neck_radius": rn, "cap_height": cap_h,
              "neck_length": neck_len, "shoulder_length": shoulder_len, "push_up": push,
              "shoulder_warp": warp}
    return _Shape(_revolve(profile), params, True, ())


def _rim_cap(outer_end: np.ndarray, inner_end: np.ndarray, n: int = 6) -> np.ndarray:
    """Semicircular lip from the outer wall's top to the inner wall's top, bulging upward."""
    c = 0.5 * (outer_end + inner_end)
    d = outer_end - c
    a0 = np.arctan2(d[1], d[0])
    # Counter-clockwise from the outer point sweeps over the top when outer lies to the right.
    return _arc((c[0], c[1]), float(np.linalg.norm(d)), a0, a0 + np.pi, n)[1:-1]


def _build_bowl(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.06, 0.12)
    h = r * _u(rng, 0.4, 0.75)
    w = _u(rng, 0.003, 0.006)
    r_foot = r * _u(rng, 0.35, 0.5)
    foot_h = _u(rng, 0.004, 0.008)
    q = _u(rng, 1.8, 2.8)
    top = h - w / 2
    phi = np.linspace(0.0, np.pi / 2, 24)
    outer = np.column_stack([r_foot + (r - r_foot) * np.sin(phi) ** (2 / q),
                             top - (top - foot_h) * np.cos(phi) ** (2 / q)])
    inner = _offset_curve(outer, w)
    _check_simple_wall(inner)
    fw = 0.004
    profile = _polyline(
        [[0.0, 0.4 * foot_h], [r_foot - fw, 0.4 * foot_h], [r_foot - fw + 0.001, 0.0],
         [r_foot - 0.001, 0.0]], outer, _rim_cap(outer[-1], inner[-1]), inner[::-1],
        [0.0, inner[0, 1]])
    params = {"radius": r, "height": h, "wall": w, "foot_radius": r_foot, "foot_height": foot_h,
              "squareness": q}
    return _Shape(_revolve(profile), params, True, ())


def _mug_body(r_top: float, r_bot: float, h: float, w: float, tb: float,
              rim_n: int = 6) -> np.ndarray:
    """Profile of a straight-walled open container (mug) with a chamfered foot and round lip."""
    fillet = 0.004
    outer = np.array([[r_bot, 0.003], [r_top, h - w / 2]])
    inner_top = np.array([r_top - w, h - w / 2])
    r_in_bot = r_bot - w + (r_top - r_bot) * (tb + fillet) / h
    return _polyline(
        [[0.0, 0.002], [r_bot - 0.006, 0.002], [r_bot - 0.004, 0.0], [r_bot - 0.001, 0.0]], outer,
        _rim_cap(outer[-1], inner_top, rim_n), inner_top,
        _arc((r_in_bot - fillet, tb + fillet), fillet, 0.0, -np.pi / 2, 3), [0.0, tb])


def _build_mug(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.036, 0.048)
    r_bot = r_top * _u(rng, 0.88, 1.0)
    h = _u(rng, 0.08, 0.115)
    w = _u(rng, 0.0035, 0.006)
    tb = _u(rng, 0.006, 0.01)
    reach = _u(rng, 0.022, 0.034)
    ra = _u(rng, 0.004, 0.006)
    rb = _u(rng, 0.005, 0.008)
    z1 = h - w - ra - _u(rng, 0.004, 0.012)
    z2 = _u(rng, 0.012, 0.025) + ra
    squareness = _u(rng, 0.8, 1.0)
    body = _boolean_revolve(_mug_body(r_top, r_bot, h, w, tb))

    def r_out(z: float) -> float:
        return r_bot + (r_top - r_bot) * (z - 0.003) / (h - w / 2 - 0.003)

    r1, r2 = r_out(z1), r_out(z2)
    phi = np.linspace(np.pi / 2, -np.pi / 2, 41)
    c, s = np.cos(phi), np.sin(phi)
    x = r2 + (r1 - r2) * (1 + s) / 2 + reach * np.sign(c) * np.abs(c) ** squareness
    z = (z1 + z2) / 2 + (z1 - z2) / 2 * np.sign(s) * np.abs(s) ** squareness
    path = np.vstack([[r1 - 0.5 * w, z1], np.column_stack([x, z])[1:-1], [r2 - 0.5 * w, z2]])
    handle = _planar_tube(path, ra, rb)
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "base_thickness": tb, "handle_reach": reach, "handle_thickness": ra,
              "handle_width": rb, "handle_top": z1, "handle_bottom": z2,
              "handle_squareness": squareness}
    return _Shape(_union([body, handle]), params, False, ())


def _build_cup(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.035, 0.05)
    r_bot = r_top * _u(rng, 0.6, 0.78)
    h = _u(rng, 0.08, 0.14)
    w = _u(rng, 0.0012, 0.002)
    bead = _u(rng, 1.3, 2.0) * w
    recess = _u(rng, 0.003, 0.007)
    cr = r_top - w + bead
    cz = h - bead
    a_join = 2 * np.pi - np.arccos((w - bead) / bead)   # lower-left point where r == r_top
    z_join = cz + bead * np.sin(a_join)
    bead_pts = _arc((cr, cz), bead, a_join, 3 * np.pi, 14)
    slope = (r_top - r_bot) / z_join
    r_in_floor = r_bot - w + slope * (recess + w)
    profile = _polyline(
        [[0.0, recess], [r_bot - w, recess], [r_bot - w, 0.0], [r_bot, 0.0]], bead_pts,
        [r_in_floor, recess + w], [0.0, recess + w])
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "rim_bead": bead, "bottom_recess": recess}
    return _Shape(_revolve(profile), params, True, ())


def _build_plate(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.09, 0.14)
    h = _u(rng, 0.015, 0.03)
    t = _u(rng, 0.003, 0.005)
    foot_h = _u(rng, 0.002, 0.004)
    r_well = r * _u(rng, 0.55, 0.7)
    r_foot = r_well * _u(rng, 0.7, 0.85)
    rim_rise = _u(rng, 0.1, 0.3)
    z0 = foot_h + t
    rr = np.concatenate([np.linspace(0.0, r_well, 4)[:-1], np.linspace(r_well, r - t / 2, 16)])
    rise = np.clip((rr - r_well) / (0.25 * (r - r_well)), 0.0, 1.0)
    smooth = rise * rise * (3 - 2 * rise)
    lin = np.clip((rr - r_well) / (r - t / 2 - r_well), 0.0, 1.0)
    z_top = z0 + (h - z0) * ((1 - rim_rise) * smooth + rim_rise * lin)
    top = np.column_stack([rr, z_top])
    bottom = _offset_curve(top, -t)
    bottom = bottom[bottom[:, 0] > r_foot + 0.0015]
    fw = 0.003
    profile = _polyline(
        [[0.0, foot_h], [r_foot - fw, foot_h], [r_foot - fw + 0.001, 0.0], [r_foot - 0.0005, 0.0],
         [r_foot + 0.0015, foot_h]], bottom, _rim_cap(bottom[-1], top[-1]), top[::-1])
    params = {"radius": r, "height": h, "thickness": t, "foot_height": foot_h,
              "well_radius": r_well, "foot_radius": r_foot, "rim_rise": rim_rise}
    return _Shape(_revolve(profile), params, True, ())


def _build_jar(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.03, 0.05)
    hb = _u(rng, 0.06, 0.13)
    rn = r * _u(rng, 0.75, 0.9)
    neck_h = _u(rng, 0.008, 0.014)
    shoulder = _u(rng, 0.01, 0.02)
    lid_h = _u(rng, 0.011, 0.02)
    rl = rn + _u(rng, 0.0015, 0.003)
    z_sh = hb - neck_h - shoulder
    a = np.linspace(0.0, np.pi / 2, 8)
    shoulder_pts = np.column_stack([rn + (r - rn) * np.cos(a), z_sh + shoulder * np.sin(a)])
    body_profile = _polyline(
        [[0.0, 0.002], [r - 0.008, 0.002], [r - 0.006, 0.0]],
        _arc((r - 0.004, 0.004), 0.004, -np.pi / 2, 0.0, 3), shoulder_pts, [rn, hb], [0.0, hb])
    z_l0 = hb - 0.7 * neck_h
    z_l1 = z_l0 + lid_h
    lid_profile = _polyline([[0.0, z_l0], [rl - 0.001, z_l0], [rl, z_l0 + 0.001]],
                            _arc((rl - 0.002, z_l1 - 0.002), 0.002, 0.0, np.pi / 2, 3), [0.0, z_l1])
    body = _boolean_revolve(body_profile, phase=0.5)
    lid = _boolean_revolve(lid_profile, phase=0.0)
    params = {"radius": r, "body_height": hb, "neck_radius": rn, "neck_height": neck_h,
              "shoulder_height": shoulder, "lid_height": lid_h, "lid_radius": rl}
    return _Shape(_union([body, lid]), params, True, ())


def _build_ball(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.02, 0.12)
    a = np.linspace(-np.pi / 2, np.pi / 2, 33)
    profile = np.column_stack([r * np.cos(a), r * np.sin(a)])
    profile[[0, -1], 0] = 0.0
    return _Shape(_revolve(profile), {"radius": r}, True, _FLIP_X)


def _build_donut(rng: np.random.Generator) -> _Shape:
    big = _u(rng, 0.03, 0.055)
    small = big * _u(rng, 0.45, 0.7)
    flat = _u(rng, 0.7, 0.95)
    a = np.linspace(np.pi, 3 * np.pi, 33)   # starts on the inner equator; last point == first
    profile = np.column_stack([big + small * np.cos(a), flat * small * np.sin(a)])
    profile[-1] = profile[0]
    params = {"major_radius": big, "minor_radius": small, "flatness": flat}
    return _Shape(_revolve(profile), params, True, _FLIP_X)


def _build_vase(rng: np.random.Generator) -> _Shape:
    from scipy.interpolate import PchipInterpolator

    h = _u(rng, 0.14, 0.36)
    r_base = _u(rng, 0.03, 0.065)
    r_belly = r_base * _u(rng, 1.05, 1.8)
    r_neck = r_belly * _u(rng, 0.45, 0.85)
    r_lip = r_neck * _u(rng, 1.0, 1.35)
    t_belly = _u(rng, 0.25, 0.5)
    t_neck = _u(rng, 0.7, 0.85)
    w = _u(rng, 0.003, 0.006)
    tb = _u(rng, 0.006, 0.012)
    spline = PchipInterpolator([0.0, t_belly, t_neck, 1.0], [r_base, r_belly, r_neck, r_lip])
    z = np.linspace(0.002, h - w / 2, 48)
    outer = np.column_stack([spline((z - 0.002) / (h - w / 2 - 0.002)), z])
    inner = _offset_curve(outer, w)
    inner = inner[inner[:, 1] > tb + 0.002]
    _check_simple_wall(inner)
    profile = _polyline(
        [[0.0, 0.0015], [r_base - 0.004, 0.0015], [r_base - 0.002, 0.0]], outer,
        _rim_cap(outer[-1], inner[-1]), inner[::-1], [inner[0, 0], tb], [0.0, tb])
    params = {"height": h, "base_radius": r_base, "belly_radius": r_belly, "neck_radius": r_neck,
              "lip_radius": r_lip, "belly_at": t_belly, "neck_at": t_neck, "wall": w,
              "floor_thickness": tb}
    return _Shape(_revolve(profile), params, True, ())


def _build_wine_glass(rng: np.random.Generator) -> _Shape:
    r_foot = _u(rng, 0.03, 0.042)
    t_foot = _u(rng, 0.003, 0.005)
    r_stem = _u(rng, 0.003, 0.0045)
    stem = _u(rng, 0.05, 0.09)
    r_bowl = _u(rng, 0.035, 0.05)
    b = _u(rng, 0.045, 0.07)
    phi1 = _u(rng, 0.52, 0.66) * np.pi
    w = _u(rng, 0.0015, 0.0025)
    z_stem0 = t_foot + 0.006
    z_stem1 = z_stem0 + stem
    phi0 = np.arcsin(r_stem / r_bowl)
    zc = z_stem1 + b * np.cos(phi0)
    phi = np.linspace(phi0, phi1, 32)
    outer = np.column_stack([r_bowl * np.sin(phi), zc - b * np.cos(phi)])
    phi_in = np.linspace(0.0, phi1, 32)
    inner = _offset_curve(np.column_stack([r_bowl * np.sin(phi_in), zc - b * np.cos(phi_in)]), w)
    inner = inner[inner[:, 0] > 1e-4]
    _check_simple_wall(inner)
    profile = _polyline(
        [[0.0, 0.0015], [r_foot - t_foot, 0.0]],
        _arc((r_foot - t_foot / 2, t_foot / 2), t_foot / 2, -np.pi / 2, np.pi / 2, 5)[1:],
        [r_stem + 0.006, t_foot + 0.0015], [r_stem + 0.0015, z_stem0 - 0.001], [r_stem, z_stem0],
        outer, _rim_cap(outer[-1], inner[-1], 5), inner[::-1], [0.0, inner[0, 1]])
    params = {"foot_radius": r_foot, "foot_thickness": t_foot, "stem_radius": r_stem,
              "stem_length": stem, "bowl_radius": r_bowl, "bowl_depth": b, "rim_angle": phi1,
              "wall": w}
    return _Shape(_revolve(profile), params, True, ())


def _build_bucket(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.09, 0.13)
    r_bot = r_top * _u(rng, 0.72, 0.85)
    h = _u(rng, 0.14, 0.22)
    w = _u(rng, 0.0025, 0.004)
    bead = _u(rng, 0.004, 0.006)
    wire = _u(rng, 0.0025, 0.0035)
    lug_r = _u(rng, 0.005, 0.007)
    z_lug = h - _u(rng, 0.02, 0.035)
    cr, cz = r_top - w + bead, h - bead
    a_join = 2 * np.pi - np.arccos((w - bead) / bead)   # lower-left point where r == r_top
    z_join = cz + bead * np.sin(a_join)
    slope = (r_top - r_bot) / (z_join - 0.003)
    tb = 0.004
    r_in_floor = r_bot - w + slope * tb
    profile = _polyline(
        [[0.0, 0.003], [r_bot - 0.006, 0.003], [r_bot - 0.004, 0.0], [r_bot - 0.001, 0.0]],
        [r_bot, 0.003], _arc((cr, cz), bead, a_join, 3 * np.pi, 14), [r_in_floor, tb + 0.003],
        [0.0, tb + 0.003])
    body = _boolean_revolve(profile)
    r_lug_wall = r_bot + slope * (z_lug - 0.003)
    bail_r = max(r_lug_wall + _u(rng, 0.008, 0.014), cr + bead + wire + 0.003)
    phi = np.linspace(0.0, np.pi, 49)
    arc = np.column_stack([bail_r * np.cos(phi), z_lug + bail_r * np.sin(phi)])
    path = np.vstack([[bail_r, z_lug - 0.002], arc, [-bail_r, z_lug - 0.002]])
    bail = _planar_tube(path, wire, wire, 16)
    x0, x1 = r_lug_wall - 0.4 * w, bail_r + wire + 0.002
    lugs = [_cylinder("x", [sx * (x0 + x1) / 2, 0.0, z_lug], x1 - x0, lug_r, n=24)
            for sx in (1.0, -1.0)]
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "rim_bead": bead, "bail_radius": bail_r, "wire_radius": wire, "lug_radius": lug_r,
              "lug_height": z_lug}
    return _Shape(_union([body, bail] + lugs), params, False, (_half_turn("z"),))


def _build_spray_can(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.022, 0.033)
    h_body = _u(rng, 0.1, 0.2)
    dome = r * _u(rng, 0.3, 0.5)
    r_cup = 0.0127
    r_act = _u(rng, 0.008, 0.010)
    h_act = _u(rng, 0.012, 0.02)
    r_noz = _u(rng, 0.0012, 0.0018)
    d = _u(rng, 0.003, 0.006)
    z_sh = h_body - dome
    a = np.linspace(0.0, np.pi / 2, 10)
    shoulder = np.column_stack([r_cup + 0.002 + (r - r_cup - 0.002) * np.cos(a),
                                z_sh + (dome - 0.003) * np.sin(a)])
    dr = np.linspace(0.0, 1.0, 5)
    body_profile = _polyline(
        np.column_stack([0.8 * r * dr, d - (d - 0.001) * dr ** 2]), [0.86 * r, 0.0],
        [0.93 * r, 0.0], [r, 0.006], shoulder, [r_cup + 0.001, h_body], [r_cup - 0.0015, h_body],
        [r_cup - 0.002, h_body - 0.003], [0.0, h_body - 0.003])
    z_a0 = h_body - 0.004
    z_a1 = h_body + h_act
    act_profile = _polyline([[0.0, z_a0], [r_act, z_a0]],
                            _arc((r_act - 0.002, z_a1 - 0.002), 0.002, 0.0, np.pi / 2, 3),
                            [0.0, z_a1])
    body = _boolean_revolve(body_profile, phase=0.5)
    actuator = _boolean_revolve(act_profile, phase=0.0)
    z_noz = z_a1 - 0.004 - r_noz
    x0, x1 = 0.3 * r_act, r_act + 0.0015
    nozzle = _cylinder("x", [(x0 + x1) / 2, 0.0, z_noz], x1 - x0, r_noz, n=16)
    params = {"radius": r, "body_height": h_body, "shoulder_height": dome, "dome_depth": d,
              "actuator_radius": r_act, "actuator_height": h_act, "nozzle_radius": r_noz}
    return _Shape(_union([body, actuator, nozzle]), params, False, ())


def _distinct_extents(rng: np.random.Generator, ranges: list[tuple[float, float]],
                      min_ratio: float = 1.08) -> np.ndarray:
    """Three extents from uniform ranges, redrawn until each pair differs by >= min_ratio."""
    for _ in range(100):
        e = np.array([rng.uniform(lo, hi) for lo, hi in ranges])
        s = np.sort(e)
        if s[1] / s[0] >= min_ratio and s[2] / s[1] >= min_ratio:
            return e
    raise RuntimeError("procedural: could not draw distinct extents")


def _build_box(rng: np.random.Generator) -> _Shape:
    ext = _distinct_extents(rng, [(0.05, 0.3), (0.03, 0.2), (0.03, 0.3)])
    rc = _u(rng, 0.002, 0.006)
    bevel = _u(rng, 0.4, 0.8) * rc
    hx, hy, h = ext[0] / 2, ext[1] / 2, ext[2]
    mesh = _textured(*_sweep(_rounded_box_rows(hx, hy, h, rc, bevel)))
    params = {"size_x": float(ext[0]), "size_y": float(ext[1]), "size_z": float(ext[2]),
              "corner_radius": rc, "bevel": bevel}
    return _Shape(mesh, params, False, _box_group(ext, flip_z=True))


def _build_block(rng: np.random.Generator) -> _Shape:
    studded = bool(rng.uniform() < 0.7)
    rc = _u(rng, 0.0015, 0.003)
    bevel = _u(rng, 0.3, 0.7) * rc
    if studded:
        layouts = [(2, 2), (2, 3), (2, 4), (3, 3), (1, 3), (1, 4), (2, 6), (4, 4)]
        nx, ny = layouts[int(rng.integers(len(layouts)))]
        pitch = _u(rng, 0.016, 0.032)
        h = pitch * _u(rng, 0.6, 1.2)
        if nx == ny:   # keep the height clearly off the base so only z rotations remain
            h = min(h, 0.85 * nx * pitch)
        ext = np.array([nx * pitch, ny * pitch, h])
        body = _solid(*_sweep(_rounded_box_rows(ext[0] / 2, ext[1] / 2, h, rc, bevel))[:2])
        stud_r, stud_h = 0.3 * pitch, 0.18 * pitch
        studs = [_cylinder("z", [(i - (nx - 1) / 2) * pitch, (j - (ny - 1) / 2) * pitch,
                                 h + (stud_h - 0.001) / 2], stud_h + 0.001, stud_r, n=24)
                 for i in range(nx) for j in range(ny)]
        mesh = _union([body] + studs)
        discrete = _box_group(ext, flip_z=False)
        params = {"studs_x": nx, "studs_y": ny, "pitch": pitch, "height": h, "stud_radius": stud_r,
                  "stud_height": stud_h}
    else:
        if rng.uniform() < 0.5:
            side = _u(rng, 0.03, 0.06)
            ext = np.array([side, side, side * rng.choice([_u(rng, 0.4, 0.8), _u(rng, 1.25, 2.5)])])
        else:
            ext = _distinct_extents(rng, [(0.03, 0.1), (0.02, 0.06), (0.015, 0.06)])
        mesh = _textured(*_sweep(_rounded_box_rows(ext[0] / 2, ext[1] / 2, ext[2], rc, bevel)))
        discrete = _box_group(ext, flip_z=True)
        params = {"size_x": float(ext[0]), "size_y": float(ext[1]), "size_z": float(ext[2])}
    params.update({"studded": studded, "corner_radius": rc, "bevel": bevel})
    return _Shape(mesh, params, False, discrete)


def _build_tray(rng: np.random.Generator) -> _Shape:
    length = _u(rng, 0.2, 0.38)
    width = length * _u(rng, 0.55, 0.8)
    h = _u(rng, 0.018, 0.05)
    w = _u(rng, 0.003, 0.006)
    flare = _u(rng, 0.004, 0.015)
    rc = _u(rng, w + flare + 0.006, 0.05)
    tf = _u(rng, 0.003, 0.006)
    hx, hy = length / 2, width / 2

    def ring(o: float) -> np.ndarray:
        return _rounded_rect(hx + o, hy + o, rc + o, 4, 6)

    b = 0.002
    a = np.linspace(0.0, np.pi / 2, 4)
    rows = [(0.0 * ring(-flare - b), 0.0), (0.5 * ring(-flare - b), 0.0)]
    rows += [(ring(-flare - b + b * np.sin(t)), b - b * np.cos(t)) for t in a]
    for t in np.linspace(0.0, np.pi, 7):
        rows.append((ring(-w / 2 + w / 2 * np.cos(t)), h - w / 2 + w / 2 * np.sin(t)))
    inner_floor = -w - flare * (h - w / 2 - tf) / (h - w / 2)
    rows += [(ring(inner_floor), tf + 0.002), (ring(inner_floor - 0.002), tf),
             (0.5 * ring(inner_floor - 0.002), tf), (0.0 * ring(inner_floor - 0.002), tf)]
    mesh = _textured(*_sweep(rows))
    ext = np.array([length, width, h])
    params = {"length": length, "width": width, "height": h, "wall": w, "flare": flare,
              "corner_radius": rc, "floor_thickness": tf}
    return _Shape(mesh, params, False, _box_group(ext, flip_z=False))


def _build_tube(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.012, 0.02)
    length = _u(rng, 0.11, 0.2)
    cap_r = r * _u(rng, 0.55, 0.85)
    cap_h = _u(rng, 0.01, 0.02)
    seal = _u(rng, 0.008, 0.013)
    dent = _u(rng, 0.15, 0.5)
    dent_at = _u(rng, 0.3, 0.7)
    gamma = _u(rng, 0.8, 1.5)
    b_end = 0.0008
    n = 48
    psi = 2.0 * np.pi * np.arange(n) / n
    circle = np.column_stack([np.cos(psi), np.sin(psi)])
    shoulder = 0.008
    z_body = cap_h + shoulder
    rows = [(0.0 * circle, 0.0), (circle * (cap_r - 0.001), 0.0), (circle * cap_r, 0.001),
            (circle * cap_r, cap_h), (circle * 0.45 * r, cap_h), (circle * 0.5 * r, cap_h + 0.002)]
    t = np.linspace(0.0, 1.0, 28)
    s = t ** gamma
    squeeze = 1 - dent * np.exp(-((t - dent_at) / 0.15) ** 2) * np.sin(np.pi * t)
    b = (r * (1 - s) + b_end * s) * squeeze
    a = r * (1 - s) + 0.5 * np.pi * r * s
    a = a * (1 + 0.3 * (1 - squeeze))
    z = z_body + (length - seal - z_body) * t
    rows += [(np.column_stack([ai * circle[:, 0], bi * circle[:, 1]]), zi) for ai, bi, zi in zip(a, b, z)]
    flat = np.column_stack([a[-1] * circle[:, 0], b_end * circle[:, 1]])
    rows += [(flat, length - 0.0005), (0.0 * flat, length)]
    mesh = _textured(*_sweep(rows))
    params = {"radius": r, "length": length, "cap_radius": cap_r, "cap_height": cap_h,
              "seal_length": seal, "dent": dent, "dent_at": dent_at, "flatten_exponent": gamma}
    return _Shape(mesh, params, False, (_half_turn("z"),))


def _build_book(rng: np.random.Generator) -> _Shape:
    width = _u(rng, 0.1, 0.2)
    height = width * _u(rng, 1.25, 1.6)
    thick = _u(rng, 0.008, 0.05)
    board = _u(rng, 0.0015, 0.003)
    over = _u(rng, 0.002, 0.004)
    spine_depth = _u(rng, 0.005, 0.01)     # half-width of the elliptical spine
    bulge = _u(rng, 0.001, 0.003)          # how far the spine stands proud of the boards
    hx, hy = width / 2, height / 2
    covers = [_solid(*_sweep(_rounded_box_rows(hx, hy, board, 0.0015, 0.0004, z0, 2))[:2])
              for z0 in (0.0, thick - board)]
    x_spine = -hx + spine_depth - bulge
    pages = trimesh.creation.box(extents=[hx - over - x_spine, height - 2 * over,
                                          thick - 2 * board + 0.0004])
    pages.apply_translation([(x_spine + hx - over) / 2, 0.0, thick / 2])
    az = thick / 2 + 0.0006
    spine = _cylinder("y", [x_spine, 0.0, thick / 2], height - 0.001, spine_depth, az)
    mesh = _union(covers + [pages, spine])
    params = {"width": width, "height": height, "thickness": thick, "board": board,
              "overhang": over, "spine_depth": spine_depth, "spine_bulge": bulge}
    return _Shape(mesh, params, False, _FLIP_X)


_BUILDERS: dict[str, Callable[[np.random.Generator], _Shape]] = {
    "can": _build_can, "box": _build_box, "bottle": _build_bottle, "bowl": _build_bowl,
    "mug": _build_mug, "cup": _build_cup, "plate": _build_plate, "jar": _build_jar,
    "ball": _build_ball, "tube": _build_tube, "block": _build_block, "vase": _build_vase,
    "wine_glass": _build_wine_glass, "bucket": _build_bucket, "tray": _build_tray,
    "donut": _build_donut, "book": _build_book, "spray_can": _build_spray_can,
}
assert tuple(_BUILDERS) == CATEGORIES


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------

def _json_params(params: dict) -> dict:
    """Sampled parameters as plain bool / int / float values (JSON-serialisable)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out


def generate(category: str, seed: int) -> ProceduralObject:
    """Build one object of ``category`` from ``np.random.default_rng(seed)``.

    Deterministic: the same (category, seed) gives identical vertices, faces and UVs. Raises
    ValueError for an unknown category (the message lists the valid ones).
    """
    if category not in _BUILDERS:
        raise ValueError(f"procedural: unknown category {category!r}; valid categories: "
                         f"{', '.join(CATEGORIES)}")
    seed = int(seed)
    shape = _BUILDERS[category](np.random.default_rng(seed))
    mesh = shape.mesh
    mesh.vertices = mesh.vertices - mesh.bounds.mean(axis=0)
    return ProceduralObject(mesh=mesh, category=category, seed=seed,
                            params=_json_params(shape.params),
                            symmetries=_symmetry_dict(shape.continuous_z, shape.discrete),
                            name=f"{category}_{seed:04d}")


def builtin_catalogue(n_per_category: int = 13) -> list[tuple[str, int]]:
    """(category, seed) pairs of the built-in set: seeds 0 .. n_per_category - 1 per category."""
    if int(n_per_category) != n_per_category or n_per_category < 0:
        raise ValueError(f"procedural: n_per_category must be a non-negative int, got {n_per_category!r}")
    return [(c, s) for c in CATEGORIES for s in range(int(n_per_category))]
