"""Throughput of the training data pipeline, of hypothesis rendering, and of a training step to compare.

1. Pipeline: examples/s (and hypotheses/s) of ``training.data.build_loader`` for the refiner and
   the ranker at several DataLoader worker counts, in steady state: the first batch (worker start,
   shuffle-buffer fill, kernel loading) is not timed. Rendering happens where ``render.where=auto``
   puts it (in the workers on CPU, in the main process on CUDA).
2. Renderer: renders/s of the warp backend the pipeline uses (RGB + xyz + mask straight into
   ``crop x crop`` windows, torch outputs) by batch size and mesh size (textured icospheres of
   about 1k, 5k and 20k faces, random poses 0.5-1.0 m away, crop ratio 1.2).
3. Training step (optional, ``--model``): samples/s of forward + backward + Adam of a registered
   network (``posenet.models.create_model``) at its own input size, to say which side is slower.

On a CPU shared with other jobs, torch's intra-op threads contend badly for the small tensors of
the data stages (10-100x slower in a measurement here), so pipeline rows run with ``--threads 1``
in this process, as DataLoader workers always do.

    python benchmarks/train_data.py --root /tmp/td
    python benchmarks/train_data.py --root /tmp/td --device cuda:0 --workers 0 4 8
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from geometry.se3 import make_T, random_rotation
from training.data import build_loader, load_data_config
from posenet.crops import crop_windows
from posenet.render import make_backend

FULL_K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


def pipeline_rate(root: Path, mode: str, workers: int, batch_size: int, batches: int, crop: int,
                  device: str) -> tuple[float, float]:
    """(examples/s, seconds of the untimed first batch)."""
    cfg = load_data_config([f"root={root}", f"mode={mode}", f"batch_size={batch_size}", f"crop_size={crop}",
                            f"device={device}", "shuffle.views=8", "shuffle.examples=32",
                            "instances.min_px_count_visib=50", "loader.persistent_workers=false"])
    loader = build_loader(cfg, num_workers=workers)
    t0 = time.perf_counter()
    it = iter(loader)
    next(it)
    first = time.perf_counter() - t0
    start = time.perf_counter()
    for _ in range(batches):
        b = next(it)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    rate = batches * batch_size / (time.perf_counter() - start)
    del it, loader, b
    return rate, first


def sphere(subdivisions: int, rng: np.random.Generator):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.1)
    d = mesh.vertices / 0.1
    u = 0.5 + np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)
    uv = np.stack([u, 0.5 + np.arcsin(np.clip(d[:, 2], -1, 1)) / np.pi], 1)
    return mesh, uv, rng.integers(0, 256, (512, 512, 3), dtype=np.uint8)


def trimesh_with_texture(mesh, uv: np.ndarray, texture: np.ndarray):
    """The mesh as a render backend takes it: vertices, faces, uv, texture (posenet.render)."""
    from types import SimpleNamespace

    return SimpleNamespace(vertices=mesh.vertices, faces=mesh.faces, uv=uv, texture=texture, vertex_colors=None)


def render_rate(device: str, subdivisions: int, batch: int, crop: int, min_seconds: float,
                rng: np.random.Generator) -> tuple[int, float]:
    """(faces, renders/s) of the pipeline's render backend."""
    backend = make_backend("warp", device)
    mesh, uv, tex = sphere(subdivisions, rng)
    backend.add_mesh(0, trimesh_with_texture(mesh, uv, tex))
    z = rng.uniform(0.5, 1.0, batch)
    T = make_T(random_rotation(rng, batch), np.stack([rng.uniform(-0.2, 0.2, batch) * z,
                                                       rng.uniform(-0.15, 0.15, batch) * z, z], 1))
    _, Kc = crop_windows(T[:, :3, 3], FULL_K, np.full(batch, 0.2), 1.2, crop)

    def call():
        out = backend.render_crops([0] * batch, T, Kc, crop, 0.3)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return out

    call()
    calls, start = 0, time.perf_counter()
    while calls < 2 or time.perf_counter() - start < min_seconds:
        call()
        calls += 1
    return len(mesh.faces), calls * batch / (time.perf_counter() - start)


