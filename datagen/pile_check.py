"""A generated scene's settled pile with the full models, posed in the world, and how deep its objects reach into
one another: what containment and interpenetration checks read (``benchmarks/generate.py --quality`` and the
physics tests)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from dataset.layout import DatasetLayout
from dataset.ply import read_ply_model


def closed_models(root: Path) -> dict[int, trimesh.Trimesh]:
    """The dataset's ``models/obj_*.ply`` by obj_id, vertices merged: the PLY splits them along texture seams,
    and only a closed mesh has an inside."""
    models = {}
    for ply in sorted((Path(root) / "models").glob("obj_*.ply")):
        v, f, _, _ = read_ply_model(ply)
        models[int(ply.stem.split("_")[1])] = trimesh.Trimesh(v, f, process=True)
    return models


def settled_pile(root: Path, result: dict, models: dict[int, trimesh.Trimesh]) -> tuple[list[trimesh.Trimesh], float]:
    """The objects of the scene ``result`` (its result JSON) at their settled poses (world frame, metres), and
    half the platform's side (the walls stand there).

    Their inside tests (``contains``, ``trimesh.proximity.signed_distance``) use trimesh's own ray engine: with
    ``embreex`` installed (the labels' ray caster) trimesh would take Embree's, whose inside test it documents as
    approximate; here it reported objects 52 mm deep in one another in piles where the exact test finds none.
    """
    spec = json.loads(DatasetLayout(Path(root)).spec(result["scene_id"]).read_text())
    world = []
    for o in result["objects"]:
        m = models[o["obj_id"]].copy()
        m.apply_transform(np.asarray(o["T_world_obj"]))
        m.ray = trimesh.ray.ray_triangle.RayMeshIntersector(m)
        world.append(m)
    return world, spec["platform"]["size"] / 2


def depth_into(mesh: trimesh.Trimesh, points: np.ndarray) -> float:
    """How deep (metres) the deepest of ``points`` (M, 3) lies inside the closed ``mesh``; when none is inside,
    minus the distance from the nearest of them to its surface (so <= 0)."""
    return float(trimesh.proximity.signed_distance(mesh, np.asarray(points, float)).max())  # > 0 inside


def pair_depths(world: list[trimesh.Trimesh], reach: float = 0.0) -> dict[tuple[int, int], float]:
    """Contact depth (metres) of every pair ``(i, j)``, ``i < j``, of the posed meshes ``world`` that come within
    ``reach`` of each other: the deeper of each one's vertices in the other (:func:`depth_into`).

    > 0: they interpenetrate that deep (at least: vertices only, an edge through a face is not seen). <= 0: they
    are apart, by at most minus that (a vertex of one to the other's surface: the surfaces may come closer
    between vertices), so a pair counted as touching within a gap is touching. Only the vertices of each inside
    the other's bounding box grown by ``reach`` are measured, and a pair without any is left out. Only a closed
    mesh has an inside: each direction is measured into a watertight mesh, and a pair of which neither is
    watertight is left out.
    """
    depths = {}
    for i, a in enumerate(world):
        for j in range(i + 1, len(world)):
            b = world[j]
            sides = []
            for into, other in ((b, a), (a, b)):
                lo, hi = into.bounds[0] - reach, into.bounds[1] + reach
                near = other.vertices[np.all((other.vertices >= lo) & (other.vertices <= hi), axis=1)]
                if into.is_watertight and len(near):
                    sides.append(depth_into(into, near))
            if sides:
                depths[(i, j)] = max(sides)
    return depths
