"""BOP ``models/``: ``models_info.json``, object sizes and symmetries (the PLY meshes: :mod:`dataset.ply`).

In memory everything is metres; the mm conversion of models lives in the dataset layer only: :mod:`dataset.ply`
reads and writes the meshes, :func:`model_info` reads a ``models_info.json`` entry as metres
(:class:`ModelInfo`), :func:`models_info_entry` writes one in mm.

One diameter (:func:`mesh_diameter`, the largest vertex distance) serves the asset normalizer's unit
diameter, ``models_info.json`` and :class:`dataset.mesh.MeshModel`; one function expands symmetries into
rotations (:func:`symmetry_rotations`, one density parameter ``continuous_steps``) for training and the
estimator, on top of :func:`geometry.metrics.symmetry_transforms` (BOP's expansion, in metres:
:func:`model_symmetry_transforms` reads an entry's millimetres for the evaluation's metrics). Each use samples a
continuous symmetry at its own named density: :data:`TARGET_SYMMETRY_STEPS`, :data:`HYPOTHESIS_SYMMETRY_STEPS`,
:data:`CLUSTER_SYMMETRY_STEPS` (BOP's metrics: ``geometry.metrics.BOP_MAX_SYM_DISC_STEP``, 315 angles).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from dataset.io import read_json, write_json
from dataset.layout import MODELS_INFO, model_file_name
from geometry.errors import DataError
from geometry.metrics import BOP_MAX_SYM_DISC_STEP, symmetry_transforms

__all__ = ["BOP_INFO_KEYS", "CLUSTER_SYMMETRY_STEPS", "HYPOTHESIS_SYMMETRY_STEPS", "MODELS_INFO", "ModelInfo",
           "TARGET_SYMMETRY_STEPS", "mesh_diameter", "model_file_name", "model_info", "model_symmetry_transforms",
           "models_info_entry", "read_model_infos", "read_models_info", "scale_symmetries", "symmetry_rotations",
           "write_models_info"]

BOP_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z",
                 "symmetries_continuous", "symmetries_discrete")


# ---------------------------------------------------------------- models_info

def mesh_diameter(vertices: np.ndarray, block: int = 2048) -> float:
    """Largest distance between two vertices (same units as ``vertices``), searched over convex hull vertices."""
    v = np.unique(np.asarray(vertices, dtype=np.float64), axis=0)
    if len(v) < 2:
        return 0.0
    if len(v) > 4:
        try:
            v = v[ConvexHull(v).vertices]
        except QhullError:  # flat or degenerate: joggle so qhull accepts it; the indices stay exact points
            v = v[ConvexHull(v, qhull_options="QJ").vertices]
    best = 0.0
    for s in range(0, len(v), block):  # blocked so a large hull never needs an (h, h) matrix
        d = np.linalg.norm(v[s:s + block, None, :] - v[None, :, :], axis=-1)
        best = max(best, float(d.max()))
    return best


def models_info_entry(vertices_m: np.ndarray, symmetries: Mapping[str, Any] | None = None,
                      extras: Mapping[str, Any] | None = None) -> dict:
    """A BOP ``models_info.json`` entry in mm for a model with vertices (V, 3) in metres.

    ``symmetries`` in the BOP convention, object frame of these vertices, metres:
    ``{"symmetries_continuous": [{"axis": [3], "offset": [3] m}], "symmetries_discrete": [16 floats or (4, 4)]}``
    (either key optional); the output keeps a key only when it has entries, as BOP does, with offsets and
    translations in mm. ``extras`` (asset key, category, variant, source, ...) are merged in and may not
    reuse a BOP key.
    """
    v = np.asarray(vertices_m, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices_m must be (V, 3) with V > 0, got {v.shape}")
    mm = v * 1000.0
    lo, hi = mm.min(axis=0), mm.max(axis=0)
    entry: dict[str, Any] = {"diameter": mesh_diameter(mm)}
    for i, axis in enumerate("xyz"):
        entry[f"min_{axis}"] = float(lo[i])
    for i, axis in enumerate("xyz"):
        entry[f"size_{axis}"] = float(hi[i] - lo[i])
    entry.update(_symmetries_mm(symmetries or {}))
    for key, value in (extras or {}).items():
        if key in BOP_INFO_KEYS:
            raise ValueError(f"models_info extras may not set the BOP key {key!r}")
        entry[key] = _plain(value)
    return entry


def _symmetries_mm(sym: Mapping[str, Any]) -> dict:
    unknown = set(sym) - {"symmetries_continuous", "symmetries_discrete"}
    if unknown:
        raise ValueError(f"symmetries has unknown keys {sorted(unknown)}; expected symmetries_continuous/_discrete")
    out: dict[str, Any] = {}
    cont = []
    for i, s in enumerate(sym.get("symmetries_continuous") or []):
        if "axis" not in s:
            raise ValueError(f"symmetries_continuous[{i}] lacks field 'axis'")
        axis = np.asarray(s["axis"], dtype=np.float64)
        offset = np.asarray(s.get("offset", [0.0, 0.0, 0.0]), dtype=np.float64)
        if axis.shape != (3,) or offset.shape != (3,) or np.linalg.norm(axis) == 0:
            raise ValueError(f"symmetries_continuous[{i}]: axis must be a non-zero 3-vector and offset a 3-vector")
        cont.append({"axis": axis.tolist(), "offset": (offset * 1000.0).tolist()})
    disc = []
    for i, s in enumerate(sym.get("symmetries_discrete") or []):
        T = np.asarray(s, dtype=np.float64).reshape(-1)
        if T.shape != (16,):
            raise ValueError(f"symmetries_discrete[{i}] must be 16 floats (row-major 4x4), got {T.size}")
        T = T.reshape(4, 4)
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError(f"symmetries_discrete[{i}] is not a rigid transform (orthonormal R, last row 0 0 0 1)")
        T = T.copy()
        T[:3, 3] *= 1000.0
        disc.append(T.reshape(-1).tolist())
    if cont:
        out["symmetries_continuous"] = cont
    if disc:
        out["symmetries_discrete"] = disc
    return out


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy arrays and scalars to lists and Python numbers, recursively."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def write_models_info(models_dir: str | os.PathLike, entries: Mapping[int, dict]) -> Path:
    """Write ``models_dir/models_info.json`` atomically, keys as strings of the obj ids in ascending order."""
    path = Path(models_dir) / MODELS_INFO
    write_json(path, {str(int(k)): _plain(entries[k]) for k in sorted(entries, key=int)})
    return path


def read_models_info(models_dir: str | os.PathLike) -> dict[int, dict]:
    """``models_info.json`` keyed by int obj id."""
    data = read_json(Path(models_dir) / MODELS_INFO, "models_info.json")
    return {int(k): v for k, v in data.items()}


def model_info(entry: Mapping[str, Any]) -> "ModelInfo":
    """A ``models_info.json`` entry (mm) as :class:`ModelInfo` (metres)."""
    try:
        lo = np.array([entry[f"min_{a}"] for a in "xyz"], dtype=np.float64) / 1000.0
        size = np.array([entry[f"size_{a}"] for a in "xyz"], dtype=np.float64) / 1000.0
        diameter = float(entry["diameter"]) / 1000.0
    except KeyError as exc:
        raise DataError(f"models_info entry lacks field {exc.args[0]!r} (has {sorted(entry)})") from None
    return ModelInfo(diameter=diameter, box_min=lo, box_size=size, entry=dict(entry))


@dataclass(frozen=True, eq=False)
class ModelInfo:
    """One ``models_info.json`` entry in metres.

    Attributes:
        diameter: largest vertex distance, metres (``radius`` = half of it: the unit of normalized xyz maps
            and of the refiner's ``dt``).
        box_min, box_size: (3,) the axis-aligned bounding box in the object frame, metres.
        entry: the entry as stored (BOP, mm), with our extras (asset key, category, ...).
    """

    diameter: float
    box_min: np.ndarray
    box_size: np.ndarray
    entry: dict

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    def box_corners(self) -> np.ndarray:
        """(8, 3) corners of the box in metres, object frame; bit k of the index = max on axis k."""
        bits = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64)
        return self.box_min + bits * self.box_size



def read_model_infos(models_dir: str | os.PathLike) -> dict[int, ModelInfo]:
    """``models_info.json`` of ``models_dir`` read as metres, keyed by int obj id."""
    return {obj_id: model_info(e) for obj_id, e in read_models_info(models_dir).items()}


# ---------------------------------------------------------------- symmetries

# How densely each use samples a continuous symmetry: ``continuous_steps`` angles, 360 / steps degrees apart.
TARGET_SYMMETRY_STEPS = 360
"""Training's symmetry-aware refiner targets and validation's rotation errors (``training.stages.Symmetries``):
every degree, so the symmetric equivalent chosen as a target is within half a degree of the closest one."""
HYPOTHESIS_SYMMETRY_STEPS = 72
"""Training's rotation errors of the hypotheses it draws around each ground truth (``training.data.meshes``):
every 5 degrees, fine enough for the ranker's 10-degree positive threshold."""
CLUSTER_SYMMETRY_STEPS = 36
"""The estimator's removal of symmetric duplicates from its rotation grid (``inference.inputs.check_symmetries``):
every 10 degrees, finer than its 15-degree cluster radius."""


def symmetry_rotations(entry: Mapping[str, Any], continuous_steps: int) -> np.ndarray:
    """Object-frame symmetry rotations (S, 3, 3) of a BOP ``models_info.json`` entry, the identity first.

    ``symmetries_discrete`` give their rotation parts; a continuous symmetry is sampled at ``continuous_steps``
    angles ``360 k / continuous_steps`` degrees (k = 0 .. continuous_steps - 1), and every product with the
    discrete ones is included. Only rotations (offsets of an axis move points, not orientations). An entry
    without symmetries gives the identity alone, (1, 3, 3). The expansion is BOP's
    (:func:`geometry.metrics.symmetry_transforms`), with its step set so that it draws exactly
    ``continuous_steps`` angles.
    """
    n = int(continuous_steps)
    if n < 1 or n != continuous_steps:
        raise ValueError(f"continuous_steps must be an integer >= 1, got {continuous_steps!r}")
    # ceil(pi / step) angles: a step of pi / (n - 0.5) gives n exactly, where pi / n may round up to n + 1
    return symmetry_transforms(_symmetries_m(entry), max_sym_disc_step=np.pi / (n - 0.5))[:, :3, :3]


def model_symmetry_transforms(entry: Mapping[str, Any], max_sym_disc_step: float = BOP_MAX_SYM_DISC_STEP) -> np.ndarray:
    """BOP's symmetry transforms (S, 4, 4), metres, of a ``models_info.json`` entry (mm): its symmetries read as
    metres and expanded by :func:`geometry.metrics.symmetry_transforms` (the identity first). As in BOP's
    toolkit, an entry with continuous symmetries must carry its positive ``diameter``."""
    if entry.get("symmetries_continuous") and not ("diameter" in entry and float(entry["diameter"]) > 0):
        raise ValueError("models_info entry with symmetries_continuous needs a positive 'diameter' (mm)")
    return symmetry_transforms(_symmetries_m(entry), max_sym_disc_step)


def _symmetries_m(entry: Mapping[str, Any]) -> dict[str, list]:
    """The symmetries of a ``models_info.json`` entry with their translations and offsets in metres (the values
    are checked by :func:`geometry.metrics.symmetry_transforms`; a malformed one is passed on as it is)."""
    disc = []
    for flat in entry.get("symmetries_discrete") or []:
        T = np.asarray(flat, dtype=np.float64).reshape(-1)
        if T.size == 16:
            T = T.reshape(4, 4).copy()
            T[:3, 3] /= 1000.0  # mm -> m
        disc.append(T)
    cont = []
    for sym in entry.get("symmetries_continuous") or []:
        sym = dict(sym)
        if "offset" in sym:
            sym["offset"] = np.asarray(sym["offset"], dtype=np.float64) / 1000.0
        cont.append(sym)
    return {"symmetries_discrete": disc, "symmetries_continuous": cont}


def scale_symmetries(sym: Mapping[str, Any], scale: float, shift: np.ndarray) -> dict:
    """BOP symmetries (metres, object frame) expressed after ``x -> (x + shift) * scale`` (a normalization of
    the mesh, or the scaling of a unit-diameter asset to an object's size)."""
    out: dict[str, list] = {"symmetries_continuous": [], "symmetries_discrete": []}
    for s in sym.get("symmetries_continuous", []):
        offset = (np.asarray(s.get("offset", [0, 0, 0]), float) + shift) * scale
        out["symmetries_continuous"].append({"axis": [float(a) for a in s["axis"]], "offset": offset.tolist()})
    for flat in sym.get("symmetries_discrete", []):
        T = np.asarray(flat, float).reshape(4, 4)
        # conjugate by the similarity S: x' = scale*(x+shift); S T S^-1 keeps R and maps t accordingly
        R, t = T[:3, :3], T[:3, 3]
        t_new = scale * (t + shift - R @ shift)
        T2 = np.eye(4)
        T2[:3, :3], T2[:3, 3] = R, t_new
        out["symmetries_discrete"].append(T2.reshape(-1).tolist())
    return out
