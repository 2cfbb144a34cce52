"""Throughput of geometry.render.MeshRenderer: renders/s and Mrays/s.

Training-style rows render textured icospheres (~1k, 5k, 20k faces, radius 0.1 m, random poses
0.5-1.0 m away) into 160x160 crop windows (crop ratio 1.2 around each object's projection, per-item
intrinsics), all four outputs, for several batch sizes. Scene-style rows render one full 640x480
image (all outputs, and mask only as for amodal masks); on the CPU also depth only, as the labels render, with
warp and with the labels' Embree renderer (``geometry.embree_depth``, result ``embree``) when embreex is
installed. Kernels are compiled and every configuration is run once before timing.

    python benchmarks/renderer.py --device cpu
    python benchmarks/renderer.py --device cuda:0
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh
import warp as wp
from scipy.spatial.transform import Rotation

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from geometry.embree_depth import EmbreeDepth
from geometry.render import OUTPUTS, MeshRenderer, crop_window_K

FULL_K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
RADIUS = 0.1
SUBDIVISIONS = {3: "1k", 4: "5k", 5: "20k"}  # icosphere faces: 1280, 5120, 20480


def textured_sphere(subdivisions: int, rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    """Icosphere with spherical UVs and a random 512x512 texture."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=RADIUS)
    d = mesh.vertices / RADIUS
    u = 0.5 + np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    uv = np.stack([u, v], axis=1)
    texture = rng.integers(0, 256, (512, 512, 3), dtype=np.uint8)
    return mesh, uv, texture


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    z = rng.uniform(0.5, 1.0, n)
    T[:, :3, 3] = np.stack([rng.uniform(-0.2, 0.2, n) * z, rng.uniform(-0.15, 0.15, n) * z, z], 1)
    return T


def crop_intrinsics(T: np.ndarray, size: int, ratio: float = 1.2) -> np.ndarray:
    """Square crop windows around each object's projected centre, side ratio * projected diameter."""
    c = T[:, :3, 3]
    uv = c[:, :2] / c[:, 2:] * FULL_K[0, 0] + FULL_K[:2, 2]
    half = ratio * FULL_K[0, 0] * RADIUS / c[:, 2]
    boxes = np.stack([uv[:, 0] - half, uv[:, 1] - half, uv[:, 0] + half, uv[:, 1] + half], 1)
    return crop_window_K(FULL_K, boxes, size, size)


def time_calls(fn, min_seconds: float, sync) -> tuple[float, int]:
    """Mean seconds per call over at least one call and ``min_seconds``."""
    fn()
    sync()
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        sync()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / calls, calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", help="warp device: cpu, cuda:0, ...")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64, 256])
    ap.add_argument("--crop", type=int, default=160, help="crop window side, pixels")
    ap.add_argument("--min-seconds", type=float, default=1.0, help="time each row for at least this long")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    renderer = MeshRenderer(args.device)
    device = wp.get_device(args.device)
    embree = None
    if not device.is_cuda:
        try:
            embree = EmbreeDepth()
        except ImportError:
            print("embreex is not installed: no Embree rows")
    sync = (lambda: wp.synchronize_device(device)) if device.is_cuda else (lambda: None)
    for sub in SUBDIVISIONS:
        mesh, uv, texture = textured_sphere(sub, rng)
        renderer.add_mesh(sub, mesh.vertices, mesh.faces, uv=uv, texture=texture)
        if embree is not None:
            embree.add_mesh(sub, mesh.vertices, mesh.faces)
    print(f"device: {renderer.device} ({device.name}); outputs: {', '.join(OUTPUTS)}; warp {wp.config.version}")

    rows = []
    for sub, label in SUBDIVISIONS.items():
        faces = 20 * 4**sub
        for n in args.batches:
            T = random_poses(n, rng)
            Ks = crop_intrinsics(T, args.crop)
            keys = [sub] * n
            for mode in ("numpy", "device") if device.is_cuda else ("numpy",):
                if mode == "numpy":
                    fn = lambda: renderer.render(keys, T, Ks, args.crop, args.crop)
                else:
                    fn = lambda: renderer.render_wp(keys, T, Ks, args.crop, args.crop)
                sec, calls = time_calls(fn, args.min_seconds, sync)
                hit = renderer.render(keys, T, Ks, args.crop, args.crop, outputs=("mask",))["mask"].mean()
                image = f"{args.crop}x{args.crop}"
                rows.append((image, label, faces, n, "all", mode, sec, calls, n * args.crop**2, hit))
        T = random_poses(1, rng)
        T[:, :3, 3] = [0.0, 0.0, 0.6]
        for outputs in (OUTPUTS, ("mask",)):
            fn = lambda: renderer.render([sub], T, FULL_K, 640, 480, outputs=outputs)
            sec, calls = time_calls(fn, args.min_seconds, sync)
            hit = renderer.render([sub], T, FULL_K, 640, 480, outputs=("mask",))["mask"].mean()
            name = "all" if outputs == OUTPUTS else "mask"
            rows.append(("640x480", label, faces, 1, name, "numpy", sec, calls, 640 * 480, hit))
        if embree is not None:  # the labels' render: depth only, warp's kernel and Embree's
            for name, fn in (("numpy", lambda: renderer.render([sub], T, FULL_K, 640, 480, outputs=("depth",))),
                             ("embree", lambda: embree.render([sub], T, FULL_K, 640, 480))):
                sec, calls = time_calls(fn, args.min_seconds, sync)
                rows.append(("640x480", label, faces, 1, "depth", name, sec, calls, 640 * 480, hit))

    print(f"{'image':>8} {'mesh':>4} {'faces':>6} {'batch':>5} {'outputs':>7} {'result':>6} "
          f"{'ms/call':>9} {'calls':>5} {'renders/s':>10} {'Mrays/s':>8} {'hit %':>6}")
    for image, label, faces, n, outs, mode, sec, calls, rays, hit in rows:
        print(f"{image:>8} {label:>4} {faces:>6} {n:>5} {outs:>7} {mode:>6} {sec * 1e3:9.2f} {calls:>5} "
              f"{n / sec:10.1f} {rays / sec / 1e6:8.2f} {100 * hit:6.1f}")


if __name__ == "__main__":
    main()
