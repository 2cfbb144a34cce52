"""Our results CSV scored by the BOP toolkit itself: its ``eval_calc_errors.py`` and ``eval_calc_scores.py``, run with
the arguments ``eval_bop19_pose.py`` gives them for MSSD and MSPD, reach the AR_MSSD and AR_MSPD of our
``metrics.json`` within 1e-3. Opt-in: set ``BOP_TOOLKIT_DIR`` to a checkout of https://github.com/thodan/bop_toolkit
(its readers need ``imageio`` and ``pypng``: put them on ``PYTHONPATH`` if they are not installed).

The dataset is made here without Blender and named as the toolkit knows it, ``lmo`` (its scene ids, object ids and
image size are the toolkit's ``dataset_params``): eight test meshes under LM-O's obj_ids in ``models/`` and
``models_eval/`` (the toolkit scores on the latter), two 640x480 views of ``test/000002`` rendered by our
renderer, ``test_targets_bop19.json``. Estimates come from a stand-in estimator (ICP refinement from a coarse grid
of hypotheses), whose errors spread across the thresholds. VSD is left out: the toolkit renders it with OpenGL.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dataset.bop import write_bop_scene
from dataset.models import models_info_entry, write_models_info
from dataset.ply import write_ply_model
from inference import NetInput, PoseEstimator, evaluate

from tests.inference.standins import AgreementRanker, ICPRefiner, asymmetric_mesh, bop_views, pose, small_rotation

TOOLKIT = os.environ.get("BOP_TOOLKIT_DIR")

pytestmark = pytest.mark.skipif(not TOOLKIT, reason="set BOP_TOOLKIT_DIR to a bop_toolkit checkout to score with it")

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
K = np.array([[572.4, 0.0, 325.3], [0.0, 572.4, 242.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
BOP19_THRESHOLDS = {"mssd": [f"{t:g}" for t in np.arange(0.05, 0.51, 0.05)],
                    "mspd": [f"{t:g}" for t in np.arange(5, 51, 5)]}
"""``eval_bop19_pose.py``'s ``correct_th`` per error type (fractions of the diameter; pixels at width 640)."""


def _meshes() -> tuple[list[trimesh.Trimesh], list[dict | None]]:
    rz, rx = np.diag([-1.0, -1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0, 1.0])
    cont = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    ell = asymmetric_mesh()
    small_ell = asymmetric_mesh()
    small_ell.apply_scale(0.7)
    meshes = [ell, trimesh.creation.box((0.1, 0.06, 0.04)), trimesh.creation.cylinder(0.03, 0.09, sections=40),
              trimesh.creation.cone(0.035, 0.08, sections=40), small_ell, trimesh.creation.box((0.07, 0.05, 0.03)),
              trimesh.creation.annulus(0.015, 0.035, 0.03, sections=40), trimesh.creation.box((0.05, 0.09, 0.06))]
    for m in meshes[1:]:
        if m is not small_ell:
            m.apply_translation(-m.bounds.mean(axis=0))
            m.visual.vertex_colors = np.tile([90, 160, 200, 255], (len(m.vertices), 1)).astype(np.uint8)
    cone = meshes[3]
    cone.apply_translation(-cone.bounds.mean(axis=0))
    syms = [None, {"symmetries_discrete": [rz.ravel(), rx.ravel()]}, cont, cont, None,
            {"symmetries_discrete": [rz.ravel()]}, cont, None]
    return meshes, syms


