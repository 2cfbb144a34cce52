"""The learning benchmark's report (``pipelines/learning_benchmark.py``, and the demo's): what was trained on what,
the held-out refinement and ranking tables read from the runs' last validation rows, registration metrics, the
learning curves, the time of every stage, and a plain reading of the numbers."""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

from dataset.host import usable_cores
from dataset.layout import DatasetLayout

REGISTRATION = [("ADD-S_AUC", "ADD-S AUC %", 100), ("ADD-S_0.1d", "ADD-S < 0.1d %", 100), ("AR", "BOP AR %", 100),
                ("rot_err_deg_median", "rot. err. median (deg)", 1), ("trans_err_mm_median", "trans. err. median (mm)", 1)]


def run_rows(run: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``metrics.jsonl`` (none when it has no such file)."""
    path = run / "metrics.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.is_file() else []


def last_val(run: Path) -> dict[str, Any]:
    """The last validation row of a run's ``metrics.jsonl`` (empty when there is none)."""
    val = [r for r in run_rows(run) if r.get("split") == "val"]
    return val[-1] if val else {}


def _pct(before: float, after: float) -> str:
    return f"{after:.2f} ({100 * (after - before) / before:+.0f} %)" if before else f"{after:.2f}"


def refinement_table(val: dict[str, Any]) -> list[str]:
    """Median rotation (deg) and translation (mm) errors before and after 1 and 3 iterations, all objects and
    those without symmetries, and ADD-S < 0.1 d."""
    if "refiner_rot_deg_median@0" not in val:
        return ["no refiner validation row"]
    lines = ["| objects | examples | rot. before | after 1 | after 3 | trans. before (mm) | after 1 | after 3 |",
             "|---|---|---|---|---|---|---|---|"]
    for label, suffix, count in (("all", "", "refiner_count"), ("without symmetries", "_asym", "refiner_count_asym")):
        rot = [val.get(f"refiner_rot_deg_median{suffix}@{i}") for i in (0, 1, 3)]
        trans = [val.get(f"refiner_trans_mm_median{suffix}@{i}") for i in (0, 1, 3)]
        if None in rot + trans:
            continue
        lines.append(f"| {label} | {int(val.get(count, 0))} | {rot[0]:.2f} | {_pct(rot[0], rot[1])} | "
                     f"{_pct(rot[0], rot[2])} | {trans[0]:.1f} | {_pct(trans[0], trans[1])} | "
                     f"{_pct(trans[0], trans[2])} |")
    lines.append("")
    lines.append(f"ADD-S < 0.1 d: {100 * val.get('refiner_adds01d@0', float('nan')):.0f} % before, "
                 f"{100 * val.get('refiner_adds01d@3', float('nan')):.0f} % after 3 iterations "
                 f"(step {val.get('step')}).")
    return lines


def ranker_lines(val: dict[str, Any]) -> list[str]:
    if "ranker_top1" not in val:
        return ["no ranker validation row"]
    top1, chance = val["ranker_top1"], val["ranker_chance"]
    return [f"top-1 {100 * top1:.1f} % against chance {100 * chance:.1f} % ({top1 / chance:.1f}x) over "
            f"{int(val.get('ranker_count', 0))} held-out objects, step {val.get('step')}; rotation error of its pick "
            f"{val['ranker_picked_rot_deg']:.1f} deg against {val['ranker_mean_rot_deg']:.1f} deg for the mean "
            f"hypothesis and {val['ranker_best_rot_deg']:.1f} deg for the best; Spearman {val['ranker_spearman']:.2f}."]


CURVE_TITLES = {"refine": "refiner", "polish": "refiner polish", "rank": "ranker"}


def _loop_seconds(run: Path) -> str:
    """The training-loop seconds (validations included) of a run folder's last metrics row; "-" without one."""
    times = [r["time"] for r in run_rows(run) if "time" in r]
    return f"{times[-1]:.0f}" if times else "-"


LEARNED_FRACTION = 0.1
"""A median error lowered by at least this share counts as learned in the report's plain reading."""


def plain_reading(refine: dict[str, Any], rank: dict[str, Any]) -> list[str]:
    """One sentence per quantity, from the last validation rows: did the refiner learn rotation and translation on
    the held-out objects (median after 3 iterations against before), and how the ranker compares with chance."""
    out = []
    for what, key, unit in (("rotation", "refiner_rot_deg_median", "deg"), ("translation", "refiner_trans_mm_median",
                                                                            "mm")):
        before, after = refine.get(f"{key}@0"), refine.get(f"{key}@3")
        if before is None or after is None or not before:
            continue
        change = (before - after) / before
        if change >= LEARNED_FRACTION:
            verdict = "learned"
        elif change >= 0:
            verdict = f"not learned at this budget (lowered by less than {100 * LEARNED_FRACTION:.0f} %)"
        else:
            verdict = "not learned: higher than before refinement"
        out.append(f"- {what.capitalize()}: {before:.2f} -> {after:.2f} {unit} after 3 iterations "
                   f"({100 * (after - before) / before:+.0f} %): {verdict}.")
    if "ranker_top1" in rank and rank.get("ranker_chance"):
        ratio = rank["ranker_top1"] / rank["ranker_chance"]
        out.append(f"- Ranker: picks the best of its K hypotheses {ratio:.1f}x as often as chance "
                   f"({'it ranks' if ratio >= 1.5 else 'barely better than chance'}).")
    return out


def registration_table(results: dict[str, dict]) -> list[str]:
    lines = ["| networks | targets | " + " | ".join(h for _, h, _ in REGISTRATION) + " |",
             "|---" * (len(REGISTRATION) + 2) + "|"]
    for name, r in results.items():
        m = r.get("metrics", {})
        cells = ["-" if m.get(k) is None else f"{s * m[k]:.1f}" for k, _, s in REGISTRATION]
        lines.append(f"| {name} | {r.get('n_targets', '-')} | " + " | ".join(cells) + " |")
    return lines


def write_report(out: Path, train: Path, heldout: Path, results: dict[str, dict], timings: dict[str, float],
                 runs: Path | None = None, title: str = "Learning benchmark", refiner: str | None = None) -> Path:
    """``out/report.md`` and ``out/learning_curves.png``; returns the report's path. ``refiner``: the stage whose
    refiner was exported (``refine`` or ``polish``; None: ``polish`` when its run is there)."""
    from training.curves import plot_learning_curve

    runs = runs or out / "runs"
    refiner = refiner or ("polish" if (runs / "polish" / "metrics.jsonl").is_file() else "refine")
    stages = [s for s in ("refine", "polish", "rank") if (runs / s / "metrics.jsonl").is_file()
              and (s != "polish" or refiner == "polish")]  # a polish run left from another command is not this one
    refine, rank = last_val(runs / refiner), last_val(runs / "rank")
    counts = {name: json.loads(DatasetLayout(d).manifest.read_text())["counts"] for name, d in
              (("train", train), ("held-out", heldout))}
    curves = plot_learning_curve([runs / s / "metrics.jsonl" for s in stages], out / "learning_curves.png",
                                 [CURVE_TITLES[s] for s in stages])
    lines = [f"# {title}", "",
             f"{time.strftime('%Y-%m-%d')}, {platform.node()} ({platform.machine()}, {usable_cores()} CPUs).", "",
             "## Data", ""]
    lines += [f"- {name}: {c.get('scenes')} scenes, {c.get('images')} views (`{d}`)"
              for (name, c), d in zip(counts.items(), (train, heldout))]
    lines += ["", "Held-out = objects never trained on, rendered in another domain (LM-O's camera, 0.7-1.3 m, other "
              "lights, sensor depth, no texture variants; docs/learning_result.md).", "",
              "## Refinement of the paper's perturbations on held-out objects (median errors)", ""]
    lines += [f"The exported refiner: the {refiner} stage's (`{runs / refiner}`).", ""] + refinement_table(refine)
    lines += ["", "## Ranker on held-out objects", ""] + ranker_lines(rank)
    lines += ["", "## Registration on held-out targets (hypotheses, refinement, ranking)", ""]
    lines += registration_table(results)
    lines += ["", "## What the numbers mean", ""] + plain_reading(refine, rank) + ["",
              "A refiner that learned rotation lowers the rotation column, not only the translation one; the "
              "untrained row of the registration table is what the pipeline gives without learning, and 'no "
              "refinement' what the ranker alone picks from the grid of hypotheses. Chance for the ranker is one "
              "in K.", "",
              f"Learning curves: `{curves.name}`; runs: `{runs}`.", "",
              "| stage | seconds (this command) | training loop, as the run recorded it |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:.0f} | {_loop_seconds(runs / k)} |" for k, v in timings.items()]
    lines += ["", "A stage reused from an earlier command takes about no time here; its run folder keeps the time of "
              "its training loop, validations included (since its last start or resume)."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
