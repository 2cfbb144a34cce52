"""Frame-to-frame pose tracking of several objects at once (FoundationPose's "track_one", batched).

Per frame (:meth:`PoseTracker.track`):

1. the frame is pre-processed once (depth filters, xyz map) for every object;
2. objects waiting for registration (added with a detection instead of a pose, or lost) are
   registered with the estimator's full pipeline when a detection is at hand;
3. every other object gets ``iterations`` refiner steps (1 in the paper; by default the estimator's
   profile's ``track_iterations``) from its previous pose,
   all objects in one batch (one render launch and one network call per step);
4. with ``loss_threshold`` set, each refined pose is scored by the ranker on its own (K = 1) and
   an object whose score falls below the threshold is *lost*. A lost object is re-registered in
   the same frame when a detection for it is available (``detections=`` of :meth:`track`, or the
   ``detector`` callable); otherwise it keeps its last pose, flagged ``lost``, and is registered
   as soon as a detection arrives.

Ranker scores are not calibrated: choose ``loss_threshold`` from the scores of correct poses on
your data (``tracker.states[obj_id].score`` holds the latest one, the registration score is a
natural reference).

Inputs are checked where they are given, each error an :class:`inference.InputError` naming the
object: a pose (``add(pose=)``, or one set on ``states[obj_id].pose``) with
:func:`inference.inputs.check_pose` (rigid, finite, ``0 < t_z``, metres), a detection with
:func:`inference.inputs.check_detection` (a binary mask or a box). A bad input leaves every other
object's state as it was: poses are checked before a frame changes any state, and a frame's
refined poses are all stored before any lost object is re-registered.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Hashable, Mapping

import numpy as np
from numpy.typing import ArrayLike

from dataset.mesh import MeshModel
from inference.estimator import PoseEstimator
from inference.inputs import InputError, check_detection, check_pose, detection_mask

Detector = Callable[[np.ndarray, np.ndarray, np.ndarray, Hashable], Any]
"""``detector(rgb, depth, K, obj_id) -> mask_or_bbox or None`` (None: not found in this frame)."""


@dataclass
class TrackState:
    """One tracked object.

    Attributes:
        mesh: the registered model.
        pose: (4, 4) latest ``T_cam_obj`` (metres), or None before the first registration.
        score: latest ranker score (None when not scored).
        lost: the latest score fell below the threshold and no re-registration happened yet.
        registrations: how many times the object was registered (by detection, not by a given pose).
        pending: (H, W) mask or box to register from at the next frame, if any.
        symmetries: as given to :meth:`PoseTracker.add`.
    """

    mesh: MeshModel
    pose: np.ndarray | None
    score: float | None = None
    lost: bool = False
    registrations: int = 0
    pending: Any = None
    symmetries: Any = None


class PoseTracker:
    """Tracks registered objects through frames with a :class:`PoseEstimator`'s networks.

    Args:
        estimator: provides the refiner, the ranker, pre-processing and registration.
        iterations: refiner steps per frame (an integer >= 1; 1 in the paper); None: the estimator's profile's
            ``track_iterations``.
        loss_threshold: ranker score below which an object is lost (a finite number); None: no loss
            detection (and no ranker call per frame).
        detector: optional ``detector(rgb, depth, K, obj_id) -> mask_or_bbox | None`` consulted for
            lost or pending objects that have no detection in ``track(..., detections=)``.
    """

    def __init__(self, estimator: PoseEstimator, iterations: int | None = None, loss_threshold: float | None = None,
                 detector: Detector | None = None):
        if iterations is None:
            iterations = estimator.profile.track_iterations
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise InputError(f"PoseTracker: iterations must be an integer >= 1 (refiner steps per frame), got {iterations!r}")
        if loss_threshold is not None:
            try:
                loss_threshold = float(loss_threshold)
            except (TypeError, ValueError) as exc:
                raise InputError(f"PoseTracker: loss_threshold must be a number (a ranker score) or None, "
                                 f"got {loss_threshold!r}") from exc
            if not np.isfinite(loss_threshold):
                raise InputError(f"PoseTracker: loss_threshold must be finite (a ranker score) or None for no loss "
                                 f"detection, got {loss_threshold}")
        if detector is not None and not callable(detector):
            raise InputError(f"PoseTracker: detector must be callable as detector(rgb, depth, K, obj_id), "
                             f"got {type(detector).__name__}")
        self.estimator = estimator
        self.iterations = int(iterations)
        self.loss_threshold = loss_threshold
        self.detector = detector
        self.states: dict[Hashable, TrackState] = {}
        self.frame = 0

    def add(self, obj_id: Hashable, mesh: Any, pose: ArrayLike | None = None, mask_or_bbox: ArrayLike | None = None,
            symmetries: Any = None) -> None:
        """Start tracking ``obj_id``: from a known ``pose`` (4, 4) metres, or registered on the next frame
        from ``mask_or_bbox`` (or from the detector when neither is given and a detector exists).

        ``pose`` is checked by :func:`inference.inputs.check_pose` (rigid to 1e-4, t_z > 0 m) and
        ``mask_or_bbox`` by :func:`inference.inputs.check_detection` (a binary mask or a box); both
        are copied. Nothing is added when a check fails.
        """
        if obj_id in self.states:
            raise KeyError(f"PoseTracker.add: {obj_id!r} is tracked already; remove() it first")
        if pose is None and mask_or_bbox is None and self.detector is None:
            raise InputError(f"PoseTracker.add({obj_id!r}): give a pose, a mask_or_bbox to register from, "
                             "or construct the tracker with a detector")
        T = None if pose is None else check_pose(pose, f"PoseTracker.add({obj_id!r}): pose")
        pending = None if mask_or_bbox is None else check_detection(
            mask_or_bbox, self.estimator.box_format, f"PoseTracker.add({obj_id!r}): mask_or_bbox")
        model = self.estimator.mesh(mesh)
        self.states[obj_id] = TrackState(model, T, pending=pending, symmetries=symmetries)

    def remove(self, obj_id: Hashable) -> None:
        """Stop tracking ``obj_id``."""
        del self.states[obj_id]

    def track(self, rgb: ArrayLike, depth: ArrayLike, K: ArrayLike,
              detections: Mapping[Hashable, ArrayLike] | None = None) -> dict[Hashable, np.ndarray]:
        """Poses (4, 4) of every object with one, after this frame; see the module docstring.

        ``detections`` maps obj_id -> mask or box for objects to (re-)register in this frame when
        they are pending or lost (ignored for objects tracked fine). A lost object without a
        detection keeps being refined from its last pose (and is no longer lost once its score
        is back above the threshold); check ``states[obj_id].lost``.
        """
        # Poses set on states directly are checked before the frame changes anything. No upper bound on
        # t_z: a refined pose may drift far away (then it is lost), which is no unit error.
        checked = {i: check_pose(st.pose, f"PoseTracker.track: object {i!r}: pose (states[{i!r}].pose)", max_tz=None)
                   for i, st in self.states.items() if st.pose is not None}
        for i, T in checked.items():
            self.states[i].pose = T
        obs = self.estimator.observe(rgb, depth, K)
        detections = dict(detections or {})
        fresh = set()
        for obj_id, st in self.states.items():
            if st.pose is None or st.lost or st.pending is not None:
                if self._register(obj_id, st, obs, rgb, depth, K, detections):
                    fresh.add(obj_id)
        ids = [i for i, st in self.states.items() if st.pose is not None and i not in fresh]
        if ids:
            meshes = [self.states[i].mesh for i in ids]
            T = np.stack([self.states[i].pose for i in ids])
            T = self.estimator.refine(obs, meshes, T, self.iterations)
            scores = self.estimator.score_each(obs, meshes, T) if self.loss_threshold is not None else [None] * len(ids)
            for i, T_i, s in zip(ids, T, scores):  # every refined pose is stored before any re-registration can fail
                st = self.states[i]
                st.pose, st.score = T_i, None if s is None else float(s)
                if s is not None:
                    st.lost = bool(s < self.loss_threshold)
            for i in ids:
                if self.states[i].lost:
                    self._register(i, self.states[i], obs, rgb, depth, K, detections)
        self.frame += 1
        return {i: st.pose.copy() for i, st in self.states.items() if st.pose is not None}

    def _register(self, obj_id: Hashable, st: TrackState, obs, rgb, depth, K,
                  detections: Mapping[Hashable, ArrayLike]) -> bool:
        """Register ``obj_id`` from a detection if one is available; True when it was."""
        det = detections.get(obj_id)
        if det is None:
            det = st.pending
        if det is None and self.detector is not None:
            det = self.detector(np.asarray(rgb), np.asarray(depth), np.asarray(K), obj_id)
        if det is None:
            return False
        source = ("detections" if obj_id in detections and detections[obj_id] is not None
                  else "the pending mask_or_bbox" if st.pending is not None else "the detector")
        det = detection_mask(det, obs.shape, self.estimator.box_format,
                             f"PoseTracker.track: object {obj_id!r}: detection from {source}")
        try:
            res = self.estimator.register_observation(obs, det, st.mesh, st.symmetries)
        except InputError as exc:  # e.g. no depth inside the detection: say which object
            raise InputError(f"PoseTracker.track: object {obj_id!r}: {exc}") from exc
        st.pose, st.score, st.pending = res.pose, res.score, None
        st.registrations += 1
        st.lost = self.loss_threshold is not None and res.score < self.loss_threshold
        return True
