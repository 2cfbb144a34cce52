"""Evaluation: BOP CSV round trip, metrics against closed forms, estimation on the generated dataset with tiny
exported models (CLI), detections files, and tracking on a synthetic sequence."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import torch

from geometry.rotations import viewpoint_rotations
from inference import NetInput, PoseEstimator, evaluate, read_bop_csv, write_bop_csv
from dataset.reader import BopDataset
from dataset.results import decode_rle
from inference.scoring import EvalObjects, pose_errors, summarise
from tests.inference.standins import AgreementRanker, ICPRefiner, asymmetric_mesh, pose, small_rotation, write_bop_dataset
from posenet.export import export
from posenet.models import create_model


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    """Randomly initialised refiner and ranker, exported (width 1/8, 32-pixel crops)."""
    root = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    extra = {"normalisers": {"rgb": {"mean": [0.0] * 3, "std": [1.0] * 3}}, "data_manifest_hash": None}
    ref = export(create_model("refiner", width=0.125, input_size=32), root / "refiner", {**extra, "crop_ratio": 1.2})
    rank = export(create_model("ranker", width=0.125, input_size=32), root / "ranker", {**extra, "crop_ratio": 1.1})
    return ref, rank


def test_bop_csv_round_trip(tmp_path):
    T = pose(small_rotation([1, 2, 3], 40.0), [0.1, -0.02, 0.7])
    path = write_bop_csv(tmp_path / "r.csv", [{"scene_id": 3, "im_id": 7, "obj_id": 12, "score": 0.5, "T_cam_obj": T,
                                               "time": 1.25}])
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    fields = lines[1].split(",")
    assert fields[:4] == ["3", "7", "12", "0.5"] and len(fields[4].split()) == 9 and fields[6] == "1.2500"
    np.testing.assert_allclose([float(x) for x in fields[5].split()], [100.0, -20.0, 700.0])  # millimetres
    (row,) = read_bop_csv(path)
    np.testing.assert_allclose(row["T_cam_obj"], T, atol=1e-7)
    assert (row["scene_id"], row["im_id"], row["obj_id"], row["time"]) == (3, 7, 12, 1.25)


def test_decode_uncompressed_rle():
    mask = np.zeros((4, 3), bool)
    mask[1:3, 1] = True  # column-major runs: 5 background, 2 object, 5 background
    np.testing.assert_array_equal(decode_rle({"size": [4, 3], "counts": [5, 2, 5]}), mask)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A 6-frame BOP sequence of two objects (the second symmetric under 180 deg about z), written without Blender."""
    a, b = asymmetric_mesh(), asymmetric_mesh()
    b.apply_scale(0.8)
    R = viewpoint_rotations(6, 2)
    poses = []
    Ta, Tb = pose(R[3], [-0.1, 0.0, 0.5]), pose(R[8], [0.1, 0.01, 0.55])
    for _ in range(6):
        poses.append(np.stack([Ta, Tb]))
        Ta = pose(small_rotation([0.2, 1.0, 0.1], 3.0) @ Ta[:3, :3], Ta[:3, 3] + [0.003, 0.001, 0.002])
        Tb = pose(small_rotation([1.0, 0.0, 0.3], -2.0) @ Tb[:3, :3], Tb[:3, 3] + [-0.002, 0.002, -0.003])
    flip = {"symmetries_discrete": [np.diag([-1.0, -1.0, 1.0, 1.0])]}
    return write_bop_dataset(tmp_path_factory.mktemp("seq") / "seq", [a, b], np.stack(poses), symmetries=[None, flip])


def _standin_estimator(size: int = 64) -> PoseEstimator:
    """ICP refiner + agreement ranker on the 12-rotation grid that holds the sequence's poses at frame 0
    (``size`` 128 for tracking, whose stand-in precision needs denser renders)."""
    return PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(size, 1.2), NetInput(64, 1.1), n_views=6,
                         n_inplane=2, iterations=3)


