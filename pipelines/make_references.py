"""Render reference views of one library object with Blender, for the model-free setup and its tests.

    python pipelines/make_references.py --assets LIB --asset KEY --views N --out DIR [--size 0.15] [--seed S]
                                        [--preset fast|paper] [key=value ...]

One object alone on a plain table, N cameras around and above it, in the reference-folder layout that
pipelines/reconstruct.py reads (rgb/, depth/, mask/, scene_camera.json), with the true mesh beside them
(true_model.ply, metres, in the frame of the poses: the object's own) so a reconstruction can be scored.
--size is the object's largest extent in metres; key=value overrides the generation preset (image.width=320
image.height=240 render.samples=16 ...; see configs/generate/paper.yaml). --out is replaced atomically.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from datagen.references import make_references
from pipelines import cli


def _metres(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected metres, e.g. 0.15, got {text!r}") from None


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--assets", required=True, type=Path, help="asset library")
    p.add_argument("--asset", required=True, help="asset key in the library")
    p.add_argument("--views", type=cli.pos_int, default=16, help="reference views (default 16)")
    p.add_argument("--out", required=True, type=Path, help="output reference folder (replaced)")
    p.add_argument("--size", type=_metres, default=0.15, help="largest extent of the object, metres (default 0.15)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--preset", default="fast", help="generation preset for lights and render settings (default fast)")
    cli.add_debug_flag(p)
    p.add_argument("overrides", nargs="*", help="config overrides key=value")
    a = p.parse_args(argv)
    out = make_references(a.out, a.assets, a.asset, a.views, size=a.size, preset=a.preset, overrides=a.overrides,
                          seed=a.seed, log=lambda m: print(m, flush=True))
    print(f"references: {out.resolve()}")
    return cli.EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
