"""docs/dataset_format.md's webdataset example runs and keeps every depth bit; the stock decoder it warns about
really loses them."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import webdataset as wds

from dataset.shards import decode_sample, view_to_sample, write_shard

from tests.dataset.test_writers import _view

DOC = Path(__file__).resolve().parents[2] / "docs" / "dataset_format.md"


def _shard(tmp_path: Path) -> tuple[Path, dict]:
    view = _view(np.random.default_rng(5), 0)
    view["depth"][0, :4] = [0.0, 0.0254, 1.0, 6.5]  # small and large values need all 16 bits
    sample = view_to_sample(3, view)
    path = tmp_path / "train-000000.tar"
    write_shard(path, [sample])
    return path, decode_sample(sample)


def test_the_documented_example_keeps_depth_exact(tmp_path):
    path, want = _shard(tmp_path)
    section = DOC.read_text().split("### Reading shards with plain webdataset", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) == 5
    code = code.replace("out/dataset/shards/train-000000.tar", str(path))
    scope: dict = {}
    exec(compile(code, str(DOC), "exec"), scope)
    np.testing.assert_array_equal(scope["depth_m"].astype(np.float32), want["depth"])
    np.testing.assert_array_equal(scope["inst"], want["inst"])
    np.testing.assert_array_equal(scope["rgb"], want["rgb"])
    assert scope["meta"]["instances"] == want["meta"]["instances"]


def test_the_stock_decoder_loses_depth_bits(tmp_path):
    path, want = _shard(tmp_path)
    (s,) = list(wds.WebDataset(str(path), shardshuffle=False).decode("rgb8"))
    assert s["depth.png"].dtype == np.uint8  # what the document warns about
