"""What training and inference share: the networks, their registry and export format, the pose update, crops and
the depth filters.

Layer rule (tests/test_layers.py): ``posenet`` imports ``dataset`` and ``geometry`` only; ``training`` and
``inference`` both stand on it and never import each other.
"""
