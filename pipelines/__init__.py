"""Command-line entry points: each parses arguments, calls one library function and maps errors to exit statuses
through ``pipelines.cli``.

Layer rule (tests/test_layers.py): ``pipelines`` is the top layer and may import every package.
"""
