# @package _global_
# recipe=small: the training recipe measured on a 2-core CPU (docs/learning_result.md has the runs behind each
# value and what mattered). Applied over the groups of configs/train.yaml; `make demo` and
# pipelines/learning_benchmark.py train with it.
defaults:
  - override /model: small       # ~1.1 M parameters per network
model:                           # 64x64 crops: 1.6x the samples/s of 96x96 on 2 cores (the net 2.1x); the objects
  refiner:                       # of both domains span about 30-90 px, so a 96x96 crop mostly upsamples them
    args:
      input_size: 64
  ranker:
    args:
      input_size: 64
trainer:
  optimizer:
    lr: 2.0e-4                   # 1e-3 and 5e-4 learn translation only; at 2e-4 rotation starts to fall
  schedule:
    warmup_steps: 100
data:
  refine:
    perturb:
      near_fraction: 0.5         # half the refiner hypotheses with a quarter of the translation offset, as after
                                 # a refinement step: the rotation difference is then what the crops show
  rank:
    perturb:                     # the ranker scores refined poses: small translation offsets, wide rotations
      trans_max: [0.01, 0.01, 0.02]
benchmark:                       # read by pipelines/learning_benchmark.py, not by training
  steps:                         # per stage
    refine: 7500
    polish: 400
    rank: 2400
  polish:                        # the refiner fine-tuned from the refine stage through 2 refinement iterations
    - stage.iterations=2         # (each second step from its own refined pose, as at inference): after 3
    - trainer.optimizer.lr=5.0e-5  # iterations 4.64 deg against 4.79 for 400 more steps of plain refine
    - trainer.schedule.warmup_steps=20
