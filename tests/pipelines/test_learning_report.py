"""The learning benchmark's report reads its numbers plainly, and the recipe it and the demo train with is the one
the docs describe (``configs/recipe/small.yaml``)."""
from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from pipelines.demo import DEMO
from pipelines.learning_benchmark import BENCHMARK, recipe_steps
from pipelines.learning_report import plain_reading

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
    for stage in ("refine", "rank"):
        assert f"{recipe_steps(stage)} steps" in doc, stage
    assert f"{BENCHMARK['train_scenes']} training scenes x {BENCHMARK['train_cameras']} views" in doc
    assert DEMO["refine_steps"] and DEMO["rank_steps"]  # the demo's own, smaller budget of the same recipe
    assert "recipe=small" in (ROOT / "pipelines" / "learning_benchmark.py").read_text()
