"""The whole chain on the built-in defaults, small enough for a 2-core laptop.

    python pipelines/demo.py --out demo_out          (what `make demo` runs)

Stages (each resumes if re-run): built-in asset library -> texture variants -> a small dataset (fast preset)
-> contact sheets -> report. Every stage's output stays in --out; the report is OUT/report.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path[0] = str(Path(__file__).resolve().parents[1])  # repo root, not pipelines/ (inspect.py would shadow the stdlib)


def _stage(name: str):
    print(f"\n=== {name} ===", flush=True)
    return time.time()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--assets-limit", type=int, default=40, help="built-in assets to prepare (all: 272)")
    p.add_argument("--variants", type=int, default=2, help="texture variants per asset")
    p.add_argument("--train-scenes", type=int, default=6)
    p.add_argument("--val-scenes", type=int, default=2)
    p.add_argument("--workers", type=int, default=None)
    a = p.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    lines: list[str] = ["# Demo report", ""]

    t = _stage("1/4 asset library (built-in: pybullet_data meshes + procedural objects)")
    from datagen.assets import Library, build_library
    from datagen.assets.sheet import asset_sheet

    lib_dir = out / "library"
    summary = build_library("builtin", lib_dir, limit=a.assets_limit, workers=a.workers)
    print("\n".join(summary.lines()))
    timings["assets"] = time.time() - t

    t = _stage("2/4 texture variants (template LLM -> procedural textures)")
    from textures import augment_library, contact_sheet, load_config

    tex = augment_library(lib_dir, load_config([f"variants={a.variants}"] +
                                               ([f"workers={a.workers}"] if a.workers else [])))
    print(tex.format())
    lib = Library.open(lib_dir)
    asset_sheet(lib, out / "assets_sheet.png", keys=lib.keys(originals_only=True))
    contact_sheet(lib, lib.keys(originals_only=True)[:6], out / "textures_sheet.png")
    timings["textures"] = time.time() - t

    t = _stage("3/4 dataset (Blender, fast preset): train and val scenes")
    from datagen.generate import generate_dataset

    for split, n in (("train", a.train_scenes), ("val", a.val_scenes)):
        s = generate_dataset(out / f"data_{split}", n, assets=lib_dir, preset="fast", workers=a.workers,
                             seed=0 if split == "train" else 1, split=split)
        print("\n".join(s.lines()))
    timings["generate"] = time.time() - t

    t = _stage("4/4 report")
    lines += _report_sections(out, lib, timings)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print(f"\nreport: {(out / 'report.md').resolve()}")
    return 0


def _report_sections(out: Path, lib, timings: dict[str, float]) -> list[str]:
    import json

    lines = [f"- asset library: {len(lib)} assets ({len(lib.keys(originals_only=True))} originals), "
             f"{len(lib.categories())} categories: `{out / 'library'}`; sheet `assets_sheet.png`, "
             f"texture variants `textures_sheet.png`"]
    for split in ("train", "val"):
        m = json.loads((out / f"data_{split}" / "dataset.json").read_text())
        lines.append(f"- {split} dataset: {m['counts']} -> `{out / f'data_{split}'}`")
    lines += ["", "| stage | seconds |", "| --- | --- |"] + [f"| {k} | {v:.0f} |" for k, v in timings.items()]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
