"""``pipelines/train.py``, then this rank's network weights saved to ``OUT/rank_weights/rank{RANK}.pt``.

For the multi-node test: the trainer writes checkpoints from rank 0 only, so each rank saves its own parameters
here once the run is over, to show that the ranks' replicas agree. (Not the buffers: BatchNorm's running
statistics are each rank's own after its last forward; DDP hands rank 0's to every rank before each forward.)

    torchrun ... -m tests.training.ddp_weights stage=refine data.root=... out=OUT
"""
from __future__ import annotations

import torch

import training.trainer.loop as loop

_run = loop.Trainer.run


def _run_and_save(self):
    result = _run(self)
    folder = self.out / "rank_weights"
    folder.mkdir(parents=True, exist_ok=True)
    torch.save({name: {k: v.detach().cpu().clone() for k, v in net.named_parameters()}
                for name, net in self.nets.items()}, folder / f"rank{self.ctx.rank}.pt")
    return result


loop.Trainer.run = _run_and_save

if __name__ == "__main__":  # pipelines/train.py as a script, as users run it (Hydra finds configs/ beside it)
    import runpy
    from pathlib import Path

    runpy.run_path(str(Path(__file__).resolve().parents[2] / "pipelines" / "train.py"), run_name="__main__")
