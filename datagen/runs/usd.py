"""``scene.usda`` of a run's finished scene: its spec and result from the run's ``.work`` folder, a tracking
sequence's motion from the spec; the USD itself is written by :mod:`dataset.usd`."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from datagen.scene_spec import SequenceSpec, object_motion
from dataset.io import read_json
from dataset.layout import DatasetLayout
from dataset.usd import write_scene_usd


def sequence_motion(spec: Mapping[str, Any]) -> list[np.ndarray] | None:
    """The moving object's motion per frame (:func:`datagen.scene_spec.object_motion`) of a sequence's spec
    (as a dict), or None when the spec is no sequence."""
    if not spec.get("sequence"):
        return None
    seq = SequenceSpec(**spec["sequence"])
    return [object_motion(seq, frame) for frame in range(seq.frames)]


def write_scene_usd_from_run(out: str | os.PathLike, scene_id: int) -> Path:
    """``scene.usda`` of scene ``scene_id`` of the dataset at ``out`` from its ``.work`` spec and result."""
    layout = DatasetLayout(out)
    spec = read_json(layout.spec(scene_id), "scene spec")
    result = read_json(layout.result(scene_id), "scene result")
    if result.get("status") != "ok":
        raise ValueError(f"scene {scene_id} did not succeed (status {result.get('status')!r}); no USD written")
    return write_scene_usd(layout.scene(scene_id), spec, result, layout.models, motion=sequence_motion(spec))
