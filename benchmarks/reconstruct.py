"""Model-free reconstruction: seconds per object and per step, and mesh error against steps.

    python benchmarks/reconstruct.py --refs DIR [--steps 250,500,1000,1500] [--devices cpu,cuda] [--threads 2]
                                     [--from-scratch] [--save OUT]
    python benchmarks/reconstruct.py --assets LIB --asset KEY [--views 16] [...]   # make the references first

DIR is a reference folder with ``true_model.ply`` (``pipelines/make_references.py`` writes both). Per device, one
field is trained for the largest step count (the default settings otherwise, as ``pipelines/reconstruct.py``), and
at every listed step count the mesh is extracted and coloured from it as a reconstruction would be at that point
(the learning rate then is the longer run's: an earlier row is not a shorter run; ``--from-scratch`` trains each
count from scratch instead). The last row is exactly a default reconstruction. The table gives wall and CPU
seconds for the whole object up to that step (views, cube, field, mesh, colours; the other rows' mesh
extraction is not counted) and per training step, the symmetric Chamfer distance to the true mesh (and as a
share of its diameter), the diameter error and the median colour error. The machine (CPU model, cores, torch
threads, the load average before the run, GPU) is printed first: on a shared machine, compare rows of one run
only. Rows are printed as their step is reached. ``--save OUT`` writes each row's reconstruction to
``OUT/{device}_{steps}`` as ``pipelines/reconstruct.py`` would (a ModelFreeObject folder).
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

import numpy as np
import torch
import trimesh

from dataset.models import mesh_diameter
from posenet.modelfree import (MAX_VIEWS, FieldSettings, Reconstruction, chamfer, color_error, color_vertices,
                               extract_mesh, fit_field, fused_points, new_field, normaliser, read_references,
                               select_views)


def machine() -> str:
    """The CPU, cores, torch threads, GPU and load average, as one line."""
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
    p.add_argument("--from-scratch", action="store_true", help="train every step count from scratch")
    p.add_argument("--save", type=Path, default=None, help="write each row's reconstruction under this folder")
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
    print(f"machine: {machine()}")
    print(f"object: {refs_dir} ({len(refs)} views of {refs.shape[1]}x{refs.shape[0]}), true diameter "
          f"{1000 * d_true:.1f} mm, voxel {a.voxel_mm} mm")
    print()
    head = ("| device | steps | object s (wall) | object s (CPU) | field ms/step (wall) | Chamfer mm | Chamfer % diam "
            "| diameter err % | colour err |")
    print(head)
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    counts = sorted({int(s) for s in a.steps.split(",")})
    for device in [d for d in a.devices.split(",") if d]:
        def report(r: dict, device: str = device) -> None:
            rec = r["reconstruction"]
            v, f, colors = rec.vertices, rec.faces, rec.colors
            cd = chamfer(v, f, tv, tf)
            derr = abs(mesh_diameter(v) - d_true) / d_true
            cerr = color_error(refs, v, f, colors)
            print(f"| {device} | {r['step']} | {r['wall']:.1f} | {r['cpu']:.1f} | {1000 * r['fit'] / r['step']:.0f} | "
                  f"{1000 * cd:.2f} | {100 * cd / d_true:.2f} | {100 * derr:.2f} | {cerr:.3f} |", flush=True)
            if a.save is not None:
                from inference import ModelFreeObject

                out = a.save / f"{device}_{r['step']}"
                ModelFreeObject.from_reconstruction(rec, refs).save(out)

        voxel = a.voxel_mm / 1000.0
        if a.from_scratch:
            for n in counts:
                _checkpointed(refs, FieldSettings(steps=n), voxel, device, [n], report)
        else:
            _checkpointed(refs, FieldSettings(steps=counts[-1]), voxel, device, counts, report)
    if a.save is not None:
        print(f"reconstructions in {a.save}/DEVICE_STEPS (pipelines/reconstruct.py's folder)")
    return 0


def _checkpointed(refs, settings: FieldSettings, voxel: float, device: str, checkpoints: list[int], report
                  ) -> None:
    """One reconstruction of ``refs`` (as ``posenet.modelfree.reconstruct``), its mesh extracted and coloured after
    each of ``checkpoints`` steps and passed to ``report({step, wall, cpu, fit, reconstruction})`` at once (seconds
    up to that step: views, cube, field, this mesh and its colours, not the earlier checkpoints' meshes nor the
    reports; ``fit`` the field's share; ``reconstruction`` a :class:`Reconstruction` of the field at that step,
    its history so far)."""
    t0, c0 = time.perf_counter(), time.process_time()
    used = select_views(refs, MAX_VIEWS)
    norm = normaliser(fused_points(used))
    field = new_field(settings)
    excluded = {"wall": 0.0, "cpu": 0.0}
    history: list[dict] = []
    t_fit0 = time.perf_counter()

    def at_step(step: int, _total: int, losses: dict) -> None:
        if step % 50 == 0:
            history.append({"step": step, **losses})
        if step not in checkpoints:
            return
        t1, c1 = time.perf_counter(), time.process_time()
        fit = t1 - t_fit0 - excluded["wall"]
        v, f, used_voxel = extract_mesh(field, norm, used, voxel, settings.truncation)
        colors, seen = color_vertices(v, f, used, field, norm)
        t2, c2 = time.perf_counter(), time.process_time()
        rec = Reconstruction(v, f, colors, seen, used_voxel, norm, field, settings, list(history),
                             used.view_ids, {"fit": fit, "mesh_and_color": t2 - t1,
                                             "total": t2 - t0 - excluded["wall"]})
        report({"step": step, "wall": t2 - t0 - excluded["wall"], "cpu": c2 - c0 - excluded["cpu"], "fit": fit,
                "reconstruction": rec})
        excluded["wall"] += time.perf_counter() - t1
        excluded["cpu"] += time.process_time() - c1

    fit_field(used, norm, settings, device, at_step, field=field)


if __name__ == "__main__":
    raise SystemExit(main())
