# Training entry config: `python pipelines/train.py stage=refine|rank|e2e [group=option ...] [key=value ...]`.
# Groups by concern: data (the pipeline, configs/data), model (networks, configs/model), stage (what is trained
# and how, configs/stage), trainer (devices, optimiser, schedule, logging, configs/trainer), debug (optional:
# `debug=default` forces CPU, no workers, a few steps), recipe (optional: `recipe=small`, the recipe measured to
# learn on a CPU, docs/learning_result.md). Lengths in metres, angles in degrees.
defaults:
  - data: default
  - model: paper
  - stage: refine
  - trainer: default
  - debug: null
  - _self_
  - recipe: null           # recipe=small: the CPU recipe (configs/recipe/small.yaml) over the groups above

out: out/train/${stage.name}   # run folder: checkpoints/, metrics.jsonl, metrics.csv, tb/, panels/, hydra/
resume: false                  # true: continue from the newest checkpoint in ${out}/checkpoints (fresh start if none)
seed: 0                        # model init, dropout; the data stream derives its own seeds from data.seed

val_root: null                 # held-out dataset (generate.py --split val); null: no validation

init:                          # start networks from earlier stages: a training checkpoint (.pt) or an exported folder
  refiner: null                # e.g. out/train/refine/checkpoints/last.pt
  ranker: null                 # e.g. out/train/rank/checkpoints/last.pt
  ranker_encoder: null         # a refiner (.pt or exported folder): start the ranker's pair encoder and positional
                               # embedding from it (our addition: the rank stage then learns from features that
                               # already see pose differences; ignored when init.ranker is set)

val:                           # validation on held-out objects (training.validate), every trainer.val_every steps
  batch_size: 8
  max_batches: 16              # examples = batch_size * max_batches (fewer if the split is small)
  iterations: [1, 3]           # refiner: errors after this many refinement steps
  context: 2.0                 # refiner: observed crops are read this many times wider, then re-cut around each pose
  object_split: null           # train | val: filter val_root's objects.json; null: all objects of val_root
  instances: null              # which labelled instances are measured: keys of data.instances replaced for
                               # validation; null: data.instances as training uses them. A run that trains on
                               # other instances keeps its measured set, e.g. val.instances={min_visib_fract:0.1}
  seed: 1234                   # fixed hypotheses, so every validation sees the same ones
  add_points: 1000             # model points per object for ADD / ADD-S
  perturb:                     # validation hypotheses; null: the training data's (data.refine/rank.perturb), so a
    refine: null               # run that trains on other noise can still be measured on the paper's, e.g.
    rank: null                 # val.perturb.refine={trans_max:[0.02,0.02,0.05],rot_max_deg:20,trans_dist:uniform}

data:
  crop_size: ${model.refiner.args.input_size}   # crops must match the networks' input size

hydra:
  run:
    dir: ${out}/hydra/rank${oc.env:RANK,0}     # keep Hydra's own files inside the run folder
  sweep:
    dir: ${out}/multirun
  job:
    chdir: false
