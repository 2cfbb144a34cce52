"""The training loop: :func:`train` runs one stage (``training.stages``) from a composed config.

:func:`train` checks the config (``training.config.check_train_config``), resolves ``data.root``, finds
this process's place (``training.trainer.distributed``) and runs a :class:`Trainer`. The Trainer builds
the pieces, each from its config section: the stage (``build_stage``), the networks
(``training.networks.build_networks``), the optimiser and schedule (``training.trainer.optim``), the
checkpoints (``training.trainer.checkpoints``), the batch stream (``training.trainer.stream``) and the
metrics log (``training.trainer.metrics_log``); ``run()`` is the loop: forward, loss, backward (with the
grad scaler under fp16), gradient clipping, optimiser and schedule step, a metric row every
``trainer.log_every`` steps, checkpoints every ``trainer.checkpoint_every`` steps, validation every
``trainer.val_every`` steps and at the end.

Randomness: no global seeding. The data stream derives its own generators from ``data.seed``; the torch
RNG (network initialisation with ``seed``, the same on every rank, then dropout with a per-rank seed
derived from ``(seed, rank)``) is forked for the duration of :func:`train`, so the caller's RNG state is
the same after a run as before. Checkpoints save and restore that torch state for exact resume.
"""
from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from dataset.integrity import DatasetSummary, check_dataset, data_manifest_hash
from geometry.errors import ConfigError
from posenet.depth import DepthFilterSpec
from posenet.net_input import input_extra
from training.config import GENERATE_HINT, check_train_config, resolve_data_root
from training.data.pipeline import hypothesis_renderer
from training.networks import build_networks
from training.profile_config import adopt_init_exports, apply_profile, inherited_extra, input_rules
from training.stages import STAGES, build_stage, stage_iterations
from training.trainer.checkpoints import RunCheckpoints
from training.trainer.dataset_stats import estimate_steps_per_epoch
from training.trainer.distributed import (DistContext, mean_over_ranks, resolve_threads, setup_distributed,
                                          teardown_distributed)
from training.trainer.metrics_log import MetricsLog
from training.trainer.optim import make_optimizer, make_scheduler
from training.trainer.precision import autocast, grad_scaler, resolve_precision
from training.trainer.stream import BatchStream

log = logging.getLogger(__name__)

BatchSource = Callable[[int], Iterator[dict[str, Any]]]
"""``batches(start_step)``: the batches of steps ``start_step + 1, ...`` on the training device."""


def train(cfg: DictConfig, batches: BatchSource | None = None) -> dict[str, Any]:
    """Run the stage ``cfg.stage`` (see ``training.train``); returns a summary dict.

    ``batches`` (injected data, e.g. a fixed batch in tests): ``batches(start_step)`` gives the batches of
    steps ``start_step + 1, ...`` on the training device; default: the data pipeline (:class:`BatchStream`).

    Keys: ``out``, ``stage``, ``step`` (last step), ``start_step``, ``max_steps``, ``checkpoint`` (last.pt of the
    first network), ``checkpoints`` ({network: last.pt}), ``loss_first``/``loss_last`` (mean training loss of
    the first / last logged interval), ``val`` (last validation metrics, {} without val_root), ``samples_per_s``,
    ``wall_s``, ``device``, ``world_size``, ``precision``, ``threads``, ``steps_per_epoch``.
    """
    check_train_config(cfg)
    resolve_data_root(cfg)
    ctx = setup_distributed(cfg.trainer)
    cuda = [ctx.device.index if ctx.device.index is not None else torch.cuda.current_device()] \
        if ctx.device.type == "cuda" else []
    try:
        with torch.random.fork_rng(devices=cuda):  # the run's torch seeding stays inside the run
            return Trainer(cfg, ctx, batches).run()
    finally:
        teardown_distributed(ctx)


