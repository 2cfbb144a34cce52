"""PoseTracker: following synthetic trajectories (two objects batched), loss detection and re-registration."""
from __future__ import annotations

import numpy as np
import pytest

from geometry.rotations import viewpoint_rotations
from geometry.se3 import geodesic_distance
from inference import InputError, NetInput, PoseEstimator, PoseTracker
from tests.inference.standins import (K_TEST, AgreementRanker, ICPRefiner, asymmetric_mesh, pose, render_frames,
                                      small_rotation)

GRID = (6, 2)


def _estimator(refiner=None) -> PoseEstimator:
    # 128-pixel refiner crops: ICP on the render resolves about 0.3 deg (64 pixels: about 1.5 deg)
    return PoseEstimator(refiner or ICPRefiner(), AgreementRanker(), NetInput(128, 1.2), NetInput(64, 1.1),
                         n_views=GRID[0], n_inplane=GRID[1], iterations=3)


def _trajectory(T0: np.ndarray, n: int, axis, deg_per_frame: float, step: np.ndarray) -> list[np.ndarray]:
    """Poses along a smooth path: a constant small rotation (camera axes, about the object origin) and a drift."""
    out, T = [], T0.copy()
    for _ in range(n):
        out.append(T.copy())
        T = pose(small_rotation(axis, deg_per_frame) @ T[:3, :3], T[:3, 3] + step)
    return out


def _errors(T, T_gt):
    return np.degrees(geodesic_distance(T[:3, :3], T_gt[:3, :3])), np.linalg.norm(T[:3, 3] - T_gt[:3, 3])


def test_tracks_two_objects_along_smooth_trajectories():
    a, b = asymmetric_mesh(), asymmetric_mesh()
    b.apply_scale(0.8)
    Ra = viewpoint_rotations(*GRID)[3]
    path_a = _trajectory(pose(Ra, [-0.1, 0.0, 0.5]), 9, [0.2, 1.0, 0.1], 3.0, np.array([0.003, 0.001, 0.002]))
    path_b = _trajectory(pose(Ra.T, [0.1, 0.01, 0.55]), 9, [1.0, 0.0, 0.3], -2.5, np.array([-0.002, 0.002, -0.003]))
    refiner = ICPRefiner()
    tracker = PoseTracker(_estimator(refiner), iterations=1)
    tracker.add("a", a, pose=path_a[0])
    tracker.add("b", b, pose=path_b[0])
    for Ta, Tb in zip(path_a[1:], path_b[1:]):
        rgb, depth, _ = render_frames([a, b], np.stack([Ta, Tb]))
        poses = tracker.track(rgb, depth, K_TEST)
        assert set(poses) == {"a", "b"}
        ra, ta = _errors(poses["a"], Ta)
        rb, tb = _errors(poses["b"], Tb)
        # the error stays at the stand-in's resolution instead of accumulating
        assert max(ra, rb) < 2.0 and max(ta, tb) < 0.003
    # one batched refiner call per frame for both objects (iterations=1)
    assert refiner.calls == len(path_a) - 1
    # without tracking, the motion accumulated over the path is far larger than the error
    assert _errors(path_a[-1], path_a[0])[0] > 20.0
    assert tracker.frame == len(path_a) - 1 and tracker.states["a"].score is None  # no loss check, no ranker call


def test_loss_is_detected_and_the_object_reregistered_from_the_detector():
    m = asymmetric_mesh()
    R = viewpoint_rotations(*GRID)
    frames = [pose(R[7], [0.0, 0.0, 0.5]), pose(R[7], [0.002, 0.0, 0.5]), pose(R[2], [0.01, -0.01, 0.45])]
    current = {}

    def detector(rgb, depth, K, obj_id):
        return current["mask"]

    tracker = PoseTracker(_estimator(), iterations=1, loss_threshold=-0.2, detector=detector)
    tracker.add(1, m, pose=frames[0])
    for i, T in enumerate(frames[1:], start=1):
        rgb, depth, masks = render_frames([m], T[None])
        current["mask"] = masks[0]
        poses = tracker.track(rgb, depth, K_TEST)
        st = tracker.states[1]
        r, t = _errors(poses[1], T)
        assert r < 2.0 and t < 0.003, (i, r, t)
        assert not st.lost and st.score > -0.2
        # frame 1: small motion, tracked; frame 2: the object jumped (teleported 75+ deg): lost, re-registered
        assert st.registrations == (0 if i == 1 else 1)


def test_lost_without_detection_keeps_the_pose_and_the_flag():
    m = asymmetric_mesh()
    R = viewpoint_rotations(*GRID)
    tracker = PoseTracker(_estimator(), iterations=1, loss_threshold=-0.2)
    T0 = pose(R[7], [0.0, 0.0, 0.5])
    tracker.add(1, m, pose=T0)
    T1 = pose(R[2], [0.01, -0.01, 0.45])
    rgb, depth, masks = render_frames([m], T1[None])
    tracker.track(rgb, depth, K_TEST)
    assert tracker.states[1].lost and tracker.states[1].registrations == 0
    # a detection given with the next frame registers it again
    poses = tracker.track(rgb, depth, K_TEST, detections={1: masks[0]})
    assert not tracker.states[1].lost and tracker.states[1].registrations == 1
    r, t = _errors(poses[1], T1)
    assert r < 2.0 and t < 0.003


def test_object_added_with_a_mask_is_registered_on_the_first_frame():
    m = asymmetric_mesh()
    T = pose(viewpoint_rotations(*GRID)[9], [0.0, 0.01, 0.5])
    rgb, depth, masks = render_frames([m], T[None])
    tracker = PoseTracker(_estimator())
    tracker.add("obj", m, mask_or_bbox=masks[0])
    poses = tracker.track(rgb, depth, K_TEST)
    r, t = _errors(poses["obj"], T)
    assert r < 2.0 and t < 0.003 and tracker.states["obj"].registrations == 1
    with pytest.raises(InputError, match="give a pose, a mask_or_bbox"):
        tracker.add("other", m)
    with pytest.raises(KeyError, match="tracked already"):
        tracker.add("obj", m, pose=T)
