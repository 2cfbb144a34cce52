"""The optimiser and the learning-rate schedule of a run, from ``trainer.optimizer`` and ``trainer.schedule``.

Schedule: linear warmup from ``warmup_start`` x lr to lr over ``warmup_steps`` (capped at 10% of the run),
then cosine decay to ``min_lr_ratio`` x lr at ``max_steps``; stepped once per optimiser step.
"""
from __future__ import annotations

import math

import torch
from omegaconf import DictConfig
from torch import nn

from geometry.errors import ConfigError


def make_optimizer(params: list[nn.Parameter], cfg: DictConfig) -> torch.optim.Optimizer:
    """The optimiser of ``trainer.optimizer`` (``name``: adamw | adam | sgd, ``lr``, ``weight_decay``, ``betas``
    for adam(w), ``momentum`` for sgd; values in ``configs/trainer/default.yaml``)."""
    name, lr, wd = str(cfg.name).lower(), float(cfg.lr), float(cfg.weight_decay)
    if name == "adamw":
        return torch.optim.AdamW(params, lr=lr, weight_decay=wd, betas=tuple(cfg.betas))
    if name == "adam":
        return torch.optim.Adam(params, lr=lr, weight_decay=wd, betas=tuple(cfg.betas))
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, weight_decay=wd, momentum=float(cfg.momentum))
    raise ConfigError(f"trainer.optimizer.name must be adamw, adam or sgd, got {cfg.name!r}")


def warmup_cosine(step: int, warmup: int, total: int, start: float, min_ratio: float) -> float:
    """LR factor after ``step`` scheduler steps: linear ``start -> 1`` over ``warmup``, then cosine down to
    ``min_ratio`` at ``total`` (and after)."""
    if warmup > 0 and step < warmup:
        return start + (1.0 - start) * step / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_scheduler(optimizer: torch.optim.Optimizer, cfg: DictConfig, max_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """The schedule of ``trainer.schedule`` (``warmup_steps``, ``warmup_start``, ``min_lr_ratio``) over ``max_steps``."""
    warmup = min(int(cfg.warmup_steps), max_steps // 10)
    start, min_ratio = float(cfg.warmup_start), float(cfg.min_lr_ratio)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: warmup_cosine(s, warmup, max_steps, start, min_ratio))
