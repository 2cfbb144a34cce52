"""The trainer: ``train(cfg)`` runs one stage (``training.stages``) from a composed config (``configs/train.yaml``).

One code path for every setup: a single CPU process, one GPU, or many GPUs / nodes under ``torchrun``
(``WORLD_SIZE > 1`` initialises ``torch.distributed``, gloo on CPU and nccl on CUDA, and wraps each
network in DistributedDataParallel; each rank reads its own share of the shards through the data
pipeline's rank split). Mixed precision (autocast, bf16 or fp16 with a GradScaler) on CUDA only; the
pose update and the losses always run in float32.

Run folder ``cfg.out``::

    checkpoints/step_{step:08d}.pt, last.pt   the stage's first network (refine, e2e: refiner; rank: ranker) with
                                              optimiser, scheduler, grad scaler, step and RNG states
    checkpoints/{name}/step_*.pt, last.pt     further networks of the stage (e2e: ranker), weights and step
    checkpoints/rng/step_*_rank{r}.pt         RNG states of ranks > 0 (DDP)
    metrics.jsonl                             one JSON object per row: {"step", "split": train|val, "time", values...}
    metrics.csv                               the same rows in long form: step,split,name,value
    tb/                                       TensorBoard: losses, lr, samples/s, validation metrics, image panels
    panels/{refiner|ranker}_step_*.png        validation image panels

Exact resume (``resume=true``): the data stream is cut into passes of ``trainer.checkpoint_every`` steps,
pass ``p`` reading a fresh stream seeded by ``(data.seed, p)``; data loading never touches the
training process's torch RNG. Restoring a checkpoint at step ``s`` (model, optimiser, scheduler,
scaler, RNG) and restarting pass ``s // checkpoint_every`` (skipping ``s % checkpoint_every``
batches when the checkpoint is not at a pass boundary) reproduces the uninterrupted run's batches,
steps and losses. Metric rows after ``s`` left by an interrupted run are dropped.

Before anything runs, ``train`` checks the config's numbers, switches and choices
(``training.config.check_train_config``), resolves ``data.root`` (unset: ``out/dataset``, generate.py's
default output, when it exists) and checks the dataset and its shards against ``shards/index.json``
(``dataset.integrity``, main process). Mistakes a user can fix raise ``geometry.errors.UserError``
subclasses (``ConfigError``, ``DataError``, ``CheckpointError``) with one line naming the key or file;
``pipelines/train.py`` prints that line and exits with status 2.

Logging (rank 0): the first line names the dataset (views from the shard index), stage, networks and steps;
one line per network initialised from ``init.*``; with ``trainer.progress=false`` (batch jobs, logs to files)
a line every ``trainer.log_every`` steps with step/max, loss, lr, samples/s and ETA, else a tqdm bar.

Epochs: with ``trainer.max_steps: null`` the run lasts ``stage.epochs`` epochs of
``trainer.steps_per_epoch`` steps, estimated (when null) as the number of training examples (views in
the shards x instances per view passing ``data.instances``, counted from the BOP labels of up to 50
scenes) over the global batch (``data.batch_size`` x world size).
"""
from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import itertools
import json
import logging
import math
import os
import random
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from torch import nn

from geometry.errors import ConfigError, DataError, UserError
from training.checkpoint import (checkpoint_path, latest_checkpoint, load_checkpoint, restore_rng_state, rng_state,
                                 save_checkpoint)
from training.config import GENERATE_HINT, check_train_config, resolve_data_root
from dataset.integrity import DatasetSummary, check_dataset
from training.data.pipeline import build_loader, hypothesis_renderer
from training.stages import build_networks, build_stage

log = logging.getLogger(__name__)

CHECKPOINTS = "checkpoints"
LAST = "last.pt"


class RunExistsError(UserError, FileExistsError):
    """``out`` already holds a run's checkpoints and ``resume`` is false."""


# ----------------------------------------------------------------------------- setup

