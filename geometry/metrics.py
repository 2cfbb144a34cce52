"""Pose errors of an estimate against its ground truth: ADD, ADD-S, rotation/translation errors, BOP'19's MSSD, MSPD
and VSD (their scores over a set of targets, AUC, recalls and AR: :mod:`geometry.recall`).

Units: metres and radians in every argument and result, except where BOP defines a metric in
its own units (MSPD in pixels). Symmetries are BOP's, in metres (a ``models_info.json`` entry, in
millimetres, is read by the dataset layer: :func:`dataset.models.model_symmetry_transforms`). Poses map
object-frame points into the camera frame (``x_cam = R x + t``); model points ``pts`` are (P, 3)
object-frame vertices in metres. Pose
arguments accept leading batch dimensions ``...`` (broadcast between estimate and ground truth),
so a whole set of hypotheses is scored in one call.

Definitions (M = the P model points, R/t the estimate, Rg/tg the ground truth)
-----------------------------------------------------------------------------
* ADD   = mean_{x in M} |(R x + t) - (Rg x + tg)|                      (Hinterstoisser et al. 2012)
* ADD-S = mean_{x in M} min_{y in M} |(Rg x + tg) - (R y + t)|          (for each ground-truth point,
  the nearest estimated point, as bop_toolkit's ``adi``; a k-d tree on M, queried in the estimate's frame)
* rotation error    = geodesic angle of ``R^T Rg`` in [0, pi]; translation error = |t - tg|.

BOP'19 (Hodan et al., "BOP challenge 2019/2020", ECCV 2020 workshops)
-------------------------------------------------------------------
* Symmetries: the set S of object-frame rigid transforms that leave the object's appearance
  unchanged, identity included; continuous ones are discretised (see :func:`symmetry_transforms`).
* MSSD = min_{T in S} max_{x in M} |(R x + t) - Rg (T x) - tg|          (metres)
* MSPD = min_{T in S} max_{x in M} |proj(R x + t) - proj(Rg (T x) + tg)| (pixels, pinhole K)
* VSD: render the model alone at the estimated and ground-truth poses; convert the three depth
  maps (test, estimate, ground truth) to distance maps (distance to the camera centre). Visibility
  masks, with the tolerance delta::

      V_gt  = {p : D_gt(p) > 0 and (D_gt(p) - D_test(p) <= delta or D_test(p) = 0)}
      V_est = {p : D_est(p) > 0 and (D_est(p) - D_test(p) <= delta or D_test(p) = 0)}
              union {p in V_gt : D_est(p) > 0}

  then, for each misalignment tolerance tau, with c(p) the pixel cost (``step``:
  ``[|D_est - D_gt| >= tau]``; ``tlinear``: ``min(1, |D_est - D_gt| / tau)``)::

      e_VSD = ( sum_{p in V_gt & V_est} c(p) + |V_gt ^ V_est| ) / |V_gt | V_est|

  (1 when the union is empty). ``|D_est - D_gt|`` is divided by the diameter when
  ``normalized_by_diameter`` (BOP'19: yes, taus 0.05..0.5 step 0.05, delta 15 mm, step cost).
"""

from __future__ import annotations

from typing import Any, Hashable, Iterator, Literal, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from geometry.camera import project
from geometry.rotations import symmetry_stack
from geometry.se3 import geodesic_distance, rotation_about_axis

BOP19_VSD_DELTA: float = 0.015
"""VSD visibility tolerance delta of BOP'19, metres (15 mm; 5 mm for ITODD)."""

BOP19_VSD_TAUS: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(1, 11))
"""VSD misalignment tolerances tau of BOP'19, as fractions of the object diameter."""

BOP_MAX_SYM_DISC_STEP: float = 0.01
"""Largest displacement, as a fraction of the diameter, between neighbouring samples of a continuous symmetry."""

_CHUNK_FLOATS = 1 << 22  # ~32 MB of float64 per intermediate block in MSSD/MSPD


# ---------------------------------------------------------------------------------------- ADD family


def add(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike) -> np.ndarray:
    """ADD, metres: mean distance between corresponding model points under the two poses.

    R (..., 3, 3), t (..., 3) metres (estimate and ground truth broadcast), pts (P, 3) object
    frame, metres -> (...).
    """
    R_e, t_e, R_g, t_g = _poses(R_est, t_est, R_gt, t_gt, "add")
    x = _points(pts, "add")
    diff = x @ np.swapaxes(R_e - R_g, -1, -2) + (t_e - t_g)[..., None, :]
    return np.linalg.norm(diff, axis=-1).mean(axis=-1)


