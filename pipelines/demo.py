"""The whole chain on the built-in defaults, small enough for a 2-core laptop: the learning benchmark in miniature.

    python pipelines/demo.py --out demo_out          (what `make demo` runs)

Stages (each resumes if re-run): built-in asset library (its val split: objects with and without symmetries) ->
texture variants -> a training domain (fast preset, 8 views per physics settle) and a held-out domain (unseen objects,
LM-O's camera and distances, other lights, sensor depth) -> the `small` recipe's refiner, then ranker (its encoder
from the refiner) -> exported, with an untrained pair as baseline -> registration on held-out targets -> report.
Everything stays in --out; the report is OUT/report.md. The same stages at full size are
``pipelines/learning_benchmark.py`` (docs/learning_result.md).
"""
from __future__ import annotations

from pathlib import Path

from pipelines import cli
from pipelines.learning_benchmark import BENCHMARK, parser, run

DEMO = dict(BENCHMARK, out=Path("demo_out"), assets_limit=40, val_asymmetric=4, val_symmetric=2, train_scenes=6,
            train_cameras=8, heldout_scenes=3, refine_steps=1300, polish_steps=0, rank_steps=200, eval_targets=12,
            eval_views=12, eval_inplane=4)
"""The demo's sizes, for under 15 minutes on an idle 2-core machine (measured: docs/learning_result.md); no polish
stage (it pays off only once the refiner has learned rotation); registration on a coarse grid of 12 x 4 hypotheses
(the paper: 42 x 6)."""


def _sheets(lib_dir: Path) -> None:
    """Contact sheets of the library's originals and of a few texture variants, beside the report."""
    from assets import Library
    from assets.sheet import asset_sheet
    from textures import contact_sheet

    lib, out = Library.open(lib_dir), lib_dir.parent
    asset_sheet(lib, out / "assets_sheet.png", keys=lib.keys(originals_only=True))
    contact_sheet(lib, lib.keys(originals_only=True)[:6], out / "textures_sheet.png")


@cli.command
def main(argv: list[str] | None = None) -> int:
    return run(parser(__doc__, DEMO).parse_args(argv), "Demo report", after_library=_sheets)


if __name__ == "__main__":
    raise SystemExit(main())
