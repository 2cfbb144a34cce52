"""A generated dataset read with the BOP toolkit's own readers, and its scene_gt_info.json recomputed the way
the toolkit's ``scripts/calc_gt_info.py`` computes it. Opt-in: set ``BOP_TOOLKIT_DIR`` to a checkout of
https://github.com/thodan/bop_toolkit (its readers need ``imageio`` and ``pypng``).

The recomputation follows ``calc_gt_info.py`` line by line with the toolkit's functions
(``misc.depth_im_to_dist_im_fast``, ``visibility.estimate_visib_mask_gt`` in bop19 mode with delta 15 mm,
``misc.calc_2d_bbox``), reading the depth image, ``scene_camera.json``, ``scene_gt.json`` and the models with
``inout``; only the renderer of the model depth is ours (the toolkit's needs OpenGL): each model rendered
alone on a 3W x 3H canvas with the principal point moved by (W, H), as the script does.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from dataset.reader import BopDataset
from geometry.render import MeshRenderer

TOOLKIT = os.environ.get("BOP_TOOLKIT_DIR")

pytestmark = [pytest.mark.blender, pytest.mark.skipif(not TOOLKIT, reason="set BOP_TOOLKIT_DIR to a bop_toolkit "
                                                                          "checkout to compare with its readers")]


@pytest.fixture(scope="module")
def toolkit():
    sys.path.insert(0, str(Path(TOOLKIT).resolve()))
    try:
        from bop_toolkit_lib import inout, misc, visibility
    except ImportError as exc:
        pytest.skip(f"bop_toolkit_lib does not import ({exc}); pip install imageio pypng")
    return inout, misc, visibility


def test_toolkit_readers_give_our_poses_intrinsics_and_diameters(toolkit, dataset):
    assert compare_readers(dataset, toolkit) == 6


def compare_readers(dataset: Path, toolkit) -> int:
    """Read ``dataset`` with the toolkit's ``inout`` and with ours; assert they agree (poses, intrinsics, model
    vertices, diameters, also recomputed by ``misc.calc_pts_diameter2``); the number of views."""
    inout, misc, _ = toolkit
    ds = BopDataset(dataset)
    info = inout.load_json(dataset / "models" / "models_info.json", keys_to_int=True)
    for obj_id, entry in info.items():
        assert entry["diameter"] == pytest.approx(ds.diameter(obj_id) * 1000.0, rel=1e-12)
        model = inout.load_ply(str(dataset / "models" / f"obj_{obj_id:06d}.ply"))
        np.testing.assert_allclose(model["pts"], ds.model(obj_id).vertices * 1000.0, rtol=1e-6, atol=1e-4)
        hull = model["pts"][ConvexHull(model["pts"]).vertices]  # the farthest pair is among these
        assert misc.calc_pts_diameter2(hull) == pytest.approx(entry["diameter"], rel=1e-6)  # BOP's diameter
    views = 0
    for labels in ds.view_labels():
        scene = ds.scene_dir(labels.scene_id)
        cams = inout.load_scene_camera(str(scene / "scene_camera.json"))
        gts = inout.load_scene_gt(str(scene / "scene_gt.json"))
        np.testing.assert_array_equal(cams[labels.view_id]["cam_K"], labels.K)
        assert len(gts[labels.view_id]) == len(labels.instances)
        for gt, ins in zip(gts[labels.view_id], labels.instances):
            assert gt["obj_id"] == ins.obj_id
            np.testing.assert_allclose(gt["cam_R_m2c"], ins.T_cam_obj[:3, :3], atol=1e-12)
            np.testing.assert_allclose(gt["cam_t_m2c"].ravel(), ins.T_cam_obj[:3, 3] * 1000.0, rtol=1e-12)
        views += 1
    return views


def test_scene_gt_info_is_what_calc_gt_info_computes(toolkit, dataset):
    diffs = recompute_gt_info(dataset, toolkit)
    n = len(diffs["bbox"])
    print(f"{n} instances; max relative difference: " + ", ".join(
        f"{k} {max(v):.4f}" for k, v in diffs.items() if k != "bbox") + f"; bbox_obj max {max(diffs['bbox'])} px")
    assert n >= 6  # every listed instance; each of the 6 views lists at least its camera's target
    assert np.median(diffs["px_count_all"]) <= 0.01 and np.median(diffs["visib_fract"]) <= 0.01
    assert max(diffs["visib_fract"]) <= 0.05 and max(diffs["bbox"]) <= 2


def recompute_gt_info(dataset: Path, toolkit) -> dict[str, list]:
    """``calc_gt_info.py`` on every view of ``dataset``; per instance the differences to its scene_gt_info.json
    (relative for pixel counts, absolute for visib_fract, pixels for bbox_obj)."""
    inout, misc, visibility = toolkit
    renderer = MeshRenderer("cpu")
    diffs = {"px_count_all": [], "px_count_visib": [], "px_count_valid": [], "visib_fract": [], "bbox": []}
    for scene in sorted((dataset / "scenes").iterdir()):
        cams = inout.load_scene_camera(str(scene / "scene_camera.json"))
        gts = inout.load_scene_gt(str(scene / "scene_gt.json"))
        infos = inout.load_json(str(scene / "scene_gt_info.json"), keys_to_int=True)
        for im_id in sorted(gts):
            depth = inout.load_depth(str(scene / "depth" / f"{im_id:06d}.png")) * cams[im_id]["depth_scale"]  # mm
            K = cams[im_id]["cam_K"]
            h, w = depth.shape
            K_large = K.copy()
            K_large[0, 2] += w
            K_large[1, 2] += h
            for gt_id, gt in enumerate(gts[im_id]):
                key = gt["obj_id"]
                if not renderer.has_mesh(key):
                    model = inout.load_ply(str(dataset / "models" / f"obj_{key:06d}.ply"))
                    renderer.add_mesh(key, model["pts"] / 1000.0, model["faces"].astype(np.int64))
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = gt["cam_R_m2c"], gt["cam_t_m2c"].ravel() / 1000.0
                depth_gt_large = renderer.render([key], T[None], K_large, 3 * w, 3 * h,
                                                 outputs=("depth",))["depth"][0] * 1000.0
                # from here on, calc_gt_info.py
                depth_gt = depth_gt_large[h:2 * h, w:2 * w]
                dist_gt = misc.depth_im_to_dist_im_fast(depth_gt, K)
                dist_im = misc.depth_im_to_dist_im_fast(depth, K)
                visib_gt = visibility.estimate_visib_mask_gt(dist_im, dist_gt, 15, visib_mode="bop19")
                obj_mask_gt_large = depth_gt_large > 0
                px_count_all = np.sum(obj_mask_gt_large)
                px_count_valid = np.sum(dist_im[dist_gt > 0] > 0)
                px_count_visib = visib_gt.sum()
                visib_fract = px_count_visib / float(px_count_all) if px_count_all > 0 else 0.0
                bbox = [-1, -1, -1, -1]
                if px_count_visib > 0:
                    ys, xs = obj_mask_gt_large.nonzero()
                    bbox = misc.calc_2d_bbox(xs - w, ys - h, (w, h))
                ours = infos[im_id][gt_id]
                for name, theirs in (("px_count_all", px_count_all), ("px_count_visib", px_count_visib),
                                     ("px_count_valid", px_count_valid)):
                    diffs[name].append(abs(int(theirs) - ours[name]) / max(int(theirs), 1))
                diffs["visib_fract"].append(abs(visib_fract - ours["visib_fract"]))
                diffs["bbox"].append(int(np.abs(np.subtract(bbox, ours["bbox_obj"])).max()))
    return diffs