def test_pose_errors_closed_forms(sequence):
    ds = BopDataset(sequence)
    objects = EvalObjects(ds, 2000)
    est = _standin_estimator()
    img = ds.image(0, 0)
    T_gt = img["instances"][0]["T_cam_obj"]
    obj = objects[1]
    exact = pose_errors(T_gt, T_gt, obj, img["K"], img["depth"], est)
    assert exact["add"] == pytest.approx(0, abs=1e-9) and exact["mssd"] == pytest.approx(0, abs=1e-9)
    assert max(exact["vsd"]) < 0.05  # depth quantisation (0.1 mm) and JPEG-free PNG: nearly perfect
    shifted = T_gt.copy()
    shifted[:3, 3] += [0.004, -0.003, 0.0]  # 5 mm sideways
    e = pose_errors(shifted, T_gt, obj, img["K"], img["depth"], est)
    assert e["add"] == pytest.approx(0.005) and e["mssd"] == pytest.approx(0.005)
    assert e["trans_m"] == pytest.approx(0.005) and e["rot_deg"] == pytest.approx(0, abs=1e-6)
    assert 0 < e["adds"] < e["add"]
    # object 2 is symmetric under 180 deg about z: that rotation costs nothing in MSSD or rotation error
    Tb = ds.image(0, 0)["instances"][1]["T_cam_obj"]
    flipped = Tb.copy()
    flipped[:3, :3] = Tb[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    e = pose_errors(flipped, Tb, objects[2], img["K"], img["depth"], est)
    assert e["rot_deg"] == pytest.approx(0, abs=1e-6) and e["mssd"] == pytest.approx(0, abs=1e-9)
    assert e["add"] > 0.01
    missing = pose_errors(None, T_gt, obj, img["K"], img["depth"], est)
    s = summarise([{**exact, "diameter": obj.diameter, "width": 320}, {**missing, "diameter": obj.diameter, "width": 320}])
    assert s["n"] == 2 and s["n_estimated"] == 1
    assert s["ADD_AUC"] == pytest.approx(0.5) and s["ADD_0.1d"] == 0.5 and s["AR_MSSD"] == 0.5 and s["AR_MSPD"] == 0.5


def test_evaluate_cli_writes_bop_csv_metrics_and_overlays(dataset, tiny_models, tmp_path, capsys):
    from pipelines.evaluate import main

    ref, rank = tiny_models
    out = tmp_path / "eval"
    rc = main(["--dataset", str(dataset), "--refiner", str(ref), "--ranker", str(rank), "--out", str(out),
               "--max-targets", "3", "--n-views", "6", "--n-inplane", "2", "--iterations", "1", "--overlays", "1"])
    assert rc == 0
    device = "cuda" if torch.cuda.is_available() else "cpu"  # --device auto
    printed = capsys.readouterr().out
    assert f"estimating 3 target(s) of {dataset.name}-scenes on {device} (device auto: " in printed
    assert "12 hypotheses (6 views x 2 in-plane) x 1 refinement iteration(s) each" in printed
    assert "[3/3] scene" in printed and "ADD-S" in printed  # per-image lines with the running ADD-S (no tty)
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["settings"]["device"].startswith(device)
    assert summary["mode"] == "estimation" and summary["n_targets"] == 3 and summary["n_estimated"] == 3
    m = summary["metrics"]
    for key in ("ADD_AUC", "ADD-S_AUC", "ADD_0.1d", "ADD-S_0.1d", "AR_VSD", "AR_MSSD", "AR_MSPD", "AR"):
        assert 0.0 <= m[key] <= 1.0, key
    assert m["AR"] == pytest.approx((m["AR_VSD"] + m["AR_MSSD"] + m["AR_MSPD"]) / 3)
    rows = read_bop_csv(out / summary["csv"])
    assert len(rows) == 3 and summary["csv"] == f"fpsynth_{dataset.name}-scenes.csv"
    with open(out / summary["csv"], newline="") as f:
        raw = list(csv.DictReader(f))
    ds = BopDataset(dataset)
    targets = ds.targets()[:3]
    for row, r, t in zip(rows, raw, targets):
        assert (row["scene_id"], row["im_id"], row["obj_id"]) == (t.scene_id, t.im_id, t.obj_id)
        R = row["T_cam_obj"][:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert 0 < row["T_cam_obj"][2, 3] < 5.0 and row["time"] > 0
        assert all(np.isfinite(float(x)) for x in r["t"].split())
    # the time column is per image: equal for the estimates of one image
    per_image = {}
    for row in rows:
        per_image.setdefault((row["scene_id"], row["im_id"]), set()).add(row["time"])
    assert all(len(v) == 1 for v in per_image.values())
    assert (out / "per_object.md").read_text().startswith("| obj_id | n |")
    assert set(summary["per_object"]) == {str(t.obj_id) for t in targets}
    assert len(list((out / "overlays").glob("*.png"))) == 1
    assert len((out / "errors.csv").read_text().splitlines()) == 4


def test_evaluate_with_a_detections_file(dataset, tiny_models, tmp_path):
    ds = BopDataset(dataset)
    targets = ds.targets()[:2]
    dets = []
    for t in targets:
        ins = ds.image(t.scene_id, t.im_id)["instances"][t.inst]
        dets.append({"scene_id": t.scene_id, "image_id": t.im_id, "category_id": t.obj_id, "score": 0.9,
                     "bbox": ins["bbox_visib"], "time": 0.01})
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    ref, rank = tiny_models
    s = evaluate(dataset, ref, rank, tmp_path / "out", detections=tmp_path / "dets.json", max_targets=3, n_views=6,
                 n_inplane=2, iterations=1, max_overlays=0)
    # the first two targets have detections; the third has none and counts as a failure
    assert s["n_targets"] == 3 and s["n_estimated"] == 2
    assert len(s["failures"]) == 1 and "no detection" in s["failures"][0]
    assert len(read_bop_csv(tmp_path / "out" / s["csv"])) == 2


def test_evaluate_estimation_on_the_val_split_recovers_poses(sequence, tmp_path, capsys):
    (sequence / "objects.json").write_text(json.dumps({"objects": {"1": {"split": "train"}, "2": {"split": "val"}}}))
    s = evaluate(sequence, None, None, tmp_path / "est", estimator=_standin_estimator(), split="val", max_targets=2,
                 max_overlays=1, progress=True)
    bar = capsys.readouterr().err  # tqdm over targets with the running ADD-S
    assert "2/2" in bar and "ADD-S" in bar and "AUC" in bar
    assert set(s["per_object"]) == {"2"} and s["n_targets"] == 2 and s["n_estimated"] == 2
    m = s["metrics"]
    assert m["ADD-S_0.1d"] == 1.0 and m["ADD-S_AUC"] > 0.95 and m["rot_err_deg_median"] < 2.0
    with pytest.raises(ValueError, match="no object has split 'test'"):
        evaluate(sequence, None, None, tmp_path / "x", estimator=_standin_estimator(), split="test")


def test_evaluate_reads_a_real_bop_layout(sequence, tmp_path):
    """A BOP challenge folder: test/ scenes without our inst/ and gt_info, targets from test_targets_bop19.json."""
    import shutil

    root = tmp_path / "bopds"
    shutil.copytree(sequence / "models", root / "models")
    shutil.copytree(sequence / "scenes" / "000000", root / "test" / "000048")
    shutil.rmtree(root / "test" / "000048" / "inst")
    (root / "test" / "000048" / "scene_gt_info.json").unlink()
    (root / "test_targets_bop19.json").write_text(json.dumps([{"scene_id": 48, "im_id": 3, "obj_id": 2, "inst_count": 1}]))
    s = evaluate(root, None, None, tmp_path / "out", estimator=_standin_estimator(), max_overlays=0)  # 6 deg off the grid: ICP closes it
    assert s["dataset"] == "bopds-test" and s["n_targets"] == 1 and s["n_estimated"] == 1
    (row,) = read_bop_csv(tmp_path / "out" / "fpsynth_bopds-test.csv")
    assert (row["scene_id"], row["im_id"], row["obj_id"]) == (48, 3, 2)
    assert s["metrics"]["ADD-S_0.1d"] == 1.0


def test_evaluate_tracking_on_a_sequence(sequence, tmp_path):
    s = evaluate(sequence, None, None, tmp_path / "track", estimator=_standin_estimator(128), track=True,
                 max_overlays=2)
    assert s["mode"] == "tracking" and s["n_targets"] == 2 * 5  # 2 objects x frames 1..5
    assert len(s["per_frame"]) == 5 and s["tracking_hz"] > 0
    m = s["metrics"]
    assert m["ADD-S_AUC"] > 0.95 and m["ADD_0.1d"] == 1.0 and m["rot_err_deg_median"] < 2.0
    assert m["trans_err_mm_median"] < 3.0
    rows = read_bop_csv(tmp_path / "track" / s["csv"])
    assert len(rows) == 10 and {r["im_id"] for r in rows} == {1, 2, 3, 4, 5}
    assert len(list((tmp_path / "track" / "overlays").glob("*.png"))) == 2
    assert math.isfinite(s["per_frame"][-1]["adds_mean_mm"])


def test_evaluate_estimates_with_the_given_mesh_and_scores_on_the_dataset_model(sequence, tmp_path):
    """models= (evaluate.py --model, a reconstruction): the estimator gets that mesh, the errors use the dataset's.
    Object 1 given 2 cm off its own frame: the estimate aligns the shifted mesh, so it is 2 cm off the truth."""
    shifted = asymmetric_mesh()
    shifted.apply_translation([0.02, 0.0, 0.0])
    kw = dict(estimator=_standin_estimator(), max_targets=2, max_overlays=0)
    own = evaluate(sequence, None, None, tmp_path / "own", **kw)
    other = evaluate(sequence, None, None, tmp_path / "other", models={1: shifted}, **kw)
    assert own["per_object"]["1"]["trans_err_mm_median"] < 3.0
    assert 15.0 < other["per_object"]["1"]["trans_err_mm_median"] < 25.0
    assert other["per_object"]["2"]["trans_err_mm_median"] == pytest.approx(own["per_object"]["2"]["trans_err_mm_median"])
    assert other["settings"]["estimate_models"] == [1]


def test_tracks_follow_their_instance_when_an_object_enters_the_frustum():
    """scene_gt.json lists the frustum's objects per frame, so an object entering the view shifts the positions of
    the others: tracks are matched by obj_id and nearest translation, not by position."""
    from inference.eval_run import match_instances

    def ins(obj_id, x):
        T = np.eye(4)
        T[:3, 3] = [x, 0.0, 0.5]
        return {"obj_id": obj_id, "T_cam_obj": T}

    first = [ins(42, 0.0), ins(22, 0.1), ins(42, 0.2)]
    last = {i: e["T_cam_obj"] for i, e in enumerate(first)}
    obj_ids = {i: e["obj_id"] for i, e in enumerate(first)}
    later = [ins(42, 0.01), ins(19, 0.3), ins(22, 0.11), ins(42, 0.19)]  # obj 19 came into view at position 1
    assert match_instances(last, obj_ids, later) == {0: 0, 1: 2, 2: 3}
    assert match_instances(last, obj_ids, [ins(42, 0.21)]) == {2: 0}  # the others left the frustum


def _real_bop_copy(sequence, root, distort=None):
    """``sequence`` as a BOP challenge folder (test/000048, no gt_info); ``distort(R) -> R'`` rewrites every
    ground-truth rotation of scene_gt.json."""
    import shutil

    shutil.copytree(sequence / "models", root / "models")
    shutil.copytree(sequence / "scenes" / "000000", root / "test" / "000048")
    shutil.rmtree(root / "test" / "000048" / "inst")
    (root / "test" / "000048" / "scene_gt_info.json").unlink()
    if distort is not None:
        path = root / "test" / "000048" / "scene_gt.json"
        gts = json.loads(path.read_text())
        for view in gts.values():
            for g in view:
                g["cam_R_m2c"] = distort(np.asarray(g["cam_R_m2c"]).reshape(3, 3)).ravel().tolist()
        path.write_text(json.dumps(gts))
    return root


def test_ground_truth_rotations_off_so3_are_projected_and_evaluate_as_their_orthonormal_copy(sequence, tmp_path):
    """LM-O's scene_gt.json rotations are orthonormal to about 1e-2 only: the reader projects them onto SO(3),
    warns once with the largest deviation, and evaluation (VSD renders the ground truth) gives the metrics of a
    copy whose rotations were orthonormalised beforehand."""
    from geometry.se3 import orthonormalize

    E = np.array([[0.005, 0.002, -0.001], [0.002, -0.004, 0.003], [-0.001, 0.003, 0.002]])  # max |R'^T R' - I| ~ 1e-2

    def off(R):
        return R @ (np.eye(3) + E)

    deviating = _real_bop_copy(sequence, tmp_path / "lmo", off)
    clean = _real_bop_copy(sequence, tmp_path / "lmo_clean", lambda R: orthonormalize(off(R)))
    kw = dict(estimator=_standin_estimator(), max_targets=3, max_overlays=1, min_visib_fract=0.0)
    with pytest.warns(UserWarning, match=r"12 ground-truth rotation\(s\) .* not orthonormal \(max \|R\^T R - I\| = "
                                         r"1\.[0-9]+e-02\); projected onto SO\(3\)") as caught:
        got = evaluate(deviating, None, None, tmp_path / "out", **kw)
    assert sum("not orthonormal" in str(w.message) for w in caught) == 1
    want = evaluate(clean, None, None, tmp_path / "out_clean", **kw)
    assert got["n_estimated"] == want["n_estimated"] == 3
    assert got["gt_rotations_projected"]["count"] == 12 and want["gt_rotations_projected"] is None
    for key, value in want["metrics"].items():
        assert got["metrics"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
