"""A tiny asset library for the texture tests: a box with UVs, a cylinder without UVs, a UV sphere.

Meshes are centred at the origin and scaled to unit diameter (bounding-sphere diameter 1), as the library's
normalized meshes are; the library.json follows the schema in assets/library.py.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from assets.library import Library


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None) -> None:
    lines = [f"v {x:.8f} {y:.8f} {z:.8f}" for x, y, z in vertices]
    if uv is not None:
        lines += [f"vt {u:.8f} {v:.8f}" for u, v in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in faces + 1]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def box_with_uv(extents=(0.6, 0.4, 0.5)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """24 vertices (4 per face), 12 triangles, each face in its own cell of a 3 x 2 UV atlas."""
    h = np.asarray(extents) / 2
    verts, faces, uvs = [], [], []
    for f, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]):
        a, b = [i for i in range(3) if i != axis]
        if sign < 0:
            a, b = b, a
        quad = []
        for s, t in [(-1, -1), (1, -1), (1, 1), (-1, 1)]:
            p = np.zeros(3)
            p[axis], p[a], p[b] = sign * h[axis], s * h[a], t * h[b]
            quad.append(p)
        base = len(verts)
        verts += quad
        cu, cv = f % 3, f // 3
        uvs += [((cu + (s + 1) / 2 * 0.9 + 0.05) / 3, (cv + (t + 1) / 2 * 0.9 + 0.05) / 2)
                for s, t in [(-1, -1), (1, -1), (1, 1), (-1, 1)]]
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(verts), np.array(faces), np.array(uvs)


def uv_sphere(n_lat: int = 12, n_lon: int = 24, radius: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude-longitude sphere with a duplicated seam column so u runs 0..1 around it."""
    verts, uvs, faces = [], [], []
    for i in range(n_lat + 1):
        theta = np.pi * i / n_lat
        for j in range(n_lon + 1):
            phi = 2 * np.pi * j / n_lon
            verts.append([radius * np.sin(theta) * np.cos(phi), radius * np.sin(theta) * np.sin(phi),
                          radius * np.cos(theta)])
            uvs.append([j / n_lon, 1 - i / n_lat])
    w = n_lon + 1
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = i * w + j, i * w + j + 1, (i + 1) * w + j, (i + 1) * w + j + 1
            if i > 0:
                faces.append([a, c, b])
            if i < n_lat - 1:
                faces.append([b, c, d])
    return np.array(verts), np.array(faces), np.array(uvs)


def _unit(vertices: np.ndarray) -> np.ndarray:
    v = vertices - 0.5 * (vertices.min(0) + vertices.max(0))
    return v / (2 * np.linalg.norm(v, axis=1).max())


def add_asset(lib: Library, name: str, category: str, vertices, faces, uv=None, split: str = "train") -> str:
    key = hashlib.sha256(name.encode()).hexdigest()[:16]
    vertices = _unit(np.asarray(vertices, dtype=float))
    faces = np.asarray(faces, dtype=np.int64).copy()
    tri = vertices[faces]          # convex test shapes around the origin: orient every face outwards
    outward = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri.mean(1)) > 0
    faces[~outward] = faces[~outward][:, ::-1]
    rel = f"assets/{key}"
    write_obj(lib.root / rel / "visual.obj", vertices, faces, uv)
    write_obj(lib.root / rel / "collision.obj", vertices, faces)
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    lib.assets[key] = {
        "key": key, "category": category, "source": "builtin", "source_id": name, "license": None,
        "files": {"visual": f"{rel}/visual.obj", "texture": None, "collision": f"{rel}/collision.obj",
                  "convex_parts": None},
        "diameter": 1.0, "scale_to_unit": 1.0, "extents": (vertices.max(0) - vertices.min(0)).tolist(),
        "watertight": bool(mesh.is_watertight), "convex": True, "n_faces": int(len(faces)),
        "n_faces_collision": int(len(faces)), "split": split,
        "symmetries": {"symmetries_continuous": [], "symmetries_discrete": []}, "variant_of": None,
    }
    return key


@pytest.fixture
def tiny_library(tmp_path: Path) -> Path:
    """LIB with three assets (box: asset UVs, train; can: no UVs, val; ball: asset UVs, train)."""
    lib = Library.open(tmp_path / "lib", create=True)
    add_asset(lib, "box", "box", *box_with_uv())
    cyl = trimesh.creation.cylinder(radius=0.3, height=0.8, sections=24)
    add_asset(lib, "can", "can", cyl.vertices, cyl.faces, split="val")
    add_asset(lib, "ball", "ball", *uv_sphere())
    lib.save()
    return lib.root
