# CPU training on a small machine: float32, frequent checkpoints.
defaults:
  - default

device: cpu
precision: 32
checkpoint_every: 250
val_every: 250
log_every: 5
