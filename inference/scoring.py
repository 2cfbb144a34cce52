"""The errors of one pose estimate against its ground truth, and their summaries (evaluation's metrics).

Errors per estimate (metres unless noted; :mod:`geometry.metrics`): ADD, ADD-S, rotation error (degrees, the
smallest over the object's symmetries), translation error, MSSD, MSPD (pixels) and VSD (10 taus), on at most
``max_points`` model vertices (an evenly spaced subset). Summaries: AUC of ADD and ADD-S up to 0.1 m
(YCB-Video protocol), ADD-0.1d and ADD-S-0.1d recall, mean and median rotation and translation errors, BOP'19
AR_VSD / AR_MSSD / AR_MSPD / AR. Fractions are in [0, 1].
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from dataset.models import model_symmetry_transforms
from dataset.reader import BopDataset
from geometry.metrics import BOP19_VSD_TAUS, add, adds, mspd, mssd, vsd
from geometry.recall import add_recall, auc, bop19_average_recall
from geometry.rotations import symmetric_distance
from inference.estimator import PoseEstimator
from dataset.mesh import MeshModel
from inference.inputs import load_mesh


@dataclass
class EvalObject:
    """Per-object evaluation data: model, metric points (m), their k-d tree, symmetries (S, 4, 4) m, diameter (m),
    and the mesh the estimator is given (the model itself unless ``evaluate(models=...)`` names another)."""

    model: MeshModel
    pts: np.ndarray
    tree: cKDTree
    symmetries: np.ndarray
    diameter: float
    info: dict
    estimate_model: MeshModel


class EvalObjects:
    """Lazily built :class:`EvalObject` per obj_id; ``models``: meshes to estimate with, by obj_id."""

    def __init__(self, ds: BopDataset, max_points: int, models: Mapping[int, Any] | None = None):
        self.ds, self.max_points, self._cache = ds, max_points, {}
        self.models = {int(k): load_mesh(m) for k, m in (models or {}).items()}

    def __getitem__(self, obj_id: int) -> EvalObject:
        if obj_id not in self._cache:
            model = self.ds.model(obj_id)
            v = model.vertices
            if len(v) > self.max_points:
                v = v[np.linspace(0, len(v) - 1, self.max_points).astype(np.int64)]
            info = self.ds.models_info[obj_id]
            self._cache[obj_id] = EvalObject(model, v, cKDTree(v), model_symmetry_transforms(info),
                                             self.ds.diameter(obj_id), info, self.models.get(int(obj_id), model))
        return self._cache[obj_id]


def pose_errors(T_est: np.ndarray | None, T_gt: np.ndarray, obj: EvalObject, K: np.ndarray, depth: np.ndarray,
                estimator: PoseEstimator) -> dict[str, Any]:
    """Errors of one estimate (see the module docstring); infinite (VSD 1) when ``T_est`` is None."""
    n_tau = len(BOP19_VSD_TAUS)
    if T_est is None:
        return {"add": math.inf, "adds": math.inf, "rot_deg": math.inf, "trans_m": math.inf, "mssd": math.inf,
                "mspd": math.inf, "vsd": [1.0] * n_tau}
    R, t, Rg, tg = T_est[:3, :3], T_est[:3, 3], T_gt[:3, :3], T_gt[:3, 3]
    try:
        mspd_px = float(mspd(R, t, Rg, tg, obj.pts, K, obj.symmetries))
    except ValueError:  # model points behind the camera: no projection distance, a failed estimate
        mspd_px = math.inf
    key = estimator.renderer.add(obj.model)
    rot = symmetric_distance(Rg, R, obj.symmetries[:, :3, :3])
    return {
        "add": float(add(R, t, Rg, tg, obj.pts)),
        "adds": float(adds(R, t, Rg, tg, obj.pts, obj.tree)),
        "rot_deg": float(np.degrees(rot)),
        "trans_m": float(np.linalg.norm(t - tg)),
        "mssd": float(mssd(R, t, Rg, tg, obj.pts, obj.symmetries)),
        "mspd": mspd_px,
        "vsd": [float(x) for x in vsd(depth, K, R, t, Rg, tg, estimator.renderer.backend, key, obj.diameter)],
    }


def summarise(records: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Summary metrics of error records (``pose_errors`` output plus ``diameter`` m and ``width`` px)."""
    if not records:
        return {"n": 0}
    col = {k: np.array([r[k] for r in records], dtype=np.float64) for k in
           ("add", "adds", "rot_deg", "trans_m", "mssd", "mspd", "diameter", "width")}
    ok = np.isfinite(col["add"])
    ar = bop19_average_recall(np.array([r["vsd"] for r in records]), col["mssd"], col["mspd"], col["diameter"],
                              col["width"])

    def stat(fn, values):
        return float(fn(values)) if values.size else math.nan

    return {
        "n": len(records),
        "n_estimated": int(ok.sum()),
        "ADD_AUC": auc(col["add"]),
        "ADD-S_AUC": auc(col["adds"]),
        "ADD_0.1d": add_recall(col["add"], col["diameter"]),
        "ADD-S_0.1d": add_recall(col["adds"], col["diameter"]),
        "rot_err_deg_mean": stat(np.mean, col["rot_deg"][ok]),
        "rot_err_deg_median": float(np.median(col["rot_deg"])),
        "trans_err_mm_mean": stat(np.mean, col["trans_m"][ok] * 1000.0),
        "trans_err_mm_median": float(np.median(col["trans_m"]) * 1000.0),
        **ar,
    }
