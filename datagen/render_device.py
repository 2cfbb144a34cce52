"""Which device Cycles renders on: ``render.device`` = ``auto`` | ``cpu`` | ``cuda`` | ``optix``.

Pure (no Blender): :func:`choose_device` takes what Cycles found (``datagen.blender.render.cycles_devices``
asks it) and returns the choice, so the rule is tested without a GPU. ``auto`` takes a GPU when there is one,
OptiX before CUDA (OptiX is CUDA's ray-tracing path on RTX cards and the faster of the two), then the other
backends Cycles knows (HIP, oneAPI, Metal), else the CPU; ``cuda`` and ``optix`` insist on that backend and
fail naming what was found. The choice is recorded per scene in its result and, summed, in the manifest.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from geometry.errors import ConfigError

DEVICE_CHOICES = ("auto", "cpu", "cuda", "optix")
"""Allowed values of ``render.device``."""
AUTO_ORDER = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
"""Cycles compute backends ``auto`` tries, best first."""


@dataclass(frozen=True)
class RenderDevice:
    """A Cycles device choice: ``backend`` is Cycles' compute device type (``NONE`` = CPU), ``names`` the GPUs
    used (empty on the CPU)."""

    backend: str
    names: tuple[str, ...] = ()

    @property
    def is_gpu(self) -> bool:
        return self.backend != "NONE"

    def describe(self) -> str:
        """``CPU`` or e.g. ``OPTIX: NVIDIA H100 80GB HBM3``, as the result and manifest record it."""
        return "CPU" if not self.is_gpu else f"{self.backend}: {', '.join(self.names)}"


def choose_device(requested: str, found: Mapping[str, Sequence[str]]) -> RenderDevice:
    """The device for ``render.device`` = ``requested`` given ``found`` = {Cycles backend: [GPU names]} (only
    GPUs; a backend with no device may be absent or empty). Raises ConfigError for an unknown value or a
    backend that was asked for and not found."""
    if requested not in DEVICE_CHOICES:
        raise ConfigError(f"render.device: expected one of {', '.join(DEVICE_CHOICES)}, got {requested!r}")
    gpus = {backend.upper(): tuple(names) for backend, names in found.items() if names}
    if requested == "cpu":
        return RenderDevice("NONE")
    if requested == "auto":
        for backend in AUTO_ORDER:
            if backend in gpus:
                return RenderDevice(backend, gpus[backend])
        return RenderDevice("NONE")
    backend = requested.upper()
    if backend not in gpus:
        have = ", ".join(f"{b}: {', '.join(n)}" for b, n in sorted(gpus.items())) or "no GPU"
        raise ConfigError(f"render.device={requested}: Cycles found no {backend} device (found {have})",
                          hint="use render.device=auto to render on whatever is there, or cpu")
    return RenderDevice(backend, gpus[backend])
