"""Inference from exported checkpoints: pose estimation (register), tracking, and evaluation.

    from inference import ModelFreeObject, PoseEstimator, PoseTracker
    est = PoseEstimator.from_pretrained("export/refiner", "export/ranker", device="cuda")
    result = est.register(rgb, depth, K, mask, mesh)          # result.pose: 4x4 T_cam_obj, metres
    obj = ModelFreeObject.build("refs/")                      # model-free: a mesh from posed RGB-D reference views
    result = est.register(rgb, depth, K, mask, obj)           # (accepted wherever a mesh is)
    tracker = PoseTracker(est)
    tracker.add("mug", mesh, pose=result.pose)
    poses = tracker.track(rgb_next, depth_next, K)            # {"mug": 4x4}

Needs no training code: the networks are rebuilt from their export folders by
``posenet.export.load_exported``, which also says how their crops were made (crop ratio, normalisers,
depth filters, render backend, preprocessing profile). Crops, depth filters, renders and the pose update
are ``posenet``'s, the same functions training uses, so inference pre-processing is exactly training's.

The dataset reader (``BopDataset``, ``Target``, ``DatasetError``), the BOP results and detections files and the
mesh loaders (``load_mesh``, ``mesh_model``) belong to the ``dataset`` layer (``dataset.reader``,
``dataset.results``, ``dataset.mesh``) and are re-exported here. The mesh type they return is imported from its
one home, ``dataset.mesh.MeshModel``.

Layer rule (tests/test_layers.py): ``inference`` imports ``posenet``, ``dataset`` and ``geometry``; never
``training`` (both stand on ``posenet``), ``datagen`` or ``textures``.
"""
from dataset.reader import BopDataset, DatasetError, Target
from dataset.results import read_bop_csv, read_detections, write_bop_csv
from inference.estimator import EstimateResult, PoseEstimator
from inference.evaluate import evaluate
from inference.inputs import (MAX_DIAMETER_M, MIN_DIAMETER_M, InputError, check_symmetries, detection_mask,
                              load_mesh, mesh_model)
from inference.modelfree import ModelFreeObject
from inference.models import load_network, rank_all
from inference.observation import Observation, observe
from inference.render import CropRenderer
from inference.scoring import pose_errors, summarise
from inference.tracker import PoseTracker, TrackState
from posenet.net_input import NetInput

__all__ = [
    "BopDataset", "CropRenderer", "DatasetError", "EstimateResult", "InputError", "MAX_DIAMETER_M", "MIN_DIAMETER_M",
    "ModelFreeObject", "NetInput", "Observation", "PoseEstimator", "PoseTracker", "Target", "TrackState",
    "check_symmetries", "detection_mask",
    "evaluate", "load_mesh", "load_network", "mesh_model", "observe", "pose_errors", "rank_all", "read_bop_csv",
    "read_detections", "summarise", "write_bop_csv",
]
