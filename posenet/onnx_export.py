"""ONNX export of a network and its check against PyTorch (the optional ``model.onnx`` of an exported folder).

The file is written with the TorchScript exporter (opset 17) with dynamic leading axes (``B``, and ``K`` for the
ranker, from the network's ``describe()``), then run with onnxruntime on inputs of other sizes; the export fails
unless the largest absolute difference from PyTorch is below ``atol``. onnx and onnxruntime are the optional
``export`` extra.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dataset.io import atomic_path
from posenet.export import ExportError
from posenet.models import unwrap_model

ONNX_OPSET = 17
_ONNX_AXIS_NAMES = {"B": "batch", "K": "k"}


def export_onnx(model: nn.Module, path: str | Path, atol: float = 1e-4, opset: int = ONNX_OPSET) -> dict[str, Any]:
    """Write ``model`` to ONNX at ``path`` and check it against PyTorch with onnxruntime.

    The dynamic axes are the named dimensions of the network's ``describe()`` shapes (``B`` -> ``batch``,
    ``K`` -> ``k``). Returns what ``config.json`` records: file, opset, input/output names, dynamic axes,
    the measured max abs difference. Raises ExportError when the difference is ``>= atol``.
    """
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError("ONNX export needs onnx and onnxruntime: pip install -e '.[export]'") from exc
    net = unwrap_model(model)
    desc = net.describe()
    shapes = {**desc["inputs"], **desc["outputs"]}
    dynamic = {n: {i: _ONNX_AXIS_NAMES.get(d, str(d).lower()) for i, d in enumerate(shapes[n]) if isinstance(d, str)}
               for n in (*net.input_names, *net.output_names)}
    more_k = {"k": 4} if any("K" in shape for shape in desc["inputs"].values()) else {}
    was_training = net.training
    net.eval()
    try:
        # The wrapper must be in eval mode too: the exporter restores the wrapper's own mode
        # afterwards, and a training-mode wrapper would switch the whole network to training.
        wrapped = _TupleOutputs(net).cpu().eval()
        gen = torch.Generator().manual_seed(0)
        trace_inputs = net.example_inputs(2, generator=gen)
        path = Path(path)
        with warnings.catch_warnings(), atomic_path(path) as tmp:
            warnings.simplefilter("ignore")  # TorchScript-exporter deprecation and tracer warnings
            torch.onnx.export(wrapped, trace_inputs, str(tmp), dynamo=False, opset_version=opset,
                              input_names=list(net.input_names), output_names=list(net.output_names),
                              dynamic_axes=dynamic)
        # Check on inputs of another batch size (and K), so the dynamic axes are exercised too.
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
