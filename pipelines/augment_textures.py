"""Add prompt-templated texture variants to an asset library.

    python pipelines/augment_textures.py --assets LIB --variants 3 [--llm template|openai|transformers]
        [--texture procedural|diffusers] [--workers K] [--limit N] [--sheet PNG] [key=value ...]

``key=value`` items are OmegaConf dotlist overrides of configs/textures.yaml (e.g. ``texture.resolution=256``,
``llm.openai.base_url=http://127.0.0.1:8000/v1``). Re-running resumes: variants already in the library are skipped.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


from pipelines import cli
from textures import augment_library, contact_sheet, load_config


@cli.command
def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--assets", required=True, type=Path, help="asset library folder (with library.json)")
    ap.add_argument("--variants", type=cli.pos_int, help="texture variants per original asset (config: variants)")
    ap.add_argument("--llm", help="language-model backend: template | openai | transformers (config: llm.backend)")
    ap.add_argument("--texture", help="texture backend: procedural | diffusers (config: texture.backend)")
    ap.add_argument("--workers", type=cli.pos_int, help="texture processes (config: workers)")
    ap.add_argument("--limit", type=cli.pos_int, help="at most this many original assets (config: limit)")
    ap.add_argument("--config", type=Path, help="config file instead of configs/textures.yaml")
    ap.add_argument("--sheet", type=Path, help="also write a contact sheet PNG of the first assets")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    cli.add_debug_flag(ap)
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args(argv)
    flags = {"variants": args.variants, "llm.backend": args.llm, "texture.backend": args.texture,
             "workers": args.workers, "limit": args.limit}
    overrides = [f"{k}={v}" for k, v in flags.items() if v is not None] + list(args.overrides)
    cfg = load_config(overrides, path=args.config)
    summary = augment_library(args.assets, cfg, progress=not args.no_progress)
    print(summary.format())
    if args.sheet is not None:
        from assets.library import Library
        lib = Library.open(args.assets)
        print(f"contact sheet: {contact_sheet(lib, lib.keys(originals_only=True)[:6], args.sheet)}")
    if summary.failed:
        print(f"{summary.failed} variants failed (recorded in {args.assets / 'texture_failures.json'}; "
              "a re-run retries them)", file=sys.stderr)
        return cli.EXIT_INCOMPLETE
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
