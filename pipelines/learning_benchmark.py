"""The learning benchmark: does a training recipe learn? Trains the refiner and ranker on synthetic data and measures
them on unseen objects in a held-out domain (docs/learning_result.md is its report, made with this command).

    python pipelines/learning_benchmark.py --out bench                     # the standard run (about 1 h of training)
    python pipelines/learning_benchmark.py --out bench --refine-steps 3000 --rank-steps 1200 [key=value ...]

Stages (a stage's output is its folder; each is reused when the command is run again with the same --out):

1. ``library``: the built-in assets with one texture variant each; its val split re-drawn so that it holds
   ``--val-asymmetric`` objects without symmetries and ``--val-symmetric`` with (``Library.balance_val_split``).
2. ``train``: the training domain, ``fast`` preset scenes of the train objects, ``--train-cameras`` views each.
3. ``heldout``: the held-out domain, ``heldout`` preset scenes of the val objects (configs/generate/heldout.yaml:
   LM-O's camera, distances and image size, other lights, sensor depth, no texture variants).
4. ``runs/refine``, ``runs/rank``: the two stages with ``recipe=small`` (``configs/recipe/small.yaml``; trailing
   ``key=value`` arguments override it), validated on the held-out domain with the paper's perturbations; the
   ranker's encoder starts from the refine stage's.
   ``runs/polish``: the refiner fine-tuned from the refine stage through 2 refinement iterations
   (``benchmark.polish`` of the recipe; ``--polish-steps 0`` skips it); the refiner that is exported.
5. ``models/``: both networks exported, and an untrained pair as the baseline.
6. ``eval_*``: registration (pose hypotheses, refinement, ranking) on held-out targets, for the trained networks,
   the untrained ones and the trained ranker without refinement.
7. ``report.md`` and ``learning_curves.png``.

The library and the domains are resumed by their own builders (finished assets and scenes are kept). The training,
export and registration stages record what they were made from in ``recipe/{stage}.json``
(``pipelines/recipes/stages.py``): the command, the data's and the recipe's digests, and the digests of the
checkpoints they start from. A stage is reused only when all of these are the same; otherwise it runs again, and so
does every stage that starts from its output: train the refiner anew (more steps, another override, other data) and
its polish, the ranker, the export and the registration follow. A folder made from other inputs is moved aside to
``NAME.stale-N``, never overwritten; a training stage interrupted part-way resumes from its checkpoint; a run or an
export deleted since its record is made again.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from dataset.io import read_json, write_json
from pipelines import cli
from pipelines.recipes.stages import Stages, plain

ROOT = Path(__file__).resolve().parents[1]
TRAIN_DOMAIN = ["objects.size=[0.05,0.2]"]
"""Overrides of the ``fast`` preset for the training domain (with ``cameras.count`` from ``--train-cameras``)."""
PAPER_REFINE_VAL = "val.perturb.refine={trans_max:[0.02,0.02,0.05],rot_max_deg:20.0,trans_dist:uniform,rot_dist:uniform}"
"""The paper's refiner perturbation, U(+-2, +-2, +-5) cm and U(0, 20) deg, for the refiner's validation."""


VAL_BATCHES = 32
"""Validation batches of 8 examples (256 held-out examples; fewer when the held-out domain has fewer)."""


def banner(name: str) -> float:
    """Print a stage's title; its start time."""
    print(f"\n=== {name} ===", flush=True)
    return time.time()


def build_benchmark_library(out: Path, val_asymmetric: int, val_symmetric: int, variants: int,
                            limit: int | None = None, workers: int | None = None) -> Path:
    """``out`` as the benchmark's library (built-in assets, a balanced val split, texture variants); reused."""
    from assets import Library, build_library
    from textures import augment_library, load_config

    print("\n".join(build_library("builtin", out, limit=limit, workers=workers).lines()))
    lib = Library.open(out)
    val = lib.balance_val_split(val_asymmetric, val_symmetric)
    lib.save()
    print(f"val split: {len(val['asymmetric'])} objects without symmetries, {len(val['symmetric'])} with")
    if variants:
        cfg = load_config([f"variants={variants}"] + ([f"workers={workers}"] if workers else []))
        print(augment_library(out, cfg).format())
    return out


