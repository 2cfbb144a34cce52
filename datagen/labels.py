"""Per-view labels from a rendered scene: poses, amodal and visible masks, boxes, pixel counts, by BOP's rules.

Which instances: every object of the scene whose silhouette covers at least one pixel of the image (the
objects in the camera's frustum, BOP's convention), hidden ones included, in object order; an object the
index pass sees is always among them. The statistics are those of the BOP toolkit's ``calc_gt_info.py``
(``dataset.gt_info``): each object is rendered alone by ray casting through the pixel centres (no second
Blender render: Embree's kernels, :mod:`geometry.embree_depth`, or warp's :class:`geometry.render.MeshRenderer`
where ``embreex`` is not installed; the same rays) on the part of the toolkit's 3x canvas
that holds its silhouette, so ``px_count_all`` and ``bbox_obj`` count the part beyond the image border;
the visible mask is bop19's depth test against Blender's depth (15 mm), ``visib_fract = px_count_visib /
px_count_all``.

``inst`` (the instance image) is Blender's object-index pass mapped to instance numbers: pixel = i + 1 where a
ray through the pixel centre first hits ``instances[i]``, 0 where it hits no object. It is exclusive (one
instance per pixel); ``mask_visib`` is BOP's visibility test and may also claim a few pixels of an object
touching it within 15 mm in front.

The layers of a labelled view are those of ``dataset.layers.LAYERS``: the rendered ones that are stored pass
through as Blender rendered them, the derived ones (``inst``, ``mask``, ``mask_visib``) are computed here.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from assets.library import Library
from dataset.gt_info import Window, distance_factor, gt_info, silhouette_window
from dataset.layers import depth_to_uint16, rendered, uint16_to_depth
from dataset.obj import read_obj_triangles
from geometry.embree_depth import label_renderer
from geometry.se3 import invert_T, transform_points


class SceneMeshes:
    """Loads each asset's visual mesh once and registers it in a renderer at each instance scale (kept across
    the scenes of a serving worker, :mod:`datagen.worker`)."""

    def __init__(self, lib: Library, renderer=None):
        self.lib = lib
        self.renderer = renderer or label_renderer()  # add_mesh, has_mesh, render(..., outputs=("depth",))
        self._unit: dict[str, trimesh.Trimesh] = {}

    def unit_mesh(self, asset_key: str) -> trimesh.Trimesh:
        """The asset's unit-diameter visual mesh (its vertices and faces as in the file), read once."""
        if asset_key not in self._unit:
            path = self.lib.path(asset_key, "visual")
            plain = read_obj_triangles(path) if str(path).lower().endswith(".obj") else None
            self._unit[asset_key] = (trimesh.Trimesh(*plain, process=False) if plain is not None
                                     else trimesh.load(path, force="mesh", process=False))
        return self._unit[asset_key]

    def points(self, asset_key: str, diameter: float) -> np.ndarray:
        """(P, 3) object-frame vertices of the asset at ``diameter`` metres: the points whose projections bound
        the silhouette (``dataset.gt_info.silhouette_window``; the same box as their convex hull's vertices,
        which cost a hull per asset to find)."""
        return np.asarray(self.unit_mesh(asset_key).vertices, dtype=np.float64) * float(diameter)

    def key(self, asset_key: str, diameter: float) -> tuple[str, float]:
        """The renderer key of the asset at ``diameter`` metres (the unit-diameter mesh scaled), registered."""
        k = (asset_key, float(diameter))
        if not self.renderer.has_mesh(k):
            m = self.unit_mesh(asset_key)
            self.renderer.add_mesh(k, np.asarray(m.vertices) * diameter, np.asarray(m.faces))
        return k


def view_labels(view: dict[str, Any], objects: list[dict[str, Any]], meshes: SceneMeshes,
                depth_scale: float | None = None) -> dict[str, Any]:
    """Labels of one view in the writer format (the in-memory view of ``dataset.bop``; module docstring).

    ``view`` holds ``K, T_world_cam, width, height`` and the rendered layers (``rgb, depth, index``; Blender pass
    index = object index + 1);
    ``objects`` holds ``index, obj_id, asset_key, diameter, T_world_obj`` of the objects in the scene (and
    ``labelled``: False leaves the object out of the instances, its pixels 0 in ``inst``); a view's
    ``object_poses`` ({index: T_world_obj}) overrides poses of objects that move in a sequence.
    ``depth_scale`` (mm per unit, the writer's): the visibility test reads the depth as the BOP file will store
    it (quantised), so the toolkit recomputing it from the files gets the same counts; None: as rendered.
    An instance carries ``obj_id, T_cam_obj, scene_index``, the ``scene_gt_info`` fields and its masks.
    """
    K, W, H = np.asarray(view["K"], float), int(view["width"]), int(view["height"])
    T_cam_world = invert_T(np.asarray(view["T_world_cam"], float))
    index = view["index"]
    counts = np.bincount(index.ravel(), minlength=max((o["index"] for o in objects), default=0) + 2)
    moved = view.get("object_poses") or {}
    factor = distance_factor(K, W, H)
    depth = view["depth"]
    if depth_scale is not None:
        depth = uint16_to_depth(depth_to_uint16(depth, depth_scale)[0], depth_scale)
    for o in objects:  # every mesh registered before the first render: the renderer's table is rebuilt once
        meshes.key(o["asset_key"], o["diameter"])
    inst = np.zeros((H, W), np.uint16)
    instances = []
    for o in objects:
        if not o.get("labelled", True):
            continue  # an unlabelled distractor: it occludes (Blender's depth), it is no instance
        T = T_cam_world @ np.asarray(moved.get(o["index"], o["T_world_obj"]), float)
        seen = counts[o["index"] + 1] > 0
        window = silhouette_window(transform_points(T, meshes.points(o["asset_key"], o["diameter"])), K, W, H)
        if window is None or not (seen or window.overlaps(W, H)):
            continue  # outside the frustum
        info = gt_info(_render_window(meshes, o, T, K, window), window, depth, K, dist_factor=factor)
        if not (seen or info.mask.any()):
            continue  # its vertices' box reaches into the image, the object does not
        inst[index == o["index"] + 1] = len(instances) + 1
        instances.append({"obj_id": int(o["obj_id"]), "T_cam_obj": T, **info.record(), "mask": info.mask,
                          "mask_visib": info.mask_visib, "scene_index": int(o["index"])})
    return {"view_id": int(view["view_id"]), "width": W, "height": H, "K": K,
            "T_world_cam": np.asarray(view["T_world_cam"], float),
            **{lay.name: view[lay.name] for lay in rendered() if lay.bop_folder},  # stored as rendered: rgb, depth
            "inst": inst, "instances": instances}


def _render_window(meshes: SceneMeshes, o: dict[str, Any], T_cam_obj: np.ndarray, K: np.ndarray,
                   window: Window) -> np.ndarray:
    """(h, w) planar depth (metres, 0 = miss) of object ``o`` alone at ``T_cam_obj`` over ``window``."""
    key = meshes.key(o["asset_key"], o["diameter"])
    return meshes.renderer.render([key], T_cam_obj[None], window.K(K), window.width, window.height,
                                  outputs=("depth",))["depth"][0]
