"""Training checkpoints: everything needed to resume a run exactly, in one ``torch.save`` file.

A checkpoint is a dict of plain containers and tensors, loadable with ``torch.load(weights_only=True)``::

    {
      "format_version": 1,
      "model_name": str,            architecture ("refiner" | "ranker"), see posenet.models.ARCHITECTURES
      "model_args": dict,           its constructor arguments: ARCHITECTURES[model_name](**model_args) rebuilds it
      "model": state_dict,          no DDP "module." / torch.compile "_orig_mod." prefixes
      "step": int,                  optimiser steps taken
      "extra": dict,                caller's plain data; for export it must hold "crop_ratio", "normalisers",
                                    "data_manifest_hash" (see training.checkpoint_export)
      "optimizer": state_dict | None, "scheduler": state_dict | None, "scaler": state_dict | None,
      "rng": {"python": random.getstate(), "numpy": legacy global state, "torch": ByteTensor,
              "cuda": [ByteTensor per device] | None, "generators": {name: numpy bit_generator.state}},
      "model_sha256": str,          hex SHA-256 of the model state dict (``state_dict_sha256``), checked on read
    }

Integrity: ``read_checkpoint`` recomputes ``model_sha256`` and refuses a file whose weights differ ("model
weights do not match their checksum: the file is corrupted"); a torch zip does not notice flipped bytes inside
a tensor by itself. Checkpoints written before the checksum existed still load, with a warning. A file that
is not a torch zip archive at all (random bytes, text, empty) is refused with one line saying what it is.

Files are written atomically and durably (``dataset.io.atomic_path(fsync=True)``: temporary file in the
same folder, fsync, rename), so a crash never leaves a truncated checkpoint under its final name. ``latest_checkpoint`` finds the newest
``step_{step:08d}.pt`` in a folder for ``resume=true``. RNG states are the calling process's; under
DDP each rank that should resume its own streams must save and load its own file.
"""
from __future__ import annotations

