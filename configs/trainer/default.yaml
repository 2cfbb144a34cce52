# Devices, precision, optimiser, schedule, checkpoints and logging (training.train).
device: auto               # auto (cuda when available) | cpu | cuda; under torchrun each rank uses cuda:LOCAL_RANK
precision: auto            # auto: bf16 on CUDA (fp16 where bf16 is unsupported), 32 on CPU | 32 | bf16 | 16
threads: auto              # torch CPU threads of the training process; auto: CPUs per rank minus data workers, 1..8
dist_backend: auto         # auto: nccl on CUDA, gloo on CPU (used when WORLD_SIZE > 1, i.e. under torchrun)

max_steps: null            # optimiser steps; null: stage.epochs * steps_per_epoch
steps_per_epoch: null      # null: estimated from the dataset (views x selected instances / global batch)
stop_at_step: null         # stop early (with a checkpoint) as if interrupted; the schedule still spans max_steps
max_minutes: null          # stop (with a checkpoint and the final validation) after this much training-loop time;
                           # the schedule still spans max_steps; resume=true continues with a fresh budget

optimizer:
  name: adamw              # adamw | adam | sgd
  lr: 1.0e-4               # peak learning rate (per global batch of data.batch_size x world size). Measured with
                           # model=small, refiner batch 32: at 1e-3 only translation is learned (the rotation loss
                           # stays at its predict-zero level for 1500 steps, and the ranker's scores collapse to a
                           # constant: triplet loss = margin); at 2e-4 the rotation loss starts falling after ~300
                           # steps (training objects: 9.0 -> 7.3 deg after 800 steps); 3000 steps at 2e-4 take
                           # held-out rotation from 8.6 to 5.7 deg after 3 iterations (docs/learning_result.md)
  weight_decay: 1.0e-4
  betas: [0.9, 0.999]
  momentum: 0.9            # sgd only
schedule:
  warmup_steps: 500        # linear warmup from warmup_start to 1 (x lr); capped at 10% of max_steps
  warmup_start: 0.01
  min_lr_ratio: 0.01       # cosine decay from lr to min_lr_ratio * lr at max_steps
grad_clip: 1.0             # max global gradient norm; null or 0: no clipping

checkpoint_every: 1000     # steps; also the length of one seeded pass of the data stream (exact resume)
keep_checkpoints: 3        # step_*.pt files kept (last.pt always)
val_every: 1000            # steps; 0: only at the end (when val_root is set)
log_every: 10              # steps between metric rows (loss of that step, lr, samples/s)
progress: true             # tqdm bar on rank 0
tensorboard: true          # ${out}/tb (needs the tensorboard package; skipped with a warning if missing)
image_panels: 4            # examples shown in validation image panels (observed, render, refined render)
