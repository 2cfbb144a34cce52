"""The training data pipeline assembled from ``configs/data/default.yaml``: shards -> device batches.

Per DataLoader worker (or the main process with ``num_workers = 0``), a :class:`ShardStream`
chains the stages of :mod:`training.data.shards` and :mod:`training.data.examples`::

    shard tasks (epoch split or resampled) -> tar samples -> shuffle(views) -> decode
      -> examples (filter, depth filters, hypotheses, crops, augment, targets) -> shuffle(examples)
      -> batches (training.data.batch.collate) -> [render hypotheses, when rendering in workers]

:class:`TrainLoader` wraps the ``torch.utils.data.DataLoader`` and yields batches on
``data.device``, rendering the hypotheses in the training process when ``render.where`` is
``main`` (the default for CUDA: one batched launch on the GPU). On CPU the default renders in the
workers, so rendering scales with ``loader.num_workers``.
"""
from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from dataset.layout import DatasetLayout
from dataset.reader import split_object_ids
from geometry.errors import ConfigError
from training.data.augment import AugmentSpec
from training.data.batch import collate, to_device
from posenet.depth import DepthFilterSpec
from training.data.examples import ExampleMaker, HypothesisSpec, InstanceFilter
from training.data.meshes import ObjectModels
from training.data.perturb import PerturbSpec
from training.data.render import HypothesisRenderer
from training.profile_config import MODE_ROLE, input_rules
from training.data.shards import (ErrorPolicy, batched, current_consumer, decode, epoch_shards, expand, list_shards,
                                  read_tasks, resampled_shards, shuffle)
from training.data.view_cache import ViewCache

CONFIG_PATH = Path(__file__).resolve().parents[2] / "configs" / "data" / "default.yaml"


def load_data_config(overrides: Sequence[str] = (), path: str | Path = CONFIG_PATH) -> DictConfig:
    """``configs/data/default.yaml`` with dotlist ``overrides`` (``["root=/data", "mode=rank"]``), no Hydra needed."""
    cfg = OmegaConf.load(path)
    return OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))


def instance_filter(cfg: DictConfig, root: str | Path | None = None) -> InstanceFilter:
    """The :class:`InstanceFilter` of a ``data`` config (``data.instances``; ``root`` overrides ``cfg.root``): the
    one selection both the examples and the epoch estimate (``training.trainer.dataset_stats``) apply."""
    ic = cfg.instances
    root = Path(root or cfg.root)
    return InstanceFilter(min_visib_fract=float(ic.min_visib_fract), min_px_count_visib=int(ic.min_px_count_visib),
                          min_depth=float(ic.min_depth),
                          obj_ids=(split_object_ids(root, ic.object_split, "data.instances.object_split")
                                   if ic.object_split else None),
                          max_per_view=ic.max_per_view, min_in_image_fract=float(ic.min_in_image_fract))


def example_maker(cfg: DictConfig, root: str | Path | None = None, mode: str | None = None) -> ExampleMaker:
    """The :class:`ExampleMaker` of a ``data`` config (``root`` and ``mode`` override ``cfg``)."""
    root = Path(root or cfg.root)
    mode = mode or cfg.mode
    if mode not in ("refine", "rank"):
        raise ConfigError(f"data.mode must be 'refine' or 'rank', got {mode!r}")
    m = cfg[mode]
    rules = input_rules(cfg, MODE_ROLE[mode])
    hyp = HypothesisSpec(mode=mode, perturb=PerturbSpec.from_config(m.perturb), crop_ratio=float(m.crop_ratio),
                         crop_size=int(cfg.crop_size), num_hypotheses=int(m.num_hypotheses) if mode == "rank" else 1,
                         positive_angle=math.radians(float(cfg.rank.positive_deg)),
                         min_positive=int(cfg.rank.min_positive), window=rules.window)
    depth = DepthFilterSpec(**OmegaConf.to_container(cfg.depth, resolve=True))
    cache_mb = float(cfg.get("view_cache_mb", 0) or 0)
    return ExampleMaker(ObjectModels(DatasetLayout(root).models), hyp, instance_filter(cfg, root), depth,
                        AugmentSpec.from_config(cfg.augment), xyz=rules.xyz,
                        cache=ViewCache(int(cache_mb * 2**20)) if cache_mb > 0 else None)


