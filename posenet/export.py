"""The exported-model folder: its ``config.json`` contract, writing it and reading it back.

This module is the one owner of the format. Training writes folders through :func:`export`
(``training.checkpoint_export`` adds only what needs a training checkpoint); inference and ``init.*`` read them
with :func:`load_exported` and :meth:`posenet.net_input.NetInput.from_export_config`, with no training code::

    DIR/model.safetensors   the state dict (float tensors, no pickle)
    DIR/config.json         {"format": "fpsynth.model", "version": 1, "architecture": str, "arguments": {...},
                             "weights": {"file": "model.safetensors", "sha256": str, "num_parameters": int,
                                         "dtype": "float32"},
                             "input": {"size": [S, S], "channels": C, "crop_ratio": float, "normalisers": {...},
                                       "render_backend": str, "profile": str, "window": {...}, "shading": {...}},
                             "inputs"/"outputs": tensor shapes, "rotation_representation": str | null,
                             "pose_update": {...} | null, "training_data": {"manifest_hash": str | null},
                             "onnx": {...} | null, "package_version": str, "torch_version": str, "extra": {...},
                             "licence": {...} (optional), "source": {...} (optional)}
    DIR/model.onnx          optional

``input`` says how the network's crops were made, which is what inference must repeat:

    crop_ratio        crop side / projected object diameter (paper: refiner 1.2, ranker 1.1)
    normalisers       {"rgb": {"mean": [3], "std": [3]}, "xyz": {"zero_beyond": c, "zero": "pixel" | "component",
                       "min_depth": m, ...}, "depth": {DepthFilterSpec fields}}; every part optional
    render_backend    the render backend (``posenet.render.BACKENDS``) that drew the training crops
    profile           the preprocessing profile (``posenet.profiles.PROFILES``) whose settings fill in what the
                      folder does not record (hypothesis grid, iterations, depth filters when absent)
    window            {"focal": "mean" | "max", "integer_edges": bool} (``posenet.crops.WindowRule``)
    shading           {"model", "ambient", "diffuse"} of the hypothesis renders (``posenet.render.shading``)

``render_backend``, ``profile``, ``window``, ``shading`` and the xyz ``zero`` / ``min_depth`` are optional: a
folder without them means ``warp``, ``fpsynth`` and the profile's rules.

``licence`` (optional) states the terms the weights are under, for weights derived from someone else's
(``posenet.released``: FoundationPose's released networks are non-commercial); a network trained from an
exported folder that has one carries it on (``training``). ``source`` (optional) says where imported weights came
from (project, run, file and its SHA-256, the run's config).

:func:`export` takes ``extra_config`` with what the network does not know itself: ``crop_ratio``,
``normalisers`` and ``data_manifest_hash`` (required), ``render_backend`` and ``profile`` (optional,
defaults as above), anything else is kept under ``"extra"``. Weights that are not finite (NaN or inf)
are refused, naming the tensor. The ONNX file (optional) is written and checked by
:func:`posenet.onnx_export.export_onnx`; export fails unless onnxruntime agrees with PyTorch within
``onnx_atol`` (1e-4).

``load_exported(DIR)`` rebuilds the network from ``config.json`` alone and refuses weights that disagree
(SHA-256, keys, shapes).
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dataset.io import atomic_path
from geometry.errors import UserError
from posenet.models import ARCHITECTURES, clean_state_dict, model_spec, unwrap_model
from posenet.profiles import DEFAULT_PROFILE, PROFILES
from posenet.render import BACKENDS, DEFAULT_BACKEND

EXPORT_FORMAT = "fpsynth.model"
EXPORT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
ONNX_FILE = "model.onnx"
REQUIRED_EXTRA = ("crop_ratio", "normalisers", "data_manifest_hash")


class ExportedModelError(UserError, ValueError):
    """An exported model folder that cannot be loaded; the message names the file and the problem."""


class ExportError(UserError, RuntimeError):
    """Export could not produce a faithful model folder (bad extra config, ONNX mismatch, non-finite weights)."""


# ----------------------------------------------------------------------------- writing

def export(
    model: nn.Module,
    out_dir: str | Path,
    extra_config: Mapping[str, Any],
    onnx: bool = False,
    onnx_atol: float = 1e-4,
) -> Path:
    """Write ``out_dir/model.safetensors`` and ``out_dir/config.json`` (and ``model.onnx`` if asked); returns ``out_dir``.

    ``model`` may be wrapped (DDP, torch.compile); it is exported in eval mode on the CPU and left
    as it was. ``extra_config`` must hold the keys in ``REQUIRED_EXTRA`` (see the module docstring).
    ``config.json`` is written last, so a folder with a config is complete.
    """
    from safetensors.torch import save_file

    extra = dict(extra_config)
    missing = [k for k in REQUIRED_EXTRA if k not in extra]
    if missing:
        raise ExportError(f"export: extra_config lacks {missing}; it needs {list(REQUIRED_EXTRA)} "
                          "(from the data config / training checkpoint 'extra')")
    crop_ratio = float(extra.pop("crop_ratio"))
    if not crop_ratio > 0:
        raise ExportError(f"export: crop_ratio must be > 0, got {crop_ratio}")
    normalisers = extra.pop("normalisers")
    if not isinstance(normalisers, Mapping):
        raise ExportError(f"export: normalisers must be a dict, got {type(normalisers).__name__}")
    manifest_hash = extra.pop("data_manifest_hash")
    backend = str(extra.pop("render_backend", DEFAULT_BACKEND))
    profile = str(extra.pop("profile", DEFAULT_PROFILE))
    window, shading = extra.pop("window", None), extra.pop("shading", None)
    licence, source = extra.pop("licence", None), extra.pop("source", None)
    if backend not in BACKENDS:
        raise ExportError(f"export: render_backend must be one of {sorted(BACKENDS)}, got {backend!r}")
    if profile not in PROFILES:
        raise ExportError(f"export: profile must be one of {sorted(PROFILES)}, got {profile!r}")

    net = unwrap_model(model)
    name, args = model_spec(net)
    state = {k: v.detach().cpu().contiguous() for k, v in clean_state_dict(net.state_dict()).items()}
    check_finite(state, f"export of the {name}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w_path = out_dir / WEIGHTS_FILE
    with atomic_path(w_path) as tmp:
        save_file(state, str(tmp), metadata={"format": "pt", "architecture": name})

    desc = net.describe()
    config = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "architecture": name,
        "arguments": args,
        "weights": {"file": WEIGHTS_FILE, "sha256": file_sha256(w_path),
                    "num_parameters": sum(p.numel() for p in net.parameters()), "dtype": "float32"},
        "input": {"size": [net.input_size, net.input_size], "channels": net.in_channels,
                  "crop_ratio": crop_ratio, "normalisers": _jsonable(normalisers, "normalisers"),
                  "render_backend": backend, "profile": profile,
                  **({"window": _jsonable(window, "window")} if window is not None else {}),
                  **({"shading": _jsonable(shading, "shading")} if shading is not None else {})},
        "inputs": desc["inputs"],
        "outputs": desc["outputs"],
        "rotation_representation": desc["rotation_representation"],
        "pose_update": desc["pose_update"],
        "training_data": {"manifest_hash": manifest_hash},
        "onnx": None,
        "package_version": _package_version(),
        "torch_version": torch.__version__,
        "extra": _jsonable(extra, "extra_config"),
    }
    if licence is not None:
        config["licence"] = _jsonable(licence, "licence")
    if source is not None:
        config["source"] = _jsonable(source, "source")
    if onnx:
        from posenet.onnx_export import export_onnx  # imported here: it imports this module for ExportError
        config["onnx"] = export_onnx(net, out_dir / ONNX_FILE, atol=onnx_atol)
    text = json.dumps(config, indent=2) + "\n"
    with atomic_path(out_dir / CONFIG_FILE) as tmp:
        tmp.write_text(text)
    return out_dir


def check_finite(state: Mapping[str, torch.Tensor], where: str) -> None:
    """Raise ExportError naming the first floating-point tensor of ``state`` with NaN or inf values."""
    for key, value in state.items():
        if torch.is_tensor(value) and value.is_floating_point():
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                raise ExportError(f"{where}: weight tensor {key!r} holds {int(bad.sum())} non-finite value(s) (NaN "
                                  f"or inf) of {value.numel()}: training diverged or the file is corrupted",
                                  hint="export an earlier checkpoint of the run (checkpoints/step_*.pt)")


# ----------------------------------------------------------------------------- reading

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
    inp = cfg.get("input")
    if isinstance(inp, dict):
        for key, known in (("render_backend", BACKENDS), ("profile", PROFILES)):
            if key in inp and inp[key] not in known:
                raise ExportedModelError(f"{cfg_path}: input.{key} {inp[key]!r} is not one of {sorted(known)} "
                                         "(written by a newer version?)")
    return cfg


def describe_export(cfg: Mapping[str, Any], *details: str) -> str:
    """One line naming an exported model from its ``config.json``: ``arch (N parameters, input WxH, details...)``."""
    w, h = cfg["input"]["size"][:2]
    parts = [f"{cfg['weights']['num_parameters']:,} parameters", f"input {w}x{h}", *details]
    return f"{cfg['architecture']} ({', '.join(parts)})"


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


def _jsonable(value: Any, where: str) -> Any:
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError) as exc:
        raise ExportError(f"export: {where} is not JSON-serialisable ({exc})") from exc


def _package_version() -> str | None:
    try:
        return metadata.version("fpsynth")
    except metadata.PackageNotFoundError:
        return None
