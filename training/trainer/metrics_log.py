"""The run's metric rows: ``metrics.jsonl``, ``metrics.csv`` and TensorBoard (rank 0 only).

``metrics.jsonl`` holds one JSON object per row (``{"step", "split": train|val, "time", values...}``),
``metrics.csv`` the same rows in long form (``step,split,name,value``), ``tb/`` the scalars and image
panels when TensorBoard is installed and ``trainer.tensorboard`` is true. On resume, rows after the
restored step (left by an interrupted run) are dropped.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


class MetricsLog:
    """Rows to ``metrics.jsonl`` and ``metrics.csv`` (rank 0), and to TensorBoard when enabled.

    ``resume_step``: rows with a larger step (from an interrupted run) are dropped; None: start new files.
    """

    def __init__(self, out: Path, resume_step: int | None, tensorboard: bool, enabled: bool = True):
        self.enabled = enabled
        self.jsonl, self.csv = out / "metrics.jsonl", out / "metrics.csv"
        self.tb = None
        if not enabled:
            return
        if resume_step is None:
            self.jsonl.write_text("")
            self.csv.write_text("step,split,name,value\n")
        else:
            self._truncate(resume_step)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                log.warning("trainer.tensorboard=true but tensorboard is not installed (pip install -e '.[logging]'); "
                            "metrics go to metrics.jsonl / metrics.csv only")
            else:
                kw = {"purge_step": resume_step + 1} if resume_step is not None else {}
                self.tb = SummaryWriter(str(out / "tb"), **kw)

    def _truncate(self, step: int) -> None:
        rows = []
        if self.jsonl.is_file():
            rows = [r for r in (json.loads(x) for x in self.jsonl.read_text().splitlines() if x.strip())
                    if r["step"] <= step]
        self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
        with open(self.csv, "w") as f:
            f.write("step,split,name,value\n")
            for r in rows:
                f.writelines(f"{r['step']},{r['split']},{k},{v!r}\n" for k, v in r.items()
                             if k not in ("step", "split"))

    def row(self, step: int, split: str, values: Mapping[str, float]) -> None:
        if not self.enabled:
            return
        vals = {k: float(v) for k, v in values.items()}
        with open(self.jsonl, "a") as f:
            f.write(json.dumps({"step": step, "split": split, **vals}) + "\n")
        with open(self.csv, "a") as f:
            f.writelines(f"{step},{split},{k},{v!r}\n" for k, v in vals.items())
        if self.tb is not None:
            for k, v in vals.items():
                if k != "time":
                    self.tb.add_scalar(f"{split}/{k}", v, step)

    def image(self, step: int, tag: str, img: np.ndarray) -> None:
        if self.enabled and self.tb is not None:
            self.tb.add_image(tag, img, step, dataformats="HWC")

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
