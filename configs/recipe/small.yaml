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
benchmark:                       # steps of pipelines/learning_benchmark.py per stage (read there, not by training)
  steps:
    refine: 7500
    rank: 2400
