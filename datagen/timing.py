"""Seconds by phase of a scene's work, recorded around each phase rather than through it."""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterator


class Timing(dict):
    """``{phase: seconds}``; :meth:`phase` times a block."""

    @contextmanager
    def phase(self, name: str, cpu: str | None = None) -> Iterator[None]:
        """Wall seconds of the block as ``name`` (and this process's CPU seconds as ``cpu``, when given)."""
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self[name] = time.perf_counter() - t0
            if cpu is not None:
                self[cpu] = time.process_time() - c0