@dataclass(frozen=True)
class DistContext:
    """This process's place in the run: DDP ``rank`` of ``world_size`` (``local_rank`` on its node) and device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup_distributed(trainer: DictConfig) -> DistContext:
    """Resolve the device; with ``WORLD_SIZE > 1`` (torchrun) initialise the process group (gloo CPU, nccl CUDA)."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    rank = int(os.environ.get("RANK", 0))
    local = int(os.environ.get("LOCAL_RANK", 0))
    want = str(trainer.device)
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"trainer.device={trainer.device} but CUDA is not available (use trainer.device=cpu)")
        device = torch.device("cuda", local if world > 1 or want == "cuda" else torch.device(want).index)
        torch.cuda.set_device(device)
    elif want == "cpu":
        device = torch.device("cpu")
    else:
        raise ConfigError(f"trainer.device must be auto, cpu, cuda or cuda:N, got {trainer.device!r}")
    if world > 1 and not dist.is_initialized():
        backend = trainer.get("dist_backend", "auto")
        if backend == "auto":
            backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, **({"device_id": device} if backend == "nccl" else {}))
    return DistContext(rank, world, local, device)


def resolve_precision(precision: str | int, device: torch.device) -> str:
    """``"32"``, ``"bf16"`` or ``"16"`` for ``trainer.precision`` (auto: bf16 / fp16 on CUDA, 32 on CPU)."""
    p = str(precision)
    if p == "auto":
        if device.type != "cuda":
            return "32"
        return "bf16" if torch.cuda.is_bf16_supported() else "16"
    if p not in ("32", "bf16", "16"):
        raise ConfigError(f"trainer.precision must be auto, 32, bf16 or 16, got {precision!r}")
    if p != "32" and device.type != "cuda":
        raise ConfigError(f"trainer.precision={p} (mixed precision) needs CUDA; on {device} use trainer.precision=32")
    return p


def resolve_threads(threads: str | int, num_workers: int, local_world: int) -> int:
    """Torch threads of the training process: an int as given; auto = CPUs per rank minus data workers, in [1, 8]."""
    if str(threads) != "auto":
        n = int(threads)
        if n < 1:
            raise ConfigError(f"trainer.threads must be >= 1 or auto, got {threads}")
        return n
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(8, cpus // max(1, local_world) - int(num_workers)))


def warmup_cosine(step: int, warmup: int, total: int, start: float = 0.01, min_ratio: float = 0.01) -> float:
    """LR factor after ``step`` scheduler steps: linear ``start -> 1`` over ``warmup``, then cosine down to
    ``min_ratio`` at ``total`` (and after)."""
    if warmup > 0 and step < warmup:
        return start + (1.0 - start) * step / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_optimizer(params: list[nn.Parameter], cfg: DictConfig) -> torch.optim.Optimizer:
    """The optimiser of ``trainer.optimizer`` (adamw | adam | sgd)."""
    name, lr, wd = str(cfg.name).lower(), float(cfg.lr), float(cfg.get("weight_decay", 0.0))
    if name == "adamw":
        return torch.optim.AdamW(params, lr=lr, weight_decay=wd, betas=tuple(cfg.get("betas", (0.9, 0.999))))
    if name == "adam":
        return torch.optim.Adam(params, lr=lr, weight_decay=wd, betas=tuple(cfg.get("betas", (0.9, 0.999))))
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, weight_decay=wd, momentum=float(cfg.get("momentum", 0.9)))
    raise ConfigError(f"trainer.optimizer.name must be adamw, adam or sgd, got {cfg.name!r}")


def data_manifest_hash(root: str | Path) -> str:
    """Hex SHA-256 of a dataset's ``dataset.json`` and ``shards/index.json`` bytes (in that order)."""
    h = hashlib.sha256()
    for rel in ("dataset.json", "shards/index.json"):
        p = Path(root) / rel
        if not p.is_file():
            raise DataError(f"{p} not found: data.root must be a dataset written by pipelines/generate.py")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def estimate_steps_per_epoch(data: DictConfig, global_batch: int, max_scenes: int = 50) -> int:
    """Steps of one epoch: training examples / ``global_batch`` (module docstring), at least 1."""
    from training.data.pipeline import split_object_ids

    root = Path(data.root)
    index = json.loads((root / "shards" / "index.json").read_text())
    views = sum(int(v["count"]) for k, v in index["shards"].items() if fnmatch.fnmatch(k, data.shards.pattern))
    ic = data.instances
    ids = split_object_ids(root, ic.object_split) if ic.object_split else None
    counted = kept = 0
    scenes = sorted(p for p in (root / "scenes").iterdir() if (p / "scene_gt_info.json").is_file())[:max_scenes] \
        if (root / "scenes").is_dir() else []
    for scene in scenes:
        gt = json.loads((scene / "scene_gt.json").read_text())
        info = json.loads((scene / "scene_gt_info.json").read_text())
        for view, insts in gt.items():
            counted += 1
            sel = [i for g, i in zip(insts, info.get(view, []))
                   if i["visib_fract"] >= ic.min_visib_fract and i["px_count_visib"] >= ic.min_px_count_visib
                   and g["cam_t_m2c"][2] / 1000.0 >= ic.min_depth and (ids is None or int(g["obj_id"]) in ids)]
            kept += min(len(sel), ic.max_per_view) if ic.max_per_view is not None else len(sel)
    per_view = kept / counted if counted else 1.0
    return max(1, math.ceil(views * per_view / global_batch))


