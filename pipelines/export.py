"""Export a training checkpoint as a self-describing model folder.

    python pipelines/export.py --checkpoint RUN/checkpoints/step_00005000.pt --out DIR [--onnx]
    python pipelines/export.py --checkpoint RUN/checkpoints/last.pt --out DIR --all    # e2e: DIR/refiner, DIR/ranker

Writes DIR/model.safetensors and DIR/config.json (and DIR/model.onnx, checked against PyTorch with
onnxruntime); ``posenet.export.load_exported(DIR)`` loads it back. An e2e run trains both networks: its
refiner checkpoints are RUN/checkpoints/*.pt and its ranker's RUN/checkpoints/ranker/*.pt. Without --all the
given file's network is exported to DIR (and the other one is named); --all exports every network of the
run's step to DIR/{refiner,ranker} (for a refine or rank run: DIR/refiner or DIR/ranker).
"""
from __future__ import annotations

import argparse
from pathlib import Path


from pipelines import cli
from posenet.export import describe_export, read_export_config
from training.checkpoint_export import export_checkpoint, export_run, run_checkpoints


@cli.command
def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path,
                    help="training checkpoint (.pt, written by training.checkpoint_file)")
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument("--onnx", action="store_true", help="also write model.onnx (needs the export extra)")
    ap.add_argument("--all", action="store_true",
                    help="export every network of the run's step to OUT/{network} (e2e: OUT/refiner and OUT/ranker)")
    cli.add_debug_flag(ap)
    args = ap.parse_args(argv)
    outs = (export_run(args.checkpoint, args.out, onnx=args.onnx) if args.all else
            {None: export_checkpoint(args.checkpoint, args.out, onnx=args.onnx)})
    for out in outs.values():
        cfg = read_export_config(out)
        onnx = f", onnx max abs diff {cfg['onnx']['max_abs_diff']:.2g}" if cfg["onnx"] else ""
        print(f"exported {describe_export(cfg)} to {out}{onnx}")
    run = {} if args.all else run_checkpoints(args.checkpoint)
    for name, path in run.items():
        if path != args.checkpoint:
            print(f"note: this run also trained a {name}: {path} (not exported); --all exports every network, "
                  f"to {args.out}/{{{','.join(run)}}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
