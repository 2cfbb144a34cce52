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
"""
from __future__ import annotations

import json
import os
import logging
import sys
from pathlib import Path

sys.path[0] = str(Path(__file__).resolve().parents[1])  # repo root, not pipelines/ (inspect.py would shadow the stdlib)

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from training.train import train  # noqa: E402


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def main(cfg: DictConfig) -> None:
    result = train(cfg)
    if int(os.environ.get("RANK", 0)) == 0:
        logging.getLogger("train").info("done: %s", json.dumps({k: v for k, v in result.items() if k != "val"}))
        from training.validate import summary_lines

        for line in summary_lines(result["val"]):
            print(line)
        print(f"checkpoint: {result['checkpoint']}")


if __name__ == "__main__":
    main()
