# Demos and tests: small images, a small pile of objects, few samples. Only what differs from paper.yaml.
preset: fast
image: {width: 256, height: 192}
objects:
  count: [18, 24]        # a pile, so objects occlude each other (benchmarks/exposure.py: occlusion, size, clipping)
  size: [0.05, 0.16]
  sizes_per_asset: 2
platform:
  size: [0.5, 0.6]
  wall_height: 0.6
drop:
  area_fraction: 0.5
physics:
  max_seconds: 6.0
  freeze_at_rest: false  # the paper preset's cheaper settling changes piles; the fast preset's datasets stay as
  hull_subdivisions: 0   # they were (small piles: their physics costs little)
cameras:
  radius: [0.35, 0.6]    # objects 56 px across at 256x192 (median over 20 scenes, benchmarks/exposure.py)
  elevation_deg: [30.0, 80.0]
  roll_deg: [-30.0, 30.0]
render:
  samples: 8
  denoise: true
  max_bounces: 3
writer:
  scenes_per_shard: 50
  scene_timeout_s: 300
