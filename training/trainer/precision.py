"""Numeric precision of a run: ``trainer.precision`` resolved for the device, autocast and the grad scaler.

Mixed precision (autocast, bf16 or fp16 with a GradScaler) on CUDA only; the pose update and the losses
always run in float32 outside the autocast context (``training.stages``).
"""
from __future__ import annotations

import contextlib
from typing import Any

import torch

from geometry.errors import ConfigError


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


def autocast(precision: str) -> contextlib.AbstractContextManager:
    """Autocast for the networks' forward passes (CUDA mixed precision), else a no-op; ``precision`` resolved."""
    if precision == "32":
        return contextlib.nullcontext()
    return torch.autocast("cuda", dtype=torch.bfloat16 if precision == "bf16" else torch.float16)


def grad_scaler(precision: str) -> Any | None:
    """A GradScaler for fp16 (``"16"``), else None (bf16 and float32 need none)."""
    return torch.amp.GradScaler("cuda") if precision == "16" else None
