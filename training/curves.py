"""Learning curves from a run's ``metrics.jsonl`` (or ``metrics.csv``), without TensorBoard
(the command line: ``pipelines/plot_curves.py``).

One column per metrics file (e.g. the refine and the rank stage): the training loss per logged step
(light) with an exponential moving average (dark) on top, and below it the validation metrics of
that run (refiner rotation / translation error before and after refinement, ranker top-1 against
chance) when there are any.
"""
from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dataset.figures import pyplot, save_figure


def read_metrics(path: str | Path) -> list[dict]:
    """Rows ``{"step", "split", name: value, ...}`` of a ``metrics.jsonl`` or long-form ``metrics.csv``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"metrics file not found: {path}")
    if path.suffix == ".csv":
        rows: dict[tuple[int, str], dict] = {}
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                key = (int(r["step"]), r["split"])
                rows.setdefault(key, {"step": key[0], "split": key[1]})[r["name"]] = float(r["value"])
        return list(rows.values())
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def ema(values: Sequence[float], alpha: float | None = None) -> np.ndarray:
    """Bias-corrected exponential moving average (as Adam's moments: no pull towards the first value).

    ``alpha`` is the weight of each new value; None: ``5 / len(values)`` clipped to [0.02, 0.3], so a
    short curve is not dominated by its first points.
    """
    if alpha is None:
        alpha = float(np.clip(5.0 / max(1, len(values)), 0.02, 0.3))
    out, m = np.empty(len(values)), 0.0
    for i, v in enumerate(values):
        m = (1 - alpha) * m + alpha * v
        out[i] = m / (1 - (1 - alpha) ** (i + 1))
    return out


def plot_learning_curve(metrics: str | Path | Sequence[str | Path], out_png: str | Path,
                        titles: Sequence[str] | None = None) -> Path:
    """Write the learning-curve figure of one or more metrics files to ``out_png``; returns its path."""
    plt = pyplot()
    files = [metrics] if isinstance(metrics, (str, Path)) else list(metrics)
    runs = [read_metrics(f) for f in files]
    has_val = [any(r["split"] == "val" for r in rows) for rows in runs]
    nrows = 2 if any(has_val) else 1
    fig, axes = plt.subplots(nrows, len(runs), figsize=(5.5 * len(runs), 3.6 * nrows), squeeze=False)
    for c, (path, rows) in enumerate(zip(files, runs)):
        title = titles[c] if titles else Path(path).parent.name
        train = [r for r in rows if r["split"] == "train" and "loss" in r]
        ax = axes[0][c]
        if train:
            steps = [r["step"] for r in train]
            loss = [r["loss"] for r in train]
            ax.plot(steps, loss, color="tab:blue", alpha=0.3, lw=1, label="loss")
            ax.plot(steps, ema(loss), color="tab:blue", lw=2, label="loss (EMA)")
            if min(loss) > 0:
                ax.set_yscale("log")
        ax.set(title=f"{title}: training loss", xlabel="step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        if nrows > 1:
            _plot_val(axes[1][c], [r for r in rows if r["split"] == "val"], title)
    fig.tight_layout()
    return save_figure(fig, out_png)


def _plot_val(ax, val: list[dict], title: str) -> None:
    ax.set(title=f"{title}: validation (held-out objects)", xlabel="step")
    ax.grid(alpha=0.3)
    if not val:
        ax.axis("off")
        return
    steps = [r["step"] for r in val]
    its = sorted({int(k.split("@")[1]) for r in val for k in r if k.startswith("refiner_rot_deg@")})
    if its:
        # the medians (the numbers the learning report's tables give) where the rows hold them, else the means
        median = any(k.startswith("refiner_rot_deg_median@") for r in val for k in r)
        kind = "_median" if median else ""
        for it, style in zip(its, ("-", "--", "-.", ":")):
            label = "before" if it == 0 else f"after {it}"
            ax.plot(steps, [r.get(f"refiner_rot_deg{kind}@{it}", np.nan) for r in val], "o" + style,
                    color="tab:red", label=f"rot deg {label}")
            ax.plot(steps, [r.get(f"refiner_trans_mm{kind}@{it}", np.nan) for r in val], "s" + style,
                    color="tab:green", label=f"trans mm {label}")
        ax.set_ylabel("median error" if median else "mean error")
    if any("ranker_top1" in r for r in val):
        tw = ax.twinx() if its else ax
        tw.plot(steps, [r.get("ranker_top1", np.nan) for r in val], "o-", color="tab:purple", label="ranker top-1")
        tw.plot(steps, [r.get("ranker_chance", np.nan) for r in val], ":", color="gray", label="chance (1/K)")
        tw.set_ylim(0, 1)
        tw.set_ylabel("top-1 accuracy")
        tw.legend(fontsize=8, loc="upper right")
    if its:
        ax.legend(fontsize=7, loc="upper left" if any("ranker_top1" in r for r in val) else "best")
