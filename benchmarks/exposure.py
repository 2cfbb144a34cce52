"""Exposure and scale of the generate presets: blown-out pixels, object sizes and occlusion, before and after.

    python benchmarks/exposure.py --assets LIB [--presets fast,paper] [--scenes 20] [--workers 2]
                                  [--paper-size 320x240] [--keep DIR]

For each preset two datasets of the same scenes (same seed) are generated in this run: ``before``, the preset
as it was before tone mapping and the fast preset's new scale (:data:`BEFORE` holds those overrides), and
``after``, the preset as it is. RGB is written as PNG for the measurement, so no JPEG ringing moves a value
off 255. Per image: the share of clipped pixels (some channel at 255) and of white ones (all three at 255);
per instance with a visible pixel: the larger side of its amodal box (BOP box, + 1: pixels across) and the
square root of ``px_count_all``, its visible fraction and its occluded share inside the image
(1 - px_count_visib / amodal pixels in the image, so truncation at the border does not count).

``--paper-size`` renders the paper preset smaller (focal length scales with the width, so object sizes in
pixels scale by the same factor; the clipped share does not depend on it); ``full`` keeps 640x480.

Measured 2026-12-15 (2 shared cores, x86_64 VM, under load from other jobs; builtin library, defaults: 20 scenes
per row, seed 7, paper at 320x240), before -> after: clipped pixels median / p90, fast 35.3 % / 61.7 % ->
0.3 % / 2.9 %, paper 21.4 % / 43.0 % -> 0.5 % / 1.3 %; fast objects 54 -> 56 px across (median), 8 -> 12
shown per view, visib_fract median 0.95 -> 0.73, instances at least 25 % occluded 12 % -> 26 % (paper: 53 %);
fast seconds per scene x 1.99, paper x 1.03.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from datagen.generate import generate_dataset
from dataset.bop import read_bop_scene
from dataset.layout import DatasetLayout

BEFORE = {
    "paper": ["render.tone_mapping=standard", "render.auto_exposure=false", "render.exposure=[-0.7,0.7]"],
    "fast": ["render.tone_mapping=standard", "render.auto_exposure=false", "render.exposure=[-0.7,0.7]",
             "objects.count=[8,12]", "objects.size=[0.06,0.20]", "cameras.radius=[0.45,0.9]",
             "platform.size=[0.6,0.8]"],
}
"""Overrides that give each preset as it was before this benchmark's change (tone mapping, fast scale)."""


def measure(root: Path) -> dict:
    """The figures of one generated dataset (module docstring)."""
    layout = DatasetLayout(root)
    clipped, white, across, sqrt_all, visib, occluded, per_view = [], [], [], [], [], [], []
    for sid in layout.scene_ids():
        for view in read_bop_scene(layout.scene(sid)):
            rgb = view["rgb"]
            clipped.append(float((rgb == 255).any(axis=-1).mean()))
            white.append(float((rgb == 255).all(axis=-1).mean()))
            shown = [ins for ins in view["instances"] if ins["px_count_visib"] > 0]
            per_view.append(len(shown))
            for ins in shown:
                across.append(max(ins["bbox_obj"][2], ins["bbox_obj"][3]) + 1)
                sqrt_all.append(np.sqrt(ins["px_count_all"]))
                visib.append(ins["visib_fract"])
                occluded.append(1.0 - ins["px_count_visib"] / max(int(ins["mask"].sum()), 1))
    results = [json.loads(p.read_text()) for p in sorted(layout.results.glob("*.json"))]
    ok = [r for r in results if r.get("status") == "ok"]
    occluded = np.asarray(occluded)
    return {"images": len(clipped), "scenes": len(ok),
            "clipped_median": float(np.median(clipped)), "clipped_p90": float(np.percentile(clipped, 90)),
            "white_median": float(np.median(white)), "white_p90": float(np.percentile(white, 90)),
            "across_median": float(np.median(across)), "sqrt_area_median": float(np.median(sqrt_all)),
            "shown_per_view": float(np.median(per_view)), "visib_median": float(np.median(visib)),
            "occluded_median": float(np.median(occluded)), "occluded_25": float((occluded >= 0.25).mean()),
            "scene_s": float(np.mean([r["timing"]["total"] for r in ok])) if ok else float("nan")}


def run(assets: Path, preset: str, overrides: list[str], scenes: int, workers: int, keep: Path | None,
        name: str) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"bench_exposure_{name}_"))
    try:
        generate_dataset(out / "d", scenes, assets=assets, preset=preset, overrides=overrides, workers=workers,
                         seed=7, split=None, progress=False)
        return measure(out / "d")
    finally:
        if keep:
            shutil.copytree(out / "d", keep / name, dirs_exist_ok=True)
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--assets", type=Path, required=True)
    p.add_argument("--presets", default="fast,paper")
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--paper-size", default="320x240", help="WxH of the paper preset's images, or 'full'")
    p.add_argument("--keep", type=Path, default=None, help="copy the datasets here")
    a = p.parse_args()
    rows = []
    t0 = time.time()
    for preset in a.presets.split(","):
        common = ["render.rgb_format=png"]
        if preset == "paper" and a.paper_size != "full":
            w, h = (int(v) for v in a.paper_size.split("x"))
            common += [f"image.width={w}", f"image.height={h}"]
        for name, extra in (("before", BEFORE[preset]), ("after", [])):
            r = run(a.assets, preset, common + extra, a.scenes, a.workers, a.keep, f"{preset}_{name}")
            rows.append((preset, name, common, r))
            print(f"{preset} {name}: {r}", flush=True)
    print(f"\nmachine: {platform.node()}, {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
          f"{a.scenes} scenes per row, {a.workers} workers, seed 7; {time.time() - t0:.0f} s in all")
    head = ("| preset | presets of | image | images | clipped median | clipped p90 | white median | object px across "
            "(median) | sqrt(px_count_all) | objects shown / view | visib_fract median | occluded median | "
            ">= 25 % occluded | s / scene |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for preset, name, common, r in rows:
        size = next((o.split("=")[1] for o in common if o.startswith("image.width")), None)
        image = f"{size}x{next(o.split('=')[1] for o in common if o.startswith('image.height'))}" if size else "preset"
        print(f"| {preset} | {name} | {image} | {r['images']} | {r['clipped_median']:.1%} | {r['clipped_p90']:.1%} | "
              f"{r['white_median']:.1%} | {r['across_median']:.0f} | {r['sqrt_area_median']:.0f} | "
              f"{r['shown_per_view']:.0f} | {r['visib_median']:.2f} | {r['occluded_median']:.0%} | "
              f"{r['occluded_25']:.0%} | {r['scene_s']:.1f} |")
    for preset in a.presets.split(","):
        before, after = (r for p_, _, _, r in rows if p_ == preset)
        ratio = after["clipped_median"] / max(before["clipped_median"], 1e-9)
        print(f"{preset}: clipped median after / before = {ratio:.2f}, "
              f"object px across after / before = {after['across_median'] / before['across_median']:.2f}, "
              f"time per scene after / before = {after['scene_s'] / before['scene_s']:.2f}")


if __name__ == "__main__":
    main()
