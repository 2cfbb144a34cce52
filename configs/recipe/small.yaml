# @package _global_
# recipe=small: the training recipe measured on a 2-core CPU (docs/learning_result.md has the runs behind each
# value and what mattered). Applied over the groups of configs/train.yaml; `make demo` and
# pipelines/learning_benchmark.py train with it.
defaults:
  - override /model: small       # ~1.1 M parameters per network, 96x96 crops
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
    refine: 1600
    rank: 400
