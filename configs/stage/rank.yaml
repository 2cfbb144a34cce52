# @package _global_
# Stage 2: the ranker alone, K = 5 hypotheses per object (paper: 25 epochs).
stage:
  name: rank
  epochs: 25
  loss:
    kind: triplet            # triplet (paper) | infonce (ablation)
    margin: 0.1
    temperature: 1.0         # infonce only
data:
  mode: rank
  rank:
    num_hypotheses: 5
