"""Perturbation bounds and the ranker's positive guarantee."""
from __future__ import annotations

import math

import numpy as np
import pytest

from geometry.se3 import geodesic_distance, make_T, random_rotation, rotation_about_axis, so3_log
from training.data.perturb import PerturbSpec, perturb_pose, rank_hypotheses, sample_offsets


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_refiner_perturbation_within_paper_bounds(dist):
    rng = np.random.default_rng(0)
    spec = PerturbSpec(trans_dist=dist, rot_dist=dist)
    T_gt = make_T(random_rotation(rng), [0.05, -0.02, 0.7])
    T = perturb_pose(T_gt, spec, rng, 4000)
    d = T[:, :3, 3] - T_gt[:3, 3]
    assert np.all(np.abs(d) <= np.array([0.02, 0.02, 0.05]) + 1e-12)
    # The noise fills its range (a broken draw would sit at 0 or one value).
    assert np.all(np.abs(d).max(axis=0) > 0.8 * np.array([0.02, 0.02, 0.05]))
    # Left perturbation: R_hyp R_gt^T is the noise rotation; its angle is at most 20 deg.
    ang = np.linalg.norm(so3_log(T[:, :3, :3] @ T_gt[:3, :3].T), axis=1)
    assert ang.max() <= math.radians(20) + 1e-9 and ang.max() > math.radians(19)
    if dist == "uniform":
        assert np.mean(ang) == pytest.approx(math.radians(10), rel=0.05)
        assert np.mean(np.abs(d), axis=0) == pytest.approx([0.01, 0.01, 0.025], rel=0.06)
    # Random axes: no preferred direction.
    axes = so3_log(T[:, :3, :3] @ T_gt[:3, :3].T)
    assert np.abs(np.mean(axes / np.maximum(ang, 1e-12)[:, None], axis=0)).max() < 0.05


def test_sample_offsets_zero_noise():
    dt, rv = sample_offsets(PerturbSpec(trans_max=(0, 0, 0), rot_max=0.0), np.random.default_rng(0), 5)
    assert not dt.any() and not rv.any()


def test_rank_hypotheses_always_hold_a_positive():
    rng = np.random.default_rng(1)
    spec = PerturbSpec(rot_max=math.radians(90))  # most draws are negatives
    T_gt = make_T(random_rotation(rng), [0, 0, 0.8])
    forced = 0
    for _ in range(200):
        T, err = rank_hypotheses(T_gt, 5, spec, rng, math.radians(10), 1)
        np.testing.assert_allclose(err, geodesic_distance(T_gt[:3, :3], T[:, :3, :3]), atol=1e-9)
        assert (err < math.radians(10)).sum() >= 1
        forced += (err < math.radians(10)).sum() == 1
    assert forced > 100  # the guarantee did the work most of the time
    T, err = rank_hypotheses(T_gt, 5, spec, rng, math.radians(10), min_positive=5)
    assert np.all(err < math.radians(10))


def test_rank_errors_respect_symmetry():
    """With a continuous symmetry about the object z axis, the error is the angle between the z axes."""
    rng = np.random.default_rng(2)
    T_gt = make_T(random_rotation(rng), [0, 0, 0.8])
    steps = 360
    sym = rotation_about_axis(np.tile([0, 0, 1.0], (steps, 1)), 2 * math.pi * np.arange(steps) / steps)
    spec = PerturbSpec(trans_max=(0, 0, 0), rot_max=math.pi)
    T, err = rank_hypotheses(T_gt, 50, spec, rng, min_positive=0, symmetries=sym)
    z_angle = np.arccos(np.clip(T[:, :3, 2] @ T_gt[:3, 2], -1, 1))
    np.testing.assert_allclose(err, z_angle, atol=math.radians(0.5) + 1e-9)
    assert np.all(err <= geodesic_distance(T_gt[:3, :3], T[:, :3, :3]) + 1e-9)


def test_spec_validation():
    with pytest.raises(ValueError, match="trans_dist"):
        PerturbSpec(trans_dist="cauchy")
    with pytest.raises(ValueError, match="min_positive"):
        rank_hypotheses(np.eye(4), 2, PerturbSpec(), np.random.default_rng(0), min_positive=3)


def test_near_fraction_scales_that_share_of_translation_offsets_and_leaves_rotations_alone():
    paper = PerturbSpec()
    near = PerturbSpec(near_fraction=0.5, near_scale=0.25)
    dt0, rv0 = sample_offsets(paper, np.random.default_rng(3), 4000)
    dt1, rv1 = sample_offsets(near, np.random.default_rng(3), 4000)
    assert np.allclose(dt0, sample_offsets(PerturbSpec(near_fraction=0.0), np.random.default_rng(3), 4000)[0])
    ratio = np.linalg.norm(dt1, axis=1) / np.linalg.norm(dt0, axis=1)
    scaled = np.isclose(ratio, 0.25)
    assert np.isclose(ratio[~scaled], 1.0).all()  # the others are the paper's offsets
    assert 0.45 < scaled.mean() < 0.55
    assert np.allclose(np.linalg.norm(rv1, axis=1).max(), np.linalg.norm(rv0, axis=1).max(), atol=0.05)
    with pytest.raises(ValueError, match="near_fraction"):
        PerturbSpec(near_fraction=1.5)
