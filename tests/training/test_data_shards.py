"""Streaming stages on in-memory lists, and shard splitting across ranks and DataLoader workers."""
from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import torch

from dataset.shards import sample_key, write_shard
from training.data.shards import (Consumer, batched, current_consumer, decode, epoch_shards, expand, list_shards,
                                  read_tasks, resampled_shards, shuffle)


def _consumers(world, workers):
    return [Consumer(r, world, w, workers) for r in range(world) for w in range(workers)]


@pytest.mark.parametrize("n_shards,world,workers", [(12, 2, 2), (7, 3, 2), (5, 1, 1), (3, 2, 2)])
def test_epoch_split_reads_every_shard_once_per_epoch(n_shards, world, workers):
    urls = [f"s{i}.tar" for i in range(n_shards)]
    seen = Counter()
    firsts = set()
    for c in _consumers(world, workers):
        tasks = list(epoch_shards(urls, c, seed=3, epochs=2))
        if tasks:
            firsts.add(tasks[0].url)
        for t in tasks:
            # Fewer shards than consumers: each consumer reads every shard, 1/C of its samples.
            seen[(t.epoch, t.url, t.sample_slot, t.sample_stride)] += 1
    for epoch in (0, 1):
        for u in urls:
            share = [k for k in seen if k[0] == epoch and k[1] == u]
            C = world * workers
            if n_shards >= C:
                assert len(share) == 1 and share[0][3] == 1 and seen[share[0]] == 1
            else:
                assert sorted(k[2] for k in share) == list(range(C)) and all(k[3] == C for k in share)


def test_epoch_order_changes_per_epoch_and_is_shared():
    urls = [f"s{i}.tar" for i in range(20)]
    c = Consumer(0, 1, 0, 1)
    tasks = list(epoch_shards(urls, c, seed=0, epochs=2))
    e0 = [t.url for t in tasks if t.epoch == 0]
    e1 = [t.url for t in tasks if t.epoch == 1]
    assert sorted(e0) == sorted(urls) == sorted(e1) and e0 != e1
    assert e0 == [t.url for t in epoch_shards(urls, c, seed=0, epochs=1)]


def test_resampled_streams_are_seeded_per_consumer():
    urls = [f"s{i}.tar" for i in range(10)]
    a = [t.url for t in resampled_shards(urls, Consumer(0, 2, 0, 2), seed=1, count=200)]
    b = [t.url for t in resampled_shards(urls, Consumer(0, 2, 1, 2), seed=1, count=200)]
    c = [t.url for t in resampled_shards(urls, Consumer(1, 2, 0, 2), seed=1, count=200)]
    assert a == [t.url for t in resampled_shards(urls, Consumer(0, 2, 0, 2), seed=1, count=200)]
    assert a != b and a != c and b != c
    assert set(a) == set(urls)  # with replacement, all shards come up


def test_shuffle_is_a_permutation_and_mixes():
    rng = np.random.default_rng(0)
    items = list(range(100))
    out = list(shuffle(items, 16, rng))
    assert sorted(out) == items and out != items
    assert list(shuffle(items, 1, rng)) == items
    assert sorted(shuffle(items[:5], 16, rng)) == items[:5]  # buffer larger than the stream: drained


def test_batched_groups_and_drops_last():
    assert list(batched(range(7), 3, list)) == [[0, 1, 2], [3, 4, 5]]
    assert list(batched(range(7), 3, list, drop_last=False))[-1] == [6]


def test_decode_and_expand_error_policies():
    good = {"__key__": "a"}
    bad = {"__key__": "b"}

    def decoder(s):
        if s["__key__"] == "b":
            raise ValueError("corrupt")
        return {"__key__": s["__key__"]}

    with pytest.raises(ValueError, match="corrupt"):
        list(decode([good, bad], "raise", decoder))
    assert [v["__key__"] for v in decode([bad, good], "skip", decoder)] == ["a"]
    make = lambda v, rng: [v["__key__"]] * 2  # noqa: E731
    assert list(expand([{"__key__": "x"}, {"__key__": "y"}], make, np.random.default_rng(0))) == ["x", "x", "y", "y"]


# ------------------------------------------------------------------ real tar shards, real DataLoader workers

def _write_shards(root, n_shards, per_shard):
    keys = []
    for s in range(n_shards):
        samples = []
        for v in range(per_shard):
            key = sample_key(s, v)
            keys.append(key)
            samples.append({"__key__": key, "meta.json": json.dumps({"scene_id": s, "view_id": v}).encode()})
        write_shard(root / f"train-{s:06d}.tar", samples)
    return keys


class _KeyStream(torch.utils.data.IterableDataset):
    """The shard stages of training.data.pipeline.ShardStream, yielding (rank, worker, epoch, key)."""

    def __init__(self, urls, rank, world):
        self.urls, self.rank, self.world = urls, rank, world

    def __iter__(self):
        c = current_consumer(self.rank, self.world)
        for s in read_tasks(epoch_shards(self.urls, c, seed=0, epochs=2)):
            yield c.rank, c.worker, s["__epoch__"], s["__key__"]


@pytest.mark.parametrize("n_shards", [6, 2])
def test_dataloader_workers_and_ranks_cover_each_sample_once_per_epoch(tmp_path, n_shards):
    keys = _write_shards(tmp_path, n_shards, 3)
    urls = list_shards(tmp_path)
    assert len(urls) == n_shards
    got = []
    for rank in range(2):
        loader = torch.utils.data.DataLoader(_KeyStream(urls, rank, 2), batch_size=None, num_workers=2,
                                             multiprocessing_context="fork")
        got += [tuple(x) for x in loader]
    assert {(r, w) for r, w, _, _ in got} == {(0, 0), (0, 1), (1, 0), (1, 1)}
    for epoch in (0, 1):
        assert sorted(k for _, _, e, k in got if e == epoch) == sorted(keys)


def test_list_shards_errors_when_empty(tmp_path):
    with pytest.raises(FileNotFoundError, match="no shards"):
        list_shards(tmp_path)