class Trainer:
    """One stage's training run; ``run()`` is the loop. Built by :func:`train` (module docstring)."""

    def __init__(self, cfg: DictConfig, ctx: DistContext, batches: BatchSource | None = None):
        if OmegaConf.is_missing(cfg.data, "root"):
            raise ConfigError("data.root is required: the dataset folder from pipelines/generate.py (data.root=DIR)",
                              hint=GENERATE_HINT)
        self.cfg, self.ctx, self.tcfg = cfg, ctx, cfg.trainer
        self.batch_source = batches
        # init.* exported folders define their networks and the preprocessing profile (training.profile_config).
        report = log.info if ctx.is_main else None
        stage_networks = STAGES[cfg.stage.name].networks if cfg.stage.name in STAGES else ()
        self.init_sources = adopt_init_exports(cfg, stage_networks, report)
        apply_profile(cfg.data, report)
        self.out = Path(cfg.out)
        self.device = ctx.device
        self.precision = resolve_precision(self.tcfg.precision, self.device)
        self.threads = resolve_threads(self.tcfg.threads, int(cfg.data.loader.num_workers))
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
        if cfg.val_root and ctx.is_main:
            check_dataset(cfg.val_root, pattern, key="val_root",
                          hint="generate held-out data: python pipelines/generate.py --split val --dataset DIR")

        renders = cfg.stage.name == "e2e" or (cfg.stage.name == "refine" and stage_iterations(cfg) > 1)
        renderer = hypothesis_renderer(cfg.data, cfg.data.root, str(self.device)) if renders else None
        self.stage = build_stage(cfg, renderer)
        self.names = list(self.stage.networks)

        self.data = self.stage.data_config(cfg.data)
        self.global_batch = int(self.data.batch_size) * ctx.world_size
        estimated = not self.tcfg.steps_per_epoch
        self.steps_per_epoch = int(self.tcfg.steps_per_epoch or estimate_steps_per_epoch(self.data, self.global_batch))
        self.max_steps = int(self.tcfg.max_steps or int(cfg.stage.epochs) * self.steps_per_epoch)
        stop_at = self.tcfg.stop_at_step
        self.stop = min(self.max_steps, int(stop_at)) if stop_at else self.max_steps
        self.ckpt_every = max(1, int(self.tcfg.checkpoint_every))
        if ctx.is_main:
            log.info("%s", self.first_line(estimated))

        torch.manual_seed(int(cfg.seed))  # identical initial weights on every rank (inside train's fork_rng)
        nets = build_networks(cfg, self.names, report=log.info if ctx.is_main else None)
        self.nets = {n: net.to(self.device) for n, net in nets.items()}
        self.params = [p for n in self.names for p in self.nets[n].parameters() if p.requires_grad]
        torch.manual_seed(int(np.random.SeedSequence([int(cfg.seed), ctx.rank]).generate_state(1)[0]))  # dropout

        self.opt = make_optimizer(self.params, self.tcfg.optimizer)
        self.sched = make_scheduler(self.opt, self.tcfg.schedule, self.max_steps)
        self.scaler = grad_scaler(self.precision)
        self.manifest = data_manifest_hash(cfg.data.root)
        self.checkpoints = RunCheckpoints(self.out, self.names, ctx, int(self.tcfg.keep_checkpoints))
        self.start_step = self.checkpoints.restore(bool(cfg.resume), cfg.stage.name, self.nets, self.opt, self.sched,
                                                   self.scaler)
        self.models = self._wrap()
        self.validator = None
        if cfg.val_root and ctx.is_main:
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
        return autocast(self.precision)

    def _wrap(self) -> dict[str, nn.Module]:
        if not self.ctx.distributed:
            return dict(self.nets)
        ids = [self.device.index] if self.device.type == "cuda" else None
        return {n: nn.parallel.DistributedDataParallel(m, device_ids=ids) for n, m in self.nets.items()}

    def extra(self, name: str) -> dict[str, Any]:
        """Checkpoint ``extra`` of network ``name``: what export needs (crop ratio, normalisers, manifest hash,
        render backend, profile, window and shading: ``posenet.export``), the licence and source carried on from an
        ``init.*`` folder (``training.profile_config.inherited_extra``), the stage and the resolved config."""
        d = self.cfg.data
        crop_ratio = float(d.refine.crop_ratio if name == "refiner" else d.rank.crop_ratio)
        rules = input_rules(d, name)
        return {
            **input_extra(crop_ratio, rules.xyz.clip, DepthFilterSpec(**OmegaConf.to_container(d.depth)),
                          str(d.render.backend), str(d.profile), xyz_per_component=rules.xyz.per_component,
                          xyz_min_depth=rules.xyz.min_depth, window=rules.window, shading=rules.shading),
            **inherited_extra(self.init_sources.get(name)),
            "data_manifest_hash": self.manifest,
            "stage": self.cfg.stage.name,
            "network": name,
            "data_root": str(d.root),
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }

    def save(self, step: int) -> Path:
        """Checkpoints of every network at ``step`` (``RunCheckpoints.save``); returns the first network's last.pt."""
        return self.checkpoints.save(step, self.nets, self.opt, self.sched, self.scaler, self.extra)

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

    def _past(self, deadline: float) -> bool:
        """Whether the time budget is spent, as rank 0 sees it (every rank stops at the same step)."""
        past = time.perf_counter() >= deadline
        if not self.ctx.distributed:
            return past
        flag = torch.tensor([float(past)], device=self.device)
        dist.broadcast(flag, src=0)
        return bool(flag.item())

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict[str, Any]:
        ctx, t = self.ctx, self.tcfg
        mlog = self._open_log()
        log_every = max(1, int(t.log_every))
        val_every = int(t.val_every or 0)
        clip = float(t.grad_clip or 0.0)
        progress = _Progress(bar=self._progress_bar())
        deadline = progress.t_start + 60.0 * float(t.max_minutes) if t.get("max_minutes") else None
        timed_out, last_val = False, {}
        step = self.start_step
        batches = self._batches()
        try:
            for step in range(self.start_step + 1, self.stop + 1):
                batch = next(batches)
                progress.record(*self._train_step(step, batch, clip), batch)
                timed_out = deadline is not None and self._past(deadline)
                if step % log_every == 0 or step == self.stop or timed_out:
                    self._log_train(step, progress, mlog)
                if progress.bar is not None:
                    progress.bar.update(1)
                if step % self.ckpt_every == 0 or step == self.stop or timed_out:
                    self.save(step)
                if timed_out:
                    if ctx.is_main:
                        log.info("trainer.max_minutes=%g reached: stopping at step %d of %d", float(t.max_minutes),
                                 step, self.stop)
                    break
                if val_every > 0 and step % val_every == 0 and step != self.stop:
                    last_val = self.validate(step, mlog)
            if self.stop > self.start_step:
                last_val = self.validate(step, mlog)
        finally:
            if hasattr(batches, "close"):
                batches.close()
            if progress.bar is not None:
                progress.bar.close()
            mlog.close()
        return self._summary(step, progress, last_val, timed_out)

    def _open_log(self) -> MetricsLog:
        """The run folder's ``config.yaml`` (rank 0) and metrics log; the networks in training mode."""
        if self.ctx.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(OmegaConf.to_yaml(self.cfg, resolve=True))
        mlog = MetricsLog(self.out, self.start_step if self.cfg.resume else None, bool(self.tcfg.tensorboard),
                          self.ctx.is_main)
        for m in self.models.values():
            m.train()
        return mlog

    def _progress_bar(self):
        """A tqdm bar on rank 0 with ``trainer.progress``; None otherwise (progress goes to the log)."""
        if not (self.ctx.is_main and self.tcfg.progress):
            return None
        from tqdm.auto import tqdm

        return tqdm(total=self.stop, initial=self.start_step, desc=self.cfg.stage.name, dynamic_ncols=True)

    def _batches(self) -> Iterator[dict[str, Any]]:
        """The batches of steps ``start_step + 1, ...``: the injected source, else the data pipeline."""
        if self.batch_source is not None:
            return iter(self.batch_source(self.start_step))
        return BatchStream(self.data, self.ckpt_every, self.ctx, self.stage.render_in_loader).batches(self.start_step)

    def _train_step(self, step: int, batch: dict[str, Any], clip: float) -> tuple[dict[str, Any], Tensor]:
        """Forward, loss, backward (scaled under fp16), gradient clipping (``clip`` 0: none, the norm is still
        measured), optimiser and schedule step; returns the stage's losses and the gradient norm."""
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
        return losses, grad_norm

    def _log_train(self, step: int, progress: "_Progress", mlog: MetricsLog) -> None:
        """One ``train`` metric row (the interval's means over ranks, lr, samples/s, time), shown on the bar or
        logged with an ETA; the interval starts again."""
        ctx = self.ctx
        now = time.perf_counter()
        rate = progress.n_examples * ctx.world_size / max(now - progress.t_interval, 1e-9)
        row = mean_over_ranks({k: float(np.mean(v)) for k, v in progress.interval.items()}, ctx)
        row.update(lr=self.sched.get_last_lr()[0], samples_per_s=rate, time=now - progress.t_start)
        mlog.row(step, "train", row)
        progress.logged.append(row["loss"])
        progress.rates.append(rate)
        if progress.bar is not None:
            progress.bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.2e}", sps=f"{rate:.1f}")
        elif ctx.is_main:
            done = step - self.start_step
            eta = (now - progress.t_start) / done * (self.stop - step)
            log.info("step %d/%d  loss %.4f  lr %.2e  %.1f samples/s  ETA %s", step, self.stop,
                     row["loss"], row["lr"], rate, _duration(eta))
        progress.interval, progress.n_examples, progress.t_interval = {}, 0, time.perf_counter()

    def _summary(self, step: int, progress: "_Progress", last_val: dict[str, float], timed_out: bool
                 ) -> dict[str, Any]:
        """What :func:`train` returns (its docstring lists the keys)."""
        logged, rates = progress.logged, progress.rates
        return {
            "out": str(self.out), "stage": self.cfg.stage.name, "step": step, "start_step": self.start_step,
            "max_steps": self.max_steps, "checkpoint": str(self.checkpoints.path(self.names[0])),
            "checkpoints": {n: str(self.checkpoints.path(n)) for n in self.names},
            "loss_first": logged[0] if logged else None, "loss_last": logged[-1] if logged else None,
            "val": last_val, "samples_per_s": float(np.mean(rates)) if rates else None,
            "wall_s": time.perf_counter() - progress.t_start, "device": str(self.device),
            "world_size": self.ctx.world_size,
            "precision": self.precision, "threads": self.threads, "steps_per_epoch": self.steps_per_epoch,
            "timed_out": timed_out,
        }


@dataclass
class _Progress:
    """What the loop gathers for the metric rows: the current interval's values and example count, and over the
    run the logged losses and rates (for the summary); times from ``time.perf_counter``."""

    bar: Any = None
    t_start: float = field(default_factory=time.perf_counter)
    t_interval: float = field(default_factory=time.perf_counter)
    interval: dict[str, list[float]] = field(default_factory=dict)
    n_examples: int = 0
    logged: list[float] = field(default_factory=list)
    rates: list[float] = field(default_factory=list)

    def record(self, losses: dict[str, Any], grad_norm: Tensor, batch: dict[str, Any]) -> None:
        """Add one step's scalar losses, gradient norm and batch size to the interval."""
        for k, v in losses.items():
            if torch.is_tensor(v) and v.numel() == 1 and v.dtype.is_floating_point:
                self.interval.setdefault(k, []).append(float(v.detach()))
        self.interval.setdefault("grad_norm", []).append(float(grad_norm))
        self.n_examples += int(batch["T_hyp"].shape[0])


def _duration(seconds: float) -> str:
    """``42s``, ``3m05s``, ``2h07m``."""
    s = int(round(max(0.0, seconds)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"
