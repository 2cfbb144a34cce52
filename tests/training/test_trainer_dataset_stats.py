"""The epoch estimate counts what the data pipeline actually yields: the dataset layer's labels filtered by the
training InstanceFilter (min_in_image_fract and the object split included)."""
from __future__ import annotations

import math

import pytest

from training.data import build_loader, load_data_config
from training.trainer.dataset_stats import estimate_steps_per_epoch

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _examples_of_one_epoch(cfg) -> int:
    loader = build_loader(cfg, num_workers=0)
    loader.stream.renderer = loader.renderer = None  # counting only
    return sum(len(b["key"]) for b in loader)


@pytest.mark.parametrize("overrides", [[], ["instances.min_in_image_fract=0"], ["instances.object_split=train"],
                                       ["instances.max_per_view=1", "instances.min_in_image_fract=0"]])
def test_estimate_equals_the_examples_one_epoch_yields(dataset, overrides):
    cfg = load_data_config([f"root={dataset}", "crop_size=32", "batch_size=1", "shards.resample=false",
                            "shards.epochs=1", "shuffle.views=0", "shuffle.examples=0", "augment.enabled=false",
                            "instances.min_px_count_visib=30", *overrides])
    n = _examples_of_one_epoch(cfg)
    assert n > 0
    for batch in (1, 3):
        assert estimate_steps_per_epoch(cfg, batch) == max(1, math.ceil(n / batch))


def test_truncated_instances_are_not_counted(dataset):
    """The tiny dataset has instances cut by the image border: a filter that wants all of an object's points
    in the image keeps fewer, and the estimate is still what one epoch yields."""
    base = [f"root={dataset}", "crop_size=32", "batch_size=1", "shards.resample=false", "shards.epochs=1",
            "shuffle.views=0", "shuffle.examples=0", "augment.enabled=false", "instances.min_px_count_visib=10",
            "instances.min_visib_fract=0"]
    strict_cfg = load_data_config([*base, "instances.min_in_image_fract=0.99"])
    strict = estimate_steps_per_epoch(strict_cfg, 1)
    loose = estimate_steps_per_epoch(load_data_config([*base, "instances.min_in_image_fract=0"]), 1)
    assert strict < loose
    assert strict == _examples_of_one_epoch(strict_cfg)
