"""The refiner learns to correct rotation, not only translation, on its own training images.

A guard for the whole rotation path (targets, update frame, crops, input normalisation, loss and its weight, the
recipe's schedule): a small refiner trained a few hundred steps on one tiny scene must at least halve the median
rotation error of fresh perturbed hypotheses of those same images, after 3 refinement iterations, as it does the
translation error. Before this test existed the recipe left rotation where it was while translation fell.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from training.train import train

ROOT = Path(__file__).resolve().parents[2]
FIT_SCENE = ["image.width=128", "image.height=96", "objects.count=[5,5]", "objects.size=[0.08,0.12]",
             "render.samples=4", "render.denoise=false", "cameras.count=8", "cameras.radius=[0.22,0.3]",
             "cameras.fx=[480,480]", "physics.max_seconds=6.0"]
"""One scene of 5 objects seen by 8 close cameras: objects about 40 px across at 128x96."""
FIT_STEPS = 700
"""Steps of the recipe: measured, rotation 8.8 -> 3.9 deg after 500 steps, 3.1 after 600 of a 900-step run, 1.9 at
900 (docs/learning_result.md, section 1); about 3 minutes on 2 idle cores."""

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_torch_thread")]


@pytest.fixture(scope="module")
def fit_scene(tiny_library, tmp_path_factory) -> Path:
    from datagen.generate import generate_dataset

    out = tmp_path_factory.mktemp("fit") / "d"
    summary = generate_dataset(out, 1, assets=tiny_library, preset="fast", overrides=FIT_SCENE, workers=1, seed=3,
                               split=None, progress=False)
    assert summary.done_now == 1, summary.lines()
    return out


def test_refiner_halves_rotation_and_translation_errors_on_its_training_images(fit_scene, tmp_path):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=[
            "recipe=small", "debug=default", f"data.root={fit_scene}", f"val_root={fit_scene}",
            f"out={tmp_path / 'fit'}", f"trainer.max_steps={FIT_STEPS}", "trainer.val_every=0",
            f"trainer.checkpoint_every={FIT_STEPS}",
            "data.batch_size=16", "data.instances.min_px_count_visib=200",
            "val.batch_size=16", "val.max_batches=4"])
    res = train(cfg)
    val = res["val"]
    before_rot, after_rot = val["refiner_rot_deg_median@0"], val["refiner_rot_deg_median@3"]
    before_trans, after_trans = val["refiner_trans_mm_median@0"], val["refiner_trans_mm_median@3"]
    assert val["refiner_count"] >= 10, val  # every instance the filters keep (16 of 40 on the machines tried)
    assert after_rot <= 0.5 * before_rot, (before_rot, after_rot, val)
    assert after_trans <= 0.5 * before_trans, (before_trans, after_trans, val)
