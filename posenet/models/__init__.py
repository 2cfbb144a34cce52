"""Networks (refiner, ranker) and their registry.

Registry: an *architecture* is a model class (``refiner``, ``ranker``) built from explicit arguments;
a *variant* is a name for a set of those arguments (``refiner_paper``, ``refiner_small``, ...).
``create_model(name, **overrides)`` accepts either; ``model_spec(model)`` gives back the
``(architecture, arguments)`` that rebuild it, which is what checkpoints and exported folders record.

The interfaces the rest of the project relies on (a new design registers here and keeps them):

* every network: ``architecture``, ``role`` (``"refiner"`` or ``"ranker"``: the interface below), ``args``,
  ``in_channels``, ``input_size``, ``input_names``, ``output_names``, ``example_inputs(batch, ..., generator=)``
  and ``describe()`` (shapes for ``config.json``, with ``"B"``/``"K"`` for the dynamic axes);
* a refiner: ``forward(rendered, observed) -> {"dt", "w"}`` and ``max_rotation`` (rad, from its
  ``max_rotation_deg`` argument), the bound of :func:`posenet.pose_update.apply_update`;
* a ranker: ``forward_features(rendered, observed) -> (N, D)`` per (rendered, observed) pair and
  ``forward_head(features (B, K, D)) -> scores (B, K)``, with ``forward = forward_head . forward_features``,
  so inference can encode hypotheses in chunks and score all of them together.

Architectures: ``refiner`` and ``ranker`` (this project's designs) and ``foundationpose_refiner`` and
``foundationpose_ranker`` (the layouts of FoundationPose's released networks, :mod:`posenet.models.foundationpose`;
variants ``refiner_foundationpose`` and ``ranker_foundationpose``). Code that needs "a refiner" asks for the
role (:func:`architecture_role`), never for an architecture name.

The exported-folder format (write and read) is :mod:`posenet.export`.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from posenet.models import foundationpose as _foundationpose
from posenet.models import ranker as _ranker
from posenet.models import refiner as _refiner
from posenet.models.foundationpose import FoundationPoseRanker, FoundationPoseRefiner
from posenet.models.ranker import Ranker
from posenet.models.refiner import Refiner

ARCHITECTURES: dict[str, type[nn.Module]] = {"refiner": Refiner, "ranker": Ranker, **_foundationpose.ARCHITECTURES}
"""Architecture name -> model class (``cls.architecture`` equals the name)."""

ROLES = ("refiner", "ranker")
"""What a network is for (``cls.role``): the interface it has (module docstring)."""

VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: ("refiner", args) for name, args in _refiner.VARIANTS.items()},
    **{name: ("ranker", args) for name, args in _ranker.VARIANTS.items()},
    **_foundationpose.VARIANTS,
}
"""Variant name -> (architecture, arguments)."""


def architecture_role(name: str) -> str:
    """The role (``"refiner"`` or ``"ranker"``) of an architecture or variant name; KeyError when unknown."""
    arch = VARIANTS[name][0] if name in VARIANTS else name
    if arch not in ARCHITECTURES:
        raise KeyError(f"unknown model {name!r}; architectures: {sorted(ARCHITECTURES)}, variants: {list_models()}")
    return ARCHITECTURES[arch].role


def list_models() -> list[str]:
    """Registered variant names, sorted."""
    return sorted(VARIANTS)


def create_model(name: str, **args: Any) -> nn.Module:
    """Build a variant (its arguments, updated by ``args``) or an architecture (from ``args`` alone)."""
    if name in VARIANTS:
        arch, base = VARIANTS[name]
        return ARCHITECTURES[arch](**{**base, **args})
    if name in ARCHITECTURES:
        return ARCHITECTURES[name](**args)
    raise KeyError(f"unknown model {name!r}; architectures: {sorted(ARCHITECTURES)}, variants: {list_models()}")


def model_from_config(cfg: Mapping[str, Any]) -> nn.Module:
    """Build from a config section ``{"name": architecture or variant, "args": {...}}`` (e.g. configs/model/*.yaml)."""
    if "name" not in cfg:
        raise KeyError(f"model config needs a 'name' (architecture or variant), got keys {sorted(cfg)}")
    return create_model(str(cfg["name"]), **dict(cfg.get("args") or {}))


def model_spec(model: nn.Module) -> tuple[str, dict[str, Any]]:
    """``(architecture, arguments)`` that rebuild ``model`` (unwrapped from DDP / torch.compile)."""
    m = unwrap_model(model)
    if not hasattr(m, "architecture") or not hasattr(m, "args"):
        raise TypeError(f"{type(m).__name__} is not a registered network (no .architecture / .args)")
    return m.architecture, dict(m.args)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The plain network inside DistributedDataParallel / DataParallel / torch.compile wrappers."""
    while True:
        if isinstance(model, (nn.parallel.DistributedDataParallel, nn.DataParallel)):
            model = model.module
        elif hasattr(model, "_orig_mod"):
            model = model._orig_mod
        else:
            return model


def clean_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state dict with the wrapper prefixes (``module.`` from DDP, ``_orig_mod.`` from torch.compile) removed.

    The one place where those prefixes are handled; saving and loading both go through it.
    """
    out = {}
    for key, value in state.items():
        while True:
            for prefix in ("module.", "_orig_mod."):
                if key.startswith(prefix):
                    key = key[len(prefix):]
                    break
            else:
                break
        out[key] = value
    return out


__all__ = [
    "ARCHITECTURES", "FoundationPoseRanker", "FoundationPoseRefiner", "ROLES", "VARIANTS", "Ranker", "Refiner",
    "architecture_role", "clean_state_dict", "create_model", "list_models", "model_from_config", "model_spec",
    "unwrap_model",
]
