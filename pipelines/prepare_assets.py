"""Build or extend an asset library.

    python pipelines/prepare_assets.py --source builtin --out LIB [--limit N] [--workers K]
    python pipelines/prepare_assets.py --source folder:DIR --out LIB
    python pipelines/prepare_assets.py --source gso:DIR --out LIB
    python pipelines/prepare_assets.py --source objaverse[:CACHE_DIR] --out LIB [--download] [--categories mug,bowl]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path[0] = str(Path(__file__).resolve().parents[1])  # repo root, not pipelines/ (inspect.py would shadow the stdlib)

from datagen.assets import NormaliseOptions, build_library  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", default="builtin", help="builtin | folder:DIR | gso:DIR | objaverse[:CACHE_DIR]")
    p.add_argument("--out", required=True, type=Path, help="library folder (created or extended)")
    p.add_argument("--limit", type=int, default=None, help="take only the first N assets of the source")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--face-budget", type=int, default=20_000, help="faces of the decimated physics/render copy")
    p.add_argument("--val-fraction", type=float, default=0.1, help="share of assets in the val split")
    p.add_argument("--retry-rejected", action="store_true", help="try previously rejected assets again")
    p.add_argument("--download", action="store_true", help="objaverse: download annotations and objects (network)")
    p.add_argument("--categories", default=None, help="objaverse: comma-separated LVIS categories")
    p.add_argument("--per-category", type=int, default=None, help="objaverse: at most N objects per category")
    args = p.parse_args(argv)

    kwargs = {}
    if args.source.startswith("objaverse"):
        kwargs = {"download": args.download, "per_category": args.per_category,
                  "categories": args.categories.split(",") if args.categories else None}
    try:
        summary = build_library(args.source, args.out, limit=args.limit, workers=args.workers,
                                opts=NormaliseOptions(face_budget=args.face_budget), val_fraction=args.val_fraction,
                                retry_rejected=args.retry_rejected, **kwargs)
    except (FileNotFoundError, ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(summary.lines()))
    print(f"library: {args.out / 'library.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