# ----------------------------------------------------------------------------- the data stream

class BatchStream:
    """Endless training batches, cut into seeded passes of ``pass_steps`` batches (exact resume, module docstring).

    Args:
        data: the stage's data config (``stage.data_config``), root set.
        pass_steps: batches per pass (``trainer.checkpoint_every``).
        ctx: rank, world size, device.
        render_in_loader: False: the loader delivers unrendered batches (the stage renders).
    """

    def __init__(self, data: DictConfig, pass_steps: int, ctx: DistContext, render_in_loader: bool = True):
        self.data, self.pass_steps, self.ctx = data, int(pass_steps), ctx
        self.render_in_loader = render_in_loader
        self._renderer = None  # main-process renderer, reused across passes (meshes stay registered)

    def _loader(self, seed: int):
        cfg = OmegaConf.merge(self.data, {"seed": seed, "loader": {"persistent_workers": False}})
        loader = build_loader(cfg, device=str(self.ctx.device), rank=self.ctx.rank, world_size=self.ctx.world_size)
        if not self.render_in_loader:
            loader.stream.renderer = loader.renderer = None
        elif loader.renderer is not None:
            if self._renderer is None:
                self._renderer = loader.renderer
            loader.renderer = self._renderer
        return loader

    def _pass(self, index: int) -> Iterator[dict[str, Any]]:
        """The ``pass_steps`` batches of pass ``index``; an epoch-mode loader that runs dry is followed by a
        re-seeded one."""
        n = 0
        for sub in itertools.count():
            seed = int(np.random.SeedSequence([int(self.data.seed), index, sub]).generate_state(1)[0])
            it = iter(self._loader(seed))
            try:
                while n < self.pass_steps:
                    with torch.random.fork_rng(devices=[]):  # the DataLoader seeds its workers from the torch RNG
                        batch = next(it, None)
                    if batch is None:
                        break
                    n += 1
                    yield batch
            finally:
                close = getattr(it, "close", None)
                if close is not None:
                    close()  # shuts the pass's DataLoader workers down
            if n >= self.pass_steps:
                return
            if sub > 0 and n == 0:
                raise DataError(f"data.root={self.data.root}: the training data yields no batches of "
                                f"data.batch_size={self.data.batch_size}: too few instances pass data.instances",
                                hint="lower data.instances.min_px_count_visib / min_visib_fract, or data.batch_size")

    def batches(self, start_step: int) -> Iterator[dict[str, Any]]:
        """Batches for steps ``start_step + 1, start_step + 2, ...``."""
        index, skip = divmod(start_step, self.pass_steps)
        if skip:
            log.info("resuming mid-pass: re-reading %d batches of pass %d", skip, index)
        for p in itertools.count(index):
            it = self._pass(p)
            if p == index and skip:
                for _ in itertools.islice(it, skip):
                    pass
            yield from it


# ----------------------------------------------------------------------------- logging

