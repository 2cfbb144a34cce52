"""The learning benchmark's report reads its numbers plainly, and the recipe it and the demo train with is the one
the docs describe (``configs/recipe/small.yaml``)."""
from __future__ import annotations

import json
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipelines.demo import DEMO
from pipelines.learning_benchmark import BENCHMARK, recipe_polish, recipe_steps
from pipelines.learning_report import plain_reading, write_report
from training.config import check_train_config

ROOT = Path(__file__).resolve().parents[2]


def _refine(rot: tuple[float, float], trans: tuple[float, float]) -> dict:
    return {"refiner_rot_deg_median@0": rot[0], "refiner_rot_deg_median@3": rot[1],
            "refiner_trans_mm_median@0": trans[0], "refiner_trans_mm_median@3": trans[1]}


def test_plain_reading_says_whether_rotation_and_translation_were_learned():
    lines = plain_reading(_refine((9.6, 9.9), (31.0, 9.0)), {"ranker_top1": 0.22, "ranker_chance": 0.2})
    assert lines[0].startswith("- Rotation: 9.60 -> 9.90 deg") and "not learned: higher" in lines[0]
    assert lines[1].startswith("- Translation: 31.00 -> 9.00 mm") and lines[1].endswith("(-71 %): learned.")
    assert "1.1x as often as chance (barely better than chance)" in lines[2]
    small_gain = plain_reading(_refine((10.0, 9.5), (30.0, 29.0)), {})
    assert len(small_gain) == 2 and all("not learned at this budget" in x for x in small_gain)
    assert "learned." in plain_reading(_refine((10.0, 5.0), (30.0, 10.0)), {})[0]


def test_the_demo_and_the_benchmark_train_the_recipe_the_docs_describe():
    recipe = OmegaConf.load(ROOT / "configs" / "recipe" / "small.yaml")
    size = recipe.model.refiner.args.input_size
    assert recipe.model.ranker.args.input_size == size
    doc = (ROOT / "docs" / "learning_result.md").read_text()
    assert f"{size}x{size} crops" in doc
    for stage in ("refine", "polish", "rank"):
        assert f"{recipe_steps(stage)} steps" in doc, stage
    assert f"{BENCHMARK['train_scenes']} training scenes x {BENCHMARK['train_cameras']} views" in doc
    assert DEMO["refine_steps"] and DEMO["rank_steps"]  # the demo's own, smaller budget of the same recipe
    assert "recipe=small" in (ROOT / "pipelines" / "learning_benchmark.py").read_text()


def test_the_polish_stage_composes_a_valid_refiner_config_through_two_iterations():
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=["stage=refine", "recipe=small", "init.refiner=refine/last.pt",
                                          *recipe_polish()])
    check_train_config(cfg)
    assert cfg.stage.iterations == 2 and cfg.trainer.optimizer.lr < 2.0e-4  # a fine-tune, below the recipe's lr
    assert DEMO["polish_steps"] == 0 and BENCHMARK["polish_steps"] is None  # the benchmark: the recipe's steps


def _rows(path: Path, rows: list[dict]) -> None:
    path.mkdir(parents=True)
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def _refiner_val(step: int, rot3: float) -> dict:
    return {"step": step, "split": "val", "refiner_rot_deg_median@0": 9.6, "refiner_rot_deg_median@1": 6.1,
            "refiner_rot_deg_median@3": rot3, "refiner_trans_mm_median@0": 31.6, "refiner_trans_mm_median@1": 10.0,
            "refiner_trans_mm_median@3": 6.0, "refiner_count": 256}


def test_the_report_reads_the_exported_refiner_of_the_polish_stage_and_each_runs_loop_time(tmp_path):
    for name in ("train", "heldout"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "dataset.json").write_text(json.dumps({"counts": {"scenes": 2, "images": 4}}))
    runs = tmp_path / "runs"
    train_row = {"split": "train", "loss": 0.5}
    _rows(runs / "refine", [{**train_row, "step": 10, "time": 2873.6}, _refiner_val(10, 4.89)])
    _rows(runs / "polish", [{**train_row, "step": 4, "time": 315.4}, _refiner_val(4, 4.64)])
    _rows(runs / "rank", [{**train_row, "step": 8, "time": 772.2}])
    timings = {"refine": 0.4, "polish": 330.0, "rank": 0.2}
    text = write_report(tmp_path, tmp_path / "train", tmp_path / "heldout", {}, timings).read_text()
    assert "The exported refiner: the polish stage's" in text
    assert "| all | 256 | 9.60 | 6.10 (-36 %) | 4.64 (-52 %) |" in text  # the polish run's row, not refine's 4.89
    assert "- Rotation: 9.60 -> 4.64 deg after 3 iterations (-52 %): learned." in text
    assert "| refine | 0 | 2874 |" in text and "| polish | 330 | 315 |" in text and "| rank | 0 | 772 |" in text
    assert (tmp_path / "learning_curves.png").stat().st_size > 0
