"""What an evaluation writes: the BOP results CSV, ``metrics.json``, ``errors.csv``, ``per_object.csv`` and
``.md``, and the overlays (their schemas: :mod:`inference.evaluate`)."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from PIL import Image

from dataset.io import write_json
from dataset.reader import BopDataset
from dataset.results import write_bop_csv
from inference.estimator import PoseEstimator
from dataset.mesh import MeshModel
from inference.overlay import ESTIMATE_COLOR, GT_COLOR, draw_contours
from inference.scoring import summarise

METHOD = "fpsynth"
"""Method name in the results file name (BOP: ``{method}_{dataset}-{split}.csv``)."""


def write_report(out: Path, ds: BopDataset, mode: str, result: dict[str, Any],
                 settings: dict[str, Any]) -> dict[str, Any]:
    """Write the outputs of a finished run into ``out``; returns ``metrics.json``'s dict.

    ``result``: the run's ``records`` (error records) and ``rows`` (BOP CSV rows), which are written out and
    removed, and what else ``metrics.json`` holds after ``per_object`` (failures, timings, per-frame numbers).
    """
    records, rows = result.pop("records"), result.pop("rows")
    csv_path = write_bop_csv(out / f"{METHOD}_{ds.name}.csv", rows)
    per_object = {str(o): summarise([r for r in records if r["obj_id"] == o])
                  for o in sorted({r["obj_id"] for r in records})}
    summary = {"mode": mode, "dataset": ds.name, "n_targets": len(records),
               "n_estimated": sum(math.isfinite(r["add"]) for r in records), "metrics": summarise(records),
               "per_object": per_object, **result, "csv": csv_path.name, "settings": settings,
               "gt_rotations_projected": ds.projected_rotations}
    write_json(out / "metrics.json", _finite(summary))
    _write_errors(out / "errors.csv", records)
    _write_per_object(out, per_object)
    return summary


def write_overlay(out: Path, sid: int, im: int, img: dict[str, Any],
                  items: Sequence[tuple[MeshModel, np.ndarray, np.ndarray | None]], est: PoseEstimator) -> None:
    """Write ``overlays/{sid}_{im}.png``: GT contours (green) and estimates (magenta) of ``(model, T_gt, T_est)``."""
    h, w = img["depth"].shape
    masks, colors = [], []
    for model, T_gt, T_est in items:
        key = est.renderer.add(model)
        poses = [T_gt] + ([T_est] if T_est is not None else [])
        rendered = est.renderer.render_full([key] * len(poses), np.stack(poses), img["K"], w, h, ("mask",))["mask"]
        masks.append(rendered[0])
        colors.append(GT_COLOR)
        if T_est is not None:
            masks.append(rendered[1])
            colors.append(ESTIMATE_COLOR)
    (out / "overlays").mkdir(exist_ok=True)
    Image.fromarray(draw_contours(img["rgb"], masks, colors)).save(out / "overlays" / f"{sid:06d}_{im:06d}.png")


def _write_errors(path: Path, records: Sequence[dict[str, Any]]) -> None:
    keys = ["scene_id", "im_id", "obj_id", "inst", "score", "add", "adds", "rot_deg", "trans_m", "mssd", "mspd",
            "vsd_mean", "diameter"]
    extra = [k for k in ("lost", "registrations") if records and k in records[0]]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys + extra)
        for r in records:
            w.writerow([r["scene_id"], r["im_id"], r["obj_id"], r["inst"], _num(r["score"]), _num(r["add"]),
                        _num(r["adds"]), _num(r["rot_deg"]), _num(r["trans_m"]), _num(r["mssd"]), _num(r["mspd"]),
                        _num(float(np.mean(r["vsd"]))), _num(r["diameter"])] + [r[k] for k in extra])


def _write_per_object(out: Path, per_object: dict[str, dict[str, float]]) -> None:
    cols = [("ADD-S_AUC", "ADD-S AUC %", 100), ("ADD_AUC", "ADD AUC %", 100), ("ADD-S_0.1d", "ADD-S-0.1d %", 100),
            ("ADD_0.1d", "ADD-0.1d %", 100), ("AR", "AR %", 100), ("rot_err_deg_median", "rot err med (deg)", 1),
            ("trans_err_mm_median", "trans err med (mm)", 1)]
    with open(out / "per_object.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["obj_id", "n"] + [c[0] for c in cols])
        for oid, m in per_object.items():
            w.writerow([oid, m["n"]] + [_num(m[c[0]]) for c in cols])
    lines = ["| obj_id | n | " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for oid, m in per_object.items():
        lines.append(f"| {oid} | {m['n']} | " + " | ".join(f"{m[c[0]] * c[2]:.1f}" for c in cols) + " |")
    (out / "per_object.md").write_text("\n".join(lines) + "\n")


def _num(x: Any) -> str:
    if x is None:
        return ""
    x = float(x)
    return "inf" if math.isinf(x) else ("nan" if math.isnan(x) else f"{x:.6g}")


def _finite(x: Any) -> Any:
    """JSON-safe copy: inf and NaN become None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