def train_step_rate(name: str, batch: int, k: int, device: str, steps: int,
                    min_seconds: float) -> tuple[int, float] | None:
    """(input size, samples/s) of forward + backward + Adam, or None when posenet.models is missing."""
    try:
        from posenet.models import create_model
    except ImportError as exc:
        print(f"(training step not measured: {exc})")
        return None
    torch.manual_seed(0)
    model = create_model(name).to(device).train()
    inputs = model.example_inputs(batch // k, k=k) if model.role == "ranker" else model.example_inputs(batch)
    inputs = [x.to(device) for x in inputs]
    opt = torch.optim.Adam(model.parameters(), 1e-4)

    def step():
        out = model(*inputs)
        loss = sum(v.square().mean() for v in out.values()) if isinstance(out, dict) else out.square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(3):  # warm-up: allocator and oneDNN primitive caches
        step()
    times = []
    start = time.perf_counter()
    while len(times) < steps or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return int(inputs[0].shape[-1]), batch / float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, required=True, help="dataset folder (pipelines/generate.py --out)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda[:N] (rendering and delivered batches)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--modes", nargs="+", default=["refine", "rank"], choices=["refine", "rank"])
    ap.add_argument("--crops", type=int, nargs="+", default=[160], help="crop sides to run the pipeline at")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--batches", type=int, default=6, help="timed batches per pipeline row")
    ap.add_argument("--render-batches", type=int, nargs="+", default=[1, 8, 32, 128])
    ap.add_argument("--subdivisions", type=int, nargs="+", default=[3, 4, 5], help="icosphere 1k/5k/20k faces")
    ap.add_argument("--min-seconds", type=float, default=1.0)
    ap.add_argument("--model", nargs="*", default=["refiner_small", "ranker_small"],
                    help="registered networks whose training step rate to compare (none: skip)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads of this process for the pipeline and renderer rows (workers always use 1)")
    ap.add_argument("--train-threads", type=int, default=2, help="torch threads for the training-step rows")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)

    print(f"## pipeline ({args.device}, batch {args.batch_size}, {args.batches} timed batches, root {args.root})")
    print("| mode | crop | workers | examples/s | hypotheses/s | first batch s |")
    print("| --- | --- | --- | --- | --- | --- |")
    best: dict[tuple[str, int], float] = {}
    for crop in args.crops:
        for mode in args.modes:
            k = 5 if mode == "rank" else 1
            for w in args.workers:
                rate, first = pipeline_rate(args.root, mode, w, args.batch_size, args.batches, crop, args.device)
                best[(mode, crop)] = max(best.get((mode, crop), 0.0), rate * k)
                print(f"| {mode} | {crop} | {w} | {rate:.1f} | {rate * k:.1f} | {first:.1f} |", flush=True)

    print(f"\n## renderer (warp backend, {args.device}, outputs rgb+xyz+mask, textured icospheres)")
    for crop in args.crops:
        print(f"\n| faces | batch | renders/s at {crop}x{crop} |")
        print("| --- | --- | --- |")
        for sub in args.subdivisions:
            for b in args.render_batches:
                faces, rate = render_rate(args.device, sub, b, crop, args.min_seconds, rng)
                print(f"| {faces} | {b} | {rate:.0f} |", flush=True)

    if args.model:
        torch.set_num_threads(args.train_threads)
        print(f"\n## training step ({args.device}, batch {args.batch_size}, {args.train_threads} threads; "
              "a sample is one crop pair)")
        print("| model | input | train samples/s | data pipeline, best (same crop if run) | slower |")
        print("| --- | --- | --- | --- | --- |")
        for name in args.model:
            k = 5 if "ranker" in name else 1
            batch = args.batch_size * k if k > 1 else args.batch_size
            res = train_step_rate(name, batch, k, args.device, 5, 2 * args.min_seconds)
            if res is None:
                break
            size, rate = res
            mode = "rank" if k > 1 else "refine"
            crops = [c for m, c in best if m == mode]
            crop = size if size in crops else (max(crops) if crops else None)
            data = best.get((mode, crop), math.nan)
            slower = "n/a" if math.isnan(data) else "data pipeline" if data < rate else "training step"
            print(f"| {name} | {size} | {rate:.1f} | {data:.1f} hypotheses/s at {crop} | {slower} |", flush=True)


if __name__ == "__main__":
    main()
