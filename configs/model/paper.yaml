# Networks exactly as in the FoundationPose paper (DESIGN.md, "Paper settings"): ~17 M parameters each,
# 160x160 crops, 20x20 tokens of 512, transformer layers with 4 heads and FF 512.
# Each network: `name` is an architecture (posenet.models.ARCHITECTURES), `args` its constructor arguments;
# build one with posenet.models.model_from_config(cfg.model.refiner). Same values as the registered
# variants refiner_paper / ranker_paper (a test keeps them equal).
name: paper
refiner:
  name: refiner
  args:
    in_channels: 6          # RGB + xyz map per crop
    width: 1.0              # channel multiplier: 64/128/256/512
    input_size: 160         # crop side in pixels (multiple of 8)
    heads: 4
    head_layers: 1          # transformer-encoder layers per head (translation, rotation)
    ff_ratio: 1.0           # feed-forward width / token width
    dropout: 0.1
    max_rotation_deg: 20.0  # R+ = exp(tanh(w) * 20 deg) R
ranker:
  name: ranker
  args:
    in_channels: 6
    width: 1.0
    input_size: 160
    heads: 4
    pair_layers: 1          # self-attention over each hypothesis' tokens
    hypothesis_layers: 1    # self-attention across the K hypotheses (no positional encoding)
    ff_ratio: 1.0
    dropout: 0.1
