"""BOP results and detections files: the challenge's results CSV (write and read) and default detections.

Results CSV (the BOP challenge format, one row per estimate)::

    scene_id,im_id,obj_id,score,R,t,time
    1,3,5,0.87,r11 r12 r13 r21 r22 r23 r31 r32 r33,t1 t2 t3,0.92

``R`` row-major (9 numbers), ``t`` in millimetres, ``time`` the seconds spent on the whole image
(the same for every estimate of an image, as BOP asks; -1 when unknown). In memory: ``T_cam_obj`` (4, 4)
in metres (the conversion is :func:`dataset.bop.m_to_mm` / :func:`dataset.bop.pose_from_mm`).

Detections file: BOP's default-detections JSON, a list of
``{"scene_id", "image_id", "category_id" (= obj_id), "score", "bbox": [x, y, w, h], "segmentation"?}``;
a segmentation in uncompressed COCO RLE (``counts`` a list) is decoded here, a compressed one
(``counts`` a string) needs ``pycocotools`` and falls back to the box without it.
"""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dataset.bop import DatasetError, m_to_mm, pose_from_mm

__all__ = ["CSV_HEADER", "box_iou", "decode_rle", "detection_to_mask_or_box", "read_bop_csv", "read_detections",
           "write_bop_csv"]

CSV_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


# ----------------------------------------------------------------------------- results CSV


def write_bop_csv(path: str | os.PathLike, rows: Iterable[dict[str, Any]]) -> Path:
    """Write estimates ``{scene_id, im_id, obj_id, score, T_cam_obj (4, 4) m, time}`` as a BOP results CSV."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for r in rows:
            T = np.asarray(r["T_cam_obj"], dtype=np.float64)
            w.writerow([int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]), f"{float(r['score']):.6g}",
                        " ".join(f"{x:.8f}" for x in T[:3, :3].reshape(-1)),
                        " ".join(f"{x:.4f}" for x in m_to_mm(T[:3, 3])), f"{float(r.get('time', -1.0)):.4f}"])
    return path


def read_bop_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Rows of a BOP results CSV: ``{scene_id, im_id, obj_id, score, T_cam_obj (4, 4) metres, time}``."""
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != CSV_HEADER:
            raise DatasetError(f"{path}: header must be {','.join(CSV_HEADER)}, got {reader.fieldnames}")
        out = []
        for n, r in enumerate(reader, start=2):
            R = np.array(r["R"].split(), dtype=np.float64)
            t = np.array(r["t"].split(), dtype=np.float64)
            if R.shape != (9,) or t.shape != (3,):
                raise DatasetError(f"{path} line {n}: R needs 9 numbers and t 3, got {R.size} and {t.size}")
            T = pose_from_mm(R, t)
            out.append({"scene_id": int(r["scene_id"]), "im_id": int(r["im_id"]), "obj_id": int(r["obj_id"]),
                        "score": float(r["score"]), "T_cam_obj": T, "time": float(r["time"])})
    return out


# ------------------------------------------------------------------------------- detections


def read_detections(path: str | os.PathLike) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """BOP default detections grouped by ``(scene_id, im_id)``: ``[{obj_id, score, bbox [x, y, w, h], segmentation?}]``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read detections JSON ({exc})") from exc
    if not isinstance(data, list):
        raise DatasetError(f"{path}: detections must be a JSON list of {{scene_id, image_id, category_id, bbox, ...}}")
    out: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for i, d in enumerate(data):
        try:
            key = (int(d["scene_id"]), int(d.get("image_id", d.get("im_id"))))
            det = {"obj_id": int(d.get("category_id", d.get("obj_id"))), "score": float(d.get("score", 1.0)),
                   "bbox": [float(x) for x in d["bbox"]], "segmentation": d.get("segmentation")}
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: detection {i} lacks scene_id / image_id / category_id / bbox ({exc})") from exc
        out.setdefault(key, []).append(det)
    return out


def detection_to_mask_or_box(det: dict[str, Any], shape: tuple[int, int]) -> Any:
    """A detection's mask (H, W) bool when its segmentation can be decoded, else its box ``[x, y, w, h]``."""
    seg = det.get("segmentation")
    if isinstance(seg, dict) and "counts" in seg:
        mask = decode_rle(seg)
        if mask is not None and mask.shape == tuple(shape) and mask.any():
            return mask
    return det["bbox"]


def decode_rle(rle: dict[str, Any]) -> np.ndarray | None:
    """(H, W) bool from COCO RLE (column-major runs, starting with background); None if undecodable here."""
    h, w = (int(x) for x in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, list):
        flat = np.zeros(h * w, dtype=bool)
        pos, val = 0, False
        for c in counts:
            flat[pos:pos + int(c)] = val
            pos, val = pos + int(c), not val
        return flat.reshape(w, h).T
    try:
        from pycocotools import mask as mask_utils
    except ImportError:
        return None
    rle = {"size": [h, w], "counts": counts.encode() if isinstance(counts, str) else counts}
    return mask_utils.decode(rle).astype(bool)


def box_iou(a: Any, b: Any) -> float:
    """IoU of two ``[x, y, w, h]`` boxes."""
    ax0, ay0, aw, ah = (float(x) for x in a)
    bx0, by0, bw, bh = (float(x) for x in b)
    iw = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    ih = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0
