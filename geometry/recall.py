"""Scores of a set of targets from their errors: the YCB-Video AUC, ADD-0.1d recall, BOP'19's recalls and AR.

Units: errors in metres (ADD, ADD-S, MSSD) or pixels (MSPD), diameters in metres, as :mod:`geometry.metrics`
computes them. A target with no estimate counts as a failure: give it error ``inf`` (or NaN).

* ADD-0.1d recall   = fraction of targets with error < 0.1 * diameter.
* AUC (YCB-Video protocol of PoseCNN, as FoundationPose reports it): the accuracy curve
  ``A(d) = fraction of errors <= d`` integrated over thresholds d in [0, 0.1 m] and divided by 0.1,
  so a perfect method scores 1. With ``step`` (default 1 mm, FoundationPose's evaluation) A is
  sampled at d = 0, step, ..., 0.1 and integrated by the trapezoid rule; with ``step=None`` the
  exact integral of the step function, ``AUC = mean_i max(0, 1 - e_i / 0.1)``. The two agree to
  O(step). (PoseCNN's MATLAB ``VOCap`` differs by ``max_{e_i<0.1} e_i / (0.1 N)``, negligible for
  large N.)

BOP'19 (Hodan et al., "BOP challenge 2019/2020", ECCV 2020 workshops)
-------------------------------------------------------------------
* Correctness: a pose is correct when e < theta (strict), with theta_VSD in 0.05..0.5 step 0.05,
  theta_MSSD in 0.05..0.5 x diameter, theta_MSPD in 5..50 px x image_width / 640.
  Recall = fraction of targets with a correct pose; AR_VSD is the mean recall over all
  (tau, theta) pairs, AR_MSSD and AR_MSPD over their thresholds, and AR = mean of the three.
  A target with no estimate counts as incorrect: give it error ``inf`` (or NaN). BOP evaluates
  only targets with at least 10 % visible surface; that filtering is the caller's.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from geometry.metrics import BOP19_VSD_TAUS

BOP19_VSD_THETAS: tuple[float, ...] = BOP19_VSD_TAUS
"""VSD correctness thresholds theta of BOP'19 (e_VSD < theta), unitless."""

BOP19_MSSD_THRESHOLDS: tuple[float, ...] = BOP19_VSD_TAUS
"""MSSD correctness thresholds of BOP'19, as fractions of the object diameter."""

BOP19_MSPD_THRESHOLDS: tuple[float, ...] = tuple(float(5 * i) for i in range(1, 11))
"""MSPD correctness thresholds of BOP'19 in pixels for a 640-pixel-wide image (scaled by width / 640)."""


# ---------------------------------------------------------------------------------- AUC, ADD-0.1d


def auc(
    errors: ArrayLike,
    max_threshold: float = 0.1,
    step: float | None = 0.001,
    percent: bool = False,
) -> float:
    """Area under the accuracy-threshold curve (YCB-Video protocol), in [0, 1] (or [0, 100] with ``percent``).

    ``errors`` (N,) metres (ADD or ADD-S per target; NaN or inf for a target without estimate,
    counted as a failure). Accuracy ``A(d) = #{e_i <= d} / N`` is integrated over
    d in [0, max_threshold] and divided by max_threshold:

    * ``step`` given (default 1 mm): trapezoid rule on d = 0, step, ..., max_threshold
      (FoundationPose's evaluation); ``max_threshold`` must be a whole multiple of ``step``.
    * ``step=None``: the exact integral, ``mean_i max(0, 1 - e_i / max_threshold)``.
    """
    e = _errors(errors, "auc")
    if max_threshold <= 0:
        raise ValueError(f"auc: max_threshold must be > 0 metres, got {max_threshold}")
    if step is None:
        value = float(np.mean(np.clip(1.0 - e / max_threshold, 0.0, 1.0)))
    else:
        n = int(round(max_threshold / step)) if step > 0 else 0
        if n < 1 or not np.isclose(n * step, max_threshold, rtol=1e-9, atol=0.0):
            raise ValueError(f"auc: max_threshold ({max_threshold}) must be a positive whole multiple of step ({step})")
        d = np.linspace(0.0, max_threshold, n + 1)
        acc = np.searchsorted(np.sort(e), d, side="right") / len(e)
        value = float(np.sum(0.5 * (acc[1:] + acc[:-1]) * np.diff(d)) / max_threshold)
    return 100.0 * value if percent else value


def add_recall(errors: ArrayLike, diameters: ArrayLike, fraction: float = 0.1) -> float:
    """ADD-0.1d (or ADD-S-0.1d) recall: fraction of targets with ``error < fraction * diameter``.

    ``errors`` (N,) metres (NaN/inf: no estimate, a failure); ``diameters`` scalar or (N,) metres.
    """
    e = _errors(errors, "add_recall")
    d = _per_target(diameters, len(e), "add_recall: diameters")
    if np.any(d <= 0):
        raise ValueError("add_recall: diameters must be > 0 metres")
    return float(np.mean(e < fraction * d))


