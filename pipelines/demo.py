"""The whole chain on the built-in defaults, small enough for a 2-core laptop.

    python pipelines/demo.py --out demo_out          (what `make demo` runs)

Stages (each resumes if re-run): built-in asset library -> texture variants -> a small train and val dataset
(fast preset, val = held-out objects) -> `small` refiner and ranker trained briefly -> exported -> evaluated on the
held-out objects, beside an untrained baseline -> report. Everything stays in --out; the report is OUT/report.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


from dataset.layout import DatasetLayout
from pipelines import cli


def _stage(name: str):
    print(f"\n=== {name} ===", flush=True)
    return time.time()


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--assets-limit", type=cli.pos_int, default=40, help="built-in assets to prepare (all: 272)")
    p.add_argument("--variants", type=cli.nonneg_int, default=2, help="texture variants per asset")
    p.add_argument("--train-scenes", type=cli.pos_int, default=6)
    p.add_argument("--val-scenes", type=cli.pos_int, default=2)
    p.add_argument("--workers", type=cli.pos_int, default=None)
    p.add_argument("--refine-steps", type=cli.pos_int, default=150)
    p.add_argument("--rank-steps", type=cli.pos_int, default=100)
    p.add_argument("--eval-targets", type=cli.pos_int, default=4,
                   help="held-out targets evaluated (each: 252 hypotheses x 5 iterations)")
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    lines: list[str] = ["# Demo report", ""]

    t = _stage("1/7 asset library (built-in: pybullet_data meshes + procedural objects)")
    from assets import Library, build_library
    from assets.sheet import asset_sheet

    lib_dir = out / "library"
    summary = build_library("builtin", lib_dir, limit=a.assets_limit, workers=a.workers)
    print("\n".join(summary.lines()))
    timings["assets"] = time.time() - t

    t = _stage("2/7 texture variants (template LLM -> procedural textures)")
    from textures import augment_library, contact_sheet, load_config

    tex = augment_library(lib_dir, load_config([f"variants={a.variants}"] +
                                               ([f"workers={a.workers}"] if a.workers else [])))
    print(tex.format())
    lib = Library.open(lib_dir)
    asset_sheet(lib, out / "assets_sheet.png", keys=lib.keys(originals_only=True))
    contact_sheet(lib, lib.keys(originals_only=True)[:6], out / "textures_sheet.png")
    timings["textures"] = time.time() - t

    t = _stage("3/7 dataset (Blender, fast preset): train and val scenes")
    from datagen.generate import generate_dataset

    for split, n in (("train", a.train_scenes), ("val", a.val_scenes)):
        s = generate_dataset(out / f"data_{split}", n, assets=lib_dir, preset="fast", workers=a.workers,
                             seed=0 if split == "train" else 1, split=split)
        print("\n".join(s.lines()))
    timings["generate"] = time.time() - t

    t = _stage("4/7 training (model=small): refiner, then ranker")
    train = out / "train"
    for stage, steps in (("refine", a.refine_steps), ("rank", a.rank_steps)):
        _run([sys.executable, "pipelines/train.py", f"stage={stage}", "model=small",
              f"data.root={out / 'data_train'}", f"val_root={out / 'data_val'}", f"out={train / stage}",
              f"trainer.max_steps={steps}", "trainer.optimizer.lr=5e-4", "trainer.schedule.warmup_steps=20",
              f"trainer.val_every={steps}", f"trainer.checkpoint_every={steps}", "trainer.progress=false",
              "resume=true"])
    timings["train"] = time.time() - t

    t = _stage("5/7 export")
    models = out / "models"
    for stage in ("refine", "rank"):
        _run([sys.executable, "pipelines/export.py", "--checkpoint", str(train / stage / "checkpoints" / "last.pt"),
              "--out", str(models / stage)])
    _export_untrained(models / "untrained", out / "data_train")
    timings["export"] = time.time() - t

    t = _stage("6/7 evaluation on held-out objects (trained vs untrained)")
    from inference.evaluate import evaluate

    results = {}
    for name, ref, rank in (("trained", models / "refine", models / "rank"),
                            ("untrained", models / "untrained" / "refiner", models / "untrained" / "ranker")):
        results[name] = evaluate(out / "data_val", ref, rank, out / f"eval_{name}", max_targets=a.eval_targets,
                                 n_views=42, n_inplane=6, iterations=5)
        print(name, {k: round(v, 4) for k, v in results[name]["metrics"].items() if isinstance(v, float)})
    timings["evaluate"] = time.time() - t

    t = _stage("7/7 report")
    lines += _report_sections(out, lib, timings)
    lines += _ranker_section(train / "rank" / "metrics.jsonl")
    lines += _metrics_table(results, out)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print(f"\nreport: {(out / 'report.md').resolve()}")
    return 0


def _run(cmd: list[str]) -> None:
    import subprocess

    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])


def _export_untrained(out: Path, data_root: Path) -> None:
    """Randomly initialised small networks, exported like trained ones: the baseline of the report."""
    import hashlib

    import torch

    from posenet.export import export
    from posenet.models import create_model

    torch.manual_seed(0)
    manifest = hashlib.sha256(DatasetLayout(data_root).manifest.read_bytes()).hexdigest()
    for name, crop_ratio in (("refiner", 1.2), ("ranker", 1.1)):
        if not (out / name / "config.json").exists():
            export(create_model(f"{name}_small"), out / name, {"crop_ratio": crop_ratio, "normalisers": {},
                                                               "data_manifest_hash": manifest})


def _metrics_table(results: dict, out: Path) -> list[str]:
    keys = ["ADD-S_AUC", "ADD_AUC", "ADD_0.1d", "ADD-S_0.1d", "rot_err_deg_median", "trans_err_mm_median", "AR"]
    present = [k for k in keys if any(k in r["metrics"] for r in results.values())] or \
        sorted({k for r in results.values() for k in r["metrics"]})[:8]
    lines = ["", "## Evaluation on held-out objects", "",
             "| model | targets | " + " | ".join(present) + " |", "|---" * (len(present) + 2) + "|"]
    for name, r in results.items():
        vals = [r["metrics"].get(k) for k in present]
        lines.append(f"| {name} | {r['n_targets']} | " + " | ".join("-" if v is None else f"{v:.4g}" for v in vals) + " |")
    lines += ["", "Overlays (ground truth green, estimate magenta): `eval_trained/overlays/`, `eval_untrained/overlays/`.",
              "Learning curves: `train/refine/metrics.csv`, `train/rank/metrics.csv` (TensorBoard: `train/*/tb`)."]
    return lines


def _ranker_section(metrics_jsonl: Path) -> list[str]:
    """The ranker's held-out top-1 against chance, from the last validation row of its training run."""
    import json

    rows = [json.loads(x) for x in metrics_jsonl.read_text().splitlines() if x.strip()] \
        if metrics_jsonl.is_file() else []
    val = [r for r in rows if r.get("split") == "val" and "ranker_top1" in r]
    if not val:
        return ["", "## Ranker", "", "no validation row in `train/rank/metrics.jsonl`"]
    r = val[-1]
    return ["", "## Ranker (held-out objects, last validation)", "",
            f"top-1 {100 * r['ranker_top1']:.1f} % against chance {100 * r['ranker_chance']:.1f} % "
            f"({int(r.get('ranker_count', 0))} examples, step {r['step']}); Spearman "
            f"{r.get('ranker_spearman', float('nan')):.3f}. A short demo run is expected near chance: the ranker "
            "needs about a thousand steps to rise above it (docs/learning_result.md)."]


def _report_sections(out: Path, lib, timings: dict[str, float]) -> list[str]:
    import json

    lines = [f"- asset library: {len(lib)} assets ({len(lib.keys(originals_only=True))} originals), "
             f"{len(lib.categories())} categories: `{out / 'library'}`; sheet `assets_sheet.png`, "
             f"texture variants `textures_sheet.png`"]
    for split in ("train", "val"):
        m = json.loads(DatasetLayout(out / f"data_{split}").manifest.read_text())
        lines.append(f"- {split} dataset: {m['counts']} -> `{out / f'data_{split}'}`")
    lines += ["", "| stage | seconds |", "| --- | --- |"] + [f"| {k} | {v:.0f} |" for k, v in timings.items()]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
