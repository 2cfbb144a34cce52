"""Scene generation speed: seconds per scene by stage, the share of wall time that is not path tracing,
and images per hour at several worker counts.

    python benchmarks/generate.py --assets LIB [--preset paper|fast] [--scenes 4] [--workers 1,2] [key=value ...]

Each worker count renders its own fresh dataset (same seed), so the numbers are comparable.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from datagen.generate import generate_dataset  # noqa: E402
from dataset.layout import DatasetLayout  # noqa: E402

STAGES = ("build", "physics", "render", "render_other", "labels", "write")


def run(assets: Path, preset: str, scenes: int, workers: int, overrides: list[str], keep: Path | None) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"bench_gen_w{workers}_"))
    try:
        t0 = time.time()
        summary = generate_dataset(out, scenes, assets=assets, preset=preset, overrides=overrides, workers=workers,
                                   seed=123, split=None, progress=False)
        wall = time.time() - t0
        results = [json.loads(p.read_text()) for p in sorted(DatasetLayout(out).results.glob("*.json"))]
        ok = [r for r in results if r.get("status") == "ok"]
        stages = {k: float(np.mean([r["timing"][k] for r in ok])) for k in STAGES} if ok else {}
        per_scene_wall = float(np.mean([r["wall_s"] for r in ok])) if ok else float("nan")
        images = sum(len(r["instances_per_view"]) for r in ok)
        return {"workers": workers, "scenes_ok": len(ok), "failed": len(summary.failed), "wall_s": wall,
                "scene_wall_s": per_scene_wall, "stages": stages, "images_per_hour": images / wall * 3600,
                "objects": float(np.mean([r["n_objects"] for r in ok])) if ok else 0}
    finally:
        if keep:
            shutil.copytree(out, keep / out.name, dirs_exist_ok=True)
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--assets", type=Path, required=True)
    p.add_argument("--preset", default="paper")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--workers", default="1,2")
    p.add_argument("--keep", type=Path, default=None, help="copy the datasets here")
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    rows = [run(a.assets, a.preset, a.scenes, int(w), a.overrides, a.keep) for w in a.workers.split(",")]
    print(f"\nmachine: {os.cpu_count()} cores; preset {a.preset}; {a.scenes} scenes per row; overrides {a.overrides}")
    head = "| workers | scenes ok | objects | scene wall s | " + " | ".join(STAGES) + " | not path tracing | images/hour |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        st = r["stages"]
        not_pt = 1 - st.get("render", 0) / r["scene_wall_s"] if st else float("nan")
        print(f"| {r['workers']} | {r['scenes_ok']} | {r['objects']:.0f} | {r['scene_wall_s']:.1f} | "
              + " | ".join(f"{st.get(k, float('nan')):.2f}" for k in STAGES)
              + f" | {not_pt:.0%} | {r['images_per_hour']:.0f} |")
    base = rows[0]["images_per_hour"] / rows[0]["workers"]
    for r in rows[1:]:
        print(f"parallel efficiency at {r['workers']} workers: {r['images_per_hour'] / (base * r['workers']):.0%}")


if __name__ == "__main__":
    main()
