"""Figures written to files: matplotlib's pyplot on the Agg backend and the one PNG writer.

Contact sheets and learning curves are drawn on machines without a display, so the backend is chosen before
pyplot is first imported.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, dpi: int = 110, **savefig: Any) -> Path:
    """Write a pyplot figure to ``path`` (its folder made as needed) and close it; returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, **savefig)
    pyplot().close(fig)
    return out
