"""The trainer, one job per module (the entry point is ``training.train.train``):

* ``distributed``: rank, world size, device and CPU threads of this process (``torchrun``), metric all-reduce;
* ``precision``: ``trainer.precision`` resolved for the device, autocast and the grad scaler;
* ``optim``: the optimiser and the warmup-cosine schedule (``trainer.optimizer``, ``trainer.schedule``);
* ``dataset_stats``: the estimated steps per epoch (the dataset's identity hash is
  ``dataset.integrity.data_manifest_hash``);
* ``stream``: the resumable, seeded batch stream (passes of ``trainer.checkpoint_every`` steps);
* ``metrics_log``: ``metrics.jsonl``, ``metrics.csv`` and TensorBoard;
* ``checkpoints``: each network's checkpoint files, resume, ``last.pt`` links and pruning;
* ``loop``: :class:`Trainer`, which builds the pieces from the config, and :func:`train`, the loop.

Layer rule: part of ``training`` (see ``training/__init__.py``).
"""
from training.trainer.loop import Trainer, train

__all__ = ["Trainer", "train"]
