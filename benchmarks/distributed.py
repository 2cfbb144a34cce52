"""Ray-distributed generation: images per hour against the number of Ray workers, and parallel efficiency.

    python benchmarks/distributed.py --assets LIB [--preset fast] [--scenes 4] [--workers 1,2] [--pool] [key=value ...]

Each row starts a local Ray instance with N CPUs (``ray.init(num_cpus=N)``) and warms its N worker
processes up (each imports the generator once); that start-up is reported apart and not counted. It then renders a fresh dataset of the same seed with one scene per shard, so that every
scene is its own chunk task, and one render thread per scene (``render.threads=1``), so that N workers means
N busy CPUs. Efficiency = (images/hour at N) / (N x images/hour at 1). ``--pool`` adds the local process pool
at the same worker counts for reference.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from datagen.generate import generate_dataset

FIXED = ["writer.scenes_per_shard=1", "render.threads=1"]


def run(assets: Path, preset: str, scenes: int, workers: int, overrides: list[str], scheduler: str) -> dict:
    from datagen.runs.distributed import import_ray, init_ray

    out = Path(tempfile.mkdtemp(prefix=f"bench_dist_{scheduler}{workers}_"))
    startup = 0.0
    try:
        if scheduler == "ray":
            t0 = time.time()
            init_ray("local", num_cpus=workers)
            _warm_up(import_ray(), workers)
            startup = time.time() - t0
        t0 = time.time()
        summary = generate_dataset(out, scenes, assets=assets, preset=preset, overrides=overrides + FIXED,
                                   workers=workers, seed=123, split=None, progress=False,
                                   ray="local" if scheduler == "ray" else None)
        wall = time.time() - t0
    finally:
        if scheduler == "ray":
            import_ray().shutdown()
        shutil.rmtree(out, ignore_errors=True)
    return {"scheduler": scheduler, "workers": workers, "scenes_ok": summary.done_now,
            "failed": len(summary.failed), "images": summary.images, "wall_s": wall, "startup_s": startup,
            "images_per_hour": summary.images / wall * 3600 if wall > 0 else 0.0}


def _import_generator(hold_s: float) -> None:
    import datagen.generate  # noqa: F401

    time.sleep(hold_s)  # keep the CPU so that the next warm-up task starts another worker process


def _warm_up(ray, workers: int) -> None:
    task = ray.remote(num_cpus=1)(_import_generator)
    ray.get([task.remote(1.0) for _ in range(workers)])


def table(rows: list[dict]) -> list[str]:
    lines = ["| scheduler | workers | scenes ok | images | wall s | start-up s | images/hour | speed-up | efficiency |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        base = next((b for b in rows if b["scheduler"] == r["scheduler"] and b["workers"] == 1), None)
        speed = r["images_per_hour"] / base["images_per_hour"] if base and base["images_per_hour"] else float("nan")
        lines.append(f"| {r['scheduler']} | {r['workers']} | {r['scenes_ok']} | {r['images']} | {r['wall_s']:.1f} | "
                     f"{r['startup_s']:.1f} | {r['images_per_hour']:.0f} | {speed:.2f} | {speed / r['workers']:.2f} |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--assets", type=Path, required=True)
    p.add_argument("--preset", default="fast")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--workers", default="1,2")
    p.add_argument("--pool", action="store_true", help="also time the local process pool")
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    counts = [int(w) for w in a.workers.split(",")]
    rows = [run(a.assets, a.preset, a.scenes, n, a.overrides, "ray") for n in counts]
    if a.pool:
        rows += [run(a.assets, a.preset, a.scenes, n, a.overrides, "pool") for n in counts]
    print(f"\nmachine: {os.cpu_count()} cores; preset {a.preset}; {a.scenes} scenes per row; "
          f"overrides {a.overrides + FIXED}")
    print("\n".join(table(rows)))


if __name__ == "__main__":
    main()
