"""The ``diffusers`` texture backend: a local text-to-image pipeline turned seamless by circular padding.

``texture.diffusers.model_dir`` is a folder in the diffusers ``save_pretrained`` layout (``model_index.json`` plus
``unet/``, ``vae/``, ``text_encoder/``, ``tokenizer/``, ``scheduler/``), e.g. a downloaded Stable Diffusion 1.5 or
2.1 snapshot. With ``seamless`` every ``Conv2d`` of the UNet and the VAE pads circularly, which makes the network
equivariant to shifts on the torus: the generated image tiles, so UV seams and texture wrap-around show no edge.
The image is generated at ``size`` pixels, resized to ``resolution`` and mapped through the mesh's UVs as is.
Roughness and metallic come from the description, as for the procedural backend.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from textures.appearance import parse_description
from textures.procedural import pbr
from textures.synth import TEXTURE_BACKENDS, Texture

_EXTRA = "pip install -e '.[diffusion]'"


def _import_diffusers():
    try:
        import diffusers
        import torch
    except ImportError as exc:
        raise ImportError(f"the 'diffusers' texture backend needs diffusers, transformers and torch: {_EXTRA}") from exc
    return torch, diffusers


def make_seamless(*modules, enable: bool = True) -> int:
    """Set circular (``enable``) or zero padding on every ``torch.nn.Conv2d`` inside ``modules``; returns the count."""
    import torch
    count = 0
    for module in modules:
        if module is None:
            continue
        for m in module.modules():
            if isinstance(m, torch.nn.Conv2d):
                m.padding_mode = "circular" if enable else "zeros"
                count += 1
    return count


def _resize_periodic(image: np.ndarray, size: int) -> np.ndarray:
    """Resize a tileable (H, W, 3) uint8 image to (size, size, 3) without breaking the tiling at the borders."""
    from PIL import Image
    tiled = Image.fromarray(np.tile(image, (3, 3, 1))).resize((3 * size, 3 * size), Image.LANCZOS)
    return np.asarray(tiled)[size:2 * size, size:2 * size]


@TEXTURE_BACKENDS.register("diffusers")
class DiffusersTexture:
    """Text-to-image with ``steps`` denoising steps and classifier-free guidance ``guidance_scale``."""

    name = "diffusers"

    def __init__(self, model_dir: str | Path, resolution: int = 512, steps: int = 25, guidance_scale: float = 7.5,
                 size: int = 512, negative_prompt: str = "", seamless: bool = True, device: str = "auto",
                 dtype: str = "float32") -> None:
        if not model_dir:
            raise ValueError("texture.diffusers.model_dir is not set; expected a diffusers pipeline folder "
                             "(with model_index.json)")
        self.model_dir = Path(model_dir)
        if not (self.model_dir / "model_index.json").exists():
            raise FileNotFoundError(f"texture.diffusers.model_dir {self.model_dir} has no model_index.json; "
                                    f"expected a folder written by DiffusionPipeline.save_pretrained")
        torch, diffusers = _import_diffusers()
        self._torch = torch
        from posenet.device import resolve_device

        device = resolve_device(device)[0]
        self.device = device
        self.pipe = diffusers.DiffusionPipeline.from_pretrained(
            str(self.model_dir), local_files_only=True, torch_dtype=getattr(torch, dtype)).to(device)
        self.pipe.set_progress_bar_config(disable=True)
        self.n_circular = make_seamless(getattr(self.pipe, "unet", None), getattr(self.pipe, "vae", None),
                                        enable=seamless)
        self.seamless = seamless
        self.resolution = int(resolution)
        self.steps = int(steps)
        self.guidance_scale = float(guidance_scale)
        if size % 8:
            raise ValueError(f"texture.diffusers.size must be a multiple of 8, got {size}")
        self.size = int(size)
        self.negative_prompt = negative_prompt or None

    @classmethod
    def from_config(cls, cfg: dict) -> "DiffusersTexture":
        keys = ("model_dir", "resolution", "steps", "guidance_scale", "size", "negative_prompt", "seamless",
                "device", "dtype")
        return cls(**{k: cfg[k] for k in keys if k in cfg})

    def synthesize(self, prompt: str, description: str, seed: int) -> Texture:
        torch = self._torch
        generator = torch.Generator(device="cpu").manual_seed(int(seed))
        with torch.no_grad():
            out = self.pipe(prompt, negative_prompt=self.negative_prompt, num_inference_steps=self.steps,
                            guidance_scale=self.guidance_scale, height=self.size, width=self.size,
                            generator=generator, output_type="np")
        img = np.clip(np.asarray(out.images[0], dtype=np.float32), 0.0, 1.0)
        image = (img * 255.0 + 0.5).astype(np.uint8)
        if image.shape[0] != self.resolution or image.shape[1] != self.resolution:
            image = _resize_periodic(image, self.resolution)
        h = int.from_bytes(hashlib.sha256(description.encode()).digest()[:8], "big")
        roughness, metallic = pbr(parse_description(description), np.random.default_rng([int(seed), h]))
        return Texture(image=np.ascontiguousarray(image), roughness=roughness, metallic=metallic,
                       meta={"model_dir": str(self.model_dir), "steps": self.steps, "seamless": self.seamless})
