"""From a BOP dataset on disk to a trained, evaluated pose model for its objects, in one command.

    python pipelines/bop_recipe.py --bop DIR --out OUT [--scenes N] [--train-minutes M]
                                   [--init-foundationpose RUN_DIR] [--distractors LIB] [--eval-targets N]

DIR is a BOP dataset folder: ``models/`` (or ``models_eval/``, ``models_cad/``: --models) with
``models_info.json``, and optionally ``camera.json`` and a real test split (``test/`` ...; with
``test_targets_bop19.json``). Stages, each reused when the command runs again with the same inputs: the objects
as assets (OUT/targets), distractors (OUT/distractors: built-in assets, or --distractors LIB), BOP-style training
data with the dataset's camera and test-split distances (OUT/pbr, resumable) and a small validation set
(OUT/pbr_val), the refiner then the ranker (OUT/train/, configs/train.yaml with model=small, --train-minutes in
all; --init-foundationpose fine-tunes FoundationPose's released weights instead), export (OUT/models/),
evaluation on the test split (OUT/eval/) and OUT/report.md. docs/bop_objects.md walks through it.

--generate KEY=VALUE and --train KEY=VALUE (repeatable) pass overrides to the generation config
(configs/generate/bop.yaml over paper.yaml) and to the training config (Hydra, configs/train.yaml).
Exit status: 0 done; 2 a user error (one line error: ... and a hint:); 130/143 interrupted (run again to resume).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from assets.sources import BOP_MODEL_FOLDERS
from pipelines import cli
from pipelines.recipes.bop import BopRecipe, run_bop_recipe


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bop", type=Path, required=True, help="the BOP dataset folder")
    p.add_argument("--out", type=Path, required=True, help="output folder (re-running reuses finished stages)")
    p.add_argument("--scenes", type=cli.pos_int, default=20, help="training scenes (default 20)")
    p.add_argument("--val-scenes", type=cli.pos_int, default=2, help="validation scenes (default 2)")
    p.add_argument("--train-minutes", type=float, default=20.0,
                   help="training time, refiner (2/3) and ranker (1/3) together (default 20)")
    p.add_argument("--init-foundationpose", type=Path, default=None, metavar="RUN_DIR",
                   help="fine-tune FoundationPose's released weights: a folder with its refiner and scorer runs")
    p.add_argument("--models", default="models", choices=BOP_MODEL_FOLDERS, help="the BOP models folder to read")
    p.add_argument("--distractors", type=Path, default=None, metavar="LIB",
                   help="distractors' asset library (default: the first --distractor-assets built-in assets)")
    p.add_argument("--distractor-assets", type=cli.pos_int, default=40)
    p.add_argument("--workers", type=cli.pos_int, default=None, help="scene and asset workers (default: cores)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--test-split", default=None, help="the split to evaluate on (default: test, if present)")
    p.add_argument("--eval-targets", type=cli.pos_int, default=None, help="evaluate at most N targets")
    p.add_argument("--eval-views", type=cli.pos_int, default=None, help="viewpoint hypotheses (default: profile's)")
    p.add_argument("--eval-inplane", type=cli.pos_int, default=None, help="in-plane hypotheses per viewpoint")
    p.add_argument("--eval-iterations", type=cli.pos_int, default=None, help="refinement iterations")
    p.add_argument("--generate", action="append", default=[], metavar="KEY=VALUE",
                   help="a generation config override (repeatable)")
    p.add_argument("--train", action="append", default=[], metavar="KEY=VALUE",
                   help="a training config override (repeatable)")
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    if not a.train_minutes > 0:
        p.error("--train-minutes: expected a number of minutes > 0")
    run_bop_recipe(BopRecipe(
        bop=a.bop, out=a.out, scenes=a.scenes, val_scenes=a.val_scenes, train_minutes=a.train_minutes,
        init_foundationpose=a.init_foundationpose, models=a.models, distractors=a.distractors,
        distractor_assets=a.distractor_assets, workers=a.workers, seed=a.seed, test_split=a.test_split,
        eval_targets=a.eval_targets, eval_views=a.eval_views, eval_inplane=a.eval_inplane,
        eval_iterations=a.eval_iterations, generate_overrides=tuple(a.generate), train_overrides=tuple(a.train)))
    return cli.EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
