"""Model-free end to end: ``register`` with a reconstructed mesh against ``register`` with the true mesh.

    python benchmarks/modelfree_register.py --dataset DS --obj-id N --recon RECON --refiner R --ranker K
                                            [--max-targets 12] [--every 1] [--device cpu] [--threads 2]
                                            [--n-views N] [--n-inplane N] [--iterations N]

Every ground-truth instance of ``--obj-id`` in DS (visible fraction >= 0.1, every ``--every``-th, at most ``--max-targets``) is
registered twice by one :class:`inference.PoseEstimator` (the same exported refiner and ranker, the same
ground-truth visible mask): once with the dataset's model (the true mesh) and once with the reconstruction
(``pipelines/reconstruct.py``'s folder, in the object's frame: e.g. references from
``pipelines/make_references.py`` of the same asset at the same size, or a tracking sequence with ``--obj-id``).
Both estimates are scored with ADD-S on the dataset's model (metres), so the comparison is the issue's "ADD-S
with the reconstruction within 20 % of ADD-S with the true mesh". Prints the machine, one row per target and
the mean / median ADD-S of each mesh and their ratio.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

import numpy as np
import torch

from benchmarks.reconstruct import machine
from dataset.models import mesh_diameter
from dataset.reader import BopDataset
from geometry.metrics import adds
from inference import ModelFreeObject, PoseEstimator


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, type=Path)
    p.add_argument("--obj-id", required=True, type=int)
    p.add_argument("--recon", required=True, type=Path, help="pipelines/reconstruct.py output folder")
    p.add_argument("--refiner", required=True, type=Path)
    p.add_argument("--ranker", required=True, type=Path)
    p.add_argument("--max-targets", type=int, default=12)
    p.add_argument("--every", type=int, default=1, help="every N-th target (frames of a sequence are alike)")
    p.add_argument("--min-visib", type=float, default=0.1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--n-views", type=int, default=None, help="viewpoints of the hypotheses (default: the profile's)")
    p.add_argument("--n-inplane", type=int, default=None, help="in-plane rotations per viewpoint (default: profile's)")
    p.add_argument("--iterations", type=int, default=None, help="refiner iterations (default: the profile's)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    ds = BopDataset(a.dataset)
    true = ds.model(a.obj_id)
    recon = ModelFreeObject.load(a.recon)
    targets = ds.targets([a.obj_id], a.min_visib)[::a.every][:a.max_targets]
    if not targets:
        print(f"obj_id {a.obj_id} has no target with visib_fract >= {a.min_visib} in {a.dataset}", file=sys.stderr)
        return 2
    est = PoseEstimator.from_pretrained(a.refiner, a.ranker, device=a.device, n_views=a.n_views, n_inplane=a.n_inplane,
                                        iterations=a.iterations)
    pts = true.vertices[:: max(1, len(true.vertices) // 2000)]
    d = mesh_diameter(true.vertices)
    print(f"machine: {machine()}")
    print(f"dataset {a.dataset}, obj_id {a.obj_id} (diameter {1000 * d:.1f} mm, reconstruction's "
          f"{1000 * recon.diameter:.1f} mm), {len(targets)} targets; refiner {a.refiner}, ranker {a.ranker}, "
          f"{est.n_views * est.n_inplane} hypotheses x {est.iterations} iterations")
    print()
    print("| scene | image | visib | ADD-S true mesh mm | ADD-S reconstruction mm | s true | s recon |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for t in targets:
        img = ds.image(t.scene_id, t.im_id)
        inst = img["instances"][t.inst]
        mask = ds.mask_visib(inst, img["rgb"].shape[:2])
        T_gt = inst["T_cam_obj"]
        row = []
        for mesh in (true, recon):
            t0 = time.perf_counter()
            T = est.register(img["rgb"], img["depth"], img["K"], mask, mesh).pose
            row += [float(adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts)), time.perf_counter() - t0]
        rows.append(row)
        print(f"| {t.scene_id} | {t.im_id} | {inst['visib_fract']:.2f} | {1000 * row[0]:.2f} | {1000 * row[2]:.2f} | "
              f"{row[1]:.1f} | {row[3]:.1f} |", flush=True)
    r = np.asarray(rows)
    print()
    for name, fn in (("mean", np.mean), ("median", np.median)):
        t_, m_ = fn(r[:, 0]), fn(r[:, 2])
        print(f"{name} ADD-S: true mesh {1000 * t_:.2f} mm, reconstruction {1000 * m_:.2f} mm "
              f"(ratio {m_ / t_:.3f}; {100 * (m_ - t_) / t_:+.1f} %)")
    rec_01 = [(r[:, k] < 0.1 * d).mean() for k in (0, 2)]
    print(f"ADD-S < 0.1 d: true mesh {100 * rec_01[0]:.0f} %, reconstruction {100 * rec_01[1]:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