def adds(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """ADD-S, metres: mean over ground-truth-posed points of the distance to the nearest estimate-posed point.

    Shapes as :func:`add`. One k-d tree on the object-frame points serves every pose: the
    ground-truth points are moved into the estimate's object frame, ``R^T (Rg x + tg - t)``, and
    their nearest model points looked up. ``tree`` may pass a prebuilt ``cKDTree(pts)``.
    Always <= :func:`add` for the same arguments.
    """
    R_e, t_e, R_g, t_g = _poses(R_est, t_est, R_gt, t_gt, "adds")
    x = _points(pts, "adds")
    if tree is None:
        tree = cKDTree(x)
    elif tree.n != len(x):
        raise ValueError(f"adds: tree holds {tree.n} points but pts has {len(x)}; build it as cKDTree(pts)")
    # (R_g x + t_g - t_e) then R_e^T on the left: row-vector form q = (x R_g^T + t_g - t_e) R_e.
    q = (x @ np.swapaxes(R_g, -1, -2) + (t_g - t_e)[..., None, :]) @ R_e
    batch = q.shape[:-2]
    dist, _ = tree.query(q.reshape(-1, 3), k=1)
    return dist.reshape(batch + (len(x),)).mean(axis=-1)


def rotation_error(R_est: ArrayLike, R_gt: ArrayLike) -> np.ndarray:
    """Geodesic rotation error, radians in [0, pi]: the angle of ``R_est^T R_gt``; (..., 3, 3) -> (...)."""
    return geodesic_distance(R_est, R_gt)


def rotation_error_deg(R_est: ArrayLike, R_gt: ArrayLike) -> np.ndarray:
    """:func:`rotation_error` in degrees."""
    return np.rad2deg(rotation_error(R_est, R_gt))


def translation_error(t_est: ArrayLike, t_gt: ArrayLike) -> np.ndarray:
    """Euclidean translation error, metres: ``|t_est - t_gt|``; (..., 3) -> (...)."""
    t_e = np.asarray(t_est, dtype=np.float64)
    t_g = np.asarray(t_gt, dtype=np.float64)
    if t_e.shape[-1:] != (3,) or t_g.shape[-1:] != (3,):
        raise ValueError(f"translation_error: t_est and t_gt must be (..., 3), got {t_e.shape} and {t_g.shape}")
    return np.linalg.norm(t_e - t_g, axis=-1)


# --------------------------------------------------------------------- BOP'19: symmetries, MSSD, MSPD


def symmetry_transforms(symmetries: Mapping[str, Any], max_sym_disc_step: float = BOP_MAX_SYM_DISC_STEP) -> np.ndarray:
    """Symmetry transforms (S, 4, 4) in metres of BOP-convention symmetries in metres.

    ``symmetries``: ``symmetries_discrete`` (row-major 4x4 lists, translation in metres) and
    ``symmetries_continuous`` (``{"axis": [3], "offset": [3] m}``, rotation about the line through
    ``offset`` along ``axis``), either optional, expanded as bop_toolkit does:

    * A continuous symmetry is sampled at ``n = ceil(pi / max_sym_disc_step)`` angles
      ``2 pi k / n`` (k = 1..n-1), so that a point at half the diameter from the axis moves at most
      ``max_sym_disc_step * diameter`` between samples (n = 315 for the default 0.01); each sample
      is ``x -> R (x - offset) + offset``.
    * The result is every product ``C @ D`` of a continuous sample C (identity included) and a
      discrete symmetry D (identity included). The identity comes first.

    No symmetries give the identity alone, shape (1, 4, 4).
    """
    disc = [np.eye(4)]
    for i, flat in enumerate(symmetries.get("symmetries_discrete") or []):
        T = np.asarray(flat, dtype=np.float64).reshape(-1)
        if T.size != 16:
            raise ValueError(f"symmetries_discrete[{i}] must be 16 numbers (row-major 4x4), got {T.size}")
        T = T.reshape(4, 4).copy()
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or not np.allclose(T[3], (0, 0, 0, 1)):
            raise ValueError(f"symmetries_discrete[{i}] is not a rigid transform: {T.tolist()}")
        disc.append(T)

    cont = [np.eye(4)]
    continuous = symmetries.get("symmetries_continuous") or []
    if continuous:
        if max_sym_disc_step <= 0:
            raise ValueError(f"max_sym_disc_step must be > 0 (a fraction of the diameter), got {max_sym_disc_step}")
        n = int(np.ceil(np.pi / max_sym_disc_step))
        for i, sym in enumerate(continuous):
            if "axis" not in sym:
                raise ValueError(f"symmetries_continuous[{i}] lacks field 'axis'")
            axis = np.asarray(sym["axis"], dtype=np.float64)
            offset = np.asarray(sym.get("offset", (0.0, 0.0, 0.0)), dtype=np.float64)
            if axis.shape != (3,) or offset.shape != (3,) or np.linalg.norm(axis) == 0:
                raise ValueError(
                    f"symmetries_continuous[{i}]: 'axis' must be a non-zero 3-vector and 'offset' a 3-vector"
                )
            Rs = rotation_about_axis(axis, 2.0 * np.pi * np.arange(1, n) / n)
            T = np.tile(np.eye(4), (n - 1, 1, 1))
            T[:, :3, :3] = Rs
            T[:, :3, 3] = offset - Rs @ offset
            cont.extend(T)

    C = np.asarray(cont)
    D = np.asarray(disc)
    return (C[:, None] @ D[None, :]).reshape(-1, 4, 4)


def mssd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    symmetries: ArrayLike | None = None,
) -> np.ndarray:
    """Maximum Symmetry-aware Surface Distance, metres (BOP'19).

    ``min_{T in S} max_x |(R x + t) - (Rg T x + tg)|``. Poses as :func:`add` (batched),
    ``symmetries`` (S, 4, 4) object-frame transforms in metres (from :func:`symmetry_transforms`;
    None: identity only, i.e. the maximum point distance) -> (...).
    """
    R_e, t_e, R_g, t_g = _poses(R_est, t_est, R_gt, t_gt, "mssd")
    x = _points(pts, "mssd")
    S = symmetry_stack(symmetries, 4, "mssd: symmetries", add_identity=False)
    # |R x + t - Rg T x - tg| = |Rg^T (R x + t - tg) - T x|: bring the estimate into the GT object frame once.
    q = (x @ np.swapaxes(R_e, -1, -2) + (t_e - t_g)[..., None, :]) @ R_g  # (..., P, 3)
    best = np.full(q.shape[:-2], np.inf)
    for chunk in _symmetric_points(x, S, int(np.prod(q.shape[:-2], dtype=np.int64))):  # (c, P, 3): T x
        d = np.linalg.norm(q[..., None, :, :] - chunk, axis=-1).max(axis=-1)  # (..., c)
        best = np.minimum(best, d.min(axis=-1))
    return best


