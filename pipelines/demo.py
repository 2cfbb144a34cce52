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

import argparse
import time
from pathlib import Path

from pipelines import cli
from pipelines.learning_benchmark import (banner, build_benchmark_library, evaluate_registration, export_models,
                                          generate_domains, train_stage)

DEMO = dict(train_scenes=6, heldout_scenes=3, refine_steps=400, rank_steps=100, eval_targets=12)
"""The demo's sizes, chosen for about 15 minutes on an idle 2-core machine (estimated from the stages' measured
speeds, docs/learning_result.md). Registration uses a coarse grid of 12 x 4 hypotheses (the paper: 42 x 6)."""


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--assets-limit", type=cli.pos_int, default=40, help="built-in assets to prepare (all: 272)")
    p.add_argument("--variants", type=cli.nonneg_int, default=1, help="texture variants per asset")
    p.add_argument("--val-asymmetric", type=cli.pos_int, default=4, help="held-out objects without symmetries")
    p.add_argument("--val-symmetric", type=cli.pos_int, default=2, help="held-out objects with symmetries")
    p.add_argument("--train-scenes", type=cli.pos_int, default=DEMO["train_scenes"])
    p.add_argument("--train-cameras", type=cli.pos_int, default=8, help="views per training scene")
    p.add_argument("--heldout-scenes", type=cli.pos_int, default=DEMO["heldout_scenes"])
    p.add_argument("--workers", type=cli.pos_int, default=None)
    p.add_argument("--refine-steps", type=cli.pos_int, default=DEMO["refine_steps"])
    p.add_argument("--rank-steps", type=cli.pos_int, default=DEMO["rank_steps"])
    p.add_argument("--eval-targets", type=cli.pos_int, default=DEMO["eval_targets"],
                   help="held-out targets of the registration (each: 48 hypotheses x 5 iterations)")
    p.add_argument("overrides", nargs="*", help="training config overrides (key=value) on top of recipe=small")
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t = banner("1/6 asset library (built-in: pybullet_data meshes + procedural objects) and texture variants")
    from assets import Library
    from assets.sheet import asset_sheet
    from textures import contact_sheet

    lib_dir = build_benchmark_library(out / "library", a.val_asymmetric, a.val_symmetric, a.variants,
                                      limit=a.assets_limit, workers=a.workers)
    lib = Library.open(lib_dir)
    asset_sheet(lib, out / "assets_sheet.png", keys=lib.keys(originals_only=True))
    contact_sheet(lib, lib.keys(originals_only=True)[:6], out / "textures_sheet.png")
    timings["library"] = time.time() - t

    t = banner("2/6 training and held-out domains (Blender)")
    train, heldout = generate_domains(out, lib_dir, a.train_scenes, a.train_cameras, a.heldout_scenes, a.workers)
    timings["generate"] = time.time() - t

    runs = out / "runs"
    t = banner("3/6 refiner (recipe=small)")
    refine = train_stage("refine", train, heldout, runs / "refine", a.refine_steps, a.overrides)
    timings["refine"] = time.time() - t
    t = banner("4/6 ranker (recipe=small, encoder from the refiner)")
    rank = train_stage("rank", train, heldout, runs / "rank", a.rank_steps,
                       [f"init.ranker_encoder={refine}", *a.overrides])
    timings["rank"] = time.time() - t

    t = banner("5/6 export and registration on held-out targets (trained, untrained, no refinement)")
    results = evaluate_registration(heldout, export_models(refine, rank, out / "models", train), out, a.eval_targets,
                                    n_views=12, n_inplane=4)
    timings["evaluate"] = time.time() - t

    banner("6/6 report")
    from pipelines.learning_report import write_report

    path = write_report(out, train, heldout, results, timings, title="Demo report")
    print(f"\nreport: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
