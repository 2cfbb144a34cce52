"""Puts this checkout's root on ``sys.path`` (first, unless it is there already), so ``python benchmarks/NAME.py``
measures the code beside it.

Running a script puts only ``benchmarks/`` on the path, and the venv's editable install may point at another
checkout (and does not install ``benchmarks`` itself). Every benchmark imports this module before the project's
packages: ``import _root  # noqa: F401``.
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
