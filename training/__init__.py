"""Training: the data pipeline (``training.data``: shards -> pose-conditioned crops and hypothesis renders),
losses (``losses``), stages (``stages``: refine, rank, e2e; refiner targets), re-cropping for e2e and
validation (``recrop``), network construction and ``init.*`` (``networks``), the config a run takes from its
preprocessing profile and ``init.*`` folders (``profile_config``), the trainer (``trainer``, one module per job;
entry point ``training.train.train``), validation (``validate``), the checkpoint file (``checkpoint_file``) and
export from checkpoints (``checkpoint_export``). The networks, the export format, the pose update, crops, depth
filters and render backends are ``posenet``'s, shared with inference.

Subpackages are imported explicitly (``from training.data import build_loader``) so that importing
``training`` stays cheap and pulls in no optional backend.

Layer rule (tests/test_layers.py): ``training`` imports ``posenet``, ``assets``, ``dataset`` and ``geometry``;
never ``inference`` (both stand on ``posenet``), ``datagen`` or ``textures``.
"""
