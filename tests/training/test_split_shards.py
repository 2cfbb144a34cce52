"""Training on split shards (``dataset_tools.py split --shards``) sees only its own split's instances.

A view holds objects of both splits, so ``splits/train/*.tar`` carry every instance's labels and name the train
ones in ``meta["split_instances"]``; the training selection (``InstanceFilter``) must honour it, or training on
``splits/train`` would also train on the val objects.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dataset.layout import DatasetLayout
from dataset.shards import decode_sample, read_shard, shard_files
from training.data import ShardStream, list_shards, load_data_config
from training.data.examples import in_image_points
from training.data.pipeline import example_maker

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_torch_thread")]
SMALL = ["instances.min_px_count_visib=30", "augment.enabled=false", "crop_size=32", "shuffle.views=0",
         "shuffle.examples=0", "shards.resample=false", "shards.epochs=1", "batch_size=1", "loader.num_workers=0"]


@pytest.fixture(scope="module")
def split_dataset(dataset, tmp_path_factory) -> Path:
    """A copy of the shared dataset split by object (half of the assets held out) with per-split shards."""
    root = tmp_path_factory.mktemp("split") / "d"
    shutil.copytree(dataset, root)
    r = subprocess.run([sys.executable, str(ROOT / "pipelines" / "dataset_tools.py"), "split", "--dataset", str(root),
                        "--val-fraction", "0.5", "--shards"], capture_output=True, text=True, cwd=str(ROOT),
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return root


def _split_obj_ids(root: Path) -> dict[str, set[int]]:
    splits = json.loads(DatasetLayout(root).splits_file.read_text())
    return {name: set(ids) for name, ids in splits["obj_ids"].items()}


def test_split_shards_hold_the_other_split_as_occluders(split_dataset):
    """The premise: views of the train shards also label val objects (so a reader that ignored the split
    would train on them)."""
    ids = _split_obj_ids(split_dataset)
    assert ids["train"] and ids["val"] and not ids["train"] & ids["val"]
    seen = {int(ins["obj_id"]) for p in shard_files(DatasetLayout(split_dataset).split_shards("train"))
            for s in read_shard(p) for ins in decode_sample(s)["meta"]["instances"]}
    assert seen & ids["val"], "the train shards should show val objects in their views"


@pytest.mark.parametrize("split", ["train", "val"])
def test_examples_of_split_shards_are_of_that_split_only(split_dataset, split):
    ids = _split_obj_ids(split_dataset)
    cfg = load_data_config([f"root={split_dataset}", *SMALL])
    maker = example_maker(cfg)
    rng = np.random.default_rng(0)

    def points(obj_id: int) -> np.ndarray:
        return in_image_points(maker.models.load(obj_id).vertices)

    got, leaked_without_split = set(), set()
    for path in shard_files(DatasetLayout(split_dataset).split_shards(split)):
        for sample in read_shard(path):
            view = decode_sample(sample)
            got |= {int(e["obj_id"]) for e in maker(view, rng)}
            meta = dict(view["meta"])
            del meta["split_instances"]  # what a reader that ignores the split would select
            chosen = maker.instances.select(meta, rng, view["depth"].shape[::-1], points)
            leaked_without_split |= {int(meta["instances"][i]["obj_id"]) for i in chosen} - ids[split]
    assert got, f"no training examples from splits/{split}"
    assert got <= ids[split], f"examples of splits/{split} hold obj_ids of the other split: {sorted(got - ids[split])}"
    assert leaked_without_split, "without split_instances the other split's objects would be selected"


def test_a_stream_over_the_train_shards_yields_train_objects_only(split_dataset):
    """The streaming stages (``ShardStream``: tar reading, decoding, examples, batches) over ``splits/train``."""
    cfg = load_data_config([f"root={split_dataset}", *SMALL])
    stream = ShardStream(list_shards(DatasetLayout(split_dataset).split_shards("train")), example_maker(cfg),
                         batch_size=2, resample=False, epochs=1, shuffle_views=0, shuffle_examples=0)
    got = {int(o) for batch in stream for o in batch["obj_id"]}
    assert got and got <= _split_obj_ids(split_dataset)["train"]
