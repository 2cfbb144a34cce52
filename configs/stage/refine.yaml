# @package _global_
# Stage 1: the refiner alone (paper: 50 epochs, 1 refinement iteration per training example).
stage:
  name: refine
  epochs: 50                 # used when trainer.max_steps is null
  loss:
    weight_trans: 1.0        # L2 on dt (object radii)
    weight_rot: 1.0          # L2 on dR (rotation vector / 20 deg)
    symmetry_aware: true     # targets towards the symmetric equivalent of the GT closest to the hypothesis
                             # (rotation about a symmetry axis is invisible; the paper's plain L2 targets: false)
data:
  mode: refine
