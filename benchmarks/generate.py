"""Scene generation speed and physics quality, this code against a baseline, side by side in one run.

    python benchmarks/generate.py --assets LIB [--preset paper|fast] [--scenes 4] [--workers 1] [--seed 123]
        [--baseline "KEY=VALUE ..."] [--baseline-assets LIB0] [--baseline-code DIR] [--quality]
        [--repeat N] [--libraries] [KEY=VALUE ...]

Each row generates its own fresh dataset (same seed, same scene ids) in a child process, one row after the
other on the same machine, and prints per scene: seconds by stage (build, physics, path tracing, the rest of
rendering, labels, write, and ``other``: the rest, such as a worker's start, imports and library loading, which
its first scene carries), the share of the
scene's wall time that is not path tracing, the share of the worker's CPU time that is not (what matters when
several workers share the cores: one worker's single-threaded physics then overlaps another's rendering),
physics CPU-seconds per simulated second, hulls per scene, the share of scenes that reached the rest
thresholds, scenes that failed, and images per hour, with the CPU-seconds per scene outside path tracing
(``cpu_total - render_cpu``: what a GPU node's cores still do) and in all; then how many scenes a worker
process rendered and its peak memory; then the ratios of this code's row to the baseline's.

CPU-seconds on a shared or virtual machine drift by a quarter between runs: ``--repeat N`` runs both rows N
times in alternating order (this, baseline, baseline, this, ...), pools each row's scenes into its table row and
prints the ratio of each repeat, so that a drift of the machine's speed falls on both rows alike.

The baseline row is this code with the ``--baseline`` overrides unless ``--baseline-code DIR`` names another
source tree (e.g. ``git archive <commit> | tar -x -C DIR``: the code as it was), which then runs the baseline
row, workers included; ``--baseline-assets`` gives it its own library (e.g. one built by that code). A
baseline that does not record physics CPU time is shown with its physics wall time (marked ``*``).

``--quality`` also checks the settled scenes with the full meshes of ``models/``: objects below the platform or
outside the walls, and the interpenetration depth of every pair of objects whose boxes overlap (p99 and max,
mm; vertices of one inside the other, a sample of 400 per object). ``--libraries`` also times building the
built-in library (all 272 assets) and the demo's (its first 40), each with an empty decomposition cache, and
the built-in library again into a new folder with that cache filled (a second library of the same meshes),
for this code (and the baseline code when given).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("build", "physics", "render", "render_other", "labels", "write")
"""Timing keys of a scene result; ``render`` is Cycles' own time (path tracing, BVH, denoising)."""

_GENERATE = """
import json, sys, time
from datagen.generate import generate_dataset
from dataset.layout import DatasetLayout
a = json.loads(sys.argv[1])
t0 = time.time()
s = generate_dataset(a["out"], a["scenes"], assets=a["assets"], preset=a["preset"], overrides=a["overrides"],
                     workers=a["workers"], seed=a["seed"], split=None, progress=False)
wall = time.time() - t0
results = [json.loads(p.read_text()) for p in sorted(DatasetLayout(a["out"]).results.glob("*.json"))]
print("RESULT " + json.dumps({"wall": wall, "failed": {str(k): v for k, v in s.failed.items()}, "results": results}))
"""

_BUILD = """
import json, sys, time
from assets.build import build_library
a = json.loads(sys.argv[1])
kw = {"hull_cache": a["cache"]} if a["cache"] is not None else {}
t0 = time.time()
try:
    s = build_library("builtin", a["out"], limit=a["limit"], workers=a["workers"], progress=False, **kw)
except TypeError:  # code without a decomposition cache
    s = build_library("builtin", a["out"], limit=a["limit"], workers=a["workers"], progress=False)
print("RESULT " + json.dumps({"wall": time.time() - t0, "added": s.added, "rejected": len(s.rejected)}))
"""


def _child(code_root: Path, program: str, args: dict) -> dict:
    """Run ``program`` with ``args`` in a child Python whose imports come from ``code_root``."""
    env = dict(os.environ, PYTHONPATH=str(code_root))
    done = subprocess.run([sys.executable, "-c", program, json.dumps(args)], cwd=str(code_root), env=env,
                          capture_output=True, text=True)
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"benchmark child in {code_root} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")


