"""Training entry point: ``train(cfg)`` runs one stage (``training.stages``) from a composed config (``configs/train.yaml``).

The trainer itself is :mod:`training.trainer` (one module per job); this module is the stable name callers use
(``pipelines/train.py``, tests, benchmarks)::

    from training.train import train
    summary = train(cfg)                       # cfg: hydra.compose("train", overrides=[...])

One code path for every setup: a single CPU process, one GPU, or many GPUs / nodes under ``torchrun``
(``WORLD_SIZE > 1`` initialises ``torch.distributed``, gloo on CPU and nccl on CUDA, and wraps each
network in DistributedDataParallel; each rank reads its own share of the shards through the data
pipeline's rank split). Mixed precision (autocast, bf16 or fp16 with a GradScaler) on CUDA only; the
pose update and the losses always run in float32.

Run folder ``cfg.out``::

    checkpoints/step_{step:08d}.pt, last.pt   the stage's first network (refine, e2e: refiner; rank: ranker) with
                                              optimiser, scheduler, grad scaler, step and RNG states
    checkpoints/{name}/step_*.pt, last.pt     further networks of the stage (e2e: ranker), weights and step
    checkpoints/rng/step_*_rank{r}.pt         RNG states of ranks > 0 (DDP)
    metrics.jsonl                             one JSON object per row: {"step", "split": train|val, "time", values...}
    metrics.csv                               the same rows in long form: step,split,name,value
    tb/                                       TensorBoard: losses, lr, samples/s, validation metrics, image panels
    panels/{refiner|ranker}_step_*.png        validation image panels

Exact resume (``resume=true``): the data stream is cut into passes of ``trainer.checkpoint_every`` steps,
pass ``p`` reading a fresh stream seeded by ``(data.seed, p)``; data loading never touches the
training process's torch RNG, and nothing seeds the global python or numpy RNGs. Restoring a
checkpoint at step ``s`` (model, optimiser, scheduler, scaler, RNG) and restarting pass ``s // checkpoint_every`` (skipping ``s % checkpoint_every``
batches when the checkpoint is not at a pass boundary) reproduces the uninterrupted run's batches,
steps and losses. Metric rows after ``s`` left by an interrupted run are dropped.

Before anything runs, ``train`` checks the config's numbers, switches and choices
(``training.config.check_train_config``), resolves ``data.root`` (unset: ``out/dataset``, generate.py's
default output, when it exists) and checks the dataset and its shards against ``shards/index.json``
(``dataset.integrity``, main process). Mistakes a user can fix raise ``geometry.errors.UserError``
subclasses (``ConfigError``, ``DataError``, ``CheckpointError``) with one line naming the key or file;
``pipelines/train.py`` prints that line and exits with status 2.

Logging (rank 0): the first line names the dataset (views from the shard index), stage, networks and steps;
one line per network initialised from ``init.*``; with ``trainer.progress=false`` (batch jobs, logs to files)
a line every ``trainer.log_every`` steps with step/max, loss, lr, samples/s and ETA, else a tqdm bar.

Epochs: with ``trainer.max_steps: null`` the run lasts ``stage.epochs`` epochs of
``trainer.steps_per_epoch`` steps, estimated (when null) as the number of training examples (views in
the shards x instances per view passing ``data.instances``, counted from the BOP labels of up to 50
scenes) over the global batch (``data.batch_size`` x world size).
"""
from __future__ import annotations

from training.trainer.checkpoints import RunExistsError
from training.trainer.dataset_stats import estimate_steps_per_epoch
from training.trainer.loop import Trainer, train

__all__ = ["RunExistsError", "Trainer", "estimate_steps_per_epoch", "train"]
