"""One scene job, wherever it runs (the local pool's threads or a Ray chunk task): its spec, its worker, its USD.

:class:`SceneJobs` holds what every scene job of a run needs, plain and picklable, so it travels to Ray tasks as
it is; a scene's spec is drawn from (seed, scene id, config, catalogue) by :meth:`SceneJobs.spec_json`, so it is
the same bytes wherever the job runs. :func:`run_scene_job` runs one scene's worker process
(:func:`datagen.runs.processes.run_worker`) and then writes its ``scene.usda``.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from datagen.runs.models import usd_available
from datagen.runs.processes import WORKER, WorkerSet, run_worker
from datagen.scene_spec import CatalogueEntry, sample_scene
from dataset.io import read_json, write_json
from dataset.layout import SCENE_GT_INFO, DatasetLayout


@dataclass(frozen=True)
class SceneJobs:
    """What every scene job of a run needs (module docstring)."""

    out: Path
    lib_root: Path
    config: dict[str, Any]          # the resolved generate config
    seed: int
    catalogue: tuple[CatalogueEntry, ...]
    variants: dict[str, list[str]]
    hdr_files: tuple[str, ...]
    timeout: float                  # seconds per scene
    threads: int                    # render threads per scene
    split: str                      # shard name prefix
    scenes_per_shard: int
    worker: tuple[str, ...] = WORKER  # the worker program (datagen.runs.processes.WORKER)

    @functools.cached_property
    def _cfg(self) -> DictConfig:
        return OmegaConf.create(self.config)

    def spec_json(self, sid: int) -> str:
        return sample_scene(self._cfg, self.seed, sid, list(self.catalogue), self.variants,
                            list(self.hdr_files)).to_json()

    def run(self, sid: int, workers: WorkerSet) -> dict[str, Any]:
        """:func:`run_scene_job` of scene ``sid``."""
        return run_scene_job(self.out, self.lib_root, self.spec_json(sid), sid, self.timeout, self.threads, workers,
                             self.worker)


def scene_done(out: Path, sid: int) -> bool:
    """Whether scene ``sid`` of ``out`` finished: an ok result and its BOP folder's last file."""
    layout = DatasetLayout(out)
    res = layout.result(sid)
    if not res.exists() or not (layout.scene(sid) / SCENE_GT_INFO).exists():
        return False
    try:
        return read_json(res).get("status") == "ok"
    except ValueError:
        return False


def run_scene_job(out: Path, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
                  workers: WorkerSet, worker: tuple[str, ...] = WORKER) -> dict[str, Any]:
    """One scene, wherever it runs: the worker process, then ``scene.usda`` if it succeeded. Returns the result."""
    result = run_worker(out, lib_root, spec_json, sid, timeout, threads, workers, worker)
    if result.get("status") == "ok" and usd_available():
        from datagen.writers.usd import write_scene_usd_from_run  # usd-core: optional

        try:
            write_scene_usd_from_run(out, sid)
        except Exception as exc:  # a bad USD file must cost this scene only
            result = {"scene_id": sid, "status": "failed", "reason": f"USD writer: {type(exc).__name__}: {exc}"}
            write_json(DatasetLayout(out).result(sid), result)
    return result


def backfill_usd(out: Path, sid: int) -> None:
    """``scene.usda`` of a scene finished by a version that did not write one (a warning if that fails)."""
    from datagen.writers.usd import write_scene_usd_from_run  # usd-core: optional

    try:
        write_scene_usd_from_run(out, sid)
    except Exception as exc:
        warnings.warn(f"scene {sid:06d}: cannot write scene.usda ({type(exc).__name__}: {exc})", stacklevel=2)