def run_row(name: str, code_root: Path, assets: Path, preset: str, scenes: int, workers: int, seed: int,
            overrides: list[str], quality: bool) -> dict:
    """Generate ``scenes`` scenes with ``code_root`` and summarise them (and check them, with ``quality``)."""
    out = Path(tempfile.mkdtemp(prefix=f"bench_gen_{name}_")) / "d"
    try:
        r = _child(code_root, _GENERATE, {"out": str(out), "scenes": scenes, "assets": str(assets), "preset": preset,
                                          "overrides": overrides, "workers": workers, "seed": seed})
        ok = [x for x in r["results"] if x.get("status") == "ok"]
        row = summarise(name, code_root, overrides, ok, r["failed"], r["wall"])
        if quality and ok:
            row["quality"] = check_quality(out, ok)
        return row
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)


def summarise(name: str, code_root: Path, overrides: list[str], ok: list[dict], failed: dict, wall: float) -> dict:
    """A row of the table from the results of the scenes that went well (``ok``), those that ``failed`` and the
    run's ``wall`` seconds (summed over repeats)."""
    row = {"name": name, "code": str(code_root), "overrides": overrides, "scenes_ok": len(ok),
           "failed": failed, "wall_s": wall, "results": ok}
    if ok:
        st = {k: float(np.mean([x["timing"].get(k, 0.0) for x in ok])) for k in STAGES}
        scene_wall = float(np.mean([x["wall_s"] for x in ok]))
        st["other"] = scene_wall - sum(st.values())
        cpu = [x["timing"].get("physics_cpu") for x in ok]
        row["physics_cpu_measured"] = all(c is not None for c in cpu)
        phys = [c if c is not None else x["timing"]["physics"] for c, x in zip(cpu, ok)]
        simulated = [x["physics"]["seconds"] for x in ok]
        row.update(stages=st, scene_wall_s=scene_wall, physics_cpu_s=float(np.mean(phys)),
                   simulated_s=float(np.mean(simulated)),
                   cpu_per_simulated_s=float(np.sum(phys) / max(np.sum(simulated), 1e-9)),
                   settled=float(np.mean([bool(x["physics"]["settled"]) for x in ok])),
                   objects=float(np.mean([x["n_objects"] for x in ok])),
                   hulls=float(np.mean([x["physics"].get("hulls", float("nan")) for x in ok])),
                   not_path_tracing=1.0 - st["render"] / scene_wall,
                   cpu_not_path_tracing=_cpu_share(ok), cpu_s_not_path_tracing=_cpu_outside(ok),
                   cpu_s_total=float(np.mean([x["timing"].get("cpu_total", float("nan")) for x in ok])),
                   images_per_hour=sum(len(x["instances_per_view"]) for x in ok) / wall * 3600,
                   devices=sorted({x.get("render_device", "CPU") for x in ok}),
                   peak_rss_mb=max((x["timing"].get("max_rss_mb", 0.0) for x in ok), default=0.0) or None,
                   scenes_per_worker=max((x.get("worker", {}).get("scene", 1) for x in ok), default=1))
    return row


def merged(rows: list[dict]) -> dict:
    """One row of the repeats ``rows`` of the same code and overrides: their scenes together (quality: the
    first repeat's; the same seed settles the same piles)."""
    first = rows[0]
    failed = {f"{i}:{k}": v for i, r in enumerate(rows) for k, v in r["failed"].items()}
    row = summarise(first["name"], Path(first["code"]), first["overrides"], [x for r in rows for x in r["results"]],
                    failed, sum(r["wall_s"] for r in rows))
    if "quality" in first:
        row["quality"] = first["quality"]
    return row


def _cpu_outside(results: list[dict]) -> float | None:
    """Mean CPU-seconds of a scene's worker not spent path tracing (``cpu_total - render_cpu``: physics, labels,
    build, write, the rest of rendering, a worker's start in its first scene); None for code that does not
    record them."""
    cpu = [(x["timing"].get("render_cpu"), x["timing"].get("cpu_total")) for x in results]
    if any(r is None or t is None for r, t in cpu):
        return None
    return float(np.mean([t - r for r, t in cpu]))


def _cpu_share(results: list[dict]) -> float | None:
    """Share of the workers' CPU time (imports and Cycles' threads included) not spent path tracing; None for
    code that does not record it."""
    cpu = [(x["timing"].get("render_cpu"), x["timing"].get("cpu_total")) for x in results]
    if any(r is None or t is None for r, t in cpu):
        return None
    return 1.0 - sum(r for r, _ in cpu) / max(sum(t for _, t in cpu), 1e-9)


