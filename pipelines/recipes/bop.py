"""From a BOP dataset on disk to a trained, evaluated pose model for its objects (``pipelines/bop_recipe.py``).

Stages (:class:`pipelines.recipes.stages.Stages`; each one's outputs are reused when the recipe runs again with
the same inputs), everything under ``OUT``:

1. ``targets``: the dataset's objects as a library (``OUT/targets``, ``--source bop:DIR``): obj_ids, true sizes,
   symmetries, vertex colours or textures kept;
2. ``distractors``: the distractors' library (``--distractors LIB``, or ``OUT/distractors``: the first
   ``distractor_assets`` of the built-in library);
3. ``generate``: BOP-style training data (``OUT/pbr``, ``--preset bop``): the targets at their true size under their
   obj_ids among labelled distractors, with the dataset's camera (``DIR/camera.json``) and the camera distances and
   elevations of its test split (``--match-test``) when it has them; resumable, scene by scene;
4. ``val``: a few more scenes of the same kind with another seed, the targets alone labelled (``OUT/pbr_val``): the
   training's validation set;
5. ``foundationpose`` (with ``init_foundationpose``): FoundationPose's released runs imported (``OUT/foundationpose``);
6. ``refine`` then ``rank``: the training stages (``OUT/train/{refine,rank}``), composed from the repository's Hydra
   configs (``configs/train.yaml``) with ``model=small`` and only the data, the output folder, ``resume=true`` and the
   time budget (``trainer.max_minutes``: two thirds of ``train_minutes`` for the refiner, one third for the ranker)
   given, so the training recipe is whatever ``configs/`` says; an ``init_foundationpose`` run starts each network
   from the imported one instead (``init.refiner`` / ``init.ranker``, which define the networks);
7. ``export``: ``OUT/models/{refiner,ranker}``;
8. ``evaluate``: pose estimation on the dataset's real test split (``OUT/eval``: BOP results CSV, ``metrics.json``,
   overlays), ``test_targets_bop19.json`` honoured, when the dataset has a test split;
9. ``OUT/report.md`` (always written): objects, data, time per stage, training summary, learning curves
   (``OUT/learning_curves.png``), the metrics tables and overlays.

A training stage whose inputs changed (more scenes, another budget) continues from its last checkpoint
(``resume=true``) with the new budget.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from pipelines.recipes.stages import Stages

Log = Callable[[str], None]
TEST_SPLITS = ("test", "test_primesense", "test_kinect", "val")
"""A BOP dataset's real splits, in the order the recipe looks for one to evaluate on."""


@dataclass(frozen=True)
class BopRecipe:
    """What the recipe is asked to do (``pipelines/bop_recipe.py``'s options)."""

    bop: Path                                # the BOP dataset folder (models/, camera.json, test/, ...)
    out: Path
    scenes: int = 20                         # training scenes (each: cameras.count views)
    val_scenes: int = 2
    train_minutes: float = 20.0              # refiner and ranker together
    init_foundationpose: Path | None = None  # a folder of FoundationPose's released runs (or their import)
    models: str = "models"                   # models | models_eval | models_cad
    distractors: Path | None = None          # a library; None: built-in assets
    distractor_assets: int = 40
    workers: int | None = None
    seed: int = 0
    test_split: str | None = None            # None: the first of TEST_SPLITS the dataset has
    eval_targets: int | None = None          # None: every target
    eval_views: int | None = None            # None: the networks' profile (posenet.profiles)
    eval_inplane: int | None = None
    eval_iterations: int | None = None
    generate_overrides: tuple[str, ...] = ()  # key=value of the generation config (configs/generate/)
    train_overrides: tuple[str, ...] = ()     # Hydra overrides of the training config (configs/train.yaml)
    log: Log = field(default=print, compare=False)

    def settings(self) -> dict[str, Any]:
        """The settings as plain data (for the report)."""
        return {k: v for k, v in asdict(self).items() if k != "log"}


