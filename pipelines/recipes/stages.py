"""Stages of a recipe whose outputs are reused when it runs again.

A stage is a name, a *key* (the plain-data inputs it depends on: settings and the outputs of the stages before it)
and a function that does the work and returns its outputs (plain data). :meth:`Stages.run` records
``OUT/recipe/{name}.json`` (``{"key", "outputs", "seconds", "finished"}``, written atomically) when the function
returns; run again with the same key, the stage is not run and its recorded outputs are returned. A stage whose
inputs changed (or that never finished: interrupted, or failed) runs again, and so does every stage after it,
since their keys hold its outputs.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dataset.io import read_json, write_json

RECORDS = "recipe"
"""The folder of stage records inside a recipe's output folder."""


@dataclass
class StageTime:
    """How long a stage took when it ran (seconds), and whether this run reused it."""

    seconds: float
    reused: bool


@dataclass
class Stages:
    """The stage records of the recipe output folder ``out`` (module docstring)."""

    out: Path
    log: Callable[[str], None] = print
    times: dict[str, StageTime] = field(default_factory=dict)

    def record_path(self, name: str) -> Path:
        return Path(self.out) / RECORDS / f"{name}.json"

    def run(self, name: str, key: dict[str, Any], work: Callable[[], dict[str, Any]],
            present: Callable[[dict[str, Any]], bool] | None = None) -> dict[str, Any]:
        """The outputs of stage ``name``: recorded ones when its record has this ``key`` (and ``present(outputs)``
        says they are still there, when given: a deleted output is made again), else ``work()``'s."""
        path = self.record_path(name)
        key = plain(key)
        if path.is_file():
            rec = read_json(path, f"recipe stage record {name}")
            if rec.get("key") == key and (present is None or present(rec["outputs"])):
                self.times[name] = StageTime(float(rec.get("seconds", 0.0)), True)
                self.log(f"=== {name}: reused ({path})")
                return rec["outputs"]
        self.log(f"=== {name}")
        t0 = time.time()
        outputs = plain(work())
        seconds = time.time() - t0
        write_json(path, {"key": key, "outputs": outputs, "seconds": round(seconds, 2),
                          "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self.times[name] = StageTime(seconds, False)
        self.log(f"=== {name}: done in {seconds:.0f} s")
        return outputs


def plain(value: Any) -> Any:
    """JSON's view of ``value`` (paths as strings, tuples as lists), so a key compares equal to its record."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        return value.item()
    return value
