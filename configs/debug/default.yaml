# @package _global_
# `debug=default`: CPU, no data workers, a handful of steps, tiny batches; for smoke tests and debugging.
trainer:
  device: cpu
  precision: 32
  threads: 1
  max_steps: 4
  checkpoint_every: 2
  val_every: 0
  log_every: 1
  progress: false
  tensorboard: false
  image_panels: 2
  schedule:
    warmup_steps: 1
data:
  batch_size: 2
  loader:
    num_workers: 0
  shuffle:
    views: 2
    examples: 4
val:
  batch_size: 2
  max_batches: 1