def _write_lmo(root: Path) -> Path:
    """A BOP dataset named ``lmo`` (module docstring); returns its folder."""
    meshes, syms = _meshes()
    entries = {}
    for folder in ("models", "models_eval"):
        (root / folder).mkdir(parents=True, exist_ok=True)
        for obj_id, m, sym in zip(LMO_IDS, meshes, syms):
            write_ply_model(root / folder / f"obj_{obj_id:06d}.ply", m.vertices, m.faces,
                            vertex_colors=np.asarray(m.visual.vertex_colors)[:, :3])
            entries[obj_id] = models_info_entry(m.vertices, sym)
        write_models_info(root / folder, entries)
    grid = [(x, y) for y in (-0.1, 0.1) for x in (-0.24, -0.08, 0.08, 0.24)]
    poses = np.stack([[pose(small_rotation([1.0, 0.4 * i - 1, 0.3 * v + 0.2], 25.0 * i + 40.0 * v + 10.0),
                            [x, y, 0.75 + 0.05 * ((i + v) % 3)]) for i, (x, y) in enumerate(grid)] for v in range(2)])
    write_bop_scene(root / "test" / "000002", bop_views(meshes, LMO_IDS, poses, K, SIZE), rgb_format="png")
    targets = [{"scene_id": 2, "im_id": v, "obj_id": i, "inst_count": 1} for v in range(2) for i in LMO_IDS]
    shutil.rmtree(root / "test" / "000002" / "inst")
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return root


def _toolkit_average_recall(error_type: str, results: Path, csv_name: str, datasets: Path, eval_dir: Path) -> float:
    """What ``eval_bop19_pose.py`` computes for one error type: eval_calc_errors.py, then eval_calc_scores.py per
    threshold, and the mean of the recalls (its commands and arguments, run one by one)."""
    scripts = Path(TOOLKIT) / "scripts"
    env = {**os.environ, "BOP_PATH": str(datasets),
           "PYTHONPATH": os.pathsep.join([str(Path(TOOLKIT).resolve()), os.environ.get("PYTHONPATH", "")])}
    common = [f"--eval_path={eval_dir}", "--targets_filename=test_targets_bop19.json"]
    subprocess.run([sys.executable, str(scripts / "eval_calc_errors.py"), "--n_top=-1", f"--error_type={error_type}",
                    f"--result_filenames={csv_name}", "--renderer_type=vispy", f"--results_path={results}",
                    "--max_sym_disc_step=0.01", "--skip_missing=1", "--num_workers=1", f"--datasets_path={datasets}",
                    *common], check=True, env=env, capture_output=True)
    result_name = csv_name.rsplit(".", 1)[0]
    sign = f"error={error_type}_ntop=-1"
    recalls = []
    for th in BOP19_THRESHOLDS[error_type]:
        subprocess.run([sys.executable, str(scripts / "eval_calc_scores.py"), f"--error_dir_paths={result_name}/{sign}",
                        "--visib_gt_min=-1", f"--correct_th_{error_type}={th}", f"--datasets_path={datasets}",
                        *common], check=True, env=env, capture_output=True)
        found = list((eval_dir / result_name / sign).glob(f"scores_th={float(th):.3f}_min-visib=-1.000.json"))
        assert len(found) == 1, sorted(p.name for p in (eval_dir / result_name / sign).iterdir())
        recalls.append(json.loads(found[0].read_text())["recall"])
    return float(np.mean(recalls))


@pytest.mark.timeout(3600)  # a minute on 2 idle cores
def test_the_bop_toolkit_scores_our_csv_as_metrics_json_does(tmp_path):
    root = _write_lmo(tmp_path / "datasets" / "lmo")
    est = PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2), NetInput(64, 1.1), n_views=6, n_inplane=2,
                        iterations=1)
    out = tmp_path / "eval"
    summary = evaluate(root, None, None, out, estimator=est, scenes_dir="test", max_overlays=0)
    assert summary["n_targets"] == 16 and summary["csv"] == "fpsynth_lmo-test.csv"
    ours = summary["metrics"]
    for error_type, key in (("mssd", "AR_MSSD"), ("mspd", "AR_MSPD")):
        theirs = _toolkit_average_recall(error_type, out, summary["csv"], tmp_path / "datasets",
                                         tmp_path / "toolkit_eval")
        print(f"{key}: ours {ours[key]:.4f}, the BOP toolkit's {theirs:.4f}")
        assert abs(theirs - ours[key]) <= 1e-3, (key, ours[key], theirs)
    assert 0.0 < ours["AR_MSSD"] < 1.0 or 0.0 < ours["AR_MSPD"] < 1.0  # errors across the thresholds
