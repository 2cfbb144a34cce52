"""Training data: shards -> pose-conditioned observed crops + hypothesis renders, batched for the networks.

Modules (one job each): ``shards`` (streaming stages), ``examples`` (view -> examples), ``perturb``
(hypotheses), ``crops`` (windows, crops, normalised xyz), ``depth`` (depth filters), ``augment``,
``render`` (hypothesis rendering), ``meshes`` (models/ and the mesh cache), ``targets`` (refiner
targets and the pose update), ``batch`` (collation and the batch schema), ``pipeline`` (assembly
from ``configs/data/default.yaml``).
"""
from training.data.augment import AugmentSpec, augment_crops
from training.data.batch import collate, flatten_hypotheses, to_device
from posenet.crops import XYZ_CLIP, crop_boxes, crop_K, depth_to_xyz_map, normalize_xyz, warp_crops
from posenet.depth import bilateral_filter_depth, erode_depth
from training.data.examples import DepthFilterSpec, ExampleMaker, HypothesisSpec, InstanceFilter
from training.data.meshes import MeshCache, MeshData, ObjectModels
from training.data.perturb import PerturbSpec, perturb_pose, rank_hypotheses
from training.data.pipeline import (ShardStream, TrainLoader, build_loader, example_maker, hypothesis_renderer,
                                    load_data_config)
from training.data.render import HypothesisRenderer
from training.data.shards import Consumer, ShardTask, epoch_shards, list_shards, resampled_shards
from training.data.targets import ROT_NORMALIZER, apply_update, apply_update_torch, pose_targets, so3_exp_torch

__all__ = [
    "AugmentSpec", "Consumer", "DepthFilterSpec", "ExampleMaker", "HypothesisRenderer", "HypothesisSpec",
    "InstanceFilter", "MeshCache", "MeshData", "ObjectModels", "PerturbSpec", "ROT_NORMALIZER", "ShardStream",
    "ShardTask", "TrainLoader", "XYZ_CLIP", "apply_update", "apply_update_torch", "augment_crops",
    "bilateral_filter_depth", "build_loader", "collate", "crop_K", "crop_boxes", "depth_to_xyz_map", "epoch_shards",
    "erode_depth", "example_maker", "flatten_hypotheses", "hypothesis_renderer", "list_shards", "load_data_config",
    "normalize_xyz", "perturb_pose", "pose_targets", "rank_hypotheses", "resampled_shards", "so3_exp_torch",
    "to_device", "warp_crops",
]
