# The paper's settings (FoundationPose, CVPR 2024), with Blender in place of Isaac Sim.
# Units: metres, degrees where the key says _deg, watts for light power, kelvin for colour temperature.
preset: paper
image: {width: 640, height: 480}
objects:
  count: [70, 90]            # objects dropped per scene
  size: [0.05, 0.30]         # largest extent, metres
  sizes_per_asset: 3         # size pool per asset and dataset: an obj_id is one (asset, variant, size)
  variant_ratio: 0.5         # chance to use a texture-augmented variant when the asset has some
  max_assets: null           # cap on distinct library assets the dataset uses (null = all of the split)
platform:
  size: [1.0, 1.5]           # square side, metres
  thickness: 0.2
  wall_height: 1.5           # invisible passive colliders around the platform
drop:
  area_fraction: 0.7         # objects start above this central share of the platform side
  base_height: 0.05          # lowest layer's clearance above the platform
  clearance: 0.005           # metres between the objects' turned bounding boxes at the start (no overlaps)
  candidates: 64             # random spots tried per object; the lowest free one is taken
physics:
  fps: 10                    # frames of the bake: Blender evaluates every object each frame, so few frames...
  substeps: 20               # ...of many Bullet steps (200 Hz; the same steps as 20 x 10, 10 % less CPU time)
  solver_iterations: 30      # 20 seed-7 paper piles: 20/20 at rest, none sunk into the platform, 5.3 CPU-s each;
                             # 10 iterations: 19/20, 8 objects 2-11 mm deep, 5.8 CPU-s; 600 Hz cost 2x
  max_seconds: 12.0          # time limit of the simulation
  min_seconds: 1.0
  check_every: 2             # frames between rest checks (0.2 s)
  lin_vel_threshold: 0.02    # m/s, absolute, every object
  ang_vel_threshold: 0.3     # rad/s, absolute, every object
  friction: [0.4, 1.0]
  restitution: [0.0, 0.2]
  density: [200.0, 1200.0]   # kg/m^3, mass from volume
  collision_margin: 0.0005   # metres; Blender's default (4 cm) would float small objects
  deactivation: true         # Bullet puts objects to sleep once they have moved slower than below for 2 s
  deactivate_lin_vel: 0.05   # m/s
  deactivate_ang_vel: 0.3    # rad/s
  freeze_at_rest: true       # freeze each object (kinematic) at the check where it has rested through two checks
  stage_seconds: 1.0         # freeze_at_rest false: settle in stages, after each freeze what rests; 0 = one bake
  hull_subdivisions: 3       # convex objects collide as their farthest vertices along 642 directions, grown to hold
                             # the whole object (datagen/blender/build.py support_hull); 0 = the mesh's own hull
  max_escaped_fraction: 0.2  # more objects outside the walls than this fails the scene
lights:
  count: [0, 5]
  types: [point, area, spot]
  power: [20.0, 300.0]       # watts
  size: [0.05, 1.0]          # radius or side, metres
  distance: [0.8, 3.0]       # from the platform centre
  elevation_deg: [20.0, 85.0]
  color_temperature: [2700.0, 8000.0]
  spot_angle_deg: [30.0, 90.0]
dome:
  hdr_dir: null              # folder of .hdr/.exr environment maps; null = Blender's procedural sky
  strength: [0.2, 1.5]
  sun_elevation_deg: [5.0, 85.0]
  air_density: [0.5, 2.0]
  dust_density: [0.0, 3.0]
cameras:
  count: 2
  radius: [0.2, 3.0]         # from the look-at point, metres
  elevation_deg: [15.0, 89.0]
  roll_deg: [-180.0, 180.0]
  fx: [500.0, 800.0]         # pixels at image width 640 (scaled with the width)
  K: null                    # [fx, fy, cx, cy] pixels at image.width x image.height, every view's (generate.py
                             # --camera DIR/camera.json sets it and the image size); null: cameras.fx, centred
  target_jitter: 0.05        # look-at point = a settled object's centre + uniform jitter (metres)
targets:                     # generate.py --targets LIB: a BOP dataset's objects (prepare_assets.py --source bop:DIR)
  count: [20, 20]            # target objects per scene, with replacement, at their true size, under their obj_ids
  variant_ratio: 0.0         # chance to use a texture variant of a target (0: the model's own look)
  upright: false             # drop targets upright (turned about their z axis only), as LM-style objects stand
  distractor_labels: true    # label the distractors (--distractors LIB, counted and sized by objects.*); false:
                             # leave them out of the labels and models/, as BOP's PBR data does
  distractor_obj_ids_from: 1000  # the distractors' first obj_id (above every target's, so none can take one)
materials:
  roughness: [0.05, 0.95]
  metallic_probability: 0.2
  specular: [0.2, 0.8]
  platform_texture_scale: [2.0, 40.0]
render:
  samples: 16
  adaptive_threshold: 0.05
  denoise: true
  max_bounces: 4
  exposure: [-0.5, 0.5]      # stops, random per scene, on top of the auto exposure (datagen/tonemap.py)
  tone_mapping: filmic       # filmic: film-like highlight roll-off (white at 5.3 stops over middle grey);
                             # standard: clip linear RGB at 1 (Blender's Standard view; blows out under lamps)
  auto_exposure: true        # scale each view so its log-average luminance is exposure_key, as a camera would
  exposure_key: 0.18         # linear, (0, 1]: 0.18 = middle grey
  threads: 0                 # 0 = chosen by the scheduler (locally: twice a worker's share of the cores)
  device: auto               # auto (a GPU when Cycles finds one, else the CPU) | cpu | cuda | optix
  rgb_format: jpg
depth_sensor:                # the depth files as an RGB-D sensor would measure them (datagen/sensor_depth.py);
  enabled: false             # labels always come from the exact depth; the learning benchmark's held-out domain
  noise_base: 0.0012         # m: axial noise sigma = noise_base + noise_quad * (z - noise_z0)^2 (Kinect fit)
  noise_quad: 0.0019         # 1/m
  noise_z0: 0.4              # m
  edge_jump: 0.01            # m: 4-neighbours this far apart in depth make a depth edge
  edge_px: 1                 # pixels on each side of an edge that may be lost
  edge_drop: 0.6             # probability an edge pixel is lost
  dark_threshold: 0.06       # image luminance in [0, 1] under which a pixel may be lost...
  dark_drop: 0.7             # ...with this probability
  specular_drop: 0.5         # probability a pixel of a metallic or glossy object is lost
  specular_roughness: 0.15   # objects with roughness under this count as glossy
  disparity_step: 0.125      # px: depth from disparity = fx * baseline / z rounded to this step; 0 = none
  baseline: 0.075            # m
writer:
  depth_scale: 0.1           # BOP: depth_mm = png_value * depth_scale
  scenes_per_shard: 500      # 1000 views per shard with 2 cameras
  scene_timeout_s: 900
sequence:
  frames: 0                  # > 0: render the settled scene from a smooth camera trajectory of this many frames
  arc_deg: [60.0, 150.0]     # azimuth swept over the sequence
  elevation_wobble_deg: 8.0
  radius_wobble: 0.1         # relative
  moving_object: false       # also move one object smoothly (lifted above the pile and turned)
  lift: 0.12                 # metres above its settled pose, at the peak of the motion
  spin_deg: 120.0            # rotation about the world z axis over the sequence
