"""Import FoundationPose's released refiner and scorer as exported model folders of this project.

    python pipelines/import_foundationpose.py --refiner weights/2023-10-28-18-33-37 \\
                                              --scorer weights/2024-01-11-20-02-45 --out models/foundationpose

Each run folder holds ``model_best.pth`` and ``config.yml`` as released by NVlabs/FoundationPose (get them from
the official project page; nothing is downloaded here). Writes OUT/refiner and OUT/ranker (``model.safetensors``
+ ``config.json``), which ``evaluate.py``, ``inference.PoseEstimator.from_pretrained`` and
``train.py init.refiner=OUT/refiner`` / ``init.ranker=OUT/ranker`` take like any exported folder. Either option
may be given alone. The folders record the source run, its config, the ``foundationpose`` preprocessing profile
and the licence: the NVIDIA Source Code License, non-commercial (research or evaluation only), which weights
fine-tuned from them inherit.

A wrong, truncated or unreadable file, a scorer given as --refiner (or the reverse) or a config this project does
not reproduce is one line ``error: ...`` naming the file, exit status 2, and nothing is written. The checkpoints
load with ``torch.load(weights_only=True)``; --allow-pickle lifts that for a file that needs it, from a source you
trust.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from pipelines import cli
from posenet.export import describe_export, read_export_config
from posenet.released import LICENCE, import_foundationpose


@cli.command
def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refiner", type=Path, default=None, help="released refiner run folder (RefineNet)")
    ap.add_argument("--scorer", type=Path, default=None, help="released scorer run folder (ScoreNetMultiPair)")
    ap.add_argument("--out", required=True, type=Path, help="output folder: OUT/refiner and OUT/ranker")
    ap.add_argument("--onnx", action="store_true", help="also write model.onnx (needs the export extra)")
    ap.add_argument("--allow-pickle", action="store_true",
                    help="load checkpoints that torch.load(weights_only=True) refuses (only files you trust)")
    cli.add_debug_flag(ap)
    args = ap.parse_args(argv)
    if args.refiner is None and args.scorer is None:
        ap.error("give --refiner RUN_DIR, --scorer RUN_DIR, or both")
    out = import_foundationpose(args.out, args.refiner, args.scorer, allow_pickle=args.allow_pickle, onnx=args.onnx)
    for role, folder in out.items():
        cfg = read_export_config(folder)
        what = describe_export(cfg, f"crop ratio {cfg['input']['crop_ratio']:g}", f"profile {cfg['input']['profile']}")
        print(f"imported the released {cfg['source']['network']} ({cfg['source']['run']}) as a {what} to {folder}")
    print(f"licence: {LICENCE['name']}: {LICENCE['terms']}; it applies to {LICENCE['applies_to']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
