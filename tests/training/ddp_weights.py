"""``pipelines/train.py``, then this rank's network weights saved to ``OUT/rank_weights/rank{RANK}.pt``.

For the multi-node test: the trainer writes checkpoints from rank 0 only, so each rank saves its own weights
here once the run is over, to show that the ranks' replicas agree.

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
    torch.save({name: {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
                for name, net in self.nets.items()}, folder / f"rank{self.ctx.rank}.pt")
    return result


loop.Trainer.run = _run_and_save

if __name__ == "__main__":
    from pipelines.train import entry_point

    entry_point()