def generate_domains(out: Path, lib: Path, train_scenes: int, train_cameras: int, heldout_scenes: int,
                     workers: int | None = None) -> tuple[Path, Path]:
    """The training domain (``out/train``) and the held-out domain (``out/heldout``); resumed when present."""
    from datagen.generate import generate_dataset

    runs = (("train", train_scenes, "fast", TRAIN_DOMAIN + [f"cameras.count={train_cameras}"], 2, "train"),
            ("heldout", heldout_scenes, "heldout", [], 3, "val"))
    for name, n, preset, overrides, seed, split in runs:
        s = generate_dataset(out / name, n, assets=lib, preset=preset, overrides=overrides, workers=workers,
                             seed=seed, split=split)
        print("\n".join(s.lines()))
    return out / "train", out / "heldout"


def train_stage(stages: Stages, name: str, stage: str, train: Path, heldout: Path, run: Path, steps: int,
                extra: list[str], inputs: dict) -> dict:
    """``pipelines/train.py stage=STAGE recipe=small`` into ``run`` as the stage ``name`` of ``stages``; its outputs:
    ``{"checkpoint": last.pt, "sha256": its digest}`` (the digest is what tells later stages that it changed).

    The stage is reused when its record holds this command and these ``inputs`` (the data's and the recipe's digests,
    the outputs of the stages it starts from). A run folder started with another command or inputs is moved aside
    (:func:`retire`) and trained anew; one started with the same ones and stopped part-way is resumed."""
    per_stage = ["data.batch_size=8"] if stage == "rank" else []  # 8 examples x K = 5 hypotheses
    args = [f"stage={stage}", "recipe=small", *per_stage, f"data.root={train}", f"val_root={heldout}", f"out={run}",
            f"trainer.max_steps={steps}", f"trainer.val_every={-(-steps // 3)}",
            f"trainer.checkpoint_every={-(-steps // 3)}",  # 2 + the final
            f"val.max_batches={VAL_BATCHES}", "trainer.progress=false", "resume=true", PAPER_REFINE_VAL, *extra]
    key = {"args": args, "inputs": inputs}
    last = run / "checkpoints" / "last.pt"

    def work() -> dict:
        started = run / STARTED
        if run.exists() and not stages.record_path(name).is_file() and not started.is_file() and last.is_file() \
                and _finished(run, steps):  # made before stage records: adopted as the old code reused it
            print(f"{run}: finished before stage records were kept, adopted (move it away to train it anew)")
            return _checkpoint(last)
        if run.exists() and (not started.is_file() or read_json(started, "stage key") != plain(key)):
            retire(run)
        run.mkdir(parents=True, exist_ok=True)
        write_json(started, plain(key))
        cmd = [sys.executable, str(ROOT / "pipelines" / "train.py"), *args]
        print("$", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        return _checkpoint(last)

    return stages.run(name, key, work, present=_checkpoint_present)


STARTED = "stage_key.json"
"""A training stage's run folder records the command and inputs it was started with (:func:`train_stage`)."""


def _checkpoint(path: Path) -> dict:
    from posenet.export import file_sha256

    return {"checkpoint": path, "sha256": file_sha256(path)}


def _checkpoint_present(outputs: dict) -> bool:
    """Whether a training stage's recorded checkpoint is still the file it recorded."""
    path = Path(outputs["checkpoint"])
    return path.is_file() and _checkpoint(path)["sha256"] == outputs["sha256"]


def retire(folder: Path) -> Path:
    """Move ``folder`` aside to ``folder.stale-N`` (the first free N): made from other inputs, it is kept, not
    overwritten."""
    n = 1
    while folder.with_name(f"{folder.name}.stale-{n}").exists():
        n += 1
    aside = folder.with_name(f"{folder.name}.stale-{n}")
    folder.rename(aside)
    print(f"{folder}: not recorded as made from this command's settings and inputs; moved to {aside}")
    return aside


def _finished(run: Path, steps: int) -> bool:
    from pipelines.learning_report import run_rows

    return any(r.get("split") == "val" and r.get("step") == steps for r in run_rows(run))


def export_models(refiner: Path, ranker: Path, models: Path, train: Path) -> dict:
    """The trained networks exported, and an untrained pair of the same architecture (seed 0) as the baseline:
    ``{name: {"refiner": folder, "ranker": folder}}`` for ``trained`` and ``untrained``, and the trained weights'
    ``sha256`` (what tells the registration stage that the networks changed)."""
    import torch

    from dataset.integrity import data_manifest_hash
    from posenet.export import export, read_export_config
    from posenet.models import ARCHITECTURES
    from training.checkpoint_file import read_checkpoint
    from training.checkpoint_export import export_checkpoint

    out: dict = {"trained": {}, "untrained": {}, "sha256": {}}
    for ck, name in ((refiner, "refiner"), (ranker, "ranker")):
        out["trained"][name] = export_checkpoint(ck, models / "trained" / name)
        out["sha256"][name] = read_export_config(out["trained"][name])["weights"]["sha256"]
    torch.manual_seed(0)
    for ck, name in ((refiner, "refiner"), (ranker, "ranker")):
        c = read_checkpoint(ck)
        out["untrained"][name] = models / "untrained" / name
        export(ARCHITECTURES[c["model_name"]](**c["model_args"]), out["untrained"][name],
               {**c["extra"], "data_manifest_hash": data_manifest_hash(train)})
    return out


def evaluate_registration(heldout: Path, models: dict, out: Path, targets: int, n_views: int | None = None,
                          n_inplane: int | None = None) -> dict[str, dict]:
    """Registration on ``targets`` held-out instances: trained, untrained, and trained without refinement
    (``models``: :func:`export_models`'s). ``n_views`` x ``n_inplane``: the rotation grid of hypotheses (None: the
    networks' profile's, 42 x 12 for networks trained here). An evaluation folder already there is from other
    networks or settings (the stage runs only then) and is moved aside."""
    from inference.evaluate import evaluate

    runs = {"trained": ("trained", None), "untrained": ("untrained", None), "no refinement": ("trained", 0)}
    results = {}
    for name, (nets, iterations) in runs.items():
        folder = out / f"eval_{name.replace(' ', '_')}"
        if folder.exists():
            retire(folder)
        results[name] = evaluate(heldout, models[nets]["refiner"], models[nets]["ranker"], folder,
                                 max_targets=targets, iterations=iterations, n_views=n_views, n_inplane=n_inplane,
                                 progress=True)
    return results


BENCHMARK = dict(out=Path("bench"), assets_limit=None, variants=1, val_asymmetric=12, val_symmetric=8,
                 train_scenes=50, train_cameras=12, heldout_scenes=8, refine_steps=None, polish_steps=None,
                 rank_steps=None, eval_targets=40, eval_views=None, eval_inplane=None)
"""The standard run's sizes (``pipelines/demo.py`` runs the same stages with its own)."""


def parser(description: str, defaults: dict) -> argparse.ArgumentParser:
    """The options of the benchmark's stages, with ``defaults`` (the keys of :data:`BENCHMARK`)."""
    d = defaults
    p = cli.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=d["out"])
    p.add_argument("--assets-limit", type=cli.pos_int, default=d["assets_limit"],
                   help="built-in assets to prepare (None: all 272)")
    p.add_argument("--variants", type=cli.nonneg_int, default=d["variants"], help="texture variants per asset")
    p.add_argument("--val-asymmetric", type=cli.pos_int, default=d["val_asymmetric"],
                   help="held-out objects without symmetries")
    p.add_argument("--val-symmetric", type=cli.pos_int, default=d["val_symmetric"], help="held-out objects with symmetries")
    p.add_argument("--train-scenes", type=cli.pos_int, default=d["train_scenes"])
    p.add_argument("--train-cameras", type=cli.pos_int, default=d["train_cameras"], help="views per training scene")
    p.add_argument("--heldout-scenes", type=cli.pos_int, default=d["heldout_scenes"])
    p.add_argument("--refine-steps", type=cli.pos_int, default=d["refine_steps"], help="default: the recipe's")
    p.add_argument("--polish-steps", type=cli.nonneg_int, default=d["polish_steps"],
                   help="default: the recipe's; 0: no polish stage (the refine stage's refiner is exported)")
    p.add_argument("--rank-steps", type=cli.pos_int, default=d["rank_steps"], help="default: the recipe's")
    p.add_argument("--eval-targets", type=cli.pos_int, default=d["eval_targets"],
                   help="held-out targets of the registration")
    p.add_argument("--eval-views", type=cli.pos_int, default=d["eval_views"],
                   help="viewpoints of the hypothesis grid (None: the profile's, 42)")
    p.add_argument("--eval-inplane", type=cli.pos_int, default=d["eval_inplane"],
                   help="in-plane rotations per viewpoint (None: the profile's, 12 for networks trained here)")
    p.add_argument("--workers", type=cli.pos_int, default=None)
    p.add_argument("overrides", nargs="*", help="training config overrides (key=value) on top of recipe=small")
    cli.add_debug_flag(p)
    return p


