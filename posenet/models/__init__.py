"""Networks (refiner, ranker), their registry, and loading of exported model folders.

Registry: an *architecture* is a model class (``refiner``, ``ranker``) built from explicit arguments;
a *variant* is a name for a set of those arguments (``refiner_paper``, ``refiner_small``, ...).
``create_model(name, **overrides)`` accepts either.

An exported model is a folder (written by ``training.export.export``)::

    DIR/model.safetensors   the state dict (float tensors, no pickle)
    DIR/config.json         {"format": "fpsynth.model", "version": 1, "architecture": str, "arguments": {...},
                             "weights": {"file": "model.safetensors", "sha256": str, "num_parameters": int},
                             "input": {"size": [S, S], "channels": C, "crop_ratio": float, "normalisers": {...}},
                             "inputs"/"outputs": tensor shapes, "rotation_representation": str | null,
                             "pose_update": {...} | null, "training_data": {"manifest_hash": str | null},
                             "onnx": {...} | null, "package_version": str, "torch_version": str, "extra": {...}}
    DIR/model.onnx          optional

``load_exported(DIR)`` rebuilds the network from ``config.json`` alone and refuses weights that disagree.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from posenet.models import ranker as _ranker
from posenet.models import refiner as _refiner
from posenet.pose_update import MAX_ROTATION_RAD, apply_update, rotation_angle, so3_exp, so3_log, targets
from posenet.models.ranker import Ranker
from posenet.models.refiner import Refiner
from geometry.errors import UserError

EXPORT_FORMAT = "fpsynth.model"
EXPORT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
ONNX_FILE = "model.onnx"

ARCHITECTURES: dict[str, type[nn.Module]] = {"refiner": Refiner, "ranker": Ranker}
"""Architecture name -> model class (``cls.architecture`` equals the name)."""

VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: ("refiner", args) for name, args in _refiner.VARIANTS.items()},
    **{name: ("ranker", args) for name, args in _ranker.VARIANTS.items()},
}
"""Variant name -> (architecture, arguments)."""


class ExportedModelError(UserError, ValueError):
    """An exported model folder that cannot be loaded; the message names the file and the problem."""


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


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_export_config(path: str | Path) -> dict[str, Any]:
    """The validated ``config.json`` of an exported model folder (raises ExportedModelError)."""
    cfg_path = Path(path) / CONFIG_FILE
    if not cfg_path.is_file():
        raise ExportedModelError(f"{cfg_path}: not found (an exported model folder needs {CONFIG_FILE} and {WEIGHTS_FILE})")
    try:
        cfg = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ExportedModelError(f"{cfg_path}: not valid JSON ({exc})") from exc
    if not isinstance(cfg, dict) or cfg.get("format") != EXPORT_FORMAT:
        got = cfg.get("format") if isinstance(cfg, dict) else type(cfg).__name__
        raise ExportedModelError(f"{cfg_path}: 'format' must be {EXPORT_FORMAT!r}, got {got!r}")
    if cfg.get("version") != EXPORT_VERSION:
        raise ExportedModelError(f"{cfg_path}: format version {cfg.get('version')!r}, but this code reads version "
                                 f"{EXPORT_VERSION}; re-export the checkpoint with this version")
    if cfg.get("architecture") not in ARCHITECTURES:
        raise ExportedModelError(f"{cfg_path}: 'architecture' {cfg.get('architecture')!r} is not one of {sorted(ARCHITECTURES)}")
    if not isinstance(cfg.get("arguments"), dict):
        raise ExportedModelError(f"{cfg_path}: 'arguments' must be an object of constructor arguments")
    weights = cfg.get("weights")
    if not isinstance(weights, dict) or not isinstance(weights.get("sha256"), str):
        raise ExportedModelError(f"{cfg_path}: 'weights' must be an object with 'file' and 'sha256'")
    return cfg


def load_exported(path: str | Path, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild an exported network from ``path/config.json`` and load ``path/model.safetensors`` into it.

    Returns the model in eval mode. Raises ExportedModelError naming the file when the config is
    missing, malformed, of another format version or an unknown architecture; when its arguments do
    not build the network; when the weights file is missing, corrupted (SHA-256 differs from the
    config's, or unreadable), or its tensors do not match the network (missing or unexpected keys,
    shape mismatches).
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    cfg = read_export_config(path)
    cfg_path = path / CONFIG_FILE
    try:
        model = ARCHITECTURES[cfg["architecture"]](**cfg["arguments"])
    except (TypeError, ValueError) as exc:
        raise ExportedModelError(f"{cfg_path}: 'arguments' do not build a {cfg['architecture']}: {exc}") from exc

    w_path = path / cfg["weights"].get("file", WEIGHTS_FILE)
    if not w_path.is_file():
        raise ExportedModelError(f"{w_path}: weights file not found")
    digest = file_sha256(w_path)
    if digest != cfg["weights"]["sha256"]:
        raise ExportedModelError(f"{w_path}: corrupted or replaced: SHA-256 {digest[:16]}... differs from "
                                 f"{cfg['weights']['sha256'][:16]}... recorded in {cfg_path}")
    try:
        state = load_file(str(w_path), device=str(map_location))
    except (SafetensorError, OSError, RuntimeError) as exc:
        raise ExportedModelError(f"{w_path}: not a readable safetensors file ({exc})") from exc
    check_state_dict(model, state, f"{w_path} vs {cfg_path}")
    model.load_state_dict(state, strict=True)
    return model.to(map_location).eval()


def check_state_dict(model: nn.Module, state: Mapping[str, torch.Tensor], where: str) -> None:
    """Raise ExportedModelError unless ``state`` has exactly ``model``'s keys with the same shapes."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [f"{k}: weights {tuple(state[k].shape)}, config builds {tuple(v.shape)}"
              for k, v in expected.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s) {_few(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key(s) {_few(unexpected)}")
    if shapes:
        problems.append(f"{len(shapes)} shape mismatch(es) {_few(shapes)}")
    if problems:
        raise ExportedModelError(f"{where}: weights do not match the architecture in the config: " + "; ".join(problems))


def _few(items: list[str], n: int = 3) -> str:
    return "[" + ", ".join(items[:n]) + (", ..." if len(items) > n else "") + "]"


__all__ = [
    "ARCHITECTURES", "CONFIG_FILE", "EXPORT_FORMAT", "EXPORT_VERSION", "MAX_ROTATION_RAD", "ONNX_FILE", "VARIANTS",
    "WEIGHTS_FILE", "ExportedModelError", "Ranker", "Refiner", "apply_update", "check_state_dict", "clean_state_dict",
    "create_model", "file_sha256", "list_models", "load_exported", "model_from_config", "model_spec",
    "read_export_config", "rotation_angle", "so3_exp", "so3_log", "targets", "unwrap_model",
]
