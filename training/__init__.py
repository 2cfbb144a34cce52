"""Training: the data pipeline (``training.data``: shards -> pose-conditioned crops and hypothesis renders),
the networks (``posenet.models``), losses, stages and checkpoint export.

Subpackages are imported explicitly (``from training.data import build_loader``) so that importing
``training`` stays cheap and pulls in no optional backend.

Layer rule (tests/test_layers.py): ``training`` imports ``posenet``, ``assets``, ``dataset`` and ``geometry``;
never ``inference`` (both stand on ``posenet``), ``datagen`` or ``textures``.
"""