def check_quality(out: Path, results: list[dict], per_object: int = 400) -> dict:
    """Containment and pairwise interpenetration of the settled objects, with the full models (see module)."""
    from datagen.pile_check import closed_models, depth_into, settled_pile

    rng = np.random.default_rng(0)
    models = closed_models(out)
    depths, below, outside = [], 0, 0
    for res in results:
        world, half = settled_pile(out, res, models)
        for m in world:
            below += int(m.vertices[:, 2].min() < -2e-3)
            outside += int(np.abs(m.vertices[:, :2]).max() > half + 0.02)
        for i, a in enumerate(world):
            sample = a.vertices[rng.choice(len(a.vertices), min(per_object, len(a.vertices)), replace=False)]
            for j, b in enumerate(world):
                if i == j or not b.is_watertight:
                    continue
                lo, hi = b.bounds
                inside_box = np.all((sample >= lo) & (sample <= hi), axis=1)
                if not inside_box.any():
                    continue
                depths.append(max(0.0, depth_into(b, sample[inside_box])))
    d = np.asarray(depths) * 1000
    return {"below": below, "outside": outside, "pairs": len(d),
            "penetration_p99_mm": float(np.percentile(d, 99)) if len(d) else 0.0,
            "penetration_max_mm": float(d.max()) if len(d) else 0.0}


def time_libraries(name: str, code_root: Path, workers: int) -> list[dict]:
    """Seconds to build the built-in library, the demo's 40 assets (empty cache each) and the built-in library
    again with the cache filled."""
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix=f"bench_lib_{name}_"))
    try:
        for what, limit, cache in (("demo library (40 assets)", 40, tmp / "cache_demo"),
                                   ("built-in library (272 assets)", None, tmp / "cache_full"),
                                   ("built-in library again, cache filled", None, tmp / "cache_full")):
            r = _child(code_root, _BUILD, {"out": str(tmp / f"lib_{len(rows)}"), "limit": limit, "workers": workers,
                                           "cache": str(cache)})
            rows.append({"name": name, "what": what, **r})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.1%}"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _load() -> str:
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average unknown"


