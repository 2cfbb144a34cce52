"""Level 2 of the prompt strategy: texture synthesisers behind one interface, and their registry.

Backends: ``procedural`` (offline default, textures/procedural.py) and ``diffusers`` (a local text-to-image
pipeline, textures/diffusion.py). A backend turns (level-2 prompt, description, seed) into a square sRGB image
laid out in UV space plus scalar PBR parameters.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from textures.registry import Registry


@dataclass(frozen=True)
class Texture:
    """``image``: (H, W, 3) uint8 sRGB; row 0 is the top of the image (v = 1 in OBJ texture coordinates).

    ``roughness`` and ``metallic`` are in [0, 1] (glTF / Principled BSDF meaning). ``meta`` holds backend details
    worth recording (e.g. the parsed appearance).
    """

    image: np.ndarray
    roughness: float
    metallic: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        img = self.image
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"Texture.image must be (H, W, 3) uint8, got {img.dtype} {img.shape}")
        for name in ("roughness", "metallic"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"Texture.{name} must be in [0, 1], got {value}")


@runtime_checkable
class TextureBackend(Protocol):
    name: str

    def synthesize(self, prompt: str, description: str, seed: int) -> Texture:
        """A texture for the level-2 ``prompt`` built from ``description``; same seed, same texture."""
        ...


TEXTURE_BACKENDS: Registry[TextureBackend] = Registry("texture")


def build_texture_backend(name: str, cfg: dict | None = None, resolution: int = 512) -> TextureBackend:
    """Build backend ``name`` from its config section (``texture.<name>``); ``resolution`` in pixels."""
    from textures import diffusion, procedural  # noqa: F401  (registers the backends; heavy imports are lazy)
    section = dict(cfg or {})
    section.setdefault("resolution", int(resolution))
    return TEXTURE_BACKENDS.build(name, section)
