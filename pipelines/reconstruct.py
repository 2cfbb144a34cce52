"""Reconstruct an object from posed RGB-D reference views (the model-free setup): a mesh for register/evaluate/training.

    python pipelines/reconstruct.py --refs DIR --out DIR [--steps N] [--device cpu|cuda] [--voxel-mm MM]
                                    [--obj-id N] [--scene N] [--views 16] [--bop-obj-id 1] [--seed S]

--refs: a reference folder (rgb/, depth/, mask/, scene_camera.json with cam_K, cam_R_w2c, cam_t_w2c, depth_scale;
what pipelines/make_references.py writes), a scene folder of a tracking sequence with --obj-id (its poses and
visible masks), or a dataset folder with --scene and --obj-id. Up to --views views are chosen by farthest rotation;
the object's cube comes from their fused masked depth; the neural object field trains for --steps steps (a
progress bar shows the loss); marching cubes at --voxel-mm millimetres gives the mesh, coloured from the views.

Writes to --out: model.ply (metres, vertex colours; pass it, or the folder through inference.ModelFreeObject, to
PoseEstimator.register), model.json (diameter, extents, frame, views, settings, losses, timings), field.safetensors,
models/ (the same mesh as a BOP model in mm with models_info.json, for the dataset readers and training) and
preview.png (reference views above, the reconstruction from the same cameras below).

Exit status: 0 done; 2 a user error (a bad reference folder: missing depth, empty masks, fewer than 4 views, poses
that do not agree with the depth; a bad option), one line naming the folder, view and file; 130/143 interrupted.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from inference.modelfree import ModelFreeObject
from geometry.errors import UserError
from pipelines import cli
from posenet.modelfree import FieldSettings


def _device(text: str) -> str:
    if text not in ("cpu", "cuda") and not text.startswith("cuda:"):
        raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")
    return text


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--refs", required=True, type=Path, help="reference folder (or a scene / dataset folder)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--steps", type=cli.pos_int, default=FieldSettings.steps,
                   help=f"training steps of the field (default {FieldSettings.steps})")
    p.add_argument("--device", type=_device, default="cpu", help="cpu (default) | cuda | cuda:N")
    p.add_argument("--voxel-mm", type=float, default=2.0, help="marching-cubes cell, millimetres, 0.2 .. 50 (default 2)")
    p.add_argument("--views", type=cli.pos_int, default=16, help="most reference views used (default 16)")
    p.add_argument("--obj-id", type=cli.pos_int, default=None,
                   help="the object to reconstruct in a scene of several (a tracking sequence); its poses define "
                        "the frame")
    p.add_argument("--scene", type=cli.nonneg_int, default=None, help="with a dataset folder: the scene id")
    p.add_argument("--bop-obj-id", type=cli.pos_int, default=1, help="obj_id of the BOP model in OUT/models/")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    if a.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UserError(f"--device {a.device}: torch sees no CUDA GPU on this machine", hint="use --device cpu")
    if not 0.2 <= a.voxel_mm <= 50.0:
        raise UserError(f"--voxel-mm: the marching-cubes cell in millimetres, 0.2 .. 50; got {a.voxel_mm}")
    settings = FieldSettings(steps=a.steps, seed=a.seed)
    bar = _Bar(a.steps)
    t0 = time.perf_counter()
    try:
        obj = ModelFreeObject.build(a.refs, obj_id=a.obj_id, scene_id=a.scene, settings=settings,
                                    voxel=a.voxel_mm / 1000.0, max_views=a.views, device=a.device,
                                    progress=bar.update, log=bar.write)
    finally:
        bar.close()
    obj.save(a.out, obj_id=a.bop_obj_id)
    info = obj.info
    print(f"reconstructed from {len(info['views'])} views in {time.perf_counter() - t0:.0f} s: "
          f"{info['vertices']} vertices, {info['faces']} faces, diameter {1000 * info['diameter_m']:.1f} mm")
    print(f"results in {a.out} (model.ply, model.json, models/, preview.png)")
    return cli.EXIT_OK


class _Bar:
    """tqdm over the field's steps with the loss (a line every 10 % when stderr is not a terminal)."""

    def __init__(self, total: int):
        from tqdm.auto import tqdm

        self.total = total
        self.tty = sys.stderr.isatty()
        self.bar = tqdm(total=total, unit="step", desc="field", dynamic_ncols=True, disable=not self.tty)

    def update(self, step: int, total: int, losses: dict) -> None:
        if self.tty:
            self.bar.set_postfix_str(f"loss {losses['total']:.4g}", refresh=False)
            self.bar.update(1)
        elif step % max(1, total // 10) == 0 or step == total:
            print(f"field step {step}/{total}: loss {losses['total']:.4g} (surface {losses['surface']:.3g}, "
                  f"colour {losses['colour']:.3g})", flush=True)

    def write(self, line: str) -> None:
        if self.tty:
            self.bar.write(line)
        else:
            print(line, flush=True)

    def close(self) -> None:
        self.bar.close()


if __name__ == "__main__":
    raise SystemExit(main())
