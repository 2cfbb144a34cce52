# Narrow networks that train on 2 CPU cores: width 0.25 (16/32/64/128 channels, tokens of 128),
# 96x96 crops (12x12 tokens), no dropout; ~1.1 M parameters each. Same values as the registered
# variants refiner_small / ranker_small (a test keeps them equal).
name: small
refiner:
  name: refiner
  args:
    in_channels: 6
    width: 0.25
    input_size: 96
    heads: 4
    head_layers: 1
    ff_ratio: 1.0
    dropout: 0.0
    max_rotation_deg: 20.0
ranker:
  name: ranker
  args:
    in_channels: 6
    width: 0.25
    input_size: 96
    heads: 4
    pair_layers: 1
    hypothesis_layers: 1
    ff_ratio: 1.0
    dropout: 0.0