class MetricsLog:
    """Rows to ``metrics.jsonl`` and ``metrics.csv`` (rank 0), and to TensorBoard when enabled.

    ``resume_step``: rows with a larger step (from an interrupted run) are dropped; None: start new files.
    """

    def __init__(self, out: Path, resume_step: int | None, tensorboard: bool, enabled: bool = True):
        self.enabled = enabled
        self.jsonl, self.csv = out / "metrics.jsonl", out / "metrics.csv"
        self.tb = None
        if not enabled:
            return
        if resume_step is None:
            self.jsonl.write_text("")
            self.csv.write_text("step,split,name,value\n")
        else:
            self._truncate(resume_step)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                log.warning("trainer.tensorboard=true but tensorboard is not installed (pip install -e '.[logging]'); "
                            "metrics go to metrics.jsonl / metrics.csv only")
            else:
                kw = {"purge_step": resume_step + 1} if resume_step is not None else {}
                self.tb = SummaryWriter(str(out / "tb"), **kw)

    def _truncate(self, step: int) -> None:
        rows = []
        if self.jsonl.is_file():
            rows = [r for r in (json.loads(x) for x in self.jsonl.read_text().splitlines() if x.strip())
                    if r["step"] <= step]
        self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
        with open(self.csv, "w") as f:
            f.write("step,split,name,value\n")
            for r in rows:
                f.writelines(f"{r['step']},{r['split']},{k},{v!r}\n" for k, v in r.items()
                             if k not in ("step", "split"))

    def row(self, step: int, split: str, values: Mapping[str, float]) -> None:
        if not self.enabled:
            return
        vals = {k: float(v) for k, v in values.items()}
        with open(self.jsonl, "a") as f:
            f.write(json.dumps({"step": step, "split": split, **vals}) + "\n")
        with open(self.csv, "a") as f:
            f.writelines(f"{step},{split},{k},{v!r}\n" for k, v in vals.items())
        if self.tb is not None:
            for k, v in vals.items():
                if k != "time":
                    self.tb.add_scalar(f"{split}/{k}", v, step)

    def image(self, step: int, tag: str, img: np.ndarray) -> None:
        if self.enabled and self.tb is not None:
            self.tb.add_image(tag, img, step, dataformats="HWC")

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


# ----------------------------------------------------------------------------- the trainer

def train(cfg: DictConfig, batches: Callable[[int], Iterator[dict[str, Any]]] | None = None) -> dict[str, Any]:
    """Run the stage ``cfg.stage`` (see the module docstring); returns a summary dict.

    ``batches`` (injected data, e.g. a fixed batch in tests): ``batches(start_step)`` gives the batches of
    steps ``start_step + 1, ...`` on the training device; default: the data pipeline (:class:`BatchStream`).

    Keys: ``out``, ``stage``, ``step`` (last step), ``start_step``, ``max_steps``, ``checkpoint`` (last.pt of the
    first network), ``checkpoints`` ({network: last.pt}), ``loss_first``/``loss_last`` (mean training loss of
    the first / last logged interval), ``val`` (last validation metrics, {} without val_root), ``samples_per_s``,
    ``wall_s``, ``device``, ``world_size``, ``precision``.
    """
    check_train_config(cfg)
    resolve_data_root(cfg)
    ctx = setup_distributed(cfg.trainer)
    try:
        return Trainer(cfg, ctx, batches).run()
    finally:
        if ctx.distributed and dist.is_initialized():
            dist.destroy_process_group()


