# Demos and tests: few objects, small images, few samples. Only what differs from paper.yaml.
preset: fast
image: {width: 256, height: 192}
objects:
  count: [8, 12]
  size: [0.06, 0.20]
  sizes_per_asset: 2
platform:
  size: [0.6, 0.8]
  wall_height: 0.6
drop:
  area_fraction: 0.5
physics:
  max_seconds: 6.0
cameras:
  radius: [0.45, 0.9]
  elevation_deg: [30.0, 80.0]
  roll_deg: [-30.0, 30.0]
render:
  samples: 8
  denoise: true
  max_bounces: 3
writer:
  scenes_per_shard: 50
  scene_timeout_s: 300
