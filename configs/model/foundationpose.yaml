# The layouts of FoundationPose's released networks (posenet.models.foundationpose): RefineNet with its fixed
# positional buffer and dropout 0.1, ScoreNetMultiPair with bare attention. To fine-tune the released weights,
# import them (pipelines/import_foundationpose.py) and start from them with init.refiner=DIR/refiner /
# init.ranker=DIR/ranker: the networks and the preprocessing profile then come from those folders, so this group
# is only needed to train these layouts from scratch (with data.profile=foundationpose for the released inputs).
# Same values as the registered variants refiner_foundationpose / ranker_foundationpose (a test keeps them equal).
name: foundationpose
refiner:
  name: foundationpose_refiner
  args:
    in_channels: 6
    width: 1.0
    input_size: 160
    heads: 4
    ff_ratio: 1.0
    dropout: 0.1
    max_rotation_deg: 20.0
ranker:
  name: foundationpose_ranker
  args:
    in_channels: 6
    width: 1.0
    input_size: 160
    heads: 4
