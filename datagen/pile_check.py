"""A generated scene's settled pile with the full models, posed in the world: what containment and
interpenetration checks read (``benchmarks/generate.py --quality`` and the physics tests)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from dataset.layout import DatasetLayout
from dataset.models import read_ply_model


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
