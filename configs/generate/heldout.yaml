# The held-out test domain of the learning benchmark (pipelines/learning_benchmark.py, docs/learning_result.md):
# shaped like a real test split (LM-O's camera and distances, a few objects on a table, sensor depth) and lit
# unlike the training data. Only what differs from paper.yaml; the differences from the training domain (the
# `fast` preset) are listed in docs/learning_result.md and checked by tests/datagen/test_heldout_domain.py.
preset: heldout
image: {width: 640, height: 480}   # LM-O's Kinect image
objects:
  count: [12, 16]          # a table of separate objects, not a pile
  size: [0.08, 0.20]       # largest extent; LM-O's objects are 10-26 cm across
  sizes_per_asset: 1
  variant_ratio: 0.0       # the objects' own appearance: no texture augmentation
platform:
  size: [0.7, 0.9]
  wall_height: 0.6
drop:
  area_fraction: 0.6
physics:
  max_seconds: 6.0
lights:
  count: [1, 2]            # training: 0-5 point, area and spot lights, 2700-8000 K
  types: [area]
  power: [150.0, 500.0]
  size: [0.3, 1.0]
  distance: [1.0, 2.5]
  color_temperature: [2800.0, 4000.0]  # warm indoor lamps
dome:
  strength: [0.05, 0.3]    # a dim room (training: 0.2-1.5)
  sun_elevation_deg: [30.0, 60.0]
cameras:
  count: 4
  radius: [0.7, 1.3]       # LM-O's objects are 0.7-1.3 m from the camera (median 1.0 m)
  elevation_deg: [25.0, 70.0]
  roll_deg: [-15.0, 15.0]
  fx: [572.0, 572.0]       # LM-O's fx (572.4 px at 640x480)
  target_jitter: 0.1
materials:
  roughness: [0.3, 0.9]
  platform_texture_scale: [60.0, 120.0]
render:
  samples: 24
  denoise: true
  max_bounces: 3
depth_sensor:
  enabled: true
writer:
  scenes_per_shard: 50
  scene_timeout_s: 900
