"""A released FoundationPose run folder: ``model_best.pth`` + ``config.yml``, read (checked) and written.

NVlabs/FoundationPose ships each trained network as a run folder (refiner ``2023-10-28-18-33-37``, scorer
``2024-01-11-20-02-45``)::

    RUN/model_best.pth   torch.save of {"model": state_dict} (or a bare state dict)
    RUN/config.yml       the training config (OmegaConf YAML): c_in, use_BN, input_resize, crop_ratio,
                         normalize_xyz, trans_rep, rot_rep, rot_normalizer (rad), trans_normalizer, use_normal,
                         zfar, ...

:func:`read_run` reads one, tells refiner from scorer by its keys (:data:`posenet.released.keymap.RELEASED_ROLE_KEYS`),
and checks the config against what the released predictors do with it (``learning/training/predict_*.py``):
a key they read must hold a value whose meaning this project reproduces, with the predictors' defaults for
absent keys (``c_in`` 4, ``use_BN`` false, ``normalize_xyz`` false, ``crop_ratio`` 1.2, ``trans_rep`` tracknet,
``rot_rep`` axis_angle); anything else is a :class:`ReleasedRunError` naming the file and the key. The weights
load with ``torch.load(weights_only=True)``; a file that needs arbitrary unpickling is refused unless the
caller allows it (``allow_pickle``: only for a file from a source you trust).

:func:`write_run` writes the same layout (our FoundationPose-layout network through
:func:`posenet.released.keymap.to_released`): the round-trip tests, the parity test, and a user who wants
FoundationPose's own code to run weights fine-tuned here use it.
"""
from __future__ import annotations

import math
import pickle
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml

from dataset.io import atomic_path
from geometry.errors import DataError
from posenet.export import file_sha256
from posenet.models import clean_state_dict, model_spec
from posenet.released.keymap import RELEASED_CLASS, released_role, to_released

CHECKPOINT_FILE = "model_best.pth"
CONFIG_FILE = "config.yml"

PREDICTOR_DEFAULTS: dict[str, dict[str, Any]] = {
    "refiner": {"c_in": 4, "use_BN": False, "use_normal": False, "use_mask": False, "normalize_xyz": False,
                "crop_ratio": 1.2, "n_view": 1, "trans_rep": "tracknet", "rot_rep": "axis_angle"},
    "ranker": {"c_in": 4, "use_BN": False, "use_normal": False, "normalize_xyz": False, "crop_ratio": 1.2},
}
"""What the released predictors assume for keys a config.yml lacks (``PoseRefinePredictor`` / ``ScorePredictor``)."""

SUPPORTED: dict[str, tuple[Any, str]] = {
    "c_in": (6, "6 input channels (RGB + xyz)"),
    "use_BN": (True, "BatchNorm after every convolution"),
    "use_normal": (False, "no normal maps"),
    "use_mask": (False, "no mask channel"),
    "normalize_xyz": (True, "xyz normalised by the object radius (translation in radii)"),
    "n_view": (1, "one rendered view per crop"),
    "trans_rep": ("tracknet", "the tracknet translation update"),
    "rot_rep": ("axis_angle", "the axis-angle rotation update"),
}
"""Config key -> (the value this project reproduces, what it means)."""


class ReleasedRunError(DataError):
    """A released run folder (or file) that cannot be imported; the message names the file and the problem."""


@dataclass(frozen=True)
class ReleasedRun:
    """A checked released run.

    Attributes:
        folder: the run folder.
        role: ``"refiner"`` (RefineNet) or ``"ranker"`` (ScoreNetMultiPair).
        state: the state dict in the released key layout (no ``module.`` prefixes).
        config: config.yml as a plain dict, with the predictor defaults of absent keys filled in.
        checkpoint_sha256: hex SHA-256 of ``model_best.pth``.
        input_size: crop side S (``input_resize``), pixels.
        crop_ratio: window side / projected diameter.
        max_rotation_deg: the refiner's rotation bound (``rot_normalizer``, stored in radians); None for the scorer.
    """

    folder: Path
    role: str
    state: dict[str, torch.Tensor] = field(repr=False)
    config: dict[str, Any] = field(repr=False)
    checkpoint_sha256: str
    input_size: int
    crop_ratio: float
    max_rotation_deg: float | None


