# @package _global_
# Stage 3: end-to-end fine-tuning (paper: 5 epochs). The refiner refines each of the K hypotheses once; the
# ranker scores the refined poses; both networks update. Start from the earlier stages:
#   init.refiner=out/train/refine/checkpoints/last.pt init.ranker=out/train/rank/checkpoints/last.pt
stage:
  name: e2e
  epochs: 5
  context: 1.5               # observed crops are read this many times wider, then re-cropped around each pose
                             # (refined poses move by a few cm; wider costs memory: (context * S)^2 px per crop)
  loss:
    weight_trans: 1.0
    weight_rot: 1.0
    symmetry_aware: true     # refiner targets towards the closest symmetric equivalent of the GT
    kind: triplet
    margin: 0.1
    temperature: 1.0
    weight_refiner: 1.0      # total = weight_refiner * refiner loss + weight_ranker * ranker loss
    weight_ranker: 1.0
data:
  mode: rank
  rank:
    num_hypotheses: 5
