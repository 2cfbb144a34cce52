"""scene.usda round trip: object world transforms against scene_gt.json, cameras against scene_camera.json.

Reads the shared generated ``dataset`` (its scenes are written with scene.usda) and one tiny tracking
sequence whose moving object has a time-sampled transform.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dataset.bop import parse_camera, read_scene_json

from tests.conftest import TINY

pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, UsdLux  # noqa: E402

from dataset.usd import (CV_TO_USD_CAM, camera_aperture, intrinsics_from_aperture,  # noqa: E402
                                 matrix_from_usd, write_scene_usd)

pytestmark = pytest.mark.blender


def _world(prim, time=Usd.TimeCode.Default()) -> np.ndarray:
    return matrix_from_usd(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))


def _objects(stage) -> dict[int, tuple[int, object]]:
    """scene index -> (obj_id, prim)"""
    return {p.GetAttribute("fpsynth:scene_index").Get(): (p.GetAttribute("fpsynth:obj_id").Get(), p)
            for p in stage.GetPrimAtPath("/World/Objects").GetChildren()}


def _check_scene(scene_dir: Path, result: dict, per_frame: bool = False) -> int:
    """Every labelled instance of every view has a USD object at T_world_cam @ T_cam_obj (1e-6); returns the
    number of instances checked."""
    stage = Usd.Stage.Open(str(scene_dir / "scene.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    objects = _objects(stage)
    assert sorted(objects) == sorted(o["index"] for o in result["objects"])
    for o in result["objects"]:  # the settled pose, as the worker reported it
        np.testing.assert_allclose(_world(objects[o["index"]][1]), o["T_world_obj"], atol=1e-12)
    cams, gts, _ = read_scene_json(scene_dir)
    checked = 0
    for vid_s, gt in gts.items():
        vid = int(vid_s)
        time = Usd.TimeCode(vid) if per_frame else Usd.TimeCode.Default()
        _, T_world_cam, _ = parse_camera(scene_dir, cams[vid_s], vid)
        used = set()
        for g in gt:
            T_cam_obj = np.eye(4)
            T_cam_obj[:3, :3] = np.reshape(g["cam_R_m2c"], (3, 3))
            T_cam_obj[:3, 3] = np.asarray(g["cam_t_m2c"]) / 1000.0
            want = T_world_cam @ T_cam_obj
            errs = {i: np.abs(_world(p, time) - want).max() for i, (obj_id, p) in objects.items()
                    if obj_id == g["obj_id"] and i not in used}
            best = min(errs, key=errs.get)
            assert errs[best] < 1e-6, (scene_dir.name, vid, g["obj_id"], errs[best])
            used.add(best)
            checked += 1
    return checked


def test_object_world_transforms_match_scene_gt(dataset):
    checked = 0
    for sid in range(3):
        result = json.loads((dataset / ".work" / "results" / f"{sid:06d}.json").read_text())
        checked += _check_scene(dataset / "scenes" / f"{sid:06d}", result)
    assert checked >= 6  # every listed instance; each of the 6 views lists at least its camera's target


def test_objects_reference_their_models_in_metres(dataset):
    stage = Usd.Stage.Open(str(dataset / "scenes" / "000000" / "scene.usda"))
    info = json.loads((dataset / "models" / "models_info.json").read_text())
    for obj_id, prim in _objects(stage).values():
        mesh = UsdGeom.Mesh(prim.GetChild("Mesh"))
        assert mesh, f"{prim.GetPath()} does not resolve its model reference"
        pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
        size = pts.max(axis=0) - pts.min(axis=0)
        e = info[str(obj_id)]
        np.testing.assert_allclose(size, np.array([e["size_x"], e["size_y"], e["size_z"]]) / 1000.0, atol=1e-6)


def test_cameras_have_the_pose_and_intrinsics_of_the_views(dataset):
    scene_dir = dataset / "scenes" / "000001"
    stage = Usd.Stage.Open(str(scene_dir / "scene.usda"))
    cams, gts, _ = read_scene_json(scene_dir)
    result = json.loads((dataset / ".work" / "results" / "000001.json").read_text())
    centres = {o["index"]: np.asarray(o["T_world_obj"])[:3, 3] for o in result["objects"]}
    for vid_s, cam in cams.items():
        vid = int(vid_s)
        K, T_world_cam, _ = parse_camera(scene_dir, cam, vid)
        prim = stage.GetPrimAtPath(f"/World/Cameras/view_{vid:06d}")
        np.testing.assert_allclose(_world(prim) @ CV_TO_USD_CAM, T_world_cam, atol=1e-12)
        w, h = prim.GetAttribute("fpsynth:resolution").Get()
        attrs = {n: prim.GetAttribute(n).Get() for n in camera_aperture(K, w, h)}
        np.testing.assert_allclose(intrinsics_from_aperture(attrs, w, h), K, atol=1e-3)
        # USD's own projection (Gf.Frustum) lands world points where K does: conventions agree
        frustum = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default()).frustum
        P = matrix_from_usd(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix())
        for c in centres.values():
            ndc = P @ np.append(c, 1.0)
            ndc = ndc[:3] / ndc[3]
            uv_usd = np.array([(ndc[0] + 1) / 2 * w - 0.5, (1 - ndc[1]) / 2 * h - 0.5])
            p_cam = np.linalg.inv(T_world_cam) @ np.append(c, 1.0)
            uv_cv = (K @ p_cam[:3])[:2] / p_cam[2]
            np.testing.assert_allclose(uv_usd, uv_cv, atol=1e-3)


def test_aperture_round_trip_with_offset_principal_point():
    K = np.array([[600.0, 0.0, 300.25], [0.0, 580.0, 250.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(intrinsics_from_aperture(camera_aperture(K, 640, 480), 640, 480), K, atol=1e-9)


def test_lights_dome_and_platform(dataset):
    spec = json.loads((dataset / ".work" / "specs" / "000000.json").read_text())
    stage = Usd.Stage.Open(str(dataset / "scenes" / "000000" / "scene.usda"))
    lights = stage.GetPrimAtPath("/World/Lights").GetChildren()
    assert len(lights) == len(spec["lights"])
    for prim, ls in zip(lights, spec["lights"]):
        T = _world(prim)
        np.testing.assert_allclose(T[:3, 3], ls["position"], atol=1e-12)
        emit = -T[:3, 2]  # USD lights emit along their -z axis
        np.testing.assert_allclose(emit, -np.asarray(ls["position"]) / np.linalg.norm(ls["position"]), atol=1e-9)
        assert prim.GetAttribute("fpsynth:power_w").Get() == pytest.approx(ls["power"])
        assert prim.IsA(UsdLux.DiskLight if ls["kind"] == "area" else UsdLux.SphereLight)
    assert stage.GetPrimAtPath("/World/Dome").IsA(UsdLux.DomeLight)
    top = UsdGeom.Imageable(stage.GetPrimAtPath("/World/Platform/Top"))
    box = top.ComputeWorldBound(Usd.TimeCode.Default(), UsdGeom.Tokens.default_).ComputeAlignedRange()
    s, t = spec["platform"]["size"], spec["platform"]["thickness"]
    np.testing.assert_allclose(np.array(box.GetMax()), [s / 2, s / 2, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.array(box.GetMin()), [-s / 2, -s / 2, -t], atol=1e-6)


def test_moving_object_of_a_sequence_is_time_sampled(tiny_library, tmp_path):
    from datagen.generate import generate_dataset

    out = tmp_path / "seq"
    s = generate_dataset(out, 1, assets=tiny_library, preset="fast", workers=1, seed=2, split=None, progress=False,
                         overrides=TINY + ["sequence.frames=3", "sequence.moving_object=true"])
    assert s.done_now == 1, s.lines()
    result = json.loads((out / ".work" / "results" / "000000.json").read_text())
    spec = json.loads((out / ".work" / "specs" / "000000.json").read_text())
    assert _check_scene(out / "scenes" / "000000", result, per_frame=True) >= 3
    stage = Usd.Stage.Open(str(out / "scenes" / "000000" / "scene.usda"))
    prim = _objects(stage)[spec["sequence"]["moving_object"]][1]
    lifts = [_world(prim, Usd.TimeCode(f))[2, 3] - _world(prim)[2, 3] for f in range(3)]
    assert lifts[0] == pytest.approx(0.0, abs=1e-12) and lifts[1] > 0.05  # lifted mid-sequence
    assert stage.GetEndTimeCode() == 2.0


def test_write_scene_usd_refuses_a_bad_object_index(dataset, tmp_path):
    spec = json.loads((dataset / ".work" / "specs" / "000000.json").read_text())
    result = json.loads((dataset / ".work" / "results" / "000000.json").read_text())
    result["objects"][0]["index"] = 999
    scene = tmp_path / "000000"
    scene.mkdir()
    (scene / "scene_camera.json").write_text((dataset / "scenes" / "000000" / "scene_camera.json").read_text())
    with pytest.raises(ValueError, match="index 999"):
        write_scene_usd(scene, spec, result, tmp_path)
    assert not (scene / "scene.usda").exists()


_FIRST_USE_IN_THREADS = """
import threading
from dataset import usd
barrier = threading.Barrier(4)
def first_stage():
    barrier.wait()
    usd._new_stage()
threads = [threading.Thread(target=first_stage) for _ in range(4)]
for t in threads:
    t.start()
for t in threads:
    t.join()
"""


@pytest.mark.parametrize("attempt", range(3))
def test_first_usd_use_from_several_threads_does_not_hang(attempt):
    """The generation driver writes scene.usda from one thread per worker; usd-core's first use from several
    threads at once deadlocked (two attempts in five before the lock). A fresh process each time: only the first
    use races."""
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-c", _FIRST_USE_IN_THREADS], cwd=root, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