def read_run(folder: str | Path, role: str | None = None, allow_pickle: bool = False) -> ReleasedRun:
    """Read and check the run in ``folder`` (module docstring); with ``role``, it must be that network.

    Raises :class:`ReleasedRunError` naming the file: missing folder or files, a checkpoint that is truncated,
    corrupted or not a state dict (or needs unpickling and ``allow_pickle`` is false), a scorer given where a
    refiner is expected (and the other way round), a config that is not a mapping or holds a setting this
    project does not reproduce.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReleasedRunError(f"{folder}: not a folder (a released run folder holds {CHECKPOINT_FILE} and "
                               f"{CONFIG_FILE})")
    ckpt_path, cfg_path = folder / CHECKPOINT_FILE, folder / CONFIG_FILE
    for p in (ckpt_path, cfg_path):
        if not p.is_file():
            raise ReleasedRunError(f"{p}: not found (a released run folder holds {CHECKPOINT_FILE} and {CONFIG_FILE})")
    state = load_state(ckpt_path, allow_pickle)
    found = released_role(state)
    if found is None:
        raise ReleasedRunError(f"{ckpt_path}: not a FoundationPose RefineNet or ScoreNetMultiPair state dict "
                               f"(e.g. its keys start {sorted(state)[:3]})")
    if role is not None and found != role:
        flag = "--scorer" if found == "ranker" else "--refiner"
        raise ReleasedRunError(f"{ckpt_path}: holds the released {RELEASED_CLASS[found]} (the "
                               f"{'scorer' if found == 'ranker' else 'refiner'}), not a {RELEASED_CLASS[role]}; "
                               f"give this run as {flag}")
    config = read_config(cfg_path, found)
    size = _input_size(config, cfg_path)
    crop_ratio = _number(config, "crop_ratio", cfg_path, low=0.0)
    bound = None
    if found == "refiner":
        if "rot_normalizer" not in config:
            raise ReleasedRunError(f"{cfg_path}: 'rot_normalizer' (the refiner's rotation bound, radians) is missing")
        bound = math.degrees(_number(config, "rot_normalizer", cfg_path, low=0.0))
    return ReleasedRun(folder, found, state, config, file_sha256(ckpt_path), size, crop_ratio, bound)


def load_state(path: Path, allow_pickle: bool = False) -> dict[str, torch.Tensor]:
    """The state dict of a released checkpoint (``{"model": state}`` or a bare state dict), on the CPU."""
    with open(path, "rb") as f:
        head = f.read(2)
    if not zipfile.is_zipfile(path):
        if head == b"PK":
            raise ReleasedRunError(f"{path}: not a readable PyTorch checkpoint: a truncated or corrupted torch zip "
                                   "archive (copy the file again)")
        if not head.startswith(b"\x80"):  # not the legacy format (a pickle) either
            raise ReleasedRunError(f"{path}: not a readable PyTorch checkpoint (neither a torch zip archive nor a "
                                   f"pickle; it starts with {head!r})")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=not allow_pickle)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower() or "weights_only" in str(exc).lower():
            raise ReleasedRunError(f"{path}: holds objects other than tensors and plain containers, which "
                                   f"torch.load(weights_only=True) refuses ({str(exc).splitlines()[0][:160]})",
                                   hint="if the file comes from a source you trust (the official release), import "
                                        "it with --allow-pickle") from exc
        raise ReleasedRunError(f"{path}: not a readable PyTorch checkpoint ({exc})") from exc
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ReleasedRunError(f"{path}: not a readable PyTorch checkpoint: truncated or corrupted? "
                               f"({str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__})") from exc
    if isinstance(obj, Mapping) and "model" in obj and isinstance(obj["model"], Mapping):
        obj = obj["model"]
    if not isinstance(obj, Mapping) or not obj or not all(torch.is_tensor(v) for v in obj.values()):
        raise ReleasedRunError(f"{path}: holds a {type(obj).__name__}, not a state dict of tensors (or "
                               "{'model': state_dict})")
    return clean_state_dict(obj)


def read_config(path: Path, role: str) -> dict[str, Any]:
    """config.yml as a plain dict with the predictor defaults filled in; checked against :data:`SUPPORTED`."""
    try:
        cfg = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ReleasedRunError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(cfg, dict):
        raise ReleasedRunError(f"{path}: must be a mapping of training settings, got {type(cfg).__name__}")
    cfg = {**PREDICTOR_DEFAULTS[role], **{k: v for k, v in cfg.items() if v is not None or k not in
                                           PREDICTOR_DEFAULTS[role]}}
    for key in PREDICTOR_DEFAULTS[role]:
        want, meaning = SUPPORTED.get(key, (None, ""))
        if key in SUPPORTED and cfg[key] != want:
            raise ReleasedRunError(f"{path}: {key}={cfg[key]!r} is not supported: this project reproduces "
                                   f"{key}={want!r} ({meaning}), the setting of the released networks")
    return cfg


def write_run(model: torch.nn.Module, folder: str | Path, config: Mapping[str, Any] | None = None) -> Path:
    """Write ``folder/model_best.pth`` ({"model": released state dict}) and ``folder/config.yml`` for a network of
    the FoundationPose layout (``foundationpose_refiner`` / ``foundationpose_ranker``); returns the folder.

    The config holds what :func:`read_run` (and the released predictors) read, from the network's arguments, updated
    by ``config``; the crop ratio defaults to the released values (refiner 1.2, scorer 1.1).
    """
    arch, args = model_spec(model)
    if arch not in ("foundationpose_refiner", "foundationpose_ranker"):
        raise ValueError(f"write_run: a {arch} has no released layout; only foundationpose_refiner and "
                         "foundationpose_ranker do")
    role = "refiner" if arch == "foundationpose_refiner" else "ranker"
    state = to_released({k: v.detach().cpu() for k, v in model.state_dict().items()}, role)
    cfg: dict[str, Any] = {"c_in": int(args["in_channels"]), "use_BN": True, "use_normal": False,
                           "normalize_xyz": True, "input_resize": [int(args["input_size"])] * 2,
                           "crop_ratio": 1.2 if role == "refiner" else 1.1, "zfar": float("inf")}
    if role == "refiner":
        cfg.update(trans_rep="tracknet", rot_rep="axis_angle", use_mask=False, n_view=1,
                   rot_normalizer=math.radians(float(args["max_rotation_deg"])), trans_normalizer=[0.02, 0.02, 0.05])
    cfg.update(dict(config or {}))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / CHECKPOINT_FILE) as tmp:
        torch.save({"model": state}, tmp)
    with atomic_path(folder / CONFIG_FILE) as tmp:
        tmp.write_text(yaml.safe_dump(cfg, sort_keys=True))
    return folder


def _input_size(cfg: Mapping[str, Any], path: Path) -> int:
    size = cfg.get("input_resize")
    if not isinstance(size, (list, tuple)) or len(size) != 2 or size[0] != size[1] or not isinstance(size[0], int) \
            or size[0] < 8 or size[0] % 8:
        raise ReleasedRunError(f"{path}: input_resize must be a square [S, S] with S a multiple of 8 (released: "
                               f"[160, 160]), got {size!r}")
    return int(size[0])


def _number(cfg: Mapping[str, Any], key: str, path: Path, low: float) -> float:
    value = cfg.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= low:
        raise ReleasedRunError(f"{path}: {key} must be a number > {low:g}, got {value!r}")
    return float(value)