def hypothesis_renderer(cfg: DictConfig, root: str | Path | None = None,
                        device: str | None = None) -> HypothesisRenderer:
    """The :class:`HypothesisRenderer` of a ``data`` config on ``device`` (default ``cfg.device``): the profile's
    shading, and the xyz rule of the network ``data.mode`` feeds."""
    r = cfg.render
    rules = input_rules(cfg, MODE_ROLE.get(str(cfg.mode), "refiner"))
    return HypothesisRenderer(DatasetLayout(root or cfg.root).models, device=device or cfg.device, backend=r.backend,
                              size=int(cfg.crop_size), ambient=float(r.ambient), max_meshes=r.max_meshes,
                              clip=float(cfg.target.xyz_clip), shading=rules.shading, xyz=rules.xyz)


class ShardStream(torch.utils.data.IterableDataset):
    """Batches from shards for the consumer (rank, DataLoader worker) that iterates it.

    Args:
        urls: shard paths.
        maker: view -> examples.
        mode: ``"refine"`` or ``"rank"`` (collation).
        batch_size: examples per batch.
        seed: base seed; each consumer's generator is seeded by (seed, rank, worker, pass).
        resample: draw shards with replacement (endless) instead of epoch splitting.
        epochs: epoch mode only; None = endless.
        shuffle_views, shuffle_examples: buffer sizes (0: no shuffling).
        renderer: when given, batches are rendered here (in the worker), on the renderer's device.
        rank, world_size: DDP position; None: from torch.distributed when initialised, else 0 of 1.
        errors: ``"raise"``, ``"warn"`` or ``"skip"`` for bad shards, samples and views.
        positive_angle: radians, ranker positives.

    ``drop_last`` (True): a pass's short last batch is dropped (training steps keep one batch size); validation,
    which reads each example once, keeps it.
    """

    drop_last = True

    def __init__(self, urls: Sequence[str], maker: ExampleMaker, mode: str = "refine", batch_size: int = 32,
                 seed: int = 0, resample: bool = True, epochs: int | None = None, shuffle_views: int = 32,
                 shuffle_examples: int = 128, renderer: HypothesisRenderer | None = None, rank: int | None = None,
                 world_size: int | None = None, errors: ErrorPolicy = "raise",
                 positive_angle: float = math.radians(10.0)):
        super().__init__()
        self.urls = [str(u) for u in urls]
        self.maker, self.mode, self.batch_size, self.seed = maker, mode, int(batch_size), int(seed)
        self.resample, self.epochs = bool(resample), epochs
        self.shuffle_views, self.shuffle_examples = int(shuffle_views), int(shuffle_examples)
        self.renderer, self.rank, self.world_size, self.errors = renderer, rank, world_size, errors
        self.positive_angle = positive_angle
        self.epoch = 0  # bumped by TrainLoader per pass (reaches workers that are re-created each pass)
        self._passes = 0  # passes over this copy (counts in persistent workers and with num_workers=0)
        if errors not in ("raise", "warn", "skip"):
            raise ValueError(f"data.errors must be raise, warn or skip, got {errors!r}")

    def set_epoch(self, epoch: int) -> None:
        """Pass number (like ``DistributedSampler.set_epoch``): each pass draws fresh shards and randomness."""
        self.epoch = int(epoch)

    def tasks(self, pass_index: int = 0):
        """(consumer, this consumer's shard tasks) for pass ``pass_index``."""
        consumer = current_consumer(self.rank, self.world_size)
        if self.resample:
            return consumer, resampled_shards(self.urls, consumer, self.seed, pass_index=pass_index)
        per_pass = self.epochs or 1
        return consumer, epoch_shards(self.urls, consumer, self.seed, self.epochs, start_epoch=pass_index * per_pass)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        if torch.utils.data.get_worker_info() is not None:
            torch.set_num_threads(1)  # workers run in parallel already; more threads only contend
        # Every rank and worker makes the same number of passes, so they agree on pass_index.
        pass_index = self.epoch + self._passes
        self._passes += 1
        consumer, tasks = self.tasks(pass_index)
        rng = np.random.default_rng([self.seed, consumer.rank, consumer.worker, pass_index, 1])
        samples = shuffle(read_tasks(tasks, self.errors), self.shuffle_views, rng)
        examples = expand(decode(samples, self.errors, self.maker.decode), self.maker, rng, self.errors)
        examples = shuffle(examples, self.shuffle_examples, rng)
        batches = batched(examples, self.batch_size,
                          partial(collate, mode=self.mode, positive_angle=self.positive_angle), self.drop_last)
        for batch in batches:
            yield self.renderer(batch) if self.renderer is not None else batch


