"""Where this process runs: its rank in a ``torchrun`` job, its device and its CPU threads.

One code path for every setup: a single CPU process, one GPU, or many GPUs / nodes under ``torchrun``
(``WORLD_SIZE > 1`` initialises ``torch.distributed``, gloo on CPU and nccl on CUDA, per
``trainer.dist_backend``). The variables torchrun sets are parsed in one place, :meth:`Launch.from_environ`,
from the environment the entry point hands over (``pipelines/train.py``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Mapping

import torch
import torch.distributed as dist
from omegaconf import DictConfig

from geometry.errors import ConfigError
from posenet.device import resolve_device


@dataclass(frozen=True)
class Launch:
    """How this process was started: its ``rank`` of ``world_size`` processes, ``local_rank`` on its node
    (one process, rank 0 of 1, unless torchrun started it)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> "Launch":
        """The launch torchrun describes in ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` of ``environ``."""
        return cls(rank=int(environ.get("RANK", 0)), world_size=int(environ.get("WORLD_SIZE", 1)),
                   local_rank=int(environ.get("LOCAL_RANK", 0)))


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


def setup_distributed(trainer: DictConfig, launch: Launch | None = None) -> DistContext:
    """Resolve the device; with ``launch.world_size > 1`` (torchrun) initialise the process group (gloo CPU, nccl
    CUDA). ``launch`` None: this process's environment (for callers that do not pass the entry point's)."""
    launch = launch or Launch.from_environ(os.environ)
    world, rank, local = launch.world_size, launch.rank, launch.local_rank
    want = str(trainer.device)
    want = resolve_device(want)[0]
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
        backend = trainer.dist_backend
        if backend == "auto":
            backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, **({"device_id": device} if backend == "nccl" else {}))
    return DistContext(rank, world, local, device)


def resolve_threads(threads: str | int, num_workers: int, local_world: int | None = None) -> int:
    """Torch threads of the training process: an int as given; auto = CPUs per rank minus data workers, in [1, 8]."""
    if str(threads) != "auto":
        n = int(threads)
        if n < 1:
            raise ConfigError(f"trainer.threads must be >= 1 or auto, got {threads}")
        return n
    if local_world is None:
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", os.environ.get("WORLD_SIZE", 1)))
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(8, cpus // max(1, local_world) - int(num_workers)))


def mean_over_ranks(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """``values`` averaged over all ranks (all-reduce); as they are in a single process."""
    if not ctx.distributed or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return {k: float(v) / ctx.world_size for k, v in zip(keys, t.tolist())}


def teardown_distributed(ctx: DistContext) -> None:
    """Destroy the process group of a distributed run (a no-op otherwise)."""
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()