def run_bop_recipe(r: BopRecipe) -> dict[str, Any]:
    """Run the recipe (module docstring); returns ``{stage: outputs}``."""
    from geometry.errors import ConfigError

    bop, out = Path(r.bop).resolve(), Path(r.out).resolve()
    if not (bop / r.models).is_dir():
        raise ConfigError(f"--bop: {bop} is not a BOP dataset folder (it has no {r.models}/)",
                          hint="a BOP dataset folder holds models/ (or models_eval/, models_cad/: --models) with "
                          "models_info.json")
    split = _test_split(bop, r.test_split)
    out.mkdir(parents=True, exist_ok=True)
    st = Stages(out, r.log)
    done: dict[str, Any] = {}
    done["targets"] = st.run("targets", {"bop": bop, "models": r.models},
                             lambda: _build_targets(bop, out / "targets", r.models, r.workers))
    done["distractors"] = st.run("distractors", {"distractors": r.distractors, "limit": r.distractor_assets},
                                 lambda: _distractors(r, out / "distractors"))
    camera, record = _camera(bop, split)
    gen_key = {"targets": done["targets"], "distractors": done["distractors"], "camera": camera, "seed": r.seed,
               "overrides": r.generate_overrides}
    libs = (done["targets"]["library"], done["distractors"]["library"])
    done["generate"] = st.run("generate", {**gen_key, "scenes": r.scenes},
                              lambda: _generate(r, out / "pbr", r.scenes, camera + list(r.generate_overrides),
                                                record, r.seed, *libs))
    val_overrides = camera + list(r.generate_overrides) + ["targets.distractor_labels=false"]
    done["val"] = st.run("val", {**gen_key, "scenes": r.val_scenes},
                         lambda: _generate(r, out / "pbr_val", r.val_scenes, val_overrides, record, r.seed + 1,
                                           *libs))
    init = {"refine": [], "rank": []}
    if r.init_foundationpose is not None:
        done["foundationpose"] = st.run("foundationpose", {"runs": Path(r.init_foundationpose).resolve()},
                                        lambda: _import_foundationpose(Path(r.init_foundationpose),
                                                                       out / "foundationpose"))
        init = {"refine": [f"init.refiner={done['foundationpose']['refiner']}"],
                "rank": [f"init.ranker={done['foundationpose']['ranker']}"]}
    data = {"train": done["generate"], "val": done["val"], "init": init, "overrides": r.train_overrides}
    for stage, share in (("refine", 2.0 / 3.0), ("rank", 1.0 / 3.0)):
        minutes = float(r.train_minutes) * share
        done[stage] = st.run(stage, {**data, "minutes": minutes},
                             lambda stage=stage, minutes=minutes: _train(stage, out, minutes, init[stage],
                                                                         r.train_overrides))
    done["export"] = st.run("export", {"refine": done["refine"], "rank": done["rank"]},
                            lambda: _export(done["refine"], done["rank"], out / "models"))
    if split is not None:
        ev = {"models": done["export"], "split": split, "targets": r.eval_targets, "views": r.eval_views,
              "inplane": r.eval_inplane, "iterations": r.eval_iterations}
        done["evaluate"] = st.run("evaluate", ev, lambda: _evaluate(r, bop, split, done["export"], out / "eval"))
    else:
        r.log(f"=== evaluate: skipped ({bop} has none of the splits {', '.join(TEST_SPLITS)})")
    from pipelines.recipes.bop_report import write_report

    report = write_report(out, bop, r.settings(), done, st.times)
    r.log(f"report: {report}")
    return done


def _test_split(bop: Path, name: str | None) -> str | None:
    from geometry.errors import ConfigError

    if name is not None:
        if not (bop / name).is_dir():
            raise ConfigError(f"--test-split: {bop / name} does not exist")
        return name
    return next((s for s in TEST_SPLITS if (bop / s).is_dir()), None)


def _camera(bop: Path, split: str | None) -> tuple[list[str], dict[str, Any]]:
    """Generation overrides (and their manifest record) from the dataset's camera and test split, when present."""
    from datagen.camera_match import camera_settings

    camera = bop / "camera.json"
    return camera_settings(camera if camera.is_file() else None, bop / split if split else None)


# ------------------------------------------------------------------------------------------------ stages
def _build_targets(bop: Path, lib: Path, models: str, workers: int | None) -> dict[str, Any]:
    from assets import Library, build_library
    from geometry.errors import DataError

    summary = build_library(f"bop:{bop}", lib, workers=workers, models=models)
    if summary.rejected:
        raise DataError(f"{len(summary.rejected)} object(s) of {bop / models} could not be prepared: "
                        + "; ".join(f"{k}: {v}" for k, v in sorted(summary.rejected.items())))
    entries = [e for e in Library.open(lib) if e.get("bop")]
    return {"library": lib, "objects": {str(e["bop"]["obj_id"]): {
        "category": e["category"], "diameter_m": e["bop"]["diameter_m"],
        "symmetries": {k: len(v) for k, v in (e.get("symmetries") or {}).items()}} for e in entries}}


def _distractors(r: BopRecipe, lib: Path) -> dict[str, Any]:
    from assets import Library, build_library

    if r.distractors is not None:
        return {"library": Path(r.distractors).resolve(), "assets": len(Library.open(r.distractors))}
    build_library("builtin", lib, limit=r.distractor_assets, workers=r.workers)
    return {"library": lib, "assets": len(Library.open(lib))}


