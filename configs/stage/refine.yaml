# @package _global_
# Stage 1: the refiner alone (paper: 50 epochs, 1 refinement iteration per training example).
stage:
  name: refine
  epochs: 50                 # used when trainer.max_steps is null
  iterations: 1              # refinement steps each example is trained through (the paper: 1); N > 1: steps 2..N
                             # start from the refiner's own refined pose, re-cut and re-rendered as at inference
  context: 2.0               # iterations > 1: observed crops are read this many times wider, then re-cut per step
  loss:
    refiner: l2              # l2: the paper's L2 on dt and dR; points: disentangled point matching on the model
    weight_trans: 1.0        # L2 on dt (object radii)
    weight_rot: 1.0          # L2 on dR (rotation vector / 20 deg)
    symmetry_aware: true     # targets towards the symmetric equivalent of the GT closest to the hypothesis
                             # (rotation about a symmetry axis is invisible; the paper's plain L2 targets: false)
data:
  mode: refine
