# Training data pipeline: shards -> pose-conditioned crops + hypothesis renders (training.data.pipeline).
# Lengths in metres, angles in degrees, crop sizes in pixels. Paper values unless noted.
# Build a loader with training.data.build_loader(cfg.data); see training/data/batch.py for the batch schema.

root: ???              # dataset folder or URL from pipelines/generate.py (holds shards/, models/, objects.json);
                       # pipelines/train.py without data.root reads out/dataset (generate.py's default output,
                       # relative to the current directory) when it exists (training.config.resolve_data_root)
mode: refine           # refine | rank: which batches to build (a stage config sets this)
device: cpu            # where hypotheses are rendered and batches delivered: cpu | cuda | cuda:N
batch_size: 32         # examples per batch (a ranker example holds rank.num_hypotheses hypotheses)
seed: 0                # every random choice derives from (seed, rank, worker)
errors: raise          # raise | warn | skip: what a corrupt shard, sample or view does
crop_size: 160         # side of the square crops fed to the networks
profile: fpsynth       # preprocessing profile recorded in exports (posenet.profiles); crop ratios, xyz clip and
                       # depth filters below are its values (a test keeps them equal). foundationpose: the released
                       # FoundationPose inputs, whose settings then replace those keys (training.profile_config); init.*
                       # exported folders set it (pipelines/import_foundationpose.py)

shards:
  pattern: "*.tar"     # glob under ROOT/shards, e.g. "train-*.tar"
  resample: true       # true: each (rank, worker) draws shards with replacement, endless (MegaPose-style);
                       # false: epochs; each shard is read exactly once per epoch across all ranks x workers
  epochs: null         # resample=false only: number of epochs, null = endless
  cache: false         # data.root / val_root a URL (s3://bucket/ds, https://..., pipe:CMD {path}): keep each shard
                       # read on this node (the dataset's mirror in ~/.cache/fpsynth/remote), fetched once, checked
                       # against shards/index.json; false: stream every read from the URL

view_cache_mb: 256     # per loader process: each view's RGB and filtered depth, kept once made (least recently used
                       # out first), so that a view read again is neither decoded nor filtered again (about 0.35 MB
                       # a 256x192 view, 2.1 MB at 640x480: the demo's 48 views or the learning benchmark's 600
                       # fit, a large dataset read at random gains little; training.data.view_cache); 0 = off

shuffle:
  views: 32            # buffer of encoded views (about 0.1-0.5 MB each) before decoding
  examples: 128        # buffer of examples (about 230 KB per hypothesis: uint8 RGB + float16 xyz crops)

instances:             # which labelled instances become examples (one example per instance)
  min_visib_fract: 0.1     # meta visib_fract >= this
  min_px_count_visib: 100  # meta px_count_visib >= this (visible pixels)
  min_depth: 0.1           # GT t_z >= this; must exceed the z perturbation
  max_per_view: null       # at most this many instances per view (random); null = all
  object_split: null       # train | val: only objects whose objects.json split matches; null = all
  min_in_image_fract: 0.8  # share of the object's model points inside the image at the GT pose >= this. Our
                           # addition, on truncation alone: visib_fract (BOP's) already counts the part beyond
                           # the border as not visible, this asks for most of the object in view; 0 = keep all

depth:                 # observed-depth pre-processing before cropping (posenet.depth)
  erode: true
  erode_radius: 2          # window (2r+1)^2 pixels
  erode_diff_thresh: 0.005 # neighbours differing by more than this (m) count as bad. FoundationPose's code uses
                           # 0.001 on 640x480 sensor depth; on obliquely seen surfaces of low-resolution renders
                           # that drops most pixels (97% of a 128x96 view here), so 5 mm by default
  erode_ratio_thresh: 0.8  # a pixel with more than this fraction of bad/invalid window pixels is dropped
  bilateral: true
  bilateral_radius: 2
  bilateral_sigma_spatial: 2.0  # pixels
  bilateral_sigma_range: 0.01   # metres
  min_depth: 0.0                # depth below this (m) is invalid for both filters (foundationpose: 0.001)
  bilateral_mean_gate: null     # m: only neighbours this close to the window's mean depth count (foundationpose: 0.01)
  bilateral_fill: false         # fill invalid centres with the neighbours' weighted mean (foundationpose: true)

refine:
  crop_ratio: 1.2      # window side = crop_ratio * diameter * f / t_z (pixels)
  perturb:             # hypothesis = GT with noise (training.data.perturb)
    trans_max: [0.02, 0.02, 0.05]  # m per camera axis
    rot_max_deg: 20.0              # angle about a uniformly random axis
    trans_dist: uniform            # uniform: U(-max, max); normal: N(0, (max/2)^2) clipped
    rot_dist: uniform              # uniform: U(0, max); normal: |N(0, (max/2)^2)| clipped
    near_fraction: 0.0             # share of hypotheses whose translation offset is scaled by near_scale (our
    near_scale: 0.25               # addition: as after a refinement step, the rotation is what differs); 0: paper

rank:
  crop_ratio: 1.1
  num_hypotheses: 5    # K hypotheses per example, grouped as (B, K, ...)
  positive_deg: 10.0   # hypotheses within this rotation error (up to symmetry) are positives
  min_positive: 1      # at least this many positives per example (0: no guarantee)
  perturb:             # our choice (the paper does not say): wider rotations so negatives are common
    trans_max: [0.02, 0.02, 0.05]
    rot_max_deg: 30.0
    trans_dist: uniform
    rot_dist: uniform

target:                # refiner targets use the refiner's own rotation bound (model.refiner.args.max_rotation_deg)
  xyz_clip: 2.0             # normalised xyz pixels with any |component| >= this are zeroed

render:
  backend: warp        # a render backend of posenet.render.BACKENDS: warp (geometry.render.MeshRenderer, CPU or
                       # CUDA); recorded in exports, so inference renders with the same one
  where: auto          # worker: render in DataLoader workers; main: in the training process;
                       # auto: worker when device is cpu, main otherwise
  ambient: 0.3         # ambient fraction of the headlight shading
  max_meshes: null     # most meshes registered per renderer (LRU); null = all

augment:               # observed crops only (training.data.augment); p = probability per crop
  enabled: true
  color_p: 0.8
  brightness: 0.2      # additive, U(-b, b)
  contrast: 0.2        # factor U(1-c, 1+c)
  saturation: 0.2      # factor U(1-s, 1+s)
  hue: 0.03            # shift U(-h, h) turns
  blur_p: 0.3
  blur_sigma: [0.3, 1.5]          # pixels
  depth_noise_p: 0.5
  depth_noise_sigma: 0.002        # m, per pixel along the ray
  depth_dropout_p: 0.3
  depth_dropout_fraction: [0.0, 0.1]
  occlusion_p: 0.3
  occlusion_max_patches: 2
  occlusion_size: [0.1, 0.4]      # patch side as a fraction of the crop side

loader:
  num_workers: 2
  pin_memory: auto     # auto: when device is CUDA
  prefetch_factor: 2   # batches per worker in flight (num_workers > 0 only)
  persistent_workers: true
