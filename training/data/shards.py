"""Streaming stages over webdataset shards: shard assignment, tar reading, shuffling, decoding, batching.

Every stage is a small generator over plain dicts, chained by :mod:`training.data.pipeline` and
unit-tested on in-memory lists. Randomness is an explicit ``numpy.random.Generator``.

Shard assignment, for the consumer ``c = rank * num_workers + worker`` of
``C = world_size * num_workers`` (DDP ranks x DataLoader workers):

* :func:`epoch_shards` (``resample: false``): epoch ``e`` permutes the shard list with a generator
  seeded by (seed, e), identically on every consumer, and consumer ``c`` takes shards
  ``c, c + C, c + 2C, ...`` of it. So every shard is read exactly once per epoch across all
  consumers. With fewer shards than consumers, every consumer reads every shard and keeps the
  samples ``i`` (running index within the epoch) with ``i % C == c`` instead: each sample is
  still read once per epoch, and the consumers get equal shares.
* :func:`resampled_shards` (``resample: true``, MegaPose-style): each consumer draws shards with
  replacement from its own generator seeded by (seed, rank, worker); an endless stream.

Tar files are opened by ``dataset.remote.open_shard`` (local paths, and the URLs of a dataset that is read
from object storage or HTTP) and read by webdataset's tar iterators; samples are dicts of bytes as
``dataset.shards`` writes them (``__key__``, ``rgb.jpg``, ``depth.png``, ``inst.png``,
``meta.json``) and are decoded by :func:`dataset.shards.decode_sample`.
"""
from __future__ import annotations

import fnmatch
import glob
import itertools
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal, Sequence

import numpy as np

from dataset import remote
from dataset.shards import ShardIndex, decode_sample

log = logging.getLogger(__name__)

ErrorPolicy = Literal["raise", "warn", "skip"]


@dataclass(frozen=True)
class ShardTask:
    """Read ``url`` in ``epoch``; keep the samples ``i`` with ``i % sample_stride == sample_slot`` (see read_tasks)."""

    url: str
    epoch: int = 0
    sample_slot: int = 0
    sample_stride: int = 1


@dataclass(frozen=True)
class Consumer:
    """Where a data stream runs: DDP ``rank`` of ``world_size``, DataLoader ``worker`` of ``num_workers``."""

    rank: int = 0
    world_size: int = 1
    worker: int = 0
    num_workers: int = 1

    @property
    def index(self) -> int:
        return self.rank * self.num_workers + self.worker

    @property
    def count(self) -> int:
        return self.world_size * self.num_workers


def current_consumer(rank: int | None = None, world_size: int | None = None) -> Consumer:
    """The calling process's consumer: rank/world from the arguments (the trainer passes its ``DistContext``'s),
    else torch.distributed when initialised, else a single process (0 of 1); worker from
    ``torch.utils.data.get_worker_info()``."""
    if rank is None or world_size is None:
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            rank, world_size = dist.get_rank(), dist.get_world_size()
        else:
            rank, world_size = 0, 1
    if not 0 <= rank < world_size:
        raise ValueError(f"rank must lie in [0, world_size={world_size}), got {rank}")
    import torch.utils.data

    info = torch.utils.data.get_worker_info()
    worker, num_workers = (info.id, info.num_workers) if info is not None else (0, 1)
    return Consumer(rank, world_size, worker, num_workers)


def list_shards(shards_dir: str | os.PathLike, pattern: str = "*.tar") -> list[str]:
    """Sorted shard paths ``shards_dir/pattern`` (hidden temporary files skipped); error when none. The
    ``shards/`` of a dataset URL's mirror gives the shards its index lists, where they are read
    (``dataset.remote.shard_locations``)."""
    if remote.source(Path(shards_dir).parent) is not None:
        index = ShardIndex.load(shards_dir)
        paths = remote.shard_locations(Path(shards_dir).parent, sorted(n for n in index.shards
                                                                       if fnmatch.fnmatch(n, pattern)))
    else:
        paths = sorted(p for p in glob.glob(str(Path(shards_dir) / pattern)) if not Path(p).name.startswith("."))
    if not paths:
        raise FileNotFoundError(f"no shards match {Path(shards_dir) / pattern} (data.shards.pattern)")
    return paths


# ---------------------------------------------------------------------------------------- shard streams

def epoch_shards(urls: Sequence[str], consumer: Consumer, seed: int = 0,
                 epochs: int | None = None, start_epoch: int = 0) -> Iterator[ShardTask]:
    """Each epoch's share of the shards for ``consumer`` (module docstring); ``epochs=None``: forever."""
    if not urls:
        raise ValueError("epoch_shards: no shard urls")
    c, C = consumer.index, consumer.count
    for epoch in itertools.count(start_epoch) if epochs is None else range(start_epoch, start_epoch + epochs):
        order = np.random.default_rng([seed, epoch]).permutation(len(urls))
        if len(urls) >= C:
            for j in order[c::C]:
                yield ShardTask(str(urls[j]), epoch)
        else:
            for j in order:
                yield ShardTask(str(urls[j]), epoch, sample_slot=c, sample_stride=C)


