"""Export a trained network as a self-describing folder: ``model.safetensors`` + ``config.json`` (+ ``model.onnx``).

The folder schema is in ``posenet.models`` (its docstring); ``posenet.models.load_exported`` reads it
back with no training code. ``extra_config`` supplies what the network does not know itself:

    crop_ratio: float            crop side / projected object diameter (paper: refiner 1.2, ranker 1.1)
    normalisers: dict            how crops were normalised, e.g. {"rgb": {"mean": [...], "std": [...]},
                                 "xyz": {"scale": "object_radius", "zero_beyond": 2.0}}
    data_manifest_hash: str|None hash of the training dataset's manifest (dataset.json)
    anything else                kept under "extra"

The ONNX file (optional) is written with the TorchScript exporter (opset 17) with a dynamic batch
axis (and K for the ranker), then run with onnxruntime on fresh inputs of another batch size; export
fails unless the largest absolute difference from PyTorch is below ``onnx_atol`` (1e-4).

Export refuses weights that are not finite (NaN or inf), naming the tensor: such a network would only
fail later, in evaluation, with an error that points elsewhere. Training checkpoints are checked against
their weights checksum when read (``training.checkpoint``).

A run trains one network per stage, except e2e, which trains both: its checkpoints are
``RUN/checkpoints/step_*.pt`` (refiner) and ``RUN/checkpoints/ranker/step_*.pt`` (same step; ``last.pt``
alike). :func:`run_checkpoints` finds every network's checkpoint of a step from either file, and
:func:`export_run` exports each to ``DIR/{network}``.
"""
from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import torch
from torch import nn

from training.checkpoint import model_from_checkpoint, read_checkpoint
from posenet.models import (
    CONFIG_FILE,
    EXPORT_FORMAT,
    EXPORT_VERSION,
    ONNX_FILE,
    WEIGHTS_FILE,
    clean_state_dict,
    file_sha256,
    model_spec,
    unwrap_model,
)
from dataset.io import apply_umask
from geometry.errors import UserError

REQUIRED_EXTRA = ("crop_ratio", "normalisers", "data_manifest_hash")
ONNX_OPSET = 17


