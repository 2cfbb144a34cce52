"""Evaluate pose estimation (or tracking) with exported models on a BOP-format dataset.

    python pipelines/evaluate.py --dataset DIR --refiner DIR --ranker DIR --out DIR [--split val]
                                 [--detections gt|FILE] [--track] [--max-targets N] [--model OBJ_ID=PATH ...]

DIR is one of ours (``scenes/``, ``models/``, ``objects.json``) or a real BOP dataset (``test/``
with ``models/models_info.json``). Writes to --out: the estimates as a BOP results CSV, metrics.json
(ADD / ADD-S AUC, ADD-0.1d, rotation and translation errors, BOP'19 AR_VSD / AR_MSSD / AR_MSPD / AR),
per_object.csv / per_object.md, errors.csv and overlays/ (ground truth green, estimate magenta).
The logic is ``inference.evaluate.evaluate``.

--device auto (the default) runs on CUDA when torch sees a GPU, else on the CPU; the first line says which.
On a terminal a progress bar over targets (tracking: frames) shows the running ADD-S; otherwise a line per
image does. The paper's settings (42 views x 12 in-plane rotations x 5 iterations per target) take minutes per
target on a CPU with the paper-size networks: --n-views 12 --n-inplane 6 --iterations 2 is a quick look.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


from inference.evaluate import evaluate
from pipelines import cli


def _model_option(text: str) -> tuple[int, Path]:
    obj, sep, path = text.partition("=")
    if not sep or not obj.strip().isdigit() or not path:
        raise argparse.ArgumentTypeError(f"expected OBJ_ID=PATH (e.g. 1=recon/), got {text!r}")
    return int(obj), Path(path)


def _models(items: list[tuple[int, Path]]) -> dict:
    """obj_id -> mesh: a reconstruction folder is read as a ModelFreeObject, anything else as a mesh file."""
    from inference.modelfree import ModelFreeObject

    return {obj: ModelFreeObject.load(path) if path.is_dir() else path for obj, path in items}


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, type=Path, help="BOP-format dataset folder")
    p.add_argument("--refiner", required=True, type=Path, help="exported refiner folder")
    p.add_argument("--ranker", required=True, type=Path, help="exported ranker folder")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--split", default=None, help="only objects of this split in objects.json (train | val)")
    p.add_argument("--detections", default="gt", help="'gt' (ground-truth visible masks) or a BOP detections JSON")
    p.add_argument("--track", action="store_true", help="evaluate tracking: init from GT at frame 0, then track")
    p.add_argument("--max-targets", type=cli.pos_int, default=None, help="at most N targets (tracking: objects per sequence)")
    p.add_argument("--max-frames", type=cli.pos_int, default=None, help="tracking: at most N frames per sequence")
    p.add_argument("--scenes-dir", default=None, help="folder of scene folders (default: scenes/ or test/ ...)")
    p.add_argument("--device", default="auto", help="auto (CUDA when available, else CPU) | cpu | cuda | cuda:N")
    p.add_argument("--n-views", type=cli.pos_int, default=None,
                   help="viewpoints of the rotation grid (default: the networks' profile's, 42)")
    p.add_argument("--n-inplane", type=cli.pos_int, default=None,
                   help="in-plane rotations per viewpoint (default: the profile's, 12)")
    p.add_argument("--iterations", type=cli.nonneg_int, default=None,
                   help="refinement iterations per hypothesis (default: the profile's, 5)")
    p.add_argument("--track-iterations", type=cli.pos_int, default=None,
                   help="tracking: refinement iterations per frame (default: the profile's, 1)")
    p.add_argument("--loss-threshold", type=float, default=None,
                   help="tracking: ranker score below which an object is lost and re-registered from its GT mask")
    p.add_argument("--batch-size", type=cli.pos_int, default=None, help="crop pairs per network call (default: from memory)")
    p.add_argument("--min-visib", type=cli.fraction, default=0.1,
                   help="smallest visible fraction of a target (BOP's visib_fract: the part of an object beyond "
                        "the image border counts as not visible)")
    p.add_argument("--overlays", type=cli.nonneg_int, default=10, help="overlay images to write")
    p.add_argument("--model", action="append", default=[], metavar="OBJ_ID=PATH", type=_model_option,
                   help="estimate obj_id with this mesh instead of the dataset's model (a pipelines/reconstruct.py "
                        "folder or a mesh file in metres); errors are still measured on the dataset's model; "
                        "repeatable")
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    s = evaluate(a.dataset, a.refiner, a.ranker, a.out, split=a.split, detections=a.detections, track=a.track,
                 max_targets=a.max_targets, max_frames=a.max_frames, device=a.device, n_views=a.n_views,
                 n_inplane=a.n_inplane, iterations=a.iterations, track_iterations=a.track_iterations,
                 loss_threshold=a.loss_threshold, batch_size=a.batch_size, scenes_dir=a.scenes_dir,
                 min_visib_fract=a.min_visib, max_overlays=a.overlays, log=lambda m: print(m, flush=True),
                 progress=sys.stderr.isatty(), models=_models(a.model))
    m = s["metrics"]
    print(f"\n{s['mode']} on {s['dataset']}: {s['n_estimated']}/{s['n_targets']} estimated")
    if not m.get("n"):
        print("no target was evaluated: " + "; ".join(s.get("failures", [])[:3]), file=sys.stderr)
        return cli.EXIT_INCOMPLETE
    for k in ("ADD-S_AUC", "ADD_AUC", "ADD-S_0.1d", "ADD_0.1d", "AR", "AR_VSD", "AR_MSSD", "AR_MSPD"):
        print(f"  {k:12s} {100 * m[k]:6.1f} %")
    print(f"  rotation error median {m['rot_err_deg_median']:.1f} deg, translation error median "
          f"{m['trans_err_mm_median']:.1f} mm")
    if "tracking_hz" in s:
        print(f"  tracking rate {s['tracking_hz']:.1f} Hz")
    print(f"results in {a.out} ({s['csv']}, metrics.json, per_object.md, overlays/)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
