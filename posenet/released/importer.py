"""FoundationPose's released runs -> this project's exported folders (``model.safetensors`` + ``config.json``).

:func:`import_run` turns one checked run (:func:`posenet.released.runs.read_run`) into a network of the
FoundationPose layout (:mod:`posenet.models.foundationpose`) through the key mapping of
:mod:`posenet.released.keymap`; :func:`import_foundationpose` writes ``OUT/refiner`` and/or ``OUT/ranker`` with
:func:`posenet.export.export`. Each folder records:

* ``input``: the ``foundationpose`` preprocessing profile (``posenet.profiles``) with the run's crop ratio, the
  released xyz rule (per-component clip at 2 radii, near limit 1 mm refiner / 0.1 m scorer), depth filters,
  crop window and shading: what inference and fine-tuning must repeat;
* ``source``: the project, the run folder's name, the checkpoint file and its SHA-256, the run's config;
* ``licence``: :data:`LICENCE` (NVIDIA Source Code License, non-commercial); weights fine-tuned from these
  folders are derivative works and inherit it (training carries it into their exports).

Nothing is downloaded: a user gets the runs from the official project page and gives their folders.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from torch import nn

from posenet.export import check_finite, check_state_dict, export
from posenet.models import create_model
from posenet.net_input import input_extra
from posenet.profiles import PROFILES
from posenet.released.keymap import to_ours
from posenet.released.runs import CHECKPOINT_FILE, ReleasedRun, read_run

PROFILE = "foundationpose"
"""The preprocessing profile of imported networks (``posenet.profiles.PROFILES``)."""

LICENCE: dict[str, Any] = {
    "name": "NVIDIA Source Code License (NVlabs/FoundationPose)",
    "non_commercial": True,
    "terms": "the work and any derivative works may be used or intended for use non-commercially only, i.e. for "
             "research or evaluation purposes (section 3.3 of the licence)",
    "applies_to": "these weights and any weights fine-tuned from them (derivative works)",
    "url": "https://github.com/NVlabs/FoundationPose/blob/main/LICENSE",
}
"""The licence recorded in every imported folder and carried into fine-tuned exports."""

VARIANT = {"refiner": "refiner_foundationpose", "ranker": "ranker_foundationpose"}
FOLDER = {"refiner": "refiner", "ranker": "ranker"}


def import_run(run: ReleasedRun) -> nn.Module:
    """Our network (eval mode, CPU) holding the weights of a checked released run.

    The widths come from the weights (the released networks: 64/128/256/512), the crop size from the config's
    ``input_resize`` and the refiner's rotation bound from its ``rot_normalizer``.
    """
    state = run.state
    prefix = "encodeA" if run.role == "refiner" else "encoderA"
    stem = state[f"{prefix}.0.net.0.weight"]
    args: dict[str, Any] = {"in_channels": int(stem.shape[1]), "width": float(stem.shape[0]) / 64.0,
                            "input_size": run.input_size}
    if run.role == "refiner":
        ff = state["trans_head.0.linear1.weight"].shape[0]
        dim = state["trans_head.0.linear1.weight"].shape[1]
        args.update(ff_ratio=float(ff) / float(dim), max_rotation_deg=float(run.max_rotation_deg))
    model = create_model(VARIANT[run.role], **args)
    where = str(run.folder / CHECKPOINT_FILE)
    mapped = to_ours(state, run.role, (run.input_size // 8) ** 2, where)
    check_finite(mapped, where)
    check_state_dict(model, mapped, f"{where} (mapped to {model.architecture})")
    model.load_state_dict(mapped, strict=True)
    return model.eval()


def export_extra(run: ReleasedRun) -> dict[str, Any]:
    """The :func:`posenet.export.export` extra config of an imported run (module docstring)."""
    p = PROFILES[PROFILE]
    rule = p.xyz_rule(run.role)
    return {
        **input_extra(run.crop_ratio, rule.clip, p.depth, p.render_backend, p.name,
                      xyz_per_component=rule.per_component, xyz_min_depth=rule.min_depth, window=p.window,
                      shading=p.shading),
        "data_manifest_hash": None,
        "licence": LICENCE,
        "source": {"project": "NVlabs/FoundationPose", "network": "RefineNet" if run.role == "refiner" else
                   "ScoreNetMultiPair", "run": run.folder.name, "file": CHECKPOINT_FILE,
                   "sha256": run.checkpoint_sha256, "config": _plain(run.config)},
    }


def _plain(value: Any) -> Any:
    """``value`` with non-finite floats as strings (``zfar: .inf`` -> ``"inf"``): strict JSON has no infinity."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def import_foundationpose(out: str | Path, refiner: str | Path | None = None, scorer: str | Path | None = None,
                          allow_pickle: bool = False, onnx: bool = False) -> dict[str, Path]:
    """Import the released refiner and/or scorer runs into ``out/refiner`` and ``out/ranker``; returns the folders.

    Both runs are read and checked before anything is written, so a bad second run leaves no first folder behind.
    Raises :class:`posenet.released.runs.ReleasedRunError` (a user error naming the file) for a bad run.
    """
    if refiner is None and scorer is None:
        raise ValueError("import_foundationpose: give a refiner run, a scorer run, or both")
    runs = {role: read_run(path, role, allow_pickle) for role, path in (("refiner", refiner), ("ranker", scorer))
            if path is not None}
    models = {role: import_run(run) for role, run in runs.items()}
    return {role: export(models[role], Path(out) / FOLDER[role], export_extra(run), onnx=onnx)
            for role, run in runs.items()}
