"""Synthetic reference views for the model-free tests: a mesh rendered by our own renderer (no Blender) from
cameras around and above it, and the same views written as a reference folder by the dataset's BOP writer."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import trimesh

from dataset.bop import write_bop_scene
from dataset.models import mesh_diameter
from geometry.camera import look_at
from geometry.render import MeshRenderer
from geometry.se3 import invert_T
from posenet.modelfree import References

W, H, F = 96, 72, 110.0
"""Image size and focal length (pixels) of the synthetic views."""


def mug() -> trimesh.Trimesh:
    """A mug: a cylinder with a thick handle, 12 cm tall-ish, coloured by height and angle (asymmetric)."""
    body = trimesh.creation.cylinder(radius=0.04, height=0.09, sections=48)
    handle = trimesh.creation.box((0.03, 0.014, 0.05))
    handle.apply_translation((0.05, 0.0, 0.0))
    m = trimesh.util.concatenate([body, handle])
    m = trimesh.Trimesh(m.vertices, m.faces).subdivide().subdivide()
    m.visual.vertex_colors = _colours(m.vertices)
    return m


def _colours(v: np.ndarray) -> np.ndarray:
    a = np.arctan2(v[:, 1], v[:, 0])
    c = np.stack([0.5 + 0.4 * np.cos(a), 0.35 + 0.3 * (v[:, 2] / 0.09 + 0.5), 0.3 + 0.2 * np.sin(2 * a)], -1)
    return (np.clip(c, 0, 1) * 255).round().astype(np.uint8)


def synthetic_references(m: trimesh.Trimesh, n: int = 16, seed: int = 0) -> tuple[References, trimesh.Trimesh]:
    """``n`` views of the vertex-coloured mesh ``m`` on a spiral above it (elevations 15..70 deg), and ``m`` (the
    reference frame is the mesh's frame)."""
    r = MeshRenderer("cpu")
    r.add_mesh("m", m.vertices, m.faces, vertex_colors=np.asarray(m.visual.vertex_colors)[:, :3])
    K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
    dist = F * mesh_diameter(m.vertices) / (0.6 * min(W, H))
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)
    T = []
    for i in range(n):
        el = np.deg2rad(15 + 55 * (i + 0.5) / n)
        az = phase + i * np.pi * (3 - np.sqrt(5))
        eye = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T.append(invert_T(look_at(eye, np.zeros(3), up=(0, 0, 1.0))))
    T = np.stack(T)
    out = r.render(["m"] * n, T, K, W, H, outputs=("depth", "mask", "rgb"), ambient=0.7)
    rgb = (out["rgb"] * 255).round().astype(np.uint8)
    return References(rgb, out["depth"], out["mask"], np.repeat(K[None], n, 0), T, tuple(range(n)), "synthetic"), m


OCCLUDER_AT = np.array([0.0, -0.085, 0.0])
"""Where :func:`occluded_references` stands its post (metres, the mug's frame): beside the mug, hiding part of it
from the cameras on that side."""


def occluded_references(m: trimesh.Trimesh, n: int = 16) -> tuple[References, np.ndarray]:
    """The views of :func:`synthetic_references` with a grey post (3 x 3 x 14 cm) standing beside ``m``: masks
    are ``m``'s visible pixels, ``occluder`` the post's, depth and colour composed by depth. Also returns the
    post's pose in the reference frame (4, 4)."""
    refs, _ = synthetic_references(m, n)
    post = trimesh.creation.box((0.03, 0.03, 0.14))
    T_ref_post = np.eye(4)
    T_ref_post[:3, 3] = OCCLUDER_AT
    r = MeshRenderer("cpu")
    r.add_mesh("post", post.vertices, post.faces, vertex_colors=np.full((len(post.vertices), 3), 128, np.uint8))
    out = r.render(["post"] * n, refs.T_cam_ref @ T_ref_post, refs.K[0], W, H, outputs=("depth", "mask", "rgb"),
                   ambient=0.7)
    in_front = out["mask"] & (~refs.mask | (out["depth"] < refs.depth))
    rgb = np.where(in_front[..., None], (out["rgb"] * 255).round().astype(np.uint8), refs.rgb)
    depth = np.where(in_front, out["depth"], refs.depth)
    return replace(refs, rgb=rgb, depth=depth, mask=refs.mask & ~in_front, occluder=in_front), T_ref_post


def write_references(folder: Path, refs: References, T_ref_other: np.ndarray | None = None) -> Path:
    """``refs`` as a reference folder (BOP scene layout, the object instance 0, obj_id 1), through the dataset's
    writer; with ``T_ref_other`` the occluder pixels are a second instance (obj_id 2) at that pose."""
    views = []
    for i in range(len(refs)):
        m = refs.mask[i]
        insts = [(1, m, refs.T_cam_ref[i])]
        if T_ref_other is not None:
            insts.append((2, refs.occluders()[i], refs.T_cam_ref[i] @ T_ref_other))
        inst = np.zeros(m.shape, np.uint16)
        for k, (_, mk, _) in enumerate(insts):
            inst[mk] = k + 1
        views.append({"view_id": int(refs.view_ids[i]), "width": W, "height": H, "K": refs.K[i],
                      "T_world_cam": invert_T(refs.T_cam_ref[i]), "rgb": refs.rgb[i], "depth": refs.depth[i],
                      "inst": inst,
                      "instances": [{"obj_id": oid, "T_cam_obj": T, "bbox_obj": [0, 0, 1, 1],
                                     "bbox_visib": [0, 0, 1, 1], "px_count_all": int(mk.sum()),
                                     "px_count_valid": int(mk.sum()), "px_count_visib": int(mk.sum()),
                                     "visib_fract": 1.0, "mask": mk, "mask_visib": mk} for oid, mk, T in insts]})
    return write_bop_scene(folder, views, depth_scale=0.1, rgb_format="png")


