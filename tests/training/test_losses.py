"""Refiner L2 loss, triplet loss with contrast validation, InfoNCE: closed forms on hand-made values."""
from __future__ import annotations

import math

import pytest
import torch

from training.losses import (infonce_ranking_loss, point_matching_loss, ranking_loss, refiner_loss,
                             triplet_ranking_loss)
from posenet.pose_update import so3_exp, targets

DEG = math.pi / 180.0
MAX_ROT = math.radians(20.0)


def _t(rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64)


def test_refiner_loss_closed_form_and_weights():
    pred = {"dt": _t([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]), "w": _t([[0.0, 0.0, 0.0], [math.atanh(0.5), 0.0, 0.0]])}
    dt_t = _t([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    dR_t = _t([[0.6, 0.0, 0.0], [0.0, 0.0, 0.0]])  # rotation vector / max_rot
    out = refiner_loss(pred, dt_t, dR_t)
    # per item ||dt - dt*||^2: 1, 4 + 1 -> mean 3; ||tanh w - dR*||^2: 0.36, 0.25 -> mean 0.305
    assert out["loss_trans"].item() == pytest.approx(3.0)
    assert out["loss_rot"].item() == pytest.approx(0.305)
    assert out["loss"].item() == pytest.approx(3.305)
    weighted = refiner_loss(pred, dt_t, dR_t, weight_trans=0.5, weight_rot=2.0)
    assert weighted["loss"].item() == pytest.approx(0.5 * 3.0 + 2.0 * 0.305)
    assert refiner_loss(pred, pred["dt"], torch.tanh(pred["w"]))["loss"].item() == 0.0
    # a component beyond max_rot is clipped to the largest reachable step: 1.5 -> 1
    far = refiner_loss({"dt": dt_t[:1], "w": _t([[0.0, 0.0, 0.0]])}, dt_t[:1], _t([[1.5, 0.0, 0.0]]))
    assert far["loss_rot"].item() == pytest.approx(1.0)


def test_refiner_loss_is_zero_at_the_pose_update_targets():
    # targets() -> raw (dt, w); the loss takes tanh(w) as its rotation target, and the refiner
    # output equal to the raw targets costs nothing, also for a clipped (30 deg) rotation.
    R_hyp = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    R_gt = so3_exp(_t([[0.0, 0.1, 0.0], [30 * DEG, 0.0, 0.0]]))
    t = torch.zeros(2, 3, dtype=torch.float64)
    dt, w = targets(R_hyp, t, R_gt, t + 0.01, 0.05, MAX_ROT)
    torch.testing.assert_close(torch.tanh(w)[0], _t([0.0, 0.1 / MAX_ROT, 0.0]))
    out = refiner_loss({"dt": dt, "w": w}, dt, torch.tanh(w))
    assert out["loss"].item() == 0.0
    dR_unclipped = _t([[0.0, 0.1, 0.0], [30 * DEG, 0.0, 0.0]]) / MAX_ROT
    assert refiner_loss({"dt": dt, "w": w}, dt, dR_unclipped)["loss_rot"].item() < 1e-11


def test_point_matching_loss_is_the_points_distance_of_the_refined_pose():
    # Hypothesis: identity at the origin; the refiner turns it 10 deg about z and moves it 3 cm in x (radius 0.05).
    pts = _t([[[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05]]])
    T_hyp = torch.eye(4, dtype=torch.float64)[None]
    w = torch.atanh(_t([[0.0, 0.0, 10 * DEG / MAX_ROT]]))
    pred = {"dt": _t([[0.6, 0.0, 0.0]]), "w": w}
    R_gt, t_gt, r = torch.eye(3, dtype=torch.float64)[None], torch.zeros(1, 3, dtype=torch.float64), _t([0.05])
    out = point_matching_loss(pred, T_hyp, R_gt, t_gt, r, MAX_ROT, pts)
    # x and y points move by the chord 2 r sin(5 deg), z stays: mean / r = 2 * 2 sin(5 deg) / 3
    assert out["loss_rot"].item() == pytest.approx(4 * math.sin(5 * DEG) / 3)
    assert out["loss_trans"].item() == pytest.approx(0.6)
    assert out["loss"].item() == pytest.approx(0.6 + 4 * math.sin(5 * DEG) / 3)
    # at the ground truth (the update's own targets) it costs nothing, weighted terms add up
    R_true = so3_exp(_t([[0.0, 0.0, 10 * DEG]]))
    exact = point_matching_loss(pred, T_hyp, R_true, _t([[0.03, 0.0, 0.0]]), r, MAX_ROT, pts, 2.0, 3.0)
    assert exact["loss"].item() == pytest.approx(0.0, abs=1e-12)
    weighted = point_matching_loss(pred, T_hyp, R_gt, t_gt, r, MAX_ROT, pts, 2.0, 3.0)
    assert weighted["loss"].item() == pytest.approx(2 * 0.6 + 3 * 4 * math.sin(5 * DEG) / 3)


def test_triplet_single_positive():
    scores = _t([[0.5, 0.3, 0.9]]).requires_grad_()
    err = _t([[5.0, 20.0, 30.0]]) * DEG
    out = triplet_ranking_loss(scores, err)
    # pairs (0,1): max(0, 0.3 - 0.5 + 0.1) = 0; (0,2): 0.9 - 0.5 + 0.1 = 0.5 -> mean 0.25
    assert out["n_pairs"].item() == 2 and bool(out["valid"])
    assert out["loss"].item() == pytest.approx(0.25)
    out["loss"].backward()
    torch.testing.assert_close(scores.grad, _t([[-0.5, 0.0, 0.5]]))  # only the active pair, / 2 pairs


def test_triplet_two_positives_order_by_error_and_margin():
    scores = _t([[0.0, 0.2, 0.1]])
    err = _t([[2.0, 8.0, 40.0]]) * DEG
    out = triplet_ranking_loss(scores, err, margin=0.1)
    # (0,1): 0.2 + 0.1 = 0.3; (0,2): 0.1 + 0.1 = 0.2; (1,2): 0.1 - 0.2 + 0.1 = 0 -> 0.5 / 3
    assert out["n_pairs"].item() == 3
    assert out["loss"].item() == pytest.approx(0.5 / 3)
    assert triplet_ranking_loss(scores, err, margin=0.5)["loss"].item() == pytest.approx((0.7 + 0.6 + 0.4) / 3)


def test_triplet_contrast_validation_skips_objects_without_positive():
    # Object 0: all hypotheses beyond 10 deg, none may be pushed up. Object 1: one pair.
    scores = _t([[0.0, 5.0, 9.0], [1.0, 1.0, 0.0]]).requires_grad_()
    err = _t([[11.0, 12.0, 90.0], [9.9, 30.0, 30.0]]) * DEG
    out = triplet_ranking_loss(scores, err)
    assert out["has_positive"].tolist() == [False, True]
    # object 1 pairs: (0,1): 1 - 1 + 0.1 = 0.1; (0,2): 0 - 1 + 0.1 < 0 -> 0.1 / 2
    assert out["n_pairs"].item() == 2
    assert out["loss"].item() == pytest.approx(0.05)
    out["loss"].backward()
    assert scores.grad[0].abs().sum().item() == 0.0


def test_triplet_no_positive_anywhere_gives_zero_and_flag():
    scores = _t([[3.0, 1.0], [0.0, 2.0]]).requires_grad_()
    err = _t([[15.0, 20.0], [10.0, 45.0]]) * DEG  # 10 deg exactly is not "within"
    out = triplet_ranking_loss(scores, err)
    assert out["loss"].item() == 0.0 and out["n_pairs"].item() == 0
    assert not bool(out["valid"]) and not out["has_positive"].any()
    out["loss"].backward()  # still part of the graph
    assert torch.equal(scores.grad, torch.zeros_like(scores))


def test_infonce_closed_form():
    scores = _t([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    err = _t([[1.0, 5.0, 50.0], [30.0, 20.0, 40.0]]) * DEG  # object 1: best is 20 deg -> not a valid positive
    out = infonce_ranking_loss(scores, err, temperature=1.0)
    expected = math.log(math.e + math.e ** 2 + math.e ** 3) - 1.0
    assert out["has_positive"].tolist() == [True, False] and out["n_groups"].item() == 1
    assert out["loss"].item() == pytest.approx(expected)
    t = 0.5
    expected_t = math.log(math.exp(2) + math.exp(4) + math.exp(6)) - 2.0
    assert infonce_ranking_loss(scores, err, temperature=t)["loss"].item() == pytest.approx(expected_t)
    # best hypothesis not first: positive is argmin of the error
    out2 = infonce_ranking_loss(_t([[0.0, math.log(3.0)]]), _t([[9.0, 1.0]]) * DEG)
    assert out2["loss"].item() == pytest.approx(-math.log(3.0 / 4.0))
    none = infonce_ranking_loss(scores[1:], err[1:])
    assert none["loss"].item() == 0.0 and not bool(none["valid"])


def test_ranking_loss_dispatch_and_shape_errors():
    scores, err = _t([[0.5, 0.3, 0.9]]), _t([[5.0, 20.0, 30.0]]) * DEG
    assert ranking_loss("triplet", scores, err)["loss"].item() == pytest.approx(0.25)
    assert ranking_loss("infonce", scores, err)["loss"].item() == pytest.approx(
        infonce_ranking_loss(scores, err)["loss"].item())
    with pytest.raises(ValueError, match="kind must be 'triplet' or 'infonce'"):
        ranking_loss("softmax", scores, err)
    with pytest.raises(ValueError, match=r"\(B, K\)"):
        triplet_ranking_loss(scores[0], err[0])
