"""``pipelines/bop_recipe.py`` end to end on a tiny budget: a BOP object set made by the test (mm models with
symmetries, camera.json, a test split rendered without Blender, test_targets_bop19.json) -> assets, PBR data,
refiner and ranker, export, evaluation on the test split, report; run again, every finished stage is reused."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dataset.bop import write_bop_scene

from tests.bop_set import bop_meshes, write_bop_objects
from tests.inference.standins import bop_views, pose, small_rotation

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_torch_thread")]

K = np.array([[110.0, 0.0, 63.5], [0.0, 110.0, 47.5], [0.0, 0.0, 1.0]])
SIZE = (128, 96)
TINY_GENERATE = ["targets.count=[3,3]", "objects.count=[2,2]", "cameras.count=2", "render.samples=4",
                 "render.denoise=false", "physics.max_seconds=8.0", "platform.size=[0.5,0.6]",
                 "drop.area_fraction=0.5", "writer.scenes_per_shard=2"]
TINY_TRAIN = ["debug=default", "model.refiner.args.input_size=64", "model.ranker.args.input_size=64",
              "data.instances.min_px_count_visib=30", "val.batch_size=1"]  # the validator keeps whole batches only


def write_bop_dataset_with_test_split(root):
    """``root``: the three objects of tests/bop_set.py, camera.json, test/000001 (two views of all three objects,
    rendered by the project's renderer) and test_targets_bop19.json naming two of the instances."""
    write_bop_objects(root)
    (root / "camera.json").write_text(json.dumps({"cx": 63.5, "cy": 47.5, "depth_scale": 0.1, "fx": 110.0,
                                                  "fy": 110.0, "height": 96, "width": 128}))
    meshes = bop_meshes()
    ids = sorted(meshes)
    # seen from 34 to 58 deg above each object's horizontal plane (its z up; scene_camera.json has no world frame)
    poses = np.stack([[pose(small_rotation([1, 0.3 * i, 0.2 * v], 125.0 + 15 * i + 10 * v),
                            [-0.09 + 0.09 * i, 0.01 * v, 0.45]) for i in range(len(ids))] for v in range(2)])
    write_bop_scene(root / "test" / "000001", bop_views([meshes[i] for i in ids], ids, poses, K, SIZE),
                    rgb_format="png")
    targets = [{"scene_id": 1, "im_id": 0, "obj_id": 7, "inst_count": 1},
               {"scene_id": 1, "im_id": 1, "obj_id": 3, "inst_count": 1}]
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return root


@pytest.mark.timeout(1800)  # two tiny scenes, two 4-step stages and two targets: 2 min idle, far more when busy
def test_bop_recipe_end_to_end_then_every_stage_reused(tiny_library, tmp_path, capsys):
    from pipelines.bop_recipe import main

    bop = write_bop_dataset_with_test_split(tmp_path / "tinybop")
    out = tmp_path / "recipe"
    argv = ["--bop", str(bop), "--out", str(out), "--scenes", "1", "--val-scenes", "1", "--train-minutes", "1",
            "--distractors", str(tiny_library), "--workers", "2", "--eval-views", "6", "--eval-inplane", "2",
            "--eval-iterations", "1"]
    argv += [x for g in TINY_GENERATE for x in ("--generate", g)] + [x for t in TINY_TRAIN for x in ("--train", t)]
    assert main(argv) == 0
    stages = ["targets", "distractors", "generate", "val", "refine", "rank", "export", "evaluate"]
    records = {s: json.loads((out / "recipe" / f"{s}.json").read_text()) for s in stages}
    manifest = json.loads((out / "pbr" / "dataset.json").read_text())
    assert manifest["camera"]["fx"] == 110.0 and manifest["camera_match"]["poses"] == 2  # the test split's targets
    assert records["refine"]["outputs"]["step"] == 4 and records["rank"]["outputs"]["step"] == 4
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert metrics["dataset"] == "tinybop-test" and metrics["n_targets"] == 2  # test_targets_bop19.json honoured
    rows = (out / "eval" / "fpsynth_tinybop-test.csv").read_text().splitlines()[1:]
    assert sorted((r.split(",")[1], r.split(",")[2]) for r in rows) == [("0", "7"), ("1", "3")]
    report = (out / "report.md").read_text()
    for part in ("## Objects", "| 12 |", "2 discrete", "## Time per stage", "learning_curves.png",
                 "## Evaluation on the real test split", "AR MSSD", "overlays/"):
        assert part in report, part
    assert (out / "learning_curves.png").is_file() and (out / "models" / "refiner" / "config.json").is_file()
    capsys.readouterr()

    mtimes = {p: p.stat().st_mtime_ns for p in [*(out / "recipe").glob("*.json"), out / "train" / "refine" /
                                                "checkpoints" / "last.pt", *(out / "pbr" / "scenes").rglob("*.json")]}
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for s in stages:
        assert f"=== {s}: reused" in printed, s
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # nothing redone, nothing rewritten
    assert "| refine |" in (out / "report.md").read_text() and "| reused |" in (out / "report.md").read_text()
