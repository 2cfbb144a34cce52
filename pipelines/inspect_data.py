"""Look at generated data: contact sheets a person checks label quality on.

    python pipelines/inspect_data.py dataset --dataset DIR --out sheet.png [--n 16] [--seed S]
    python pipelines/inspect_data.py assets --assets LIB --out sheet.png

dataset: samples with instance masks, projected 3D boxes and object axes, depth as a colour map, and a
summary (images, instances, objects per image, visibility histogram, depth range), also printed.
assets: every asset of a library rendered in a captioned grid.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from pipelines import cli


def _dataset(a: argparse.Namespace) -> int:
    from dataset.inspect import contact_sheet, summary_lines

    summary = contact_sheet(a.dataset, a.out, n=a.n, seed=a.seed)
    print("\n".join(summary_lines(summary)))
    print(f"contact sheet: {a.out.resolve()}")
    return 0


def _assets(a: argparse.Namespace) -> int:
    from assets.sheet import asset_sheet

    print(f"asset sheet: {asset_sheet(a.assets, a.out)}")
    return 0


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dataset", help="contact sheet and summary of a generated dataset")
    d.add_argument("--dataset", type=Path, required=True, help="dataset folder (with shards/ and models/)")
    d.add_argument("--out", type=Path, required=True, help="PNG to write")
    d.add_argument("--n", type=cli.pos_int, default=16, help="samples to draw (default 16)")
    d.add_argument("--seed", type=cli.nonneg_int, default=None, help="draw random samples (default: evenly spaced)")
    d.set_defaults(run=_dataset)
    s = sub.add_parser("assets", help="contact sheet of an asset library")
    s.add_argument("--assets", type=Path, required=True, help="asset library folder")
    s.add_argument("--out", type=Path, required=True, help="PNG to write")
    s.set_defaults(run=_assets)
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    return a.run(a)


if __name__ == "__main__":
    raise SystemExit(main())