import hashlib
import logging
import pickle
import random
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from posenet.models import ARCHITECTURES, clean_state_dict, model_spec, unwrap_model
from dataset.io import atomic_path
from geometry.errors import UserError

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ("format_version", "model_name", "model_args", "model", "step", "extra")
_NAME = re.compile(r"^step_(\d{8,})\.pt$")


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be read or does not fit; the message names the file and the problem."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """No file at the checkpoint path (a user error that is also a FileNotFoundError)."""


def state_dict_sha256(state: Mapping[str, torch.Tensor]) -> str:
    """Hex SHA-256 over a state dict in key order: each key, dtype, shape and the tensor's raw bytes (CPU).

    Checkpoints store it for their ``clean_state_dict`` (no DDP / torch.compile prefixes)."""
    h = hashlib.sha256()
    for key, value in state.items():
        if not torch.is_tensor(value):
            h.update(f"{key}|{value!r}\n".encode())
            continue
        t = value.detach().cpu().contiguous()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}\n".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().data)
    return h.hexdigest()


def checkpoint_path(folder: str | Path, step: int) -> Path:
    """``folder/step_{step:08d}.pt``: the name ``latest_checkpoint`` looks for."""
    return Path(folder) / f"step_{step:08d}.pt"


def latest_checkpoint(folder: str | Path) -> Path | None:
    """The ``step_*.pt`` file with the highest step in ``folder``, or None when there is none."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return max(found)[1] if found else None


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    step: int,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    scaler: Any | None = None,
    extra: Mapping[str, Any] | None = None,
    generators: Mapping[str, np.random.Generator] | None = None,
) -> Path:
    """Write a checkpoint of ``model`` (DDP / compiled wrappers are unwrapped) atomically to ``path``.

    ``scheduler`` and ``scaler`` are anything with ``state_dict()`` (an LR scheduler, a GradScaler).
    ``extra`` must hold only dicts, lists, tuples, str, int, float, bool, None and tensors (so that
    ``weights_only`` loading works; convert OmegaConf configs with ``OmegaConf.to_container``).
    ``generators``: numpy Generators whose states are saved under their names, with the global
    python / numpy / torch / CUDA RNG states.
    """
    extra = dict(extra or {})
    _check_plain(extra, "extra")
    name, args = model_spec(model)
    state = clean_state_dict(unwrap_model(model).state_dict())
    ckpt = {
        "format_version": CHECKPOINT_VERSION,
        "model_name": name,
        "model_args": args,
        "model": state,
        "model_sha256": state_dict_sha256(state),
        "step": int(step),
        "extra": extra,
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "scaler": scaler.state_dict() if scaler is not None else None,
        "rng": rng_state(generators),
    }
    path = Path(path)
    with atomic_path(path, fsync=True) as tmp:
        torch.save(ckpt, tmp)
    return path


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu", weights_only: bool = True) -> dict[str, Any]:
    """The validated checkpoint dict, restoring nothing.

    ``weights_only=True`` (the default) unpickles only tensors and plain containers; pass False only
    for a file you trust that holds other objects.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: a folder, not a checkpoint file (such as RUN/checkpoints/last.pt)")
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint not found: {path}")
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as f:
            zip_start = f.read(4) == b"PK\x03\x04"
        if zip_start:
            raise CheckpointError(f"{path}: not a readable torch checkpoint, truncated or corrupted? (a zip archive "
                                  f"without its end: {path.stat().st_size} bytes, no central directory)")
        raise CheckpointError(f"{path}: not a torch checkpoint: {_what_is(path)}, not the zip archive torch.save "
                              "writes")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=weights_only)
    except pickle.UnpicklingError as exc:
        hint = " If you trust this file, load it with weights_only=False." if weights_only else ""
        raise CheckpointError(f"{path}: holds objects that weights_only loading refuses ({_one_line(exc)}).{hint}") \
            from exc
    except Exception as exc:  # noqa: BLE001 - a damaged zip fails in many ways inside torch
        raise CheckpointError(f"{path}: not a readable torch checkpoint, truncated or corrupted? "
                              f"({type(exc).__name__}: {_one_line(exc)})") from exc
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path}: a checkpoint is a dict, got {type(ckpt).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: missing key(s) {missing}; a checkpoint needs {list(REQUIRED_KEYS)}")
    if ckpt["format_version"] != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {ckpt['format_version']!r}, this code reads "
                              f"{CHECKPOINT_VERSION}")
    if ckpt["model_name"] not in ARCHITECTURES:
        raise CheckpointError(f"{path}: model_name {ckpt['model_name']!r} is not one of {sorted(ARCHITECTURES)}")
    if not isinstance(ckpt["model"], Mapping):
        raise CheckpointError(f"{path}: 'model' must be a state dict, got {type(ckpt['model']).__name__}")
    expected = ckpt.get("model_sha256")
    if expected is None:
        log.warning("%s: no weights checksum (no model_sha256 key): corruption cannot be detected", path)
    elif state_dict_sha256(clean_state_dict(ckpt["model"])) != expected:  # wrapper prefixes do not count
        raise CheckpointError(f"{path}: model weights do not match their checksum: the file is corrupted",
                              hint="use another checkpoint of the run (checkpoints/step_*.pt) or train again")
    return ckpt


def load_checkpoint(
    path: str | Path,
    model: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    scaler: Any | None = None,
    generators: Mapping[str, np.random.Generator] | None = None,
    restore_rng: bool = True,
    map_location: str | torch.device = "cpu",
    weights_only: bool = True,
) -> dict[str, Any]:
    """Read ``path`` and restore into what is given; returns the checkpoint dict (``["step"]``, ``["extra"]``, ...).

    ``model`` must be the same architecture with the same arguments as the saved one (else
    CheckpointError); wrappers (DDP, torch.compile) are fine. ``optimizer`` / ``scheduler`` /
    ``scaler`` get their saved states (CheckpointError if the file has none). With ``restore_rng``,
    the python, numpy, torch and (when saved and available) CUDA global RNG states are restored, and
    each Generator in ``generators`` is set in place to its saved state.
    """
    ckpt = read_checkpoint(path, map_location, weights_only)
    if model is not None:
        name, args = model_spec(model)
        if (name, args) != (ckpt["model_name"], ckpt["model_args"]):
            raise CheckpointError(f"{path}: holds {ckpt['model_name']}({_args(ckpt['model_args'])}), but the model "
                                  f"given is {name}({_args(args)})")
        unwrap_model(model).load_state_dict(clean_state_dict(ckpt["model"]))
    for key, obj in (("optimizer", optimizer), ("scheduler", scheduler), ("scaler", scaler)):
        if obj is None:
            continue
        if ckpt.get(key) is None:
            raise CheckpointError(f"{path}: has no {key} state to restore")
        obj.load_state_dict(ckpt[key])
    if restore_rng:
        restore_rng_state(ckpt["rng"], generators, where=str(path))
    return ckpt


def model_from_checkpoint(ckpt: Mapping[str, Any] | str | Path, map_location: str | torch.device = "cpu") -> nn.Module:
    """The network saved in a checkpoint (a path or a dict from ``read_checkpoint``), weights loaded, train mode."""
    if not isinstance(ckpt, Mapping):
        ckpt = read_checkpoint(ckpt, map_location)
    model = ARCHITECTURES[ckpt["model_name"]](**ckpt["model_args"])
    model.load_state_dict(clean_state_dict(ckpt["model"]))
    return model.to(map_location)


def rng_state(generators: Mapping[str, np.random.Generator] | None = None) -> dict[str, Any]:
    """Global RNG states (python, numpy legacy, torch, CUDA if initialised) and the named Generators' states."""
    np_state = np.random.get_state(legacy=False)
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else None
    return {
        "python": random.getstate(),
        "numpy": {**np_state, "state": {"key": np_state["state"]["key"].tolist(), "pos": int(np_state["state"]["pos"])}},
        "torch": torch.get_rng_state(),
        "cuda": cuda,
        "generators": {name: g.bit_generator.state for name, g in (generators or {}).items()},
    }


