"""Pose hypotheses around ground truth: the refiner's perturbation and the ranker's K hypotheses.

Paper settings (DESIGN "refiner training"): translation noise up to (0.02, 0.02, 0.05) m on the
camera x, y, z axes, rotation up to 20 deg about a uniformly random axis. The rotation noise is
applied on the left, ``R_hyp = exp(angle * axis) @ R_gt`` (camera-frame axis), the same form as the
refiner's update (:mod:`posenet.pose_update`), so a perfect refiner step maps the hypothesis
back onto the ground truth.

Distributions (``trans_dist``, ``rot_dist``):

* ``"uniform"``: each translation component ~ U(-max_i, max_i); the angle ~ U(0, rot_max).
* ``"normal"``: each translation component ~ N(0, (max_i / 2)^2) clipped to [-max_i, max_i]; the
  angle ~ |N(0, (rot_max / 2)^2)| clipped to rot_max (more mass near the ground truth).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike

from geometry.rotations import symmetric_distance
from geometry.se3 import random_unit_vectors, so3_exp

Distribution = Literal["uniform", "normal"]
_DISTRIBUTIONS = ("uniform", "normal")


@dataclass(frozen=True)
class PerturbSpec:
    """Noise of one hypothesis around ground truth.

    Attributes:
        trans_max: (3,) metres, largest translation offset per camera axis (x, y, z).
        rot_max: radians, largest rotation angle.
        trans_dist, rot_dist: ``"uniform"`` or ``"normal"`` (module docstring).
        near_fraction: share of hypotheses whose translation offset is scaled by ``near_scale``: hypotheses as a
            refinement step leaves them (translation mostly corrected, rotation not yet), where the rotation
            is what differs between the crops. 0: none (the paper).
    """

    trans_max: tuple[float, float, float] = (0.02, 0.02, 0.05)
    rot_max: float = float(np.deg2rad(20.0))
    trans_dist: Distribution = "uniform"
    rot_dist: Distribution = "uniform"
    near_fraction: float = 0.0
    near_scale: float = 0.25

    def __post_init__(self) -> None:
        if not (0.0 <= self.near_fraction <= 1.0 and 0.0 <= self.near_scale <= 1.0):
            raise ValueError(f"PerturbSpec.near_fraction and near_scale must lie in [0, 1], got "
                             f"{self.near_fraction} and {self.near_scale}")
        tm = tuple(float(x) for x in self.trans_max)
        if len(tm) != 3 or min(tm) < 0:
            raise ValueError(f"PerturbSpec.trans_max must be 3 non-negative metres (x, y, z), got {self.trans_max}")
        object.__setattr__(self, "trans_max", tm)
        if not 0.0 <= self.rot_max <= np.pi:
            raise ValueError(f"PerturbSpec.rot_max must lie in [0, pi] rad, got {self.rot_max}")
        for name in ("trans_dist", "rot_dist"):
            if getattr(self, name) not in _DISTRIBUTIONS:
                raise ValueError(f"PerturbSpec.{name} must be one of {_DISTRIBUTIONS}, got {getattr(self, name)!r}")

    @classmethod
    def from_config(cls, cfg) -> "PerturbSpec":
        """From a config node with ``trans_max`` (m), ``rot_max_deg``, ``trans_dist`` and ``rot_dist``
        (``data.refine.perturb``, ``data.rank.perturb`` of ``configs/data/default.yaml``; ``near_fraction``
        and ``near_scale`` optional)."""
        return cls(trans_max=tuple(cfg.trans_max), rot_max=float(np.deg2rad(cfg.rot_max_deg)),
                   trans_dist=cfg.trans_dist, rot_dist=cfg.rot_dist,
                   near_fraction=float(cfg.get("near_fraction", 0.0)), near_scale=float(cfg.get("near_scale", 0.25)))


def sample_offsets(spec: PerturbSpec, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` translation offsets (n, 3) metres and rotation vectors (n, 3) radians drawn from ``spec``."""
    m = np.asarray(spec.trans_max)
    if spec.trans_dist == "uniform":
        dt = rng.uniform(-1.0, 1.0, (n, 3)) * m
    else:
        dt = np.clip(rng.normal(0.0, 1.0, (n, 3)) * (m / 2.0), -m, m)
    if spec.near_fraction > 0:  # drawn only when asked, so the paper's hypotheses stay those of a fixed seed
        dt[rng.uniform(size=n) < spec.near_fraction] *= spec.near_scale
    if spec.rot_dist == "uniform":
        angle = rng.uniform(0.0, spec.rot_max, n)
    else:
        angle = np.minimum(np.abs(rng.normal(0.0, spec.rot_max / 2.0, n)), spec.rot_max)
    return dt, random_unit_vectors(rng, n) * angle[:, None]


