"""The length of an epoch, derived from the run's dataset.

``estimate_steps_per_epoch`` is used when ``trainer.steps_per_epoch`` is null: training examples over the global batch
(``data.batch_size`` x world size), where the examples are the views in the shards (``shards/index.json``,
those matching ``data.shards.pattern``) times the mean number of instances per view that the training
selection keeps. That mean is counted on the labels of up to 50 scenes, read with the dataset layer's
reader (``dataset.reader.BopDataset.view_labels``) and filtered by the very :class:`InstanceFilter` the
data pipeline builds (``training.data.pipeline.instance_filter``: visibility, pixel count, depth, the
object split and ``min_in_image_fract``; ``max_per_view`` caps the count).
"""
from __future__ import annotations

import fnmatch
import math

import numpy as np
from omegaconf import DictConfig

from dataset.layout import DatasetLayout
from dataset.reader import BopDataset
from dataset.shards import ShardIndex


def estimate_steps_per_epoch(data: DictConfig, global_batch: int, max_scenes: int = 50) -> int:
    """Steps of one epoch: training examples / ``global_batch`` (module docstring), at least 1."""
    from training.data.examples import in_image_points
    from training.data.meshes import ObjectModels
    from training.data.pipeline import instance_filter

    layout = DatasetLayout(data.root)
    index = ShardIndex.load(layout.shards)
    views = sum(int(e["count"]) for name, e in index.shards.items() if fnmatch.fnmatch(name, data.shards.pattern))
    selection = instance_filter(data, layout.root)
    models = ObjectModels(layout.models) if selection.min_in_image_fract > 0 else None
    points: dict[int, np.ndarray] = {}

    def model_points(obj_id: int) -> np.ndarray:
        if obj_id not in points:
            points[obj_id] = in_image_points(models.load(obj_id).vertices)
        return points[obj_id]

    counted = kept = 0
    if layout.scenes.is_dir():
        for view in BopDataset(layout.root, layout.scenes).view_labels(max_scenes=max_scenes):
            meta = {"K": view.K, "instances": [
                {"obj_id": ins.obj_id, "T_cam_obj": ins.T_cam_obj, "visib_fract": ins.visib_fract or 0.0,
                 "px_count_visib": ins.px_count_visib or 0} for ins in view.instances]}
            counted += 1
            kept += selection.count(meta, (view.width, view.height), model_points)
    per_view = kept / counted if counted else 1.0
    return max(1, math.ceil(views * per_view / global_batch))