class Trainer:
    """One stage's training run; ``run()`` is the loop. Built by :func:`train`."""

    def __init__(self, cfg: DictConfig, ctx: DistContext,
                 batches: Callable[[int], Iterator[dict[str, Any]]] | None = None):
        if OmegaConf.is_missing(cfg.data, "root"):
            raise ConfigError("data.root is required: the dataset folder from pipelines/generate.py (data.root=DIR)",
                              hint=GENERATE_HINT)
        self.cfg, self.ctx, self.tcfg = cfg, ctx, cfg.trainer
        self.batch_source = batches
        self.out = Path(cfg.out)
        self.ckpt_dir = self.out / CHECKPOINTS
        self.device = ctx.device
        self.precision = resolve_precision(self.tcfg.precision, self.device)
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", ctx.world_size))
        self.threads = resolve_threads(self.tcfg.threads, int(cfg.data.loader.num_workers), local_world)
        torch.set_num_threads(self.threads)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True
            torch.set_float32_matmul_precision("high")

        # The dataset and its shards (index.json: files, sizes, sample counts) before anything is built.
        pattern = str(cfg.data.shards.pattern)
        self.dataset: DatasetSummary = check_dataset(
            cfg.data.root, pattern, verify_shards=ctx.is_main,
            hint=f"generate it: python pipelines/generate.py --scenes 1000 --dataset {cfg.data.root} (or point "
                 "data.root=DIR at a generated dataset)")
        if cfg.get("val_root") and ctx.is_main:
            check_dataset(cfg.val_root, pattern, key="val_root",
                          hint="generate held-out data: python pipelines/generate.py --split val --dataset DIR")

        random.seed(int(cfg.seed))
        np.random.seed(int(cfg.seed) % 2**32)
        renderer = None
        if cfg.stage.name == "e2e":
            renderer = hypothesis_renderer(cfg.data, cfg.data.root, str(self.device))
        self.stage = build_stage(cfg, renderer)
        self.names = list(self.stage.networks)

        self.data = self.stage.data_config(cfg.data)
        self.global_batch = int(self.data.batch_size) * ctx.world_size
        estimated = not self.tcfg.steps_per_epoch
        self.steps_per_epoch = int(self.tcfg.steps_per_epoch or estimate_steps_per_epoch(self.data, self.global_batch))
        self.max_steps = int(self.tcfg.max_steps or int(cfg.stage.epochs) * self.steps_per_epoch)
        stop_at = self.tcfg.get("stop_at_step")
        self.stop = min(self.max_steps, int(stop_at)) if stop_at else self.max_steps
        self.ckpt_every = max(1, int(self.tcfg.checkpoint_every))
        if ctx.is_main:
            log.info("%s", self.first_line(estimated))

        torch.manual_seed(int(cfg.seed))  # identical initial weights on every rank
        nets = build_networks(cfg, self.names, report=log.info if ctx.is_main else None)
        self.nets = {n: net.to(self.device) for n, net in nets.items()}
        self.params = [p for n in self.names for p in self.nets[n].parameters() if p.requires_grad]
        torch.manual_seed(int(np.random.SeedSequence([int(cfg.seed), ctx.rank]).generate_state(1)[0]))  # dropout

        self.opt = make_optimizer(self.params, self.tcfg.optimizer)
        sc = self.tcfg.schedule
        warmup = min(int(sc.warmup_steps), self.max_steps // 10)
        total, start, min_ratio = self.max_steps, float(sc.warmup_start), float(sc.min_lr_ratio)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: warmup_cosine(s, warmup, total, start, min_ratio))
        self.scaler = torch.amp.GradScaler("cuda") if self.precision == "16" else None
        self.manifest = data_manifest_hash(cfg.data.root)
        self.start_step = self._restore()
        self.models = self._wrap()
        self.validator = None
        if cfg.get("val_root") and ctx.is_main:
            from training.validate import Validator

            self.validator = Validator(cfg, self.device, self.amp)

    # ------------------------------------------------------------------ pieces
    def first_line(self, estimated: bool) -> str:
        """The run's first log line: stage, networks, dataset (views from the shard index), steps, device."""
        t = self.tcfg
        if t.max_steps:
            how = "trainer.max_steps"
        else:
            how = (f"stage.epochs={int(self.cfg.stage.epochs)} x {self.steps_per_epoch} steps per epoch"
                   + (", estimated from the dataset" if estimated else ""))
        stop = f", stopping at step {self.stop}" if self.stop < self.max_steps else ""
        world = f" x {self.ctx.world_size} processes" if self.ctx.distributed else ""
        return (f"stage {self.cfg.stage.name}: training {' and '.join(self.names)} on {self.dataset.describe()} for "
                f"{self.max_steps} steps ({how}{stop}), batch {int(self.data.batch_size)}{world}, on {self.device}")

    def amp(self) -> contextlib.AbstractContextManager:
        """Autocast for the networks' forward passes (CUDA mixed precision), else a no-op."""
        if self.precision == "32":
            return contextlib.nullcontext()
        return torch.autocast("cuda", dtype=torch.bfloat16 if self.precision == "bf16" else torch.float16)

    def _wrap(self) -> dict[str, nn.Module]:
        if not self.ctx.distributed:
            return dict(self.nets)
        ids = [self.device.index] if self.device.type == "cuda" else None
        return {n: nn.parallel.DistributedDataParallel(m, device_ids=ids) for n, m in self.nets.items()}

    def extra(self, name: str) -> dict[str, Any]:
        """Checkpoint ``extra`` of network ``name``: what export needs (crop ratio, normalisers, manifest hash),
        the stage and the resolved config."""
        d = self.cfg.data
        crop_ratio = float(d.refine.crop_ratio if name == "refiner" else d.rank.crop_ratio)
        return {
            "crop_ratio": crop_ratio,
            "normalisers": {
                "rgb": {"range": [0.0, 1.0], "mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0]},
                "xyz": {"centre": "hypothesis_translation", "scale": "object_radius",
                        "zero_beyond": float(d.target.xyz_clip)},
                "depth": OmegaConf.to_container(d.depth, resolve=True),
            },
            "data_manifest_hash": self.manifest,
            "rot_normalizer_deg": float(d.target.rot_normalizer_deg),
            "stage": self.cfg.stage.name,
            "network": name,
            "data_root": str(d.root),
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }

    def _net_ckpt(self, name: str, step: int | None = None) -> Path:
        folder = self.ckpt_dir if name == self.names[0] else self.ckpt_dir / name
        return folder / LAST if step is None else checkpoint_path(folder, step)

    def _restore(self) -> int:
        """Load the newest checkpoint when resuming; returns the step to continue from (0 for a fresh run)."""
        latest = latest_checkpoint(self.ckpt_dir)
        if not self.cfg.resume:
            if latest is not None:
                raise RunExistsError(f"{self.ckpt_dir} already holds checkpoints ({latest.name}); pass resume=true to "
                                     "continue that run, or choose another out=DIR")
            return 0
        if latest is None:
            if self.ctx.is_main:
                log.warning("resume=true but %s holds no checkpoint: starting from step 0", self.ckpt_dir)
            return 0
        main = self.names[0]
        ckpt = load_checkpoint(latest, self.nets[main], self.opt, self.sched, self.scaler,
                               restore_rng=self.ctx.is_main, map_location="cpu")
        if ckpt["extra"].get("stage") != self.cfg.stage.name:
            raise ConfigError(f"{latest}: written by stage {ckpt['extra'].get('stage')!r}, this run is stage "
                              f"{self.cfg.stage.name!r}; choose another out=DIR for this stage")
        step = int(ckpt["step"])
        for name in self.names[1:]:
            load_checkpoint(self._net_ckpt(name, step), self.nets[name], restore_rng=False)
        if not self.ctx.is_main:
            side = self.ckpt_dir / "rng" / f"step_{step:08d}_rank{self.ctx.rank}.pt"
            if side.is_file():
                restore_rng_state(torch.load(side, weights_only=True), where=str(side))
        if self.ctx.is_main:
            log.info("resumed from %s at step %d", latest, step)
        return step

    def save(self, step: int) -> Path:
        """Checkpoints of every network at ``step`` (rank 0; RNG side files on other ranks); updates last.pt."""
        if not self.ctx.is_main:
            side = self.ckpt_dir / "rng" / f"step_{step:08d}_rank{self.ctx.rank}.pt"
            side.parent.mkdir(parents=True, exist_ok=True)
            torch.save(rng_state(), side)
            return self._net_ckpt(self.names[0])
        for i, name in enumerate(self.names):
            path = self._net_ckpt(name, step)
            if i == 0:
                save_checkpoint(path, self.nets[name], step, self.opt, self.sched, self.scaler, self.extra(name))
            else:
                save_checkpoint(path, self.nets[name], step, extra=self.extra(name))
            _link(path, path.parent / LAST)
            _prune(path.parent, int(self.tcfg.keep_checkpoints))
        return self._net_ckpt(self.names[0])

    def validate(self, step: int, mlog: MetricsLog) -> dict[str, float]:
        """Validation metrics at ``step`` (rank 0; others wait), logged as a ``val`` row and image panels."""
        metrics: dict[str, float] = {}
        if self.validator is not None:
            from PIL import Image

            from training.validate import summary_lines

            with torch.random.fork_rng(devices=[]):
                metrics, panels = self.validator(self.nets, int(self.tcfg.image_panels))
            mlog.row(step, "val", metrics)
            folder = self.out / "panels"
            folder.mkdir(parents=True, exist_ok=True)
            for name, img in panels.items():
                mlog.image(step, f"panels/{name}", img)
                Image.fromarray(img).save(folder / f"{name}_step_{step:08d}.png")
            for line in summary_lines(metrics):
                log.info("step %d val %s", step, line)
        if self.ctx.distributed:
            dist.barrier()
        return metrics

    def _reduce(self, values: dict[str, float]) -> dict[str, float]:
        if not self.ctx.distributed or not values:
            return values
        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return {k: float(v) / self.ctx.world_size for k, v in zip(keys, t.tolist())}

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict[str, Any]:
        ctx, t = self.ctx, self.tcfg
        if ctx.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(OmegaConf.to_yaml(self.cfg, resolve=True))
        mlog = MetricsLog(self.out, self.start_step if self.cfg.resume else None, bool(t.tensorboard), ctx.is_main)
        for m in self.models.values():
            m.train()
        log_every = max(1, int(t.log_every))
        val_every = int(t.val_every or 0)
        clip = float(t.grad_clip or 0.0)
        bar = None
        if ctx.is_main and t.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=self.stop, initial=self.start_step, desc=self.cfg.stage.name, dynamic_ncols=True)
        t_start = time.perf_counter()
        interval: dict[str, list[float]] = {}
        n_examples, t_interval = 0, time.perf_counter()
        rates, logged, last_val = [], [], {}
        step = self.start_step
        if self.batch_source is not None:
            batches = iter(self.batch_source(self.start_step))
        else:
            batches = BatchStream(self.data, self.ckpt_every, ctx, self.stage.render_in_loader).batches(self.start_step)
        try:
            for step in range(self.start_step + 1, self.stop + 1):
                batch = next(batches)
                losses = self.stage.loss(self.models, batch, self.amp)
                loss = losses["loss"]
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"step {step}: training loss is {loss.item()} (lower trainer.optimizer.lr "
                                             "or set trainer.grad_clip)")
                self.opt.zero_grad(set_to_none=True)
                if self.scaler is not None:
                    self.scaler.scale(loss).backward()
                    self.scaler.unscale_(self.opt)
                else:
                    loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(self.params, clip if clip > 0 else float("inf"))
                if self.scaler is not None:
                    self.scaler.step(self.opt)
                    self.scaler.update()
                else:
                    self.opt.step()
                self.sched.step()
                for k, v in losses.items():
                    if torch.is_tensor(v) and v.numel() == 1 and v.dtype.is_floating_point:
                        interval.setdefault(k, []).append(float(v.detach()))
                interval.setdefault("grad_norm", []).append(float(grad_norm))
                n_examples += int(batch["T_hyp"].shape[0])

                if step % log_every == 0 or step == self.stop:
                    now = time.perf_counter()
                    rate = n_examples * ctx.world_size / max(now - t_interval, 1e-9)
                    row = self._reduce({k: float(np.mean(v)) for k, v in interval.items()})
                    row.update(lr=self.sched.get_last_lr()[0], samples_per_s=rate, time=now - t_start)
                    mlog.row(step, "train", row)
                    logged.append(row["loss"])
                    rates.append(rate)
                    if bar is not None:
                        bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.2e}", sps=f"{rate:.1f}")
                    elif ctx.is_main:
                        done = step - self.start_step
                        eta = (now - t_start) / done * (self.stop - step)
                        log.info("step %d/%d  loss %.4f  lr %.2e  %.1f samples/s  ETA %s", step, self.stop,
                                 row["loss"], row["lr"], rate, _duration(eta))
                    interval, n_examples, t_interval = {}, 0, time.perf_counter()
                if bar is not None:
                    bar.update(1)
                if step % self.ckpt_every == 0 or step == self.stop:
                    self.save(step)
                if val_every > 0 and step % val_every == 0 and step != self.stop:
                    last_val = self.validate(step, mlog)
            if self.stop > self.start_step:
                last_val = self.validate(step, mlog)
        finally:
            if hasattr(batches, "close"):
                batches.close()
            if bar is not None:
                bar.close()
            mlog.close()
        return {
            "out": str(self.out), "stage": self.cfg.stage.name, "step": step, "start_step": self.start_step,
            "max_steps": self.max_steps, "checkpoint": str(self._net_ckpt(self.names[0])),
            "checkpoints": {n: str(self._net_ckpt(n)) for n in self.names},
            "loss_first": logged[0] if logged else None, "loss_last": logged[-1] if logged else None,
            "val": last_val, "samples_per_s": float(np.mean(rates)) if rates else None,
            "wall_s": time.perf_counter() - t_start, "device": str(self.device), "world_size": ctx.world_size,
            "precision": self.precision, "threads": self.threads, "steps_per_epoch": self.steps_per_epoch,
        }


def _duration(seconds: float) -> str:
    """``42s``, ``3m05s``, ``2h07m``."""
    s = int(round(max(0.0, seconds)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def _link(src: Path, dst: Path) -> None:
    """Point ``dst`` at ``src``'s bytes (hard link, else copy), replacing it atomically."""
    tmp = dst.with_name(f".{dst.name}.tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _prune(folder: Path, keep: int) -> None:
    """Delete all but the newest ``keep`` step_*.pt files of ``folder`` (last.pt stays: it is a separate link)."""
    if keep <= 0:
        return
    steps = sorted(folder.glob("step_*.pt"))
    for p in steps[:-keep]:
        p.unlink(missing_ok=True)