def run(a: argparse.Namespace, title: str, after_library: Callable[[Path], None] | None = None) -> int:
    """Every stage with the options ``a`` of :func:`parser`; ``after_library(library_dir)``: more output once the
    library is there (the demo's contact sheets). Writes ``a.out/report.md``."""
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t = banner("1/6 asset library and texture variants")
    lib = build_benchmark_library(out / "library", a.val_asymmetric, a.val_symmetric, a.variants,
                                  limit=a.assets_limit, workers=a.workers)
    if after_library is not None:
        after_library(lib)
    timings["library"] = time.time() - t
    t = banner("2/6 training and held-out domains (Blender)")
    train, heldout = generate_domains(out, lib, a.train_scenes, a.train_cameras, a.heldout_scenes, a.workers)
    timings["generate"] = time.time() - t
    from dataset.integrity import data_manifest_hash
    from posenet.export import file_sha256

    stages = Stages(out)
    inputs = {"train": data_manifest_hash(train), "heldout": data_manifest_hash(heldout),
              "recipe": file_sha256(ROOT / "configs" / "recipe" / "small.yaml")}
    t = banner("3/6 refiner (recipe=small)")
    refine = train_stage(stages, "refine", "refine", train, heldout, out / "runs" / "refine",
                         a.refine_steps or recipe_steps("refine"), a.overrides, inputs)
    timings["refine"] = time.time() - t
    polish_steps = recipe_steps("polish") if a.polish_steps is None else a.polish_steps
    refiner, refiner_stage = refine, "refine"
    if polish_steps:
        t = banner("3b/6 refiner polish (from the refine stage, through 2 refinement iterations)")
        refiner = train_stage(stages, "polish", "refine", train, heldout, out / "runs" / "polish", polish_steps,
                              [f"init.refiner={refine['checkpoint']}", *recipe_polish(), *a.overrides],
                              {**inputs, "refine": refine})
        refiner_stage = "polish"
        timings["polish"] = time.time() - t
    t = banner("4/6 ranker (recipe=small, encoder from the refine stage)")
    rank = train_stage(stages, "rank", "rank", train, heldout, out / "runs" / "rank",
                       a.rank_steps or recipe_steps("rank"), [f"init.ranker_encoder={refine['checkpoint']}",
                                                              *a.overrides], {**inputs, "refine": refine})
    timings["rank"] = time.time() - t
    t = banner("5/6 export and registration on held-out targets (trained, untrained, no refinement)")
    models = stages.run("export", {"refiner": refiner, "ranker": rank},
                        lambda: export_models(Path(refiner["checkpoint"]), Path(rank["checkpoint"]), out / "models",
                                              train),
                        present=lambda m: all((Path(f) / "config.json").is_file()
                                              for nets in (m["trained"], m["untrained"]) for f in nets.values()))
    results = stages.run("evaluate", {"models": models, "heldout": inputs["heldout"], "targets": a.eval_targets,
                                      "views": a.eval_views, "inplane": a.eval_inplane},
                         lambda: evaluate_registration(heldout, models, out, a.eval_targets, a.eval_views,
                                                       a.eval_inplane))
    timings["evaluate"] = time.time() - t
    banner("6/6 report")
    from pipelines.learning_report import write_report

    path = write_report(out, train, heldout, results, timings, title=title, refiner=refiner_stage)
    print(f"\nreport: {path}")
    return 0


@cli.command
def main(argv: list[str] | None = None) -> int:
    return run(parser(__doc__, BENCHMARK).parse_args(argv), "Learning benchmark")


def recipe_steps(stage: str) -> int:
    """The recipe's step count of ``stage`` (``configs/recipe/small.yaml``: ``benchmark.steps.STAGE``)."""
    return int(_recipe_benchmark().steps[stage])


def recipe_polish() -> list[str]:
    """The overrides of the polish stage (``configs/recipe/small.yaml``: ``benchmark.polish``)."""
    return [str(x) for x in _recipe_benchmark().polish]


def _recipe_benchmark():
    from omegaconf import OmegaConf

    return OmegaConf.load(ROOT / "configs" / "recipe" / "small.yaml").benchmark


if __name__ == "__main__":
    raise SystemExit(main())