def apply_offsets(T_gt: ArrayLike, dt: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """Hypotheses (n, 4, 4): ``t_gt + dt``, ``exp(rotvec) @ R_gt`` for one GT pose (4, 4)."""
    T_gt = np.asarray(T_gt, dtype=np.float64)
    if T_gt.shape != (4, 4):
        raise ValueError(f"apply_offsets: T_gt must be (4, 4), got {T_gt.shape}")
    T = np.repeat(T_gt[None], len(dt), axis=0)
    T[:, :3, 3] += dt
    T[:, :3, :3] = so3_exp(rotvec) @ T_gt[:3, :3]
    return T


def perturb_pose(T_gt: ArrayLike, spec: PerturbSpec, rng: np.random.Generator, n: int = 1) -> np.ndarray:
    """``n`` refiner hypotheses (n, 4, 4) around one ground-truth ``T_cam_obj`` (4, 4)."""
    dt, rotvec = sample_offsets(spec, rng, n)
    return apply_offsets(T_gt, dt, rotvec)


def rank_hypotheses(T_gt: ArrayLike, k: int, spec: PerturbSpec, rng: np.random.Generator,
                    positive_angle: float = float(np.deg2rad(10.0)), min_positive: int = 1,
                    symmetries: Sequence[ArrayLike] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ranker's ``k`` hypotheses around one ground truth: (poses (k, 4, 4), rotation errors (k,) rad).

    Hypotheses are drawn from ``spec``; the error is the geodesic angle to the ground truth up to
    the object's ``symmetries`` (3x3 rotations, object frame). When fewer than ``min_positive``
    have an error below ``positive_angle`` (rad), that many of the others, chosen at random, get a
    new rotation with angle ~ U(0, positive_angle) (their translation is kept), so at least
    ``min_positive`` hypotheses are positives. ``min_positive = 0`` disables this.
    """
    if k < 1 or not 0 <= min_positive <= k:
        raise ValueError(f"rank_hypotheses: need k >= 1 and 0 <= min_positive <= k, got k={k}, "
                         f"min_positive={min_positive}")
    if not 0 < positive_angle <= np.pi:
        raise ValueError(f"rank_hypotheses: positive_angle must lie in (0, pi] rad, got {positive_angle}")
    T_gt = np.asarray(T_gt, dtype=np.float64)
    dt, rotvec = sample_offsets(spec, rng, k)
    T = apply_offsets(T_gt, dt, rotvec)
    err = symmetric_distance(T_gt[:3, :3], T[:, :3, :3], symmetries)
    missing = min_positive - int(np.sum(err < positive_angle))
    if missing > 0:
        idx = rng.choice(np.flatnonzero(err >= positive_angle), size=missing, replace=False)
        # A plain angle below positive_angle bounds the symmetric one, so these become positives.
        angle = rng.uniform(0.0, positive_angle, missing)
        rotvec[idx] = random_unit_vectors(rng, missing) * angle[:, None]
        T = apply_offsets(T_gt, dt, rotvec)
        err = symmetric_distance(T_gt[:3, :3], T[:, :3, :3], symmetries)
    return T, err
