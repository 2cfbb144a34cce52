"""Per-view labels from a rendered scene: poses, visible and amodal masks, boxes, pixel counts.

Visible masks come from Blender's object-index pass. Amodal masks (and so ``px_count_all``) come from the
project's own renderer (:class:`geometry.render.MeshRenderer`) at the label pose: no second Blender render.
The layers of a labelled view are those of ``dataset.layers.LAYERS``: the rendered ones that are stored pass
through as Blender rendered them, the derived ones (``inst``, ``mask``, ``mask_visib``) are computed here.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from assets.library import Library
from dataset.layers import rendered
from geometry.render import MeshRenderer
from geometry.se3 import invert_T


def mask_bbox(mask: np.ndarray) -> list[int]:
    """BOP box [x, y, w, h] of a boolean mask; [-1, -1, -1, -1] when empty (the BOP convention)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


class SceneMeshes:
    """Loads each asset's visual mesh once and registers it in a renderer at each instance scale."""

    def __init__(self, lib: Library, renderer: MeshRenderer | None = None):
        self.lib = lib
        self.renderer = renderer or MeshRenderer("cpu")
        self._unit: dict[str, trimesh.Trimesh] = {}

    def unit_mesh(self, asset_key: str) -> trimesh.Trimesh:
        if asset_key not in self._unit:
            path = self.lib.path(asset_key, "visual")
            self._unit[asset_key] = trimesh.load(path, force="mesh", process=False)
        return self._unit[asset_key]

    def key(self, asset_key: str, diameter: float) -> tuple[str, float]:
        """The renderer key of the asset at ``diameter`` metres (the unit-diameter mesh scaled), registered."""
        k = (asset_key, float(diameter))
        if not self.renderer.has_mesh(k):
            m = self.unit_mesh(asset_key)
            self.renderer.add_mesh(k, np.asarray(m.vertices) * diameter, np.asarray(m.faces))
        return k


def view_labels(view: dict[str, Any], objects: list[dict[str, Any]], meshes: SceneMeshes) -> dict[str, Any]:
    """Labels of one view in the writer format (the in-memory view of ``dataset.bop``).

    ``view`` holds ``K, T_world_cam, width, height`` and the rendered layers (``rgb, depth, index``; Blender pass
    index = object index + 1);
    ``objects`` holds ``index, obj_id, asset_key, diameter, T_world_obj`` of the objects in the scene; a view's
    ``object_poses`` ({index: T_world_obj}) overrides poses of objects that move in a sequence.
    Only instances with at least one visible pixel are labelled, in object order.
    """
    K, W, H = np.asarray(view["K"], float), int(view["width"]), int(view["height"])
    T_cam_world = invert_T(np.asarray(view["T_world_cam"], float))
    index = view["index"]
    counts = np.bincount(index.ravel(), minlength=max(o["index"] for o in objects) + 2)
    visible = [o for o in objects if counts[o["index"] + 1] > 0]
    instances = []
    inst = np.zeros((H, W), np.uint16)
    if visible:
        moved = view.get("object_poses") or {}
        poses = np.stack([T_cam_world @ np.asarray(moved.get(o["index"], o["T_world_obj"]), float) for o in visible])
        keys = [meshes.key(o["asset_key"], o["diameter"]) for o in visible]
        amodal = meshes.renderer.render(keys, poses, K, W, H, outputs=("mask",))["mask"]
        valid_depth = view["depth"] > 0
        for k, (o, T, m_all) in enumerate(zip(visible, poses, amodal)):
            m_vis = index == o["index"] + 1
            inst[m_vis] = k + 1
            px_all, px_vis = int(m_all.sum()), int(m_vis.sum())
            instances.append({
                "obj_id": int(o["obj_id"]), "T_cam_obj": T, "bbox_obj": mask_bbox(m_all), "bbox_visib": mask_bbox(m_vis),
                "px_count_all": px_all, "px_count_valid": int((m_all & valid_depth).sum()), "px_count_visib": px_vis,
                "visib_fract": float(min(1.0, px_vis / px_all)) if px_all > 0 else 0.0,
                "mask": m_all, "mask_visib": m_vis, "scene_index": int(o["index"]),
            })
    return {"view_id": int(view["view_id"]), "width": W, "height": H, "K": K,
            "T_world_cam": np.asarray(view["T_world_cam"], float),
            **{lay.name: view[lay.name] for lay in rendered() if lay.bop_folder},  # stored as rendered: rgb, depth
            "inst": inst, "instances": instances}
