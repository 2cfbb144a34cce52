"""Export from training checkpoints: one network (:func:`export_checkpoint`) or every network of a run step.

The folder format and its writer are :mod:`posenet.export` (``posenet.export.export``; read back with
``posenet.export.load_exported``, no training code). What lives here needs a training checkpoint
(``training.checkpoint_file``): its ``extra`` gives the export's extra config (crop ratio, normalisers,
manifest hash, render backend, profile: written by the trainer), and a checkpoint whose weights are not
finite is refused before anything is written.

A run trains one network per stage, except e2e, which trains both: its checkpoints are
``RUN/checkpoints/step_*.pt`` (refiner) and ``RUN/checkpoints/ranker/step_*.pt`` (same step; ``last.pt``
alike). :func:`run_checkpoints` finds every network's checkpoint of a step from either file (the networks
of a stage are ``training.stages.STAGES[name].networks``), and :func:`export_run` exports each to
``DIR/{network}``.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from posenet.export import ExportError, check_finite, export
from training.checkpoint_file import model_from_checkpoint, read_checkpoint


def export_checkpoint(checkpoint: str | Path, out_dir: str | Path, onnx: bool = False) -> Path:
    """Export the network of a training checkpoint (``training.checkpoint_file``); its ``extra`` gives the extra
    config."""
    ckpt = read_checkpoint(checkpoint)
    check_finite(ckpt["model"], str(checkpoint))
    model = model_from_checkpoint(ckpt)
    extra = {**ckpt["extra"], "checkpoint_step": ckpt["step"]}
    return export(model, out_dir, extra, onnx=onnx)


def run_checkpoints(checkpoint: str | Path) -> dict[str, Path]:
    """{network: checkpoint file} of every network the stage of ``checkpoint`` trained, at the same file name
    (module docstring); one entry for the refine and rank stages. The files are not opened except ``checkpoint``."""
    from training.stages import STAGES

    path = Path(checkpoint)
    ckpt = read_checkpoint(path)
    extra = ckpt["extra"] if isinstance(ckpt["extra"], Mapping) else {}
    me = str(extra.get("network") or ckpt["model_name"])
    stage = STAGES.get(str(extra.get("stage")))
    networks = list(stage.networks) if stage is not None else [me]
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


__all__ = ["ExportError", "export_checkpoint", "export_run", "run_checkpoints"]