def resampled_shards(urls: Sequence[str], consumer: Consumer, seed: int = 0, count: int | None = None,
                     pass_index: int = 0) -> Iterator[ShardTask]:
    """Shards drawn with replacement, ``count`` of them (None: forever), seeded by (seed, rank, worker, pass)."""
    if not urls:
        raise ValueError("resampled_shards: no shard urls")
    rng = np.random.default_rng([seed, consumer.rank, consumer.worker, pass_index, 0x5EED])
    for _ in itertools.count() if count is None else range(count):
        yield ShardTask(str(urls[int(rng.integers(len(urls)))]))


# ---------------------------------------------------------------------------------------- samples

def _handle(policy: ErrorPolicy, exc: Exception, what: str) -> None:
    if policy == "raise":
        raise exc
    if policy == "warn":
        log.warning("skipping %s: %s", what, exc)


def read_tasks(tasks: Iterable[ShardTask], errors: ErrorPolicy = "raise") -> Iterator[dict[str, Any]]:
    """Samples (dicts of bytes plus ``__url__`` and ``__epoch__``) of each task's tar file.

    A task with ``sample_stride > 1`` keeps the samples whose running index within its epoch
    (counted over that epoch's tasks in order, which every consumer sees alike) is
    ``sample_slot`` modulo ``sample_stride``, so consumers share the samples evenly.
    """
    import webdataset as wds

    epoch, index = None, 0
    for task in tasks:
        if task.epoch != epoch:
            epoch, index = task.epoch, 0
        try:
            with remote.open_shard(task.url) as stream:  # a path or a URL (dataset.remote)
                files = wds.tariterators.tar_file_expander([{"url": task.url, "stream": stream}])
                for sample in wds.tariterators.group_by_keys(files):
                    keep = index % task.sample_stride == task.sample_slot
                    index += 1
                    if keep:
                        sample["__epoch__"] = task.epoch
                        yield sample
        except Exception as exc:  # a corrupt or missing shard
            _handle(errors, exc, f"shard {task.url}")


def decode(samples: Iterable[dict[str, Any]], errors: ErrorPolicy = "raise",
           decoder: Callable[[dict], dict] = decode_sample) -> Iterator[dict[str, Any]]:
    """Decoded views (``rgb``, ``depth``, ``inst``, ``meta``, ``__key__``) of byte samples."""
    for sample in samples:
        try:
            view = decoder(sample)
        except Exception as exc:
            _handle(errors, exc, f"sample {sample.get('__key__', '?')} of {sample.get('__url__', '?')}")
            continue
        view["__url__"] = sample.get("__url__")
        yield view


def shuffle(src: Iterable[Any], bufsize: int, rng: np.random.Generator) -> Iterator[Any]:
    """Shuffle a stream through a buffer of ``bufsize`` items (0 or 1: pass through).

    The buffer first fills up; then each new input replaces a uniformly chosen buffered item,
    which is yielded. At the end the buffer is drained in random order, so every input comes out
    exactly once.
    """
    if bufsize <= 1:
        yield from src
        return
    buf: list[Any] = []
    for item in src:
        if len(buf) < bufsize:
            buf.append(item)
            continue
        j = int(rng.integers(bufsize))
        yield buf[j]
        buf[j] = item
    for j in rng.permutation(len(buf)):
        yield buf[j]


def expand(views: Iterable[dict[str, Any]], make: Callable[[dict, np.random.Generator], list[dict]],
           rng: np.random.Generator, errors: ErrorPolicy = "raise") -> Iterator[dict[str, Any]]:
    """Examples of each view: ``make(view, rng)`` returns a list (possibly empty) of examples."""
    for view in views:
        try:
            examples = make(view, rng)
        except Exception as exc:
            _handle(errors, exc, f"view {view.get('__key__', '?')}")
            continue
        yield from examples


def batched(src: Iterable[Any], batch_size: int, collate: Callable[[list[Any]], Any],
            drop_last: bool = True) -> Iterator[Any]:
    """``collate`` of consecutive groups of ``batch_size`` items (a short last group only without ``drop_last``)."""
    if batch_size < 1:
        raise ValueError(f"batched: batch_size must be >= 1, got {batch_size}")
    group: list[Any] = []
    for item in src:
        group.append(item)
        if len(group) == batch_size:
            yield collate(group)
            group = []
    if group and not drop_last:
        yield collate(group)
