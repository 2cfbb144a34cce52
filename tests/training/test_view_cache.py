"""The loader's view cache (``data.view_cache_mb``): a view read again is neither decoded nor depth-filtered again,
and the batches are the same, bit for bit, with and without it; the cache keeps to its size, least recently used
out first, and a worker's pickled copy starts empty."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

import training.data.examples as examples
from training.data import build_loader, load_data_config
from training.data.view_cache import ViewCache

pytestmark = pytest.mark.usefixtures("one_torch_thread")

PASSES = ["instances.min_px_count_visib=30", "shuffle.views=4", "shuffle.examples=8", "batch_size=4",
          "shards.resample=false", "shards.epochs=3", "crop_size=32"]
"""Three passes over the tiny dataset's shards, in epochs (every view read three times)."""


def _batches(dataset, cache_mb: float) -> list[dict]:
    cfg = load_data_config([f"root={dataset}", *PASSES, f"view_cache_mb={cache_mb}"])
    return list(build_loader(cfg, num_workers=0))


def test_views_read_again_come_from_the_cache_and_the_batches_do_not_change(dataset, monkeypatch):
    decoded = []
    real = examples.decode_sample
    monkeypatch.setattr(examples, "decode_sample", lambda s: decoded.append(s["__key__"]) or real(s))
    cached = _batches(dataset, 64)
    used = {k.rsplit("/", 1)[0] for b in cached for k in b["key"]}  # views that gave examples (and so were cached)
    assert used and all(decoded.count(v) == 1 for v in used)  # each decoded once, in its first pass only
    plain = _batches(dataset, 0)
    assert len(plain) == len(cached) > 0
    for a, b in zip(plain, cached):
        assert a.keys() == b.keys() and a["key"] == b["key"]
        for k, v in a.items():
            if isinstance(v, torch.Tensor):
                assert torch.equal(v, b[k]), k


def test_the_cache_keeps_to_its_size_least_recently_used_out_first():
    rgb, depth = np.zeros((4, 4, 3), np.uint8), torch.zeros(4, 4)  # 48 + 64 bytes
    cache = ViewCache(3 * 112)
    for key in "abc":
        cache.put(key, rgb, depth)
    assert cache.get("a") is not None  # a is now the most recently used
    cache.put("d", rgb, depth)
    assert cache.get("b") is None and {k for k in "acd" if cache.get(k) is not None} == set("acd")
    assert cache.bytes == 3 * 112 and len(cache) == 3
    cache.put("big", np.zeros((40, 40, 3), np.uint8), depth)  # larger than the whole cache: not kept
    assert cache.get("big") is None and len(cache) == 3
    copy = pickle.loads(pickle.dumps(cache))  # what a DataLoader worker gets
    assert len(copy) == 0 and copy.max_bytes == cache.max_bytes
    with pytest.raises(ValueError, match="max_bytes"):
        ViewCache(-1)
