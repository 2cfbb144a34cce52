"""One scene job, wherever it runs (the local pool's threads or a Ray chunk task): its spec, its worker, its USD.

:class:`SceneJobs` holds what every scene job of a run needs, plain and picklable, so it travels to Ray tasks as
it is; a scene's spec is drawn from (seed, scene id, config, catalogue) by :meth:`SceneJobs.spec_json`, so it is
the same bytes wherever the job runs. :func:`run_scene_job` runs one scene's worker process
(:func:`datagen.runs.processes.run_worker`) and then writes its ``scene.usda``. For a dataset URL
(``remote``) a finished scene is then sent there (:meth:`datagen.runs.storage.RunStorage.push_scene`); for a
library URL (``lib_url``) the folders of the scene's assets are fetched into the node's library cache first.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from datagen.runs.library_cache import LibraryCache
from dataset.usd import usd_available
from datagen.runs.processes import WORKER, WorkerSet, run_worker
from datagen.runs.storage import RunStorage
from datagen.scene_sampling import sample_scene
from datagen.scene_spec import CatalogueEntry, SceneSpec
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
    remote: str | None = None       # the dataset URL (None: ``out`` is the dataset)
    lib_url: str | None = None      # the library URL (None: ``lib_root`` is the library)
    node: str | None = None         # the Ray node running the jobs (recorded in results as ``ray_node``)

    @functools.cached_property
    def _cfg(self) -> DictConfig:
        return OmegaConf.create(self.config)

    @functools.cached_property
    def _library(self) -> LibraryCache:
        cache = LibraryCache(self.lib_url)
        cache.open()
        return cache

    def spec_json(self, sid: int) -> str:
        return sample_scene(self._cfg, self.seed, sid, list(self.catalogue), self.variants,
                            list(self.hdr_files)).to_json()

    def run(self, sid: int, workers: WorkerSet) -> dict[str, Any]:
        """:func:`run_scene_job` of scene ``sid`` (module docstring: library and dataset URLs)."""
        spec_json = self.spec_json(sid)
        if self.lib_url:
            self._library.ensure(o.asset_key for o in SceneSpec.from_json(spec_json).objects)
        result = run_scene_job(self.out, self.lib_root, spec_json, sid, self.timeout, self.threads, workers,
                               self.worker)
        if self.node is not None:
            result = dict(result, ray_node=self.node)
            write_json(DatasetLayout(self.out).result(sid), result)
        if self.remote and result.get("status") == "ok":
            RunStorage(self.out, self.remote).push_scene(sid)
        return result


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
        from datagen.runs.usd import write_scene_usd_from_run

        try:
            write_scene_usd_from_run(out, sid)
        except Exception as exc:  # a bad USD file must cost this scene only
            result = {"scene_id": sid, "status": "failed", "reason": f"USD writer: {type(exc).__name__}: {exc}"}
            write_json(DatasetLayout(out).result(sid), result)
    return result


def backfill_usd(out: Path, sid: int) -> None:
    """``scene.usda`` of a scene finished by a version that did not write one (a warning if that fails)."""
    from datagen.runs.usd import write_scene_usd_from_run

    try:
        write_scene_usd_from_run(out, sid)
    except Exception as exc:
        warnings.warn(f"scene {sid:06d}: cannot write scene.usda ({type(exc).__name__}: {exc})", stacklevel=2)
