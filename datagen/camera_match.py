"""The camera of a target dataset, for ``generate.py --camera DIR/camera.json --match-test DIR/test``.

:func:`camera_overrides`: the intrinsics and image size of a BOP ``camera.json`` as generation overrides
(``image.width``, ``image.height``, ``cameras.K``); Blender renders square pixels, so every view's K has
``fx = fy = sqrt(fx fy)`` (the config refuses fx and fy more than 1 % apart) and the principal point where the
file puts it (a lens shift).

:func:`match_split_overrides`: camera distances and elevations drawn to match a test split's ground-truth poses:
``cameras.radius`` and ``cameras.elevation_deg`` become the 5th to 95th percentiles, over the split's targets
(``test_targets_bop19.json`` when the dataset has one), of the camera's distance to the object's origin and of
its elevation above the object's horizontal plane. "Up" is the scene's world z axis when ``scene_camera.json``
has the camera's world pose (``cam_R_w2c``, as T-LESS and our datasets do, and it is not the identity in every
view, which means no world frame), else the object's own z axis (BOP models of objects standing on a table, LM
and LM-O, have z up). Elevations are clipped to [0, 90] deg, with a warning when most cameras look from below.
A generated camera looks at an object from ``cameras.radius`` away, so both quantities mean the same thing in the
generated scenes.

Each returns the overrides and what the manifest records about them (``dataset.json``: ``camera`` and
``camera_match``). User overrides given after them win.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from dataset.bop import read_camera_json
from dataset.reader import BopDataset
from geometry.errors import ConfigError

PERCENTILES = (5.0, 95.0)
"""The share of the test split's distances and elevations the generated cameras span."""


def camera_overrides(path: str | Path) -> tuple[list[str], dict[str, Any]]:
    """(overrides, manifest record) of a BOP ``camera.json``: image size and every view's K."""
    cam = read_camera_json(path)
    K = cam["K"]
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    overrides = [f"image.width={cam['width']}", f"image.height={cam['height']}",
                 f"cameras.K=[{fx!r},{fy!r},{cx!r},{cy!r}]"]
    record = {"file": str(Path(path).resolve()), "fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": cam["width"],
              "height": cam["height"], "rendered_f": float(np.sqrt(fx * fy))}
    return overrides, record


def view_geometry(split_dir: str | Path) -> dict[str, Any]:
    """Camera distance (m) and elevation (deg) of every target of the BOP split folder ``split_dir`` (``DIR/test``:
    its dataset is ``DIR``), and which "up" the elevations use (module docstring). A split whose every camera world
    pose is the identity has no world frame (the camera's frame stands in for it, as writers without one put it):
    "up" is then the object's z axis, as without ``cam_R_w2c``."""
    split_dir = Path(split_dir)
    ds = BopDataset(split_dir.parent, split_dir.name)
    wanted: dict[tuple[int, int], set[int]] = {}
    for t in ds.targets(min_visib_fract=0.0):
        wanted.setdefault((t.scene_id, t.im_id), set()).add(t.inst)
    distances, world, own, identity = [], [], [], []  # world: elevation above the world's horizontal plane
    for view in ds.view_labels(sorted({s for s, _ in wanted})):
        for i in sorted(wanted.get((view.scene_id, view.view_id), ())):
            T = view.instances[i].T_cam_obj
            t = T[:3, 3]
            distances.append(float(np.linalg.norm(t)))
            own.append(float(np.degrees(np.arcsin(np.clip(float(-t @ T[:3, 2]) / np.linalg.norm(t), -1.0, 1.0)))))
            world.append(None)
            if view.T_world_cam is not None:
                identity.append(bool(np.allclose(view.T_world_cam, np.eye(4), atol=1e-9)))
                c, o = view.T_world_cam[:3, 3], (view.T_world_cam @ T)[:3, 3]
                world[-1] = float(np.degrees(np.arcsin(np.clip((c - o)[2] / np.linalg.norm(c - o), -1.0, 1.0))))
    if not distances:
        raise ConfigError(f"--match-test: {split_dir} has no ground-truth pose to match")
    if identity and all(identity):
        world = [None] * len(world)
    elevations = [w if w is not None else o for w, o in zip(world, own)]
    ups = {"world z (cam_R_w2c)" if w is not None else "object z" for w in world}
    return {"distance_m": np.array(distances), "elevation_deg": np.array(elevations), "up": sorted(ups)}


def match_split_overrides(split_dir: str | Path) -> tuple[list[str], dict[str, Any]]:
    """(overrides, manifest record): ``cameras.radius`` and ``cameras.elevation_deg`` spanning the 5th to 95th
    percentiles of the split's camera distances and elevations (elevations clipped to [0, 90] deg; a warning when
    most cameras look from below, which says "up" is not what the module docstring assumes)."""
    g = view_geometry(split_dir)
    lo_d, hi_d = (float(v) for v in np.percentile(g["distance_m"], PERCENTILES))
    lo_e, hi_e = (float(np.clip(v, 0.0, 90.0)) for v in np.percentile(g["elevation_deg"], PERCENTILES))
    below = float(np.mean(g["elevation_deg"] < 0.0))
    if below > 0.5:
        warnings.warn(f"--match-test: the camera is below the object's horizontal plane ({', '.join(g['up'])} up) for "
                      f"{100 * below:.0f} % of the targets of {split_dir}; elevations clipped to [{lo_e:g}, {hi_e:g}] "
                      "deg. If its objects do not stand with that axis up, set cameras.elevation_deg=[LO,HI]",
                      stacklevel=2)
    overrides = [f"cameras.radius=[{lo_d!r},{hi_d!r}]", f"cameras.elevation_deg=[{lo_e!r},{hi_e!r}]"]
    record = {"split": str(Path(split_dir).resolve()), "poses": int(len(g["distance_m"])), "up": g["up"],
              "percentiles": list(PERCENTILES),
              "distance_m": {"range": [lo_d, hi_d], "median": float(np.median(g["distance_m"]))},
              "elevation_deg": {"range": [lo_e, hi_e], "median": float(np.median(g["elevation_deg"]))},
              "below_fraction": round(below, 4)}
    return overrides, record


def camera_settings(camera: str | Path | None, test_split: str | Path | None) -> tuple[list[str], dict[str, Any]]:
    """The overrides and manifest record of ``--camera`` and ``--match-test`` (either may be None)."""
    overrides, record = [], {}
    if camera is not None:
        o, record["camera"] = camera_overrides(camera)
        overrides += o
    if test_split is not None:
        o, record["camera_match"] = match_split_overrides(test_split)
        overrides += o
    return overrides, record
