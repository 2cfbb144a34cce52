"""Training data: shards -> pose-conditioned observed crops + hypothesis renders, batched for the networks.

Modules (one job each): ``shards`` (streaming stages), ``examples`` (view -> examples), ``perturb``
(hypotheses), ``augment``, ``render`` (hypothesis rendering), ``meshes`` (a dataset's models/), ``batch`` (collation and the
batch schema), ``pipeline`` (assembly from ``configs/data/default.yaml``). Crops, depth filters, the
pose update and its targets, and the render backends are :mod:`posenet`'s, shared with inference.
"""
from training.data.augment import AugmentSpec, augment_crops
from training.data.batch import collate, flatten_hypotheses, to_device
from training.data.examples import ExampleMaker, HypothesisSpec, InstanceFilter
from training.data.meshes import ObjectModels
from training.data.perturb import PerturbSpec, perturb_pose, rank_hypotheses
from training.data.pipeline import (ShardStream, TrainLoader, build_loader, example_maker, hypothesis_renderer,
                                    load_data_config)
from training.data.render import HypothesisRenderer
from training.data.shards import Consumer, ShardTask, epoch_shards, list_shards, resampled_shards

__all__ = [
    "AugmentSpec", "Consumer", "ExampleMaker", "HypothesisRenderer", "HypothesisSpec", "InstanceFilter",
    "ObjectModels", "PerturbSpec", "ShardStream", "ShardTask", "TrainLoader", "augment_crops", "build_loader", "collate",
    "epoch_shards", "example_maker", "flatten_hypotheses", "hypothesis_renderer", "list_shards", "load_data_config",
    "perturb_pose", "rank_hypotheses", "resampled_shards", "to_device",
]