# ------------------------------------------------------------------------------ BOP'19: recalls


def recall(errors: ArrayLike, thresholds: ArrayLike) -> np.ndarray:
    """Fraction of targets with ``error < threshold``, per threshold -> (T,).

    ``errors`` (N,) (NaN/inf: no estimate, a failure); ``thresholds`` (T,) shared or (N, T) per target.
    """
    e = _errors(errors, "recall")
    th = np.asarray(thresholds, dtype=np.float64)
    if th.ndim == 1:
        th = th[None, :]
    if th.ndim != 2 or th.shape[0] not in (1, len(e)) or th.shape[1] == 0:
        raise ValueError(f"recall: thresholds must be (T,) or (N={len(e)}, T), got {np.shape(thresholds)}")
    return np.mean(e[:, None] < th, axis=0)


def ar_vsd(vsd_errors: ArrayLike, thetas: Sequence[float] = BOP19_VSD_THETAS) -> float:
    """AR_VSD: mean recall over every (tau, theta) pair; ``vsd_errors`` (N, n_taus), a row per target."""
    e = np.asarray(vsd_errors, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] == 0 or e.shape[1] == 0:
        raise ValueError(f"ar_vsd: vsd_errors must be (N targets, n_taus) with N, n_taus > 0, got {e.shape}")
    th = np.asarray(thetas, dtype=np.float64).reshape(-1)
    if th.size == 0:
        raise ValueError("ar_vsd: thetas is empty")
    correct = e[:, :, None] < th[None, None, :]  # NaN compares False: no estimate is incorrect
    return float(correct.mean())


def ar_mssd(mssd_errors: ArrayLike, diameters: ArrayLike, thresholds: Sequence[float] = BOP19_MSSD_THRESHOLDS) -> float:
    """AR_MSSD: mean recall over thresholds ``theta * diameter``; errors (N,) and diameters scalar or (N,) metres."""
    e = _errors(mssd_errors, "ar_mssd")
    d = _per_target(diameters, len(e), "ar_mssd: diameters")
    return float(recall(e, d[:, None] * np.asarray(thresholds, dtype=np.float64)[None, :]).mean())


def ar_mspd(mspd_errors: ArrayLike, image_width: ArrayLike, thresholds: Sequence[float] = BOP19_MSPD_THRESHOLDS) -> float:
    """AR_MSPD: mean recall over thresholds ``theta * image_width / 640`` px; errors (N,) px, widths scalar or (N,)."""
    e = _errors(mspd_errors, "ar_mspd")
    r = _per_target(image_width, len(e), "ar_mspd: image_width") / 640.0
    return float(recall(e, r[:, None] * np.asarray(thresholds, dtype=np.float64)[None, :]).mean())


def bop19_average_recall(
    vsd_errors: ArrayLike,
    mssd_errors: ArrayLike,
    mspd_errors: ArrayLike,
    diameters: ArrayLike,
    image_width: ArrayLike,
) -> dict[str, float]:
    """BOP'19 scores over a set of N targets (one estimate or inf per target).

    ``vsd_errors`` (N, 10) per tau of :data:`BOP19_VSD_TAUS`; ``mssd_errors`` (N,) metres;
    ``mspd_errors`` (N,) pixels; ``diameters`` metres and ``image_width`` pixels, scalar or (N,).
    Returns ``{"AR_VSD", "AR_MSSD", "AR_MSPD", "AR"}``, each in [0, 1], AR the mean of the three.
    """
    n = np.asarray(mssd_errors).reshape(-1).shape[0]
    lengths = {"vsd_errors": np.shape(vsd_errors)[:1], "mspd_errors": np.asarray(mspd_errors).reshape(-1).shape}
    if any(v != (n,) for v in lengths.values()):
        raise ValueError(f"bop19_average_recall: every error list needs one entry per target (N={n}), got {lengths}")
    scores = {
        "AR_VSD": ar_vsd(vsd_errors),
        "AR_MSSD": ar_mssd(mssd_errors, diameters),
        "AR_MSPD": ar_mspd(mspd_errors, image_width),
    }
    scores["AR"] = (scores["AR_VSD"] + scores["AR_MSSD"] + scores["AR_MSPD"]) / 3.0
    return scores


# ----------------------------------------------------------------------------------------- helpers


def _errors(errors: ArrayLike, name: str) -> np.ndarray:
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise ValueError(f"{name}: errors is empty (no targets)")
    if np.any(e < 0):
        raise ValueError(f"{name}: errors must be >= 0, got a minimum of {np.nanmin(e)}")
    return np.where(np.isnan(e), np.inf, e)


def _per_target(values: ArrayLike, n: int, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 0:
        return np.full(n, float(v))
    v = v.reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"{name} must be a scalar or one value per target ({n}), got {v.shape[0]}")
    return v
