"""Dataset inspector: projection of boxes and axes, the summary's numbers, the sheet and its command line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dataset.inspect import contact_sheet, dataset_summary, overlay_masks, pick_samples, project_points
from dataset.models import model_info, read_model_infos

ROOT = Path(__file__).resolve().parents[2]


def test_box_corners_and_projection_closed_form():
    info = {"diameter": 74.8, "min_x": -10.0, "min_y": -20.0, "min_z": -30.0, "size_x": 20.0, "size_y": 40.0,
            "size_z": 60.0}
    c = model_info(info).box_corners()
    np.testing.assert_allclose(c.min(axis=0), [-0.01, -0.02, -0.03])
    np.testing.assert_allclose(c.max(axis=0), [0.01, 0.02, 0.03])
    assert len({tuple(p) for p in c}) == 8
    K = np.array([[100.0, 0, 50.0], [0, 100.0, 40.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 2.0]
    uv, z = project_points(K, T, np.array([[0.2, -0.1, 0.0], [0.0, 0.0, 2.0]]))
    np.testing.assert_allclose(uv, [[60.0, 35.0], [50.0, 40.0]])
    np.testing.assert_allclose(z, [2.0, 4.0])


def test_overlay_tints_only_instance_pixels():
    rgb = np.full((4, 5, 3), 100, np.uint8)
    inst = np.zeros((4, 5), np.uint16)
    inst[1, 2] = 1
    out = overlay_masks(rgb, inst)
    assert np.allclose(out[inst == 0], 100 / 255)
    assert not np.allclose(out[1, 2], 100 / 255)


@pytest.mark.blender
def test_summary_counts_match_the_labels(dataset):
    s = dataset_summary(dataset)
    gts = [json.loads((dataset / "scenes" / f"{sid:06d}" / "scene_gt.json").read_text()) for sid in range(3)]
    per_view = [len(v) for gt in gts for v in gt.values()]
    assert s["images"] == 6 and s["instances"] == sum(per_view)
    assert sum(s["visibility_hist"]["counts"]) == s["instances"]
    assert s["objects_per_image"]["max"] == max(per_view) and s["objects_per_image"]["min"] == min(per_view)
    z = [e["cam_t_m2c"][2] / 1000 for gt in gts for v in gt.values() for e in v]
    assert s["object_distance_m"]["min"] == pytest.approx(min(z))
    assert s["object_distance_m"]["max"] == pytest.approx(max(z))


@pytest.mark.blender
def test_projected_boxes_enclose_the_objects(dataset):
    """The object lies inside its 3D box, so the projected box's 2D extent holds the amodal bbox."""
    info = read_model_infos(dataset / "models")
    checked = 0
    for s in pick_samples(dataset, n=6):
        K = np.asarray(s["meta"]["K"])
        for ins in s["meta"]["instances"]:
            uv, z = project_points(K, np.asarray(ins["T_cam_obj"]), info[ins["obj_id"]].box_corners())
            assert (z > 0).all()
            x, y, w, h = ins["bbox_obj"]
            assert uv[:, 0].min() <= x + 1 and uv[:, 1].min() <= y + 1, (s["__key__"], ins["obj_id"])
            assert uv[:, 0].max() >= x + w - 2 and uv[:, 1].max() >= y + h - 2, (s["__key__"], ins["obj_id"])
            checked += 1
    assert checked >= 6  # each of the 6 views lists at least its camera's target (it aims at that object's centre)


@pytest.mark.blender
def test_contact_sheet_and_cli(dataset, tmp_path):
    summary = contact_sheet(dataset, tmp_path / "sheet.png", n=4)
    with Image.open(tmp_path / "sheet.png") as im:
        assert im.size[0] > 800 and im.size[1] > 300
    assert summary["drawn_boxes"] >= 4 and 0 < summary["pixel_depth_m"]["min"] < summary["pixel_depth_m"]["max"]
    run = subprocess.run([sys.executable, str(ROOT / "pipelines" / "inspect_data.py"), "dataset", "--dataset",
                          str(dataset), "--out", str(tmp_path / "cli.png"), "--n", "2"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "images: 6" in run.stdout and (tmp_path / "cli.png").is_file()


def test_cli_reports_a_missing_dataset(tmp_path):
    run = subprocess.run([sys.executable, str(ROOT / "pipelines" / "inspect_data.py"), "dataset", "--dataset",
                          str(tmp_path / "none"), "--out", str(tmp_path / "x.png")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "does not exist" in run.stderr


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "pipelines").glob("*.py") if p.name not in
                                           ("__init__.py", "cli.py")))
def test_pipeline_scripts_start_with_help(script):
    """Every entry point starts from any working directory with no sys.path edit (nothing in pipelines/ shadows
    the standard library) and answers --help."""
    run = subprocess.run([sys.executable, str(ROOT / "pipelines" / script), "--help"], capture_output=True, cwd="/",
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
