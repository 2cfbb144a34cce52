"""Learning curves of training runs as one PNG, without TensorBoard (``training.curves``).

    python pipelines/plot_curves.py RUN/metrics.jsonl [RUN2/metrics.jsonl ...] --out curve.png [--titles A B]

One column per metrics file (e.g. the refine and the rank stage): the training loss per logged step with its
moving average, and below it the run's validation metrics when there are any.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from pipelines import cli
from training.curves import plot_learning_curve


@cli.command
def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("metrics", nargs="+", type=Path, help="metrics.jsonl or metrics.csv files")
    ap.add_argument("--out", required=True, type=Path, help="output PNG")
    ap.add_argument("--titles", nargs="*", default=None, help="one title per file (default: the run folder's name)")
    cli.add_debug_flag(ap)
    args = ap.parse_args(argv)
    print(plot_learning_curve(args.metrics, args.out, args.titles))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