def print_rows(rows: list[dict], args) -> None:
    print(f"\nmachine: {platform.node()}, {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
          f"{_load()}; preset {args.preset}, {args.scenes} scenes per row and repeat, {args.repeat} repeat(s), "
          f"{args.workers} worker(s), seed {args.seed}")
    head = ("| row | scenes ok | failed | objects | hulls | scene wall s | " + " | ".join(STAGES) +
            " | other | not path tracing | CPU not path tracing | CPU-s not path tracing | CPU-s total |"
            " physics CPU-s / simulated s | simulated s | settled | images/hour |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        if not r["scenes_ok"]:
            print(f"| {r['name']} | 0 | {len(r['failed'])} | " + " | ".join(["-"] * (head.count("|") - 4)) + " |")
            continue
        st = r["stages"]
        star = "" if r["physics_cpu_measured"] else "*"
        print(f"| {r['name']} | {r['scenes_ok']} | {len(r['failed'])} | {r['objects']:.0f} | {r['hulls']:.0f} | "
              f"{r['scene_wall_s']:.1f} | " + " | ".join(f"{st[k]:.2f}" for k in STAGES) +
              f" | {st['other']:.2f} | {r['not_path_tracing']:.1%} | {_pct(r['cpu_not_path_tracing'])} | "
              f"{_num(r['cpu_s_not_path_tracing'])} | {r['cpu_s_total']:.2f} | {r['cpu_per_simulated_s']:.2f}{star} | "
              f"{r['simulated_s']:.2f} | {r['settled']:.0%} | {r['images_per_hour']:.0f} |")
    for r in rows:
        rss = r.get("peak_rss_mb")
        memory = (f"; a worker rendered up to {r['scenes_per_worker']} scenes, peak memory {rss:.0f} MB"
                  if rss else "")
        print(f"{r['name']}: code {r['code']}, overrides {r['overrides'] or 'none'}, render devices "
              f"{', '.join(r.get('devices', [])) or '-'}{memory}")
        for sid, reason in sorted(r["failed"].items()):
            print(f"  failed scene {sid}: {reason}")
    if any("quality" in r for r in rows):
        print("\n| row | objects below the platform | outside the walls | touching pairs | "
              "interpenetration p99 mm | max mm |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            q = r.get("quality")
            if q:
                print(f"| {r['name']} | {q['below']} | {q['outside']} | {q['pairs']} | "
                      f"{q['penetration_p99_mm']:.2f} | {q['penetration_max_mm']:.2f} |")
    if len(rows) == 2 and all(r["scenes_ok"] for r in rows):
        this, base = rows
        cpu = (f"physics CPU-s per scene {base['physics_cpu_s'] / this['physics_cpu_s']:.2f}x cheaper "
               f"({base['physics_cpu_s']:.2f} -> {this['physics_cpu_s']:.2f}); per simulated second "
               f"{base['cpu_per_simulated_s'] / this['cpu_per_simulated_s']:.2f}x; "
               if base["physics_cpu_measured"] and this["physics_cpu_measured"] else "")
        print(f"\nthis / baseline: physics wall s per scene "
              f"{base['stages']['physics'] / this['stages']['physics']:.2f}x cheaper "
              f"({base['stages']['physics']:.2f} -> {this['stages']['physics']:.2f}); {cpu}build "
              f"{base['stages']['build'] / max(this['stages']['build'], 1e-9):.2f}x; images/hour "
              f"{this['images_per_hour'] / base['images_per_hour']:.2f}x; not path tracing "
              f"{base['not_path_tracing']:.1%} -> {this['not_path_tracing']:.1%} of the wall time, "
              f"{_pct(base['cpu_not_path_tracing'])} -> {_pct(this['cpu_not_path_tracing'])} of the CPU time")
        a, b = this["cpu_s_not_path_tracing"], base["cpu_s_not_path_tracing"]
        if a is not None and b is not None:
            print(f"CPU-seconds per scene not path tracing: {b:.2f} -> {a:.2f} ({a / b:.2f} of the baseline's; "
                  f"goal: at most 0.50)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--assets", type=Path, required=True)
    p.add_argument("--preset", default="paper")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--baseline", default=None, help="overrides of the baseline row, one string (e.g. today's values)")
    p.add_argument("--baseline-assets", type=Path, default=None, help="the baseline row's library (default --assets)")
    p.add_argument("--baseline-code", type=Path, default=None, help="a source tree that runs the baseline row")
    p.add_argument("--quality", action="store_true", help="check containment and interpenetration (slow)")
    p.add_argument("--repeat", type=int, default=1,
                   help="run the rows this many times, alternating their order; the table pools the repeats")
    p.add_argument("--libraries", action="store_true", help="also time the built-in and demo library builds")
    p.add_argument("overrides", nargs="*", help="overrides of this code's row")
    a = p.parse_args()
    baseline = a.baseline is not None or a.baseline_code is not None or a.baseline_assets is not None
    rows_of = {"this": (ROOT, a.assets, a.overrides)}  # name -> (code, library, overrides)
    if baseline:
        rows_of["baseline"] = ((a.baseline_code or ROOT).resolve(), a.baseline_assets or a.assets,
                               shlex.split(a.baseline or ""))
    runs = {name: [] for name in rows_of}
    for i in range(a.repeat):
        for name in list(rows_of) if i % 2 == 0 else list(rows_of)[::-1]:  # this, baseline, baseline, this, ...
            code, assets, overrides = rows_of[name]
            runs[name].append(run_row(name, code, assets, a.preset, a.scenes, a.workers, a.seed, overrides,
                                      a.quality and i == 0))
    rows = [merged(v) for v in runs.values() if v]
    print_rows(rows, a)
    if a.repeat > 1 and len(rows) == 2:
        ratios = [t["cpu_s_not_path_tracing"] / b["cpu_s_not_path_tracing"]
                  for t, b in zip(runs["this"], runs["baseline"])
                  if t.get("cpu_s_not_path_tracing") and b.get("cpu_s_not_path_tracing")]
        print("CPU-seconds not path tracing, this / baseline, repeat by repeat: "
              + ", ".join(f"{x:.2f}" for x in ratios))
    if a.libraries:
        libs = time_libraries("this", ROOT, 2)
        if a.baseline_code:
            libs += time_libraries("baseline", a.baseline_code.resolve(), 2)
        print(f"\nasset library builds, 2 worker processes; {_load()}")
        print("| code | library | seconds | added | rejected |")
        print("|---|---|---|---|---|")
        for r in libs:
            print(f"| {r['name']} | {r['what']} | {r['wall']:.0f} | {r['added']} | {r['rejected']} |")
    print(f"\nfinished {time.strftime('%Y-%m-%d %H:%M:%S')}; {_load()}")


if __name__ == "__main__":
    main()
