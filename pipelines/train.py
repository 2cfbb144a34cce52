"""Train a stage of the refiner / ranker (Hydra config: configs/train.yaml).

    python pipelines/train.py stage=refine data.root=DIR val_root=VAL_DIR model=small out=runs/refine
    python pipelines/train.py stage=rank   data.root=DIR val_root=VAL_DIR model=small out=runs/rank
    python pipelines/train.py stage=e2e    data.root=DIR val_root=VAL_DIR model=small out=runs/e2e \\
        init.refiner=runs/refine/checkpoints/last.pt init.ranker=runs/rank/checkpoints/last.pt
    torchrun --nproc_per_node=8 pipelines/train.py stage=refine data.root=DIR ...      # DDP, one process per GPU
    python pipelines/train.py ... resume=true                                          # continue the run in out=
    python pipelines/train.py ... debug=default                                        # CPU, no workers, 4 steps

Any config entry can be overridden (trainer.max_steps=500 trainer=cpu data.batch_size=16 ...);
`--cfg job` prints the composed config. Export a result with pipelines/export.py --checkpoint OUT/checkpoints/last.pt.
Without data.root it trains on out/dataset (where `python pipelines/generate.py --scenes 1000` writes) when that
folder exists in the current directory.

A user error (a bad value such as trainer.max_steps=abc, a missing or damaged dataset or checkpoint) prints one
line `error: ...` (and `hint: ...`) and exits with status 2; `--debug` (or FPSYNTH_DEBUG=1) shows its traceback.
Internal errors keep their traceback. Hydra's own errors (an unknown key) are Hydra's (exit 1).
"""
from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from pipelines import cli
from training.train import train
from training.trainer.distributed import Launch


CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
"""Absolute, so that the ``fpsynth-train`` console script (which imports this module) finds the configs as
``python pipelines/train.py`` does."""


@hydra.main(version_base="1.3", config_path=CONFIGS, config_name="train")
def main(cfg: DictConfig) -> None:
    try:
        result = train(cfg)
    except Exception as exc:  # Hydra prints any exception with its traceback; user errors get one line, exit 2
        lines = cli.user_error_lines(exc)
        if lines is None or cli.debug_enabled([]):
            raise
        print("\n".join(lines), file=sys.stderr)
        raise SystemExit(cli.EXIT_USER_ERROR) from None
    if Launch.from_environ(os.environ).rank == 0:
        logging.getLogger("train").info("done: %s", json.dumps({k: v for k, v in result.items() if k != "val"}))
        from training.validate import summary_lines

        for line in summary_lines(result["val"]):
            print(line)
        print(f"checkpoint: {result['checkpoint']}")


def entry_point() -> None:
    """The ``fpsynth-train`` console script (and ``python pipelines/train.py``)."""
    if "--debug" in sys.argv:  # ours, not Hydra's: strip it before Hydra parses the command line
        sys.argv.remove("--debug")
        os.environ[cli.DEBUG_ENV] = "1"
    main()


if __name__ == "__main__":
    entry_point()