class TrainLoader:
    """Iterable of device batches: a DataLoader over a :class:`ShardStream`, plus main-process rendering.

    ``renderer`` (optional) renders batches in this process, on its device, after they leave the
    workers; every tensor of the batch is then moved to ``device``. Iterating again (a new pass,
    e.g. per training epoch) continues with fresh shards and randomness, not a replay.
    """

    def __init__(self, stream: ShardStream, device: str = "cpu", renderer: HypothesisRenderer | None = None,
                 num_workers: int = 0, pin_memory: bool = False, prefetch_factor: int = 2,
                 persistent_workers: bool = True):
        if stream.renderer is not None and renderer is not None:
            raise ValueError("TrainLoader: render either in the workers (stream.renderer) or here, not both")
        self.stream, self.device, self.renderer = stream, torch.device(device), renderer
        self._passes = 0
        kwargs: dict[str, Any] = {}
        if num_workers > 0:
            kwargs = {"prefetch_factor": prefetch_factor, "persistent_workers": persistent_workers,
                      "multiprocessing_context": "fork" if "fork" in torch.multiprocessing.get_all_start_methods()
                      else None}
        self.loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=num_workers,
                                                  pin_memory=pin_memory, **kwargs)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        self.stream.set_epoch(self._passes)
        self._passes += 1
        for batch in self.loader:
            if self.renderer is not None:
                batch = self.renderer(batch)
            yield to_device(batch, self.device)


def build_loader(cfg: DictConfig, root: str | Path | None = None, mode: str | None = None,
                 device: str | None = None, num_workers: int | None = None, rank: int | None = None,
                 world_size: int | None = None) -> TrainLoader:
    """The training loader of a ``data`` config; the arguments override the matching config entries."""
    root = Path(root or cfg.root)
    mode = mode or cfg.mode
    device = str(device or cfg.device)
    workers = int(cfg.loader.num_workers if num_workers is None else num_workers)
    where = cfg.render.where
    if where not in ("auto", "worker", "main"):
        raise ValueError(f"data.render.where must be auto, worker or main, got {where!r}")
    if where == "auto":
        where = "worker" if device == "cpu" else "main"
    if where == "worker" and device != "cpu":
        raise ValueError("data.render.where='worker' renders on the CPU; with a CUDA device use 'main' (or 'auto')")
    renderer = hypothesis_renderer(cfg, root, device)
    stream = ShardStream(list_shards(DatasetLayout(root).shards, cfg.shards.pattern), example_maker(cfg, root, mode), mode,
                         int(cfg.batch_size), int(cfg.seed), bool(cfg.shards.resample), cfg.shards.epochs,
                         int(cfg.shuffle.views), int(cfg.shuffle.examples),
                         renderer if where == "worker" else None, rank, world_size, cfg.errors,
                         math.radians(float(cfg.rank.positive_deg)))
    pin = cfg.loader.pin_memory
    pin = device.startswith("cuda") if pin == "auto" else bool(pin)
    return TrainLoader(stream, device, renderer if where == "main" else None, workers, pin,
                       int(cfg.loader.prefetch_factor), bool(cfg.loader.persistent_workers))
