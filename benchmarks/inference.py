"""Latency of pose estimation (register) by stage, and tracking rate, for the small, paper and imported
FoundationPose networks.

Randomly initialised networks are exported (``posenet.export``) and loaded back with
``PoseEstimator.from_pretrained``: timing does not depend on the weights. ``foundationpose`` is the released
networks' layout (paper size, 160 x 160) written as released runs (``model_best.pth`` + ``config.yml``, random
weights) and imported with ``posenet.released.import_foundationpose``, so it runs the ``foundationpose``
profile: 42 views x 6 in-plane = 252 hypotheses x 5 iterations (``--fp-grid``, on every device) and 2
refiner iterations per tracked frame. The scene is a 640x480 RGB-D frame of a ~12 cm vertex-coloured object
(3k faces) 0.6 m away, rendered with the project's renderer; tracking follows it (and copies of it, for several
objects) along a smooth path.

register: one warm-up call (one batch of hypotheses, one iteration), then ``--repeats`` timed calls; the
table gives the median seconds of the three stages (hypotheses = depth filters + translation + rotation grid; refine = renders,
crops and refiner steps over all hypotheses and iterations; select = renders, crops and the
ranker over all hypotheses) and the total. Where the grid is smaller than the paper's 42 x 12 x 5
(``--cpu-paper-grid``, since the paper network needs minutes per object on a laptop CPU), the
last column extrapolates linearly in the number of hypotheses: refine and select scale with it,
hypotheses does not.

The ``ms/hyp-it`` column is refine seconds per hypothesis and iteration, which does not depend on the
grid; ``vs paper`` is its ratio to the paper networks' on the same device in the same run.

track: frames per second of ``PoseTracker.track`` (the profile's refiner iterations per frame: 1, or 2
for foundationpose; all objects in one batch), without and with the per-frame ranker check for tracking
loss, after 3 warm-up frames.

Paper (RTX 3090): 1.3 s per object (refine 0.88 s, select 0.42 s), tracking about 32 Hz.

    python benchmarks/inference.py                                   # CPU, small and paper
    python benchmarks/inference.py --models paper foundationpose --repeats 1
    python benchmarks/inference.py --device cuda --models small paper foundationpose
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from geometry.render import MeshRenderer
from geometry.se3 import make_T, rotation_about_axis
from inference import PoseEstimator, PoseTracker
from posenet.export import export
from posenet.models import create_model
from posenet.released import import_foundationpose, write_run

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
W, H = 640, 480
PAPER = {"register_s": 1.3, "refine_s": 0.88, "select_s": 0.42, "track_hz": 32.0}


def _mesh() -> trimesh.Trimesh:
    body = trimesh.creation.cylinder(radius=0.035, height=0.09, sections=64)
    handle = trimesh.creation.box((0.05, 0.015, 0.04))
    handle.apply_translation((0.045, 0.0, 0.0))
    m = trimesh.util.concatenate([body, handle]).subdivide()
    m.apply_translation(-m.bounds.mean(axis=0))
    lo, hi = m.bounds
    rgb = ((m.vertices - lo) / (hi - lo) * 200 + 30).astype(np.uint8)
    m.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    return m


def _frames(mesh: trimesh.Trimesh, n_objects: int, n_frames: int) -> tuple[list, list[np.ndarray]]:
    """Frames (rgb, depth, masks) of ``n_objects`` copies moving along smooth paths, and the start poses."""
    ren = MeshRenderer("cpu")
    ren.add_mesh(0, mesh.vertices, mesh.faces, vertex_colors=mesh.visual.vertex_colors)
    xs = np.linspace(-0.12, 0.12, n_objects) if n_objects > 1 else [0.0]
    frames, starts = [], []
    for f in range(n_frames):
        poses = []
        for i, x in enumerate(xs):
            R = rotation_about_axis(np.array([0.3, 1.0, 0.2]), 0.03 * f + i) @ rotation_about_axis(
                np.array([1.0, 0.0, 0.0]), -1.2)
            poses.append(make_T(R, [x + 0.002 * f, 0.01 * np.sin(0.2 * f), 0.6 + 0.001 * f]))
        out = ren.render([0] * len(poses), np.stack(poses), K, W, H, outputs=("depth", "rgb", "mask"))
        d = np.where(out["mask"], out["depth"], np.inf)
        front = d.argmin(0)
        depth = np.where(np.isfinite(d.min(0)), d.min(0), 0).astype(np.float32)
        rgb = (np.take_along_axis(out["rgb"], front[None, ..., None], 0)[0] * 255).astype(np.uint8)
        frames.append((rgb, depth, [(front == i) & out["mask"][i] for i in range(len(poses))]))
        if f == 0:
            starts = poses
    return frames, starts


def _export(variant: str, root: Path) -> tuple[Path, Path]:
    torch.manual_seed(0)
    if variant == "foundationpose":  # random weights in the released layout, through the importer
        runs = [write_run(create_model(f"{role}_foundationpose"), root / f"released_{role}")
                for role in ("refiner", "ranker")]
        out = import_foundationpose(root / "imported", *runs)
        return out["refiner"], out["ranker"]
    extra = {"normalisers": {}, "data_manifest_hash": None}
    ref = export(create_model(f"refiner_{variant}"), root / f"refiner_{variant}", {**extra, "crop_ratio": 1.2})
    rank = export(create_model(f"ranker_{variant}"), root / f"ranker_{variant}", {**extra, "crop_ratio": 1.1})
    return ref, rank


def bench_register(est: PoseEstimator, frame, mesh, repeats: int) -> dict[str, float]:
    rgb, depth, masks = frame
    grid, iterations = est.rotations, est.iterations
    est.rotations, est.iterations = grid[: est.batch_size], 1  # warm-up on one batch: kernels, BVH, allocator
    try:
        est.register(rgb, depth, K, masks[0], mesh)
    finally:
        est.rotations, est.iterations = grid, iterations
    runs = [est.register(rgb, depth, K, masks[0], mesh).timings for _ in range(repeats)]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def bench_track(est: PoseEstimator, mesh, n_objects: int, n_frames: int, loss_check: bool) -> float:
    frames, starts = _frames(mesh, n_objects, n_frames + 4)
    tracker = PoseTracker(est, loss_threshold=-1e9 if loss_check else None)  # the profile's iterations per frame
    for i, T in enumerate(starts):
        tracker.add(i, mesh, pose=T)
    for rgb, depth, _ in frames[1:4]:
        tracker.track(rgb, depth, K)
    if est.device.type == "cuda":
        torch.cuda.synchronize(est.device)
    t0 = time.perf_counter()
    for rgb, depth, _ in frames[4:]:
        tracker.track(rgb, depth, K)
    if est.device.type == "cuda":
        torch.cuda.synchronize(est.device)
    return n_frames / (time.perf_counter() - t0)


def _grid(text: str) -> tuple[int, int, int]:
    v, p, i = (int(x) for x in text.lower().split("x"))
    return v, p, i


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", default=["small", "paper"], choices=["small", "paper", "foundationpose"])
    ap.add_argument("--device", nargs="+", default=None, help="devices (default: cpu, and cuda when available)")
    ap.add_argument("--grid", default="42x12x5", help="views x in-plane x iterations (the paper's: 42x12x5)")
    ap.add_argument("--cpu-paper-grid", default="6x4x5", help="grid for the paper networks on the CPU")
    ap.add_argument("--fp-grid", default="42x6x5", help="grid for foundationpose on every device (released: 42x6x5)")
    ap.add_argument("--repeats", type=int, default=2, help="timed register calls")
    ap.add_argument("--track-frames", type=int, default=20)
    ap.add_argument("--objects", nargs="+", type=int, default=[1, 4], help="objects tracked at once")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.device or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, GPU: {gpu}, load average {load:.1f}")
    mesh = _mesh()
    frame = _frames(mesh, 1, 1)[0][0]
    full = 42 * 12
    reg_rows, track_rows = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.models:
            ref, rank = _export(variant, Path(tmp))
            for dev in devices:
                grid = args.fp_grid if variant == "foundationpose" else (
                    args.cpu_paper_grid if (dev == "cpu" and variant == "paper") else args.grid)
                v, p, it = _grid(grid)
                est = PoseEstimator.from_pretrained(ref, rank, device=dev, n_views=v, n_inplane=p, iterations=it)
                t = bench_register(est, frame, mesh, args.repeats)
                n = len(est.rotations)
                scale = full / n
                extrap = t["hypotheses"] + t["refine"] * scale * (5 / max(it, 1)) + t["select"] * scale
                reg_rows.append((variant, dev, f"{v}x{p}x{it}", n, t, extrap if (n != full or it != 5) else None,
                                 est.batch_size))
                print(f"register {variant} {dev}: {t['total']:.2f} s", flush=True)
                for k in args.objects:
                    for check in (False, True):
                        hz = bench_track(est, mesh, k, args.track_frames, check)
                        track_rows.append((variant, dev, k, check, hz, est.profile.track_iterations))
                        print(f"track {variant} {dev} {k} obj{' +loss check' if check else ''}: {hz:.1f} Hz", flush=True)

    per_hyp = {(v, d): t["refine"] / (n * int(g.split("x")[2]) or 1) for v, d, g, n, t, _, _ in reg_rows}
    print("\nregister (seconds per object, median)")
    print(f"{'model':<14} {'device':<6} {'grid':>9} {'hyps':>5} {'batch':>5} {'hypotheses':>10} {'refine':>8} "
          f"{'select':>8} {'total':>8} {'504x5 est.':>10} {'ms/hyp-it':>9} {'vs paper':>8}")
    for variant, dev, grid, n, t, ex, bs in reg_rows:
        exs = f"{ex:.1f}" if ex is not None else "-"
        base = per_hyp.get(("paper", dev))
        ratio = f"{per_hyp[(variant, dev)] / base:.2f}" if base else "-"
        print(f"{variant:<14} {dev:<6} {grid:>9} {n:>5} {bs:>5} {t['hypotheses']:>10.3f} {t['refine']:>8.2f} "
              f"{t['select']:>8.2f} {t['total']:>8.2f} {exs:>10} {1e3 * per_hyp[(variant, dev)]:>9.1f} {ratio:>8}")
    print(f"{'paper':<14} {'3090':<6} {'42x12x5':>9} {504:>5} {'':>5} {'':>10} {PAPER['refine_s']:>8.2f} "
          f"{PAPER['select_s']:>8.2f} {PAPER['register_s']:>8.2f} {'':>10} {'':>9} {'':>8}")
    print("\ntracking (frames per second; refiner iterations per frame from the profile)")
    print(f"{'model':<14} {'device':<6} {'objects':>7} {'iters':>5} {'loss check':>10} {'Hz':>7}")
    for variant, dev, k, check, hz, iters in track_rows:
        print(f"{variant:<14} {dev:<6} {k:>7} {iters:>5} {'yes' if check else 'no':>10} {hz:>7.1f}")
    print(f"{'paper':<14} {'3090':<6} {1:>7} {1:>5} {'?':>10} {PAPER['track_hz']:>7.1f}")


if __name__ == "__main__":
    main()