def _generate(r: BopRecipe, out: Path, scenes: int, overrides: list[str], record: dict[str, Any], seed: int,
              targets: str, distractors: str) -> dict[str, Any]:
    from datagen.generate import generate_dataset
    from dataset.io import read_json
    from dataset.layout import DatasetLayout
    from geometry.errors import DataError

    summary = generate_dataset(out, scenes, assets=distractors, targets=targets, preset="bop", overrides=overrides,
                               workers=r.workers, seed=seed, split=None, record=record)
    r.log("\n".join(summary.lines()))
    if not summary.complete:
        raise DataError(f"{out}: {summary.incomplete_line()}",
                        hint="run the recipe again: failed scenes are retried, finished ones kept")
    manifest = read_json(DatasetLayout(out).manifest)
    return {"dataset": out, "counts": manifest["counts"]}


def _import_foundationpose(runs: Path, out: Path) -> dict[str, Any]:
    """``runs``: a folder holding FoundationPose's released refiner and scorer runs (its ``weights/``), or a folder
    with ``refiner/`` and ``ranker/`` already imported (``pipelines/import_foundationpose.py``)."""
    from geometry.errors import ConfigError
    from posenet.released import import_foundationpose
    from posenet.released.runs import CHECKPOINT_FILE, read_run

    if (runs / "refiner" / "config.json").is_file() and (runs / "ranker" / "config.json").is_file():
        return {"refiner": (runs / "refiner").resolve(), "ranker": (runs / "ranker").resolve()}
    found: dict[str, Path] = {}
    for sub in sorted(p for p in runs.iterdir() if (p / CHECKPOINT_FILE).is_file()) if runs.is_dir() else ():
        found.setdefault(read_run(sub).role, sub)
    if set(found) != {"refiner", "ranker"}:
        raise ConfigError(f"--init-foundationpose: {runs} holds {sorted(found) or 'no'} released run(s); expected "
                          "FoundationPose's refiner and scorer run folders (model_best.pth + config.yml each)")
    folders = import_foundationpose(out, found["refiner"], found["ranker"])
    return {"refiner": folders["refiner"], "ranker": folders["ranker"]}


def _train(stage: str, out: Path, minutes: float, init: list[str], overrides: tuple[str, ...]) -> dict[str, Any]:
    from hydra import compose, initialize_config_dir

    from datagen.config import CONFIG_DIR
    from training.train import train
    from training.validate import summary_lines

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run = out / "train" / stage
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[f"stage={stage}", "model=small", f"data.root={out / 'pbr'}",
                                          f"val_root={out / 'pbr_val'}", f"out={run}", "resume=true",
                                          f"trainer.max_minutes={minutes:.6g}", *init, *overrides])
    result = train(cfg)
    for line in summary_lines(result["val"]):
        logging.getLogger("train").info(line)
    keep = ("step", "start_step", "max_steps", "timed_out", "loss_first", "loss_last", "samples_per_s", "wall_s",
            "device", "checkpoint", "val")
    return {**{k: result[k] for k in keep}, "metrics": run / "metrics.jsonl"}


def _export(refine: dict[str, Any], rank: dict[str, Any], out: Path) -> dict[str, Any]:
    """The exported folders and their weights' sha256: the folders keep their paths when training continued, so
    the digests are what tells the evaluation's key that the networks changed."""
    from posenet.export import read_export_config
    from training.checkpoint_export import export_checkpoint

    folders = {"refiner": export_checkpoint(refine["checkpoint"], out / "refiner"),
               "ranker": export_checkpoint(rank["checkpoint"], out / "ranker")}
    return {**folders, "sha256": {k: read_export_config(v)["weights"]["sha256"] for k, v in folders.items()}}


def _evaluate(r: BopRecipe, bop: Path, split: str, models: dict[str, Any], out: Path) -> dict[str, Any]:
    from inference.evaluate import evaluate

    s = evaluate(bop, models["refiner"], models["ranker"], out, scenes_dir=split, max_targets=r.eval_targets,
                 n_views=r.eval_views, n_inplane=r.eval_inplane, iterations=r.eval_iterations, log=r.log,
                 max_overlays=8)
    return {"folder": out, "n_targets": s["n_targets"], "n_estimated": s["n_estimated"], "metrics": s["metrics"],
            "per_object": s["per_object"], "csv": out / s["csv"], "time_per_target_s": s["time_per_target_s"],
            "settings": {k: s["settings"][k] for k in ("n_views", "n_inplane", "iterations", "device")}}
