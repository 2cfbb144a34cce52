"""Training: the data pipeline (``training.data``: shards -> pose-conditioned crops and hypothesis renders),
the networks (``training.models``), losses, stages and checkpoint export.

Subpackages are imported explicitly (``from training.data import build_loader``) so that importing
``training`` stays cheap and pulls in no optional backend.
"""