def mspd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    K: ArrayLike,
    symmetries: ArrayLike | None = None,
) -> np.ndarray:
    """Maximum Symmetry-aware Projection Distance, pixels (BOP'19).

    ``min_{T in S} max_x |proj(R x + t) - proj(Rg T x + tg)|`` with ``proj(p) = (K p)_xy / (K p)_z``.
    Poses as :func:`add` (batched), ``K`` (3, 3), ``symmetries`` as :func:`mssd` -> (...).
    All model points must lie in front of the camera (z > 0) under both poses.
    """
    R_e, t_e, R_g, t_g = _poses(R_est, t_est, R_gt, t_gt, "mspd")
    x = _points(pts, "mspd")
    K = _intrinsics(K, "mspd")
    S = symmetry_stack(symmetries, 4, "mspd: symmetries", add_identity=False)
    uv_e = _project(K, x @ np.swapaxes(R_e, -1, -2) + t_e[..., None, :], "mspd: estimated pose")  # (..., P, 2)
    batch = np.broadcast_shapes(uv_e.shape[:-2], R_g.shape[:-2], t_g.shape[:-1])
    R_g = np.broadcast_to(R_g, batch + (3, 3))
    t_g = np.broadcast_to(t_g, batch + (3,))
    best = np.full(batch, np.inf)
    for chunk in _symmetric_points(x, S, int(np.prod(batch, dtype=np.int64))):
        cam = chunk @ np.swapaxes(R_g, -1, -2)[..., None, :, :] + t_g[..., None, None, :]  # (..., c, P, 3)
        uv_g = _project(K, cam, "mspd: ground-truth pose")
        d = np.linalg.norm(uv_e[..., None, :, :] - uv_g, axis=-1).max(axis=-1)
        best = np.minimum(best, d.min(axis=-1))
    return best


