"""Boolean union of closed parts (manifold3d in float64), with the sliver clean-up that follows it."""
from __future__ import annotations

import manifold3d
import numpy as np
import trimesh

_SLIVER_TOL = 1e-6   # m; boolean results are simplified so no surface moves more than this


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