def restore_rng_state(state: Mapping[str, Any], generators: Mapping[str, np.random.Generator] | None = None,
                      where: str = "checkpoint") -> None:
    """Set the global RNGs and, in place, each Generator in ``generators`` from ``rng_state`` output."""
    random.setstate(_as_tuple(state["python"]))
    np_state = dict(state["numpy"])
    np_state["state"] = {"key": np.asarray(np_state["state"]["key"], dtype=np.uint32), "pos": np_state["state"]["pos"]}
    np.random.set_state(np_state)
    torch.set_rng_state(state["torch"].cpu())
    if state.get("cuda") is not None and torch.cuda.is_available():
        if len(state["cuda"]) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    saved = state.get("generators", {})
    for name, g in (generators or {}).items():
        if name not in saved:
            raise CheckpointError(f"{where}: no saved state for generator {name!r}; saved: {sorted(saved)}")
        g.bit_generator.state = saved[name]


def _as_tuple(x: Any) -> Any:
    """random.setstate needs tuples where a round trip may have produced lists."""
    return tuple(_as_tuple(v) for v in x) if isinstance(x, (list, tuple)) else x


def _check_plain(value: Any, where: str) -> None:
    if value is None or isinstance(value, (str, int, float, bool, torch.Tensor)):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"save_checkpoint: {where} has a key of type {type(k).__name__}; use str or int")
            _check_plain(v, f"{where}[{k!r}]")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(f"save_checkpoint: {where} is a {type(value).__name__}; checkpoints hold only plain containers "
                    "and tensors (OmegaConf: OmegaConf.to_container(cfg, resolve=True))")


def _what_is(path: Path) -> str:
    """What a file that is not a zip archive looks like: empty, text, or other bytes (its first ones)."""
    with open(path, "rb") as f:
        head = f.read(64)
    if not head:
        return "the file is empty"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:  # a character cut at the end of the 64 bytes is still text
        text = head[: exc.start].decode("utf-8") if exc.start >= len(head) - 3 else "\0"
    if text and all(c.isprintable() or c in "\t\r\n" for c in text):
        first = next((x for x in text.splitlines() if x.strip()), "")
        return f"a text file starting {first[:40]!r}" if first else "a text file of blanks"
    return f"it starts with bytes {head[:8].hex(' ')}"


def _one_line(exc: BaseException, limit: int = 200) -> str:
    """A one-line summary of an exception message (torch's can be a page long)."""
    lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
    pick = next((x for x in lines if "WeightsUnpickler error" in x), lines[0] if lines else repr(exc))
    return pick if len(pick) <= limit else pick[: limit - 3] + "..."


def _args(args: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in sorted(args.items()))