# ------------------------------------------------------------------------------------- BOP'19: VSD


def depth_to_distance(depth: ArrayLike, K: ArrayLike) -> np.ndarray:
    """Distance to the camera centre per pixel from planar depth: (H, W) metres, K (3, 3) -> (H, W) float64.

    ``dist(u, v) = depth(u, v) * |K^-1 (u, v, 1)|``, the centre of pixel (u, v) at (u, v); 0 stays 0.
    """
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth_to_distance: depth must be (H, W), got {z.shape}")
    K = _intrinsics(K, "depth_to_distance")
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    return z * np.linalg.norm(rays, axis=-1)


def vsd_from_depths(
    depth_test: ArrayLike,
    depth_est: ArrayLike,
    depth_gt: ArrayLike,
    K: ArrayLike,
    diameter: float,
    delta: float = BOP19_VSD_DELTA,
    taus: Sequence[float] = BOP19_VSD_TAUS,
    normalized_by_diameter: bool = True,
    cost: Literal["step", "tlinear"] = "step",
) -> np.ndarray:
    """Visible Surface Discrepancy (BOP'19) from depth maps, one error in [0, 1] per tau -> (T,).

    ``depth_test`` (H, W) the test image's planar depth in metres (0 or non-finite: no
    measurement); ``depth_est``, ``depth_gt`` (H, W) the model rendered alone at the estimated and
    ground-truth poses (0: background). ``delta`` metres; ``taus`` fractions of ``diameter``
    (metres) when ``normalized_by_diameter``, else metres. See the module docstring for the formula.
    """
    if cost not in ("step", "tlinear"):
        raise ValueError(f"vsd: cost must be 'step' or 'tlinear', got {cost!r}")
    if not diameter > 0:
        raise ValueError(f"vsd: diameter must be > 0 metres, got {diameter}")
    taus_arr = np.asarray(taus, dtype=np.float64).reshape(-1)
    if taus_arr.size == 0 or np.any(taus_arr <= 0):
        raise ValueError(f"vsd: taus must be a non-empty list of positive tolerances, got {list(taus_arr)}")
    maps = {}
    for name, d in (("depth_test", depth_test), ("depth_est", depth_est), ("depth_gt", depth_gt)):
        a = np.asarray(d, dtype=np.float64)
        if a.ndim != 2:
            raise ValueError(f"vsd: {name} must be (H, W), got {a.shape}")
        maps[name] = np.where(np.isfinite(a) & (a > 0), a, 0.0)
    shapes = {name: a.shape for name, a in maps.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"vsd: depth maps must share one (H, W) size, got {shapes}")
    dist_test = depth_to_distance(maps["depth_test"], K)
    dist_est = depth_to_distance(maps["depth_est"], K)
    dist_gt = depth_to_distance(maps["depth_gt"], K)

    visib_gt = _visible(dist_test, dist_gt, delta)
    visib_est = _visible(dist_test, dist_est, delta) | (visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est
    union_count = int(np.count_nonzero(visib_gt | visib_est))
    if union_count == 0:
        return np.ones(len(taus_arr))
    exclusive_count = union_count - int(np.count_nonzero(inter))
    dists = np.abs(dist_gt[inter] - dist_est[inter])
    if normalized_by_diameter:
        dists = dists / diameter
    if cost == "step":
        costs = (dists[None, :] >= taus_arr[:, None]).sum(axis=1)
    else:
        costs = np.minimum(1.0, dists[None, :] / taus_arr[:, None]).sum(axis=1)
    return (costs + exclusive_count) / float(union_count)


def vsd(
    depth_test: ArrayLike,
    K: ArrayLike,
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    renderer: Any,
    key: Hashable,
    diameter: float,
    delta: float = BOP19_VSD_DELTA,
    taus: Sequence[float] = BOP19_VSD_TAUS,
    normalized_by_diameter: bool = True,
    cost: Literal["step", "tlinear"] = "step",
) -> np.ndarray:
    """Visible Surface Discrepancy (BOP'19) of one estimate, rendering the model -> (T,) errors in [0, 1].

    ``depth_test`` (H, W) planar depth of the test image, metres; ``K`` (3, 3) its intrinsics;
    poses R (3, 3), t (3,) metres. ``renderer`` is a :class:`geometry.render.MeshRenderer` holding
    the object's model (metres) under ``key``; both poses are rendered in one call at the test
    image's size. Other arguments as :func:`vsd_from_depths`.
    """
    z = np.asarray(depth_test)
    if z.ndim != 2:
        raise ValueError(f"vsd: depth_test must be (H, W), got {z.shape}")
    R = np.stack([_rotation(R_est, "vsd: R_est"), _rotation(R_gt, "vsd: R_gt")])
    t = np.stack([_translation(t_est, "vsd: t_est"), _translation(t_gt, "vsd: t_gt")])
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    h, w = z.shape
    depth = renderer.render([key, key], T, _intrinsics(K, "vsd"), w, h, outputs=("depth",))["depth"]
    return vsd_from_depths(z, depth[0], depth[1], K, diameter, delta, taus, normalized_by_diameter, cost)


def bop19_pose_errors(
    depth_test: ArrayLike,
    K: ArrayLike,
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    symmetries: ArrayLike | None,
    renderer: Any,
    key: Hashable,
    diameter: float,
    delta: float = BOP19_VSD_DELTA,
) -> dict[str, Any]:
    """The three BOP'19 errors of one estimate with BOP'19 settings.

    Returns ``{"vsd": (10,) per tau of BOP19_VSD_TAUS, "mssd": metres, "mspd": pixels}``.
    Arguments as :func:`vsd`, :func:`mssd` and :func:`mspd`.
    """
    return {
        "vsd": vsd(depth_test, K, R_est, t_est, R_gt, t_gt, renderer, key, diameter, delta),
        "mssd": float(mssd(R_est, t_est, R_gt, t_gt, pts, symmetries)),
        "mspd": float(mspd(R_est, t_est, R_gt, t_gt, pts, K, symmetries)),
    }


# ----------------------------------------------------------------------------------------- helpers


def _visible(dist_test: np.ndarray, dist_model: np.ndarray, delta: float) -> np.ndarray:
    """BOP'19 visibility: the model is there and not behind the test surface by more than delta (or no test data)."""
    return (dist_model > 0) & ((dist_model - dist_test <= delta) | (dist_test == 0))


def _poses(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, name: str) -> tuple[np.ndarray, ...]:
    R_e = np.asarray(R_est, dtype=np.float64)
    t_e = np.asarray(t_est, dtype=np.float64)
    R_g = np.asarray(R_gt, dtype=np.float64)
    t_g = np.asarray(t_gt, dtype=np.float64)
    for label, R in (("R_est", R_e), ("R_gt", R_g)):
        if R.ndim < 2 or R.shape[-2:] != (3, 3):
            raise ValueError(f"{name}: {label} must be (..., 3, 3), got {R.shape}")
    for label, t in (("t_est", t_e), ("t_gt", t_g)):
        if t.ndim < 1 or t.shape[-1] != 3:
            raise ValueError(f"{name}: {label} must be (..., 3) metres, got {t.shape}")
    return R_e, t_e, R_g, t_g


def _points(pts: ArrayLike, name: str) -> np.ndarray:
    x = np.asarray(pts, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
        raise ValueError(f"{name}: pts must be (P > 0, 3) object-frame points in metres, got {x.shape}")
    return x


def _rotation(R: ArrayLike, name: str) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be (3, 3), got {R.shape}")
    return R


def _translation(t: ArrayLike, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers (metres), got {np.shape(t)}")
    return t


def _intrinsics(K: ArrayLike, name: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{name}: K must be (3, 3), got {K.shape}")
    return K


def _project(K: np.ndarray, pts_cam: np.ndarray, name: str) -> np.ndarray:
    """:func:`geometry.camera.project`, refused for points behind the camera (MSPD has no meaning there)."""
    if np.any(pts_cam[..., 2] <= 0):
        raise ValueError(f"{name}: model points behind the camera (z <= 0); projection distances are undefined")
    return project(K, pts_cam)


def _symmetric_points(x: np.ndarray, S: np.ndarray, n_poses: int) -> Iterator[np.ndarray]:
    """The model points under the symmetries, (c, P, 3) blocks sized so that one (n_poses, c, P, 3)
    intermediate stays near _CHUNK_FLOATS."""
    step = max(1, _CHUNK_FLOATS // max(1, n_poses * x.size))
    for s in range(0, len(S), step):
        block = S[s:s + step]
        yield x @ np.swapaxes(block[:, :3, :3], -1, -2) + block[:, None, :3, 3]
