"""What a generation run reports: :class:`GenerateSummary` (returned to the caller) and :class:`RunState` (the
driver's view while scenes finish: which succeeded, the models they use, progress)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from datagen.runs.models import ModelWriter
from dataset.layout import FAILURES, DatasetLayout


@dataclass
class GenerateSummary:
    requested: int = 0
    done_before: int = 0
    done_now: int = 0
    failed: dict[int, str] = field(default_factory=dict)
    images: int = 0
    seconds: float = 0.0
    shards_written: int = 0
    out: Path | str | None = None   # the dataset folder, or its URL

    @property
    def complete(self) -> bool:
        """Whether every requested scene is present (finished before or now)."""
        return self.done_before + self.done_now >= self.requested

    def incomplete_line(self) -> str:
        """What a run that left scenes missing says (with exit status 1 in ``pipelines/generate.py``)."""
        missing = self.requested - self.done_before - self.done_now
        failures = (f"{self.out}/{FAILURES}" if isinstance(self.out, str) else DatasetLayout(self.out).failures)
        where = f" (reasons in {failures})" if self.out is not None else ""
        return (f"{missing} of {self.requested} requested scenes failed{where}; run the same command again to "
                f"retry them")

    def lines(self) -> list[str]:
        out = [f"{self.requested} scenes requested: {self.done_before} already done, {self.done_now} generated now, "
               f"{len(self.failed)} failed; {self.images} images this run in {self.seconds:.0f} s"
               + (f" ({self.images / self.seconds * 3600:.0f} images/hour)" if self.seconds > 0 and self.images else "")]
        out += [f"  scene {sid:06d} failed: {reason}" for sid, reason in sorted(self.failed.items())]
        return out


class RunState:
    """The driver's view of a run: which scenes finished and succeeded, counts, models, progress."""

    def __init__(self, summary: GenerateSummary, models: ModelWriter, wanted: list[int], done: set[int],
                 progress: bool, t0: float):
        self.summary, self.models, self.t0 = summary, models, t0
        self.ok, self.finished = set(done), set(done)
        self.images = 0
        self.bar = tqdm(total=len(wanted), initial=len(done), desc="scenes", unit="scene", disable=not progress,
                        dynamic_ncols=True)

    def add(self, sid: int, result: dict[str, Any]) -> None:
        """Record a finished scene (ok or failed) and write the models it uses."""
        self.finished.add(sid)
        if result.get("status") == "ok":
            self.ok.add(sid)
            self.summary.done_now += 1
            self.images += len(result.get("instances_per_view", []))
            self.models.ensure(result.get("obj_ids", []))
        else:
            self.summary.failed[sid] = result.get("reason", "unknown")
        self.bar.update(1)
        elapsed = max(time.time() - self.t0, 1e-6)
        self.bar.set_postfix(failed=len(self.summary.failed), img_per_min=f"{self.images / elapsed * 60:.1f}")
