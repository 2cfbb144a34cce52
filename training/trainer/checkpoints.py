"""The checkpoints of one run: where each network's files go, saving all of them, resuming, last.pt links.

Run folder layout (``cfg.out``)::

    checkpoints/step_{step:08d}.pt, last.pt   the stage's first network (refine, e2e: refiner; rank: ranker) with
                                              optimiser, scheduler, grad scaler, step and RNG states
    checkpoints/{name}/step_*.pt, last.pt     further networks of the stage (e2e: ranker), weights and step
    checkpoints/rng/step_*_rank{r}.pt         RNG states of ranks > 0 (DDP)

``last.pt`` is a hard link to (else a copy of) the newest ``step_*.pt``, replaced atomically; only the
newest ``trainer.keep_checkpoints`` step files of each folder are kept. The file format is
``training.checkpoint_file``'s.
"""
from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from geometry.errors import ConfigError, UserError
from training.checkpoint_file import (checkpoint_path, latest_checkpoint, load_checkpoint, restore_rng_state,
                                      rng_state, save_checkpoint)
from training.trainer.distributed import DistContext

log = logging.getLogger(__name__)

CHECKPOINTS = "checkpoints"
LAST = "last.pt"


class RunExistsError(UserError, FileExistsError):
    """``out`` already holds a run's checkpoints and ``resume`` is false."""


class RunCheckpoints:
    """Checkpoint files of the networks ``names`` (first: the one with optimiser state) under ``out/checkpoints``.

    Args:
        out: the run folder.
        names: network names in stage order (``stage.networks``).
        ctx: this process's rank (rank 0 writes checkpoints, other ranks their RNG side files).
        keep: step files kept per folder (0: all).
    """

    def __init__(self, out: Path, names: Sequence[str], ctx: DistContext, keep: int):
        self.folder = Path(out) / CHECKPOINTS
        self.names, self.ctx, self.keep = list(names), ctx, int(keep)

    def path(self, name: str, step: int | None = None) -> Path:
        """``step_{step:08d}.pt`` of network ``name`` (None: its ``last.pt``)."""
        folder = self.folder if name == self.names[0] else self.folder / name
        return folder / LAST if step is None else checkpoint_path(folder, step)

    def _rng_side(self, step: int) -> Path:
        return self.folder / "rng" / f"step_{step:08d}_rank{self.ctx.rank}.pt"

    def save(self, step: int, nets: Mapping[str, nn.Module], optimizer: torch.optim.Optimizer, scheduler: Any,
             scaler: Any | None, extra: Callable[[str], dict[str, Any]]) -> Path:
        """Checkpoints of every network at ``step`` (rank 0; RNG side files on other ranks); updates last.pt.

        ``extra(name)`` is the checkpoint ``extra`` of network ``name``; returns the first network's last.pt.
        """
        if not self.ctx.is_main:
            side = self._rng_side(step)
            side.parent.mkdir(parents=True, exist_ok=True)
            torch.save(rng_state(), side)
            return self.path(self.names[0])
        for i, name in enumerate(self.names):
            path = self.path(name, step)
            if i == 0:
                save_checkpoint(path, nets[name], step, optimizer, scheduler, scaler, extra(name))
            else:
                save_checkpoint(path, nets[name], step, extra=extra(name))
            _link(path, path.parent / LAST)
            _prune(path.parent, self.keep)
        return self.path(self.names[0])

    def restore(self, resume: bool, stage: str, nets: Mapping[str, nn.Module], optimizer: torch.optim.Optimizer,
                scheduler: Any, scaler: Any | None) -> int:
        """Load the newest checkpoint when ``resume``; returns the step to continue from (0 for a fresh run).

        Raises RunExistsError when not resuming into a folder with checkpoints, ConfigError when the newest
        checkpoint was written by another stage.
        """
        latest = latest_checkpoint(self.folder)
        if not resume:
            if latest is not None:
                raise RunExistsError(f"{self.folder} already holds checkpoints ({latest.name}); pass resume=true to "
                                     "continue that run, or choose another out=DIR")
            return 0
        if latest is None:
            if self.ctx.is_main:
                log.warning("resume=true but %s holds no checkpoint: starting from step 0", self.folder)
            return 0
        ckpt = load_checkpoint(latest, nets[self.names[0]], optimizer, scheduler, scaler,
                               restore_rng=self.ctx.is_main, map_location="cpu")
        if ckpt["extra"].get("stage") != stage:
            raise ConfigError(f"{latest}: written by stage {ckpt['extra'].get('stage')!r}, this run is stage "
                              f"{stage!r}; choose another out=DIR for this stage")
        step = int(ckpt["step"])
        for name in self.names[1:]:
            load_checkpoint(self.path(name, step), nets[name], restore_rng=False)
        if not self.ctx.is_main:
            side = self._rng_side(step)
            if side.is_file():
                restore_rng_state(torch.load(side, weights_only=True), where=str(side))
        if self.ctx.is_main:
            log.info("resumed from %s at step %d", latest, step)
        return step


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

