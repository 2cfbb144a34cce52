"""Model-free reconstruction: seconds per object and per step, and mesh error against steps.

    python benchmarks/reconstruct.py --refs DIR [--steps 250,500,1000,1500] [--devices cpu,cuda] [--threads 2]
    python benchmarks/reconstruct.py --assets LIB --asset KEY [--views 16] [...]   # make the references first

DIR is a reference folder with ``true_model.ply`` (``pipelines/make_references.py`` writes both). For every step
count and device the field is trained from scratch and the mesh extracted and coloured; the table gives wall and
CPU seconds for the whole object and per training step, the symmetric Chamfer distance to the true mesh (and as a
share of its diameter), the diameter error and the median colour error. The machine (CPU model, cores, torch
threads, the load average before the run, GPU) is printed first: on a shared machine, compare rows of one run only.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import trimesh  # noqa: E402

from dataset.models import mesh_diameter  # noqa: E402
from posenet.modelfree import FieldSettings, chamfer, color_error, read_references, reconstruct  # noqa: E402


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads, "
            f"GPU: {gpu}, load average before the run: {load}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--refs", type=Path, default=None, help="reference folder with true_model.ply")
    p.add_argument("--assets", type=Path, default=None, help="make references from this library ...")
    p.add_argument("--asset", default=None, help="... of this asset")
    p.add_argument("--views", type=int, default=16)
    p.add_argument("--steps", default="250,500,1000,1500", help="comma-separated step counts")
    p.add_argument("--devices", default="cpu" + (",cuda" if torch.cuda.is_available() else ""))
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--voxel-mm", type=float, default=2.0)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    refs_dir = a.refs
    if refs_dir is None:
        if a.assets is None or a.asset is None:
            p.error("give --refs DIR, or --assets LIB --asset KEY")
        from datagen.references import make_references

        refs_dir = Path(tempfile.mkdtemp(prefix="refs_")) / a.asset
        t0 = time.perf_counter()
        make_references(refs_dir, a.assets, a.asset, a.views, overrides=["image.width=320", "image.height=240"])
        print(f"references: {refs_dir} ({time.perf_counter() - t0:.0f} s with Blender)")
    refs = read_references(refs_dir)
    true = trimesh.load(refs_dir / "true_model.ply", force="mesh", process=False)
    tv, tf = np.asarray(true.vertices), np.asarray(true.faces)
    d_true = mesh_diameter(tv)
    print(f"machine: {_machine()}")
    print(f"object: {refs_dir} ({len(refs)} views of {refs.shape[1]}x{refs.shape[0]}), true diameter "
          f"{1000 * d_true:.1f} mm, voxel {a.voxel_mm} mm")
    print()
    head = ("| device | steps | object s (wall) | object s (CPU) | field ms/step (wall) | Chamfer mm | Chamfer % diam "
            "| diameter err % | colour err |")
    print(head)
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for device in [d for d in a.devices.split(",") if d]:
        for steps in [int(s) for s in a.steps.split(",")]:
            t0, c0 = time.perf_counter(), time.process_time()
            rec = reconstruct(refs, FieldSettings(steps=steps), voxel=a.voxel_mm / 1000.0, device=device)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            cd = chamfer(rec.vertices, rec.faces, tv, tf)
            derr = abs(mesh_diameter(rec.vertices) - d_true) / d_true
            cerr = color_error(refs, rec.vertices, rec.faces, rec.colors)
            print(f"| {device} | {steps} | {wall:.1f} | {cpu:.1f} | {1000 * rec.timings['fit'] / steps:.0f} | "
                  f"{1000 * cd:.2f} | {100 * cd / d_true:.2f} | {100 * derr:.2f} | {cerr:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
