"""The training batch stream: endless batches cut into seeded passes, so a resumed run reads the same batches.

The stream is cut into passes of ``trainer.checkpoint_every`` steps, pass ``p`` reading a fresh data
loader seeded by ``(data.seed, p)``; data loading never touches the training process's torch RNG (the
DataLoader's worker seeding runs inside ``torch.random.fork_rng``). Restarting pass ``s // pass_steps``
and skipping ``s % pass_steps`` batches reproduces the batches of an uninterrupted run after step ``s``.
"""
from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from geometry.errors import DataError
from training.data.pipeline import build_loader
from training.trainer.distributed import DistContext

log = logging.getLogger(__name__)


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