class ExportError(UserError, RuntimeError):
    """Export could not produce a faithful model folder (bad extra config, ONNX mismatch)."""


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

    net = unwrap_model(model)
    name, args = model_spec(net)
    state = {k: v.detach().cpu().contiguous() for k, v in clean_state_dict(net.state_dict()).items()}
    check_finite(state, f"export of the {name}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w_path = out_dir / WEIGHTS_FILE
    _atomic(w_path, lambda tmp: save_file(state, str(tmp), metadata={"format": "pt", "architecture": name}))

    desc = net.describe()
    config = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "architecture": name,
        "arguments": args,
        "weights": {"file": WEIGHTS_FILE, "sha256": file_sha256(w_path),
                    "num_parameters": sum(p.numel() for p in net.parameters()), "dtype": "float32"},
        "input": {"size": [net.input_size, net.input_size], "channels": net.in_channels,
                  "crop_ratio": crop_ratio, "normalisers": _jsonable(normalisers, "normalisers")},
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
    if onnx:
        config["onnx"] = export_onnx(net, out_dir / ONNX_FILE, atol=onnx_atol)
    text = json.dumps(config, indent=2) + "\n"
    _atomic(out_dir / CONFIG_FILE, lambda tmp: tmp.write_text(text))
    return out_dir


def export_checkpoint(checkpoint: str | Path, out_dir: str | Path, onnx: bool = False) -> Path:
    """Export the network of a training checkpoint (``training.checkpoint``); its ``extra`` gives the extra config."""
    ckpt = read_checkpoint(checkpoint)
    check_finite(ckpt["model"], str(checkpoint))
    model = model_from_checkpoint(ckpt)
    extra = {**ckpt["extra"], "checkpoint_step": ckpt["step"]}
    return export(model, out_dir, extra, onnx=onnx)


def run_checkpoints(checkpoint: str | Path) -> dict[str, Path]:
    """{network: checkpoint file} of every network the stage of ``checkpoint`` trained, at the same file name
    (module docstring); one entry for the refine and rank stages. The files are not opened except ``checkpoint``."""
    path = Path(checkpoint)
    ckpt = read_checkpoint(path)
    extra = ckpt["extra"] if isinstance(ckpt["extra"], Mapping) else {}
    me = str(extra.get("network") or ckpt["model_name"])
    stage = ((extra.get("config") or {}).get("stage") or {}) if isinstance(extra.get("config"), Mapping) else {}
    networks = [str(n) for n in stage.get("networks") or [me]]
    if me not in networks:
        return {me: path}
    base = path.parent if me == networks[0] else path.parent.parent
    return {n: base / path.name if n == networks[0] else base / n / path.name for n in networks}


def export_run(checkpoint: str | Path, out_dir: str | Path, onnx: bool = False) -> dict[str, Path]:
    """Export every network of the run step of ``checkpoint`` (:func:`run_checkpoints`) to ``out_dir/{network}``.

    Raises ExportError when a network's checkpoint is missing or was saved at another step.
    """
    files = run_checkpoints(checkpoint)
    steps = {}
    for name, path in files.items():
        if not Path(path).is_file():
            raise ExportError(f"{path}: the {name} checkpoint of this run is missing (expected beside {checkpoint})")
        steps[name] = int(read_checkpoint(path)["step"])
    if len(set(steps.values())) > 1:
        raise ExportError(f"{checkpoint}: the run's checkpoints are of different steps "
                          f"({', '.join(f'{n}: {s}' for n, s in steps.items())}); pick a step_*.pt file")
    return {name: export_checkpoint(path, Path(out_dir) / name, onnx=onnx) for name, path in files.items()}


def check_finite(state: Mapping[str, torch.Tensor], where: str) -> None:
    """Raise ExportError naming the first floating-point tensor of ``state`` with NaN or inf values."""
    for key, value in state.items():
        if torch.is_tensor(value) and value.is_floating_point():
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                raise ExportError(f"{where}: weight tensor {key!r} holds {int(bad.sum())} non-finite value(s) (NaN "
                                  f"or inf) of {value.numel()}: training diverged or the file is corrupted",
                                  hint="export an earlier checkpoint of the run (checkpoints/step_*.pt)")


def export_onnx(model: nn.Module, path: str | Path, atol: float = 1e-4, opset: int = ONNX_OPSET) -> dict[str, Any]:
    """Write ``model`` to ONNX at ``path`` and check it against PyTorch with onnxruntime.

    Returns what ``config.json`` records: file, opset, input/output names, dynamic axes, the
    measured max abs difference. Raises ExportError when the difference is ``>= atol``.
    """
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError("ONNX export needs onnx and onnxruntime: pip install -e '.[export]'") from exc
    net = unwrap_model(model)
    was_training = net.training
    net.eval()
    try:
        # The wrapper must be in eval mode too: the exporter restores the wrapper's own mode
        # afterwards, and a training-mode wrapper would switch the whole network to training.
        wrapped = _TupleOutputs(net).cpu().eval()
        gen = torch.Generator().manual_seed(0)
        trace_inputs = net.example_inputs(2, generator=gen)
        # Leading dims of every input and output: (batch,) for the refiner, (batch, k) for the ranker.
        axes = {0: "batch"} if net.architecture == "refiner" else {0: "batch", 1: "k"}
        dynamic = {n: axes for n in (*net.input_names, *net.output_names)}
        path = Path(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript-exporter deprecation and tracer warnings
            _atomic(path, lambda tmp: torch.onnx.export(
                wrapped, trace_inputs, str(tmp), dynamo=False, opset_version=opset,
                input_names=list(net.input_names), output_names=list(net.output_names), dynamic_axes=dynamic))
        # Check on inputs of another batch size (and K), so the dynamic axes are exercised too.
        more_k = {"k": 4} if net.architecture == "ranker" else {}
        check_inputs = net.example_inputs(3, generator=gen, **more_k)
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        got = sess.run(list(net.output_names), {n: x.numpy() for n, x in zip(net.input_names, check_inputs)})
        with torch.no_grad():
            ref = wrapped(*check_inputs)
        diff = max(float((torch.from_numpy(g) - r).abs().max()) for g, r in zip(got, ref))
    finally:
        net.train(was_training)
    if not diff < atol:
        raise ExportError(f"{path}: onnxruntime differs from PyTorch by {diff:.3g} (max abs), limit {atol:g}")
    return {"file": path.name, "opset": opset, "inputs": list(net.input_names), "outputs": list(net.output_names),
            "dynamic_axes": {k: {str(a): n for a, n in v.items()} for k, v in dynamic.items()},
            "max_abs_diff": diff, "atol": atol}


class _TupleOutputs(nn.Module):
    """The network with its outputs as a tuple in ``output_names`` order (ONNX needs positional outputs)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net(*inputs)
        return tuple(out[n] for n in self.net.output_names) if isinstance(out, dict) else (out,)


def _atomic(path: Path, write) -> None:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it onto ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        apply_umask(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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
