"""Export a training checkpoint as a self-describing model folder.

    python pipelines/export.py --checkpoint RUN/checkpoints/step_00005000.pt --out DIR [--onnx]

Writes DIR/model.safetensors and DIR/config.json (and DIR/model.onnx, checked against PyTorch with
onnxruntime); ``training.models.load_exported(DIR)`` loads it back.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path[0] = str(Path(__file__).resolve().parents[1])  # repo root, not pipelines/ (inspect.py would shadow the stdlib)

from training.checkpoint import CheckpointError  # noqa: E402
from training.export import ExportError, export_checkpoint  # noqa: E402
from training.models import read_export_config  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path, help="training checkpoint (.pt from training.checkpoint)")
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument("--onnx", action="store_true", help="also write model.onnx (needs the export extra)")
    args = ap.parse_args(argv)
    try:
        out = export_checkpoint(args.checkpoint, args.out, onnx=args.onnx)
    except (FileNotFoundError, CheckpointError, ExportError) as exc:
        print(f"export failed: {exc}", file=sys.stderr)
        return 1
    cfg = read_export_config(out)
    onnx = f", onnx max abs diff {cfg['onnx']['max_abs_diff']:.2g}" if cfg["onnx"] else ""
    print(f"exported {cfg['architecture']} ({cfg['weights']['num_parameters']:,} parameters, "
          f"input {cfg['input']['size'][0]}x{cfg['input']['size'][1]}) to {out}{onnx}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
