"""``OUT/report.md`` of the BOP recipe (:mod:`pipelines.recipes.bop`): objects, data, time per stage, training,
learning curves, the metrics on the real test split and overlays, from the stages' recorded outputs."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from dataset.io import atomic_path
from pipelines.recipes.stages import StageTime

METRICS = (("AR", "AR", 100), ("AR_VSD", "AR VSD", 100), ("AR_MSSD", "AR MSSD", 100), ("AR_MSPD", "AR MSPD", 100),
           ("ADD-S_AUC", "ADD-S AUC", 100), ("ADD-S_0.1d", "ADD-S < 0.1d", 100), ("ADD_0.1d", "ADD < 0.1d", 100),
           ("rot_err_deg_median", "rot err med (deg)", 1), ("trans_err_mm_median", "trans err med (mm)", 1))
"""metrics.json key, column title, scale (100: shown as %)."""


def write_report(out: Path, bop: Path, settings: dict[str, Any], done: dict[str, Any],
                 times: dict[str, StageTime]) -> Path:
    """Write ``out/report.md`` (and ``out/learning_curves.png``); returns the report's path."""
    lines = ["# BOP recipe report", "",
             f"`{bop}` -> `{out}`, written {time.strftime('%Y-%m-%d %H:%M')}.", ""]
    lines += _objects(done["targets"])
    lines += _data(done)
    lines += _times(times)
    lines += _training(out, done)
    lines += _evaluation(out, done.get("evaluate"))
    lines += ["", "## Settings", "", "```json", json.dumps(settings, indent=1, default=str), "```"]
    path = out / "report.md"
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path


def _objects(targets: dict[str, Any]) -> list[str]:
    lines = ["## Objects", "", "| obj_id | category | diameter (mm) | symmetries |", "| --- | --- | --- | --- |"]
    for obj_id, o in sorted(targets["objects"].items(), key=lambda kv: int(kv[0])):
        sym = ", ".join(f"{n} {k.split('_')[1]}" for k, n in sorted(o["symmetries"].items()) if n) or "none"
        lines.append(f"| {obj_id} | {o['category']} | {1000 * o['diameter_m']:.1f} | {sym} |")
    return lines


def _data(done: dict[str, Any]) -> list[str]:
    lines = ["", "## Data", ""]
    for name, what in (("generate", "training data"), ("val", "validation data (targets alone labelled)")):
        c = done[name]["counts"]
        lines.append(f"- {what}: {c.get('scenes')} scenes, {c.get('images')} images, {c.get('obj_ids_used')} obj_ids "
                     f"labelled: `{done[name]['dataset']}`")
    lines.append(f"- distractors: {done['distractors']['assets']} assets of `{done['distractors']['library']}`")
    return lines


def _times(times: dict[str, StageTime]) -> list[str]:
    lines = ["", "## Time per stage", "", "| stage | seconds | this run |", "| --- | --- | --- |"]
    for name, t in times.items():
        lines.append(f"| {name} | {t.seconds:.0f} | {'reused' if t.reused else 'ran'} |")
    lines.append(f"| total | {sum(t.seconds for t in times.values()):.0f} | |")
    return lines


def _training(out: Path, done: dict[str, Any]) -> list[str]:
    from training.curves import plot_learning_curve
    from training.validate import summary_lines

    lines = ["", "## Training (model=small, configs/train.yaml's recipe)", ""]
    for stage in ("refine", "rank"):
        t = done[stage]
        rate = f"{t['samples_per_s']:.1f} samples/s" if t.get("samples_per_s") else "no logged step"
        budget = "stopped by its time budget" if t["timed_out"] else "ran its steps"
        lines.append(f"- {stage}: steps {t['start_step']} -> {t['step']} of {t['max_steps']} ({budget}), {rate} on "
                     f"{t['device']}, loss {_num(t['loss_first'])} -> {_num(t['loss_last'])}")
        lines += [f"  - {line.strip()}" for line in summary_lines(t.get("val") or {})]
    metrics = [Path(done[s]["metrics"]) for s in ("refine", "rank")]
    if all(p.is_file() for p in metrics):
        plot_learning_curve(metrics, out / "learning_curves.png", titles=["refiner", "ranker"])
        lines += ["", "![learning curves](learning_curves.png)"]
    return lines


def _evaluation(out: Path, ev: dict[str, Any] | None) -> list[str]:
    if ev is None:
        return ["", "## Evaluation", "", "The dataset has no test split: nothing evaluated."]
    s = ev["settings"]
    m = ev["metrics"]
    lines = ["", "## Evaluation on the real test split", "",
             f"{ev['n_targets']} targets ({ev['n_estimated']} estimated), {s['n_views']} views x {s['n_inplane']} "
             f"in-plane hypotheses x {s['iterations']} refinement iterations on {s['device']}, "
             f"{_num(ev['time_per_target_s'])} s per target; BOP results: `{ev['csv']}`.", "",
             "| " + " | ".join(title for _, title, _ in METRICS) + " |", "|" + " --- |" * len(METRICS),
             "| " + " | ".join(_num(m.get(k), scale) for k, _, scale in METRICS) + " |", ""]
    per_object = Path(ev["folder"]) / "per_object.md"
    if per_object.is_file():
        lines += ["Per object (%):", "", per_object.read_text().strip(), ""]
    overlays = sorted((Path(ev["folder"]) / "overlays").glob("*.png"))[:4]
    if overlays:
        lines += ["Overlays (ground truth green, estimate magenta):", ""]
        lines += [f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in overlays]
    return lines


def _num(x: Any, scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{float(x) * scale:.4g}" if scale == 1.0 else f"{float(x) * scale:.1f}"
