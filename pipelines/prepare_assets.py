"""Build or extend an asset library.

    python pipelines/prepare_assets.py --source builtin --assets LIB [--limit N] [--workers K]
    python pipelines/prepare_assets.py --source folder:DIR --assets LIB
    python pipelines/prepare_assets.py --source gso:DIR --assets LIB
    python pipelines/prepare_assets.py --source bop:DIR --assets LIB [--models models|models_eval|models_cad]
    python pipelines/prepare_assets.py --source objaverse[:CACHE_DIR] --assets LIB [--download] [--categories mug,bowl]
"""
from __future__ import annotations

import argparse
from pathlib import Path


from assets import NormalizeOptions, build_library
from assets.build import DEFAULT_ASSET_TIMEOUT_S
from assets.sources import BOP_MODEL_FOLDERS
from geometry.errors import ConfigError
from pipelines import cli


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", default="builtin",
                   help="builtin | folder:DIR | gso:DIR | bop:DIR | objaverse[:CACHE_DIR]")
    p.add_argument("--assets", type=Path, required=True, help="library folder (created or extended)")
    p.add_argument("--limit", type=cli.pos_int, default=None, help="take only the first N assets of the source")
    p.add_argument("--workers", type=cli.pos_int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--face-budget", type=cli.pos_int, default=20_000, help="faces of the decimated physics/render copy")
    p.add_argument("--val-fraction", type=cli.fraction, default=0.1, help="share of assets in the val split")
    p.add_argument("--retry-rejected", action="store_true", help="try previously rejected assets again")
    p.add_argument("--asset-timeout", type=float, default=DEFAULT_ASSET_TIMEOUT_S, metavar="SECONDS",
                   help=f"skip (and record in rejected.json) an asset that takes longer (default "
                        f"{DEFAULT_ASSET_TIMEOUT_S:.0f} s)")
    p.add_argument("--download", action="store_true", help="objaverse: download annotations and objects (network)")
    p.add_argument("--categories", default=None, help="objaverse: comma-separated LVIS categories")
    p.add_argument("--per-category", type=cli.pos_int, default=None, help="objaverse: at most N objects per category")
    p.add_argument("--models", default=None, choices=BOP_MODEL_FOLDERS,
                   help="bop: the models folder to read (default models; each keeps its obj_id and true size)")
    cli.add_debug_flag(p)
    args = p.parse_args(argv)

    kwargs = {}
    if args.source.startswith("objaverse"):
        kwargs = {"download": args.download, "per_category": args.per_category,
                  "categories": args.categories.split(",") if args.categories else None}
    elif args.source.startswith("bop:"):
        kwargs = {"models": args.models or "models"}
    elif args.models:
        raise ConfigError(f"--models: only for a bop:DIR source, not {args.source}")
    summary = build_library(args.source, args.assets, limit=args.limit, workers=args.workers,
                            opts=NormalizeOptions(face_budget=args.face_budget), val_fraction=args.val_fraction,
                            retry_rejected=args.retry_rejected, asset_timeout_s=args.asset_timeout, **kwargs)
    print("\n".join(summary.lines()))
    print(f"library: {args.assets / 'library.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
