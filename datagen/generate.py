"""Generate a dataset: the orchestration of a run (:func:`generate_dataset`, the public entry).

Every scene runs in a fresh ``python -m datagen.worker`` process (Blender grows in memory across scenes and a
crash must cost one scene only). Scene ``i`` is fully determined by (seed, i) and the config, so the dataset
does not depend on scheduling: scenes finish in any order, and shard ``n`` always holds the views of scenes
``[n*S, (n+1)*S)`` in order, written as soon as all of them are finished. Re-running into the same ``--out``
resumes: finished scenes and up-to-date shards are kept, the rest is done.

Two schedulers share this code path (:func:`datagen.runs.jobs.run_scene_job` per scene,
:func:`datagen.runs.shards.write_chunk_shard` per shard): the local thread pool (:mod:`datagen.runs.local`),
and Ray (``ray="local" | "auto" | ADDRESS``, see :mod:`datagen.runs.distributed`), where one task renders the
scenes of one shard and writes that shard itself. The parts of a run, one job each, are in
:mod:`datagen.runs`: the manifest (``manifest``), the models writer (``models``), shard scheduling
(``shards``), the worker processes (``processes``), the scene job (``jobs``), the two schedulers (``local``,
``distributed``) and what a run reports (``state``).

Before anything is written, every option and the whole config are validated (:mod:`datagen.config`), and an
existing dataset in ``out`` is checked to match (seed, split, config): a refused command leaves no folder and
no file behind, and the corrected command then works on the same folder. Errors a user can fix are
:class:`geometry.errors.ConfigError`.

Workers never outlive the run (:mod:`datagen.runs.processes`): each worker dies with the process that started
it, however that process dies (:mod:`datagen.worker`), Ctrl-C or SIGTERM (``KeyboardInterrupt`` from
``pipelines/cli.py``) kills every running worker before the exception goes on, and a per-scene lock
(``.work/locks/``, held by the worker's process group) makes a re-run skip, and report as failed, a scene whose
old worker is somehow still alive rather than run it twice.
"""
from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from omegaconf import DictConfig

from assets.build import build_library
from assets.decompose import outdated
from assets.library import Library
from datagen.catalogue import variants_map
from datagen.config import config_to_dict, format_value, load_generate_config
from datagen.runs import manifest as manifests
from datagen.runs.distributed import run_on_ray
from datagen.runs.jobs import SceneJobs, backfill_usd
from datagen.runs.local import run_local
from datagen.runs.models import ModelWriter
from datagen.runs.processes import WORKER
from datagen.runs.shards import ShardScheduler
from datagen.runs.library_cache import LibraryCache
from datagen.runs.state import GenerateSummary, RunState
from datagen.targets import scene_library, target_catalogue, write_scene_library
from datagen.runs.storage import RunStorage
from dataset import storage
from dataset.host import usable_cores
from dataset.io import read_json, write_json
from dataset.layout import DEFAULT_DATASET, SCENE_USD, DatasetLayout
from dataset.usd import USD_MISSING
from geometry.errors import ConfigError

__all__ = ["BUILTIN_DONE", "DEFAULT_DATASET", "GenerateSummary", "default_library_dir", "ensure_builtin_library",
           "generate_dataset"]

BUILTIN_DONE = ".builtin_complete.json"
"""Marker of a finished built-in library build (an interrupted first build has a partial library.json)."""


def default_library_dir() -> Path:
    """Where the built-in library is built on first use unless a caller names another folder
    (``generate_dataset(builtin_library=...)``; the command line reads it from ``FPSYNTH_LIBRARY``)."""
    return Path.home() / ".cache" / "fpsynth" / "library-builtin"


def ensure_builtin_library(path: Path | None = None, limit: int | None = None, progress: bool = True) -> Path:
    """The built-in asset library at ``path`` (default :func:`default_library_dir`), built on first use."""
    path = path or default_library_dir()
    done = path / BUILTIN_DONE
    if not done.exists():  # first use, or a first build that was interrupted: build_library resumes it
        summary = build_library("builtin", path, limit=limit, progress=progress)
        if limit is None:
            write_json(done, {"assets": summary.total, "rejected": len(summary.rejected)})
    return path


def local_render_threads(cores: int, workers: int) -> int:
    """Cycles threads of each of ``workers`` local workers on ``cores`` cores: twice a worker's share of the cores
    (at most all), so that while one worker simulates, labels or writes on one core, another's Cycles uses the
    cores it leaves idle (images per hour for 1 and 2 threads each: docs/performance.md)."""
    return max(1, min(cores, 2 * cores // max(1, workers)))


def generate_dataset(out: str | Path, n_scenes: int, assets: str | Path | None = None, preset: str = "paper",
                     overrides: list[str] | None = None, workers: int | None = None, seed: int = 0,
                     split: str | None = "train", start: int = 0, progress: bool = True,
                     ray: str | None = None, worker: Sequence[str] = WORKER, targets: str | Path | None = None,
                     record: dict[str, Any] | None = None,
                     builtin_library: str | Path | None = None) -> GenerateSummary:
    """Generate scenes ``start .. start+n_scenes-1`` into ``out`` (resuming whatever is already there).

    ``assets``: the library the scenes' objects come from; None (without ``targets``) means the built-in
    library, built on first use in ``builtin_library`` (None: :func:`default_library_dir`).

    ``targets``: a library of a BOP dataset's objects (:mod:`datagen.targets`): they go into every scene at their
    true size under their obj_ids, and ``assets`` is then the distractors' library (None: no distractors; the
    split applies to the distractors). ``record``: more fields for a new dataset's manifest (where the camera or
    the targets came from).

    ``ray``: None runs scenes in a local pool of ``workers`` processes; ``"local"`` starts Ray on this machine
    (or uses the Ray instance this process already started), ``"auto"`` joins the running cluster, any other
    string is a cluster address (``ray://host:10001`` or ``host:6379``). ``out`` and ``assets`` may be URLs
    (``s3://bucket/prefix``, :mod:`datagen.runs.storage`); with Ray, a local ``out`` must be a path every node
    sees (a shared filesystem). With Ray ``workers`` is unused (the cluster's CPUs decide) and each scene
    renders with ``render.threads`` threads (1 when 0) on as many CPUs; locally, ``render.threads: 0`` gives each
    worker :func:`local_render_threads`. The dataset is the same either way.
    ``worker``: the scene worker program, ``python`` arguments before its options (default
    ``-m datagen.worker``; tests pass a wrapper that makes chosen scenes fail).
    """
    t0 = time.time()
    _check_arguments(n_scenes, start, workers, seed, split, ray)
    wanted = list(range(start, start + n_scenes))
    store = RunStorage.open(out)  # a dataset URL: a node-local staging folder (datagen.runs.storage)
    try:
        return _generate(store, wanted, assets, preset, overrides, workers, seed, split, progress, ray, worker, t0,
                         targets, record, builtin_library)
    finally:
        store.close()


def _generate(store: RunStorage, wanted: list[int], assets: str | Path | None, preset: str,
              overrides: list[str] | None, workers: int | None, seed: int, split: str | None, progress: bool,
              ray: str | None, worker: Sequence[str], t0: float, targets: str | Path | None = None,
              record: dict[str, Any] | None = None, builtin_library: str | Path | None = None) -> GenerateSummary:
    """:func:`generate_dataset` once its arguments are checked, with the dataset's files in ``store``."""
    out = store.local
    layout = DatasetLayout(out)
    cfg = load_generate_config(preset, overrides)
    hdr_files = _hdr_files(cfg)
    lib_url = str(assets) if storage.is_url(assets) else None
    library = LibraryCache(lib_url) if lib_url else None
    if targets is None:
        lib = (_open_remote_library(library) if library else
               _open_library(Path(assets) if assets else
                             ensure_builtin_library(Path(builtin_library) if builtin_library else None,
                                                    progress=progress)))
    elif lib_url or storage.is_url(targets):
        raise ConfigError("--targets and --distractors: libraries at URLs are not supported with targets; give "
                          "local folders (the dataset itself may be a URL)")
    else:
        lib = scene_library(layout.scene_library, _open_library(Path(targets), "--targets"),
                            _open_library(Path(assets), "--distractors") if assets else None)
    _warn_outdated_hulls(lib, builtin=not assets and targets is None)
    store.pull_driver_files(wanted)
    existing = manifests.open_existing(out, cfg, lib, seed, split)
    catalogue = None if existing else (manifests.new_catalogue(cfg, lib, seed, split) if targets is None
                                       else target_catalogue(cfg, lib, seed, split))
    # everything above only reads: a refused command leaves no folder and no file behind
    out.mkdir(parents=True, exist_ok=True)
    for d in layout.work_dirs():
        d.mkdir(parents=True, exist_ok=True)
    if targets is not None:
        write_scene_library(lib)
    if not existing:
        manifest, catalogue = manifests.create(out, cfg, lib, seed, split, preset, catalogue, record, library=lib_url)
        store.push(p for p in (layout.objects, layout.camera, layout.manifest) if p.exists())
    else:
        manifest, catalogue = existing
    summary = GenerateSummary(requested=len(wanted), out=store.url or out)
    done = {s for s in wanted if store.scene_done(s)}
    summary.done_before = len(done)
    todo = [s for s in wanted if s not in done]
    models = ModelWriter(out, lib, catalogue, publish=store.push if store.remote else None,
                         fetch=library.ensure if library else None)
    if not models.usd:
        warnings.warn(USD_MISSING, stacklevel=3)
    shards = ShardScheduler(out, split or "all", int(cfg.writer.scenes_per_shard), wanted, storage=store)
    for s in done:
        models.ensure(read_json(layout.result(s)).get("obj_ids", []))
        if models.usd and not store.remote and not (layout.scene(s) / SCENE_USD).exists():
            backfill_usd(out, s)
    shards.flush(set(done), set(done))

    cores = usable_cores()
    workers = max(1, min(workers or cores, len(todo) or 1))
    if ray is None:
        threads = local_render_threads(cores, workers) if int(cfg.render.threads) == 0 else int(cfg.render.threads)
    else:
        threads = int(cfg.render.threads) or 1
    jobs = SceneJobs(out=out, lib_root=lib.root, config=config_to_dict(cfg), seed=seed, catalogue=tuple(catalogue),
                     variants=variants_map(catalogue), hdr_files=tuple(hdr_files),
                     timeout=float(cfg.writer.scene_timeout_s), threads=threads, split=split or "all",
                     scenes_per_shard=int(cfg.writer.scenes_per_shard), worker=tuple(worker), remote=store.url,
                     lib_url=lib_url)
    state = RunState(summary, models, wanted, done, progress, t0)
    try:
        if ray is None:
            run_local(jobs, todo, workers, state, shards)
        else:
            run_on_ray(ray, jobs, todo, state, shards)
    finally:
        state.bar.close()
    summary.images = state.images
    summary.shards_written = shards.written
    summary.seconds = time.time() - t0
    manifests.finish(out, manifest, state.ok, summary.failed, scenes=store.scene_count() if store.remote else None)
    store.push([layout.failures, layout.manifest])
    return summary


def _check_arguments(n_scenes: Any, start: Any, workers: Any, seed: Any, split: Any, ray: Any) -> None:
    """The options of :func:`generate_dataset`, named as ``pipelines/generate.py`` spells them."""
    for option, value, low in (("--scenes", n_scenes, 1), ("--start", start, 0), ("--seed", seed, 0)):
        if not _is_integer(value) or value < low:
            raise ConfigError(f"{option}: expected an integer >= {low}, got {format_value(value)}")
    if workers is not None and (not _is_integer(workers) or workers < 1):
        raise ConfigError(f"--workers: expected an integer >= 1 (or none: one per core), got {format_value(workers)}")
    if split not in ("train", "val", None):
        raise ConfigError(f"--split: expected train, val or all, got {format_value(split)}")
    if ray is not None and (not isinstance(ray, str) or not ray.strip()):
        raise ConfigError(f"--ray: expected local, auto or a cluster address, got {format_value(ray)}")


def _is_integer(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _warn_outdated_hulls(lib: Library, builtin: bool) -> None:
    """Say so when the library's collision shapes come from an older decomposition (it still works)."""
    old = outdated(lib)
    if old:
        fix = (f"delete {lib.root} and it is built again on first use" if builtin else
               "build the library again into a new folder (python pipelines/prepare_assets.py --assets NEW ...)")
        warnings.warn(f"{len(old)} of {len(lib)} assets in {lib.root} collide as hulls of an older convex "
                      f"decomposition, which lay inside the surface (objects can rest a few mm deep in the "
                      f"platform); {fix}", stacklevel=4)


def _open_library(root: Path, option: str = "--assets") -> Library:
    try:
        return Library.open(root.resolve())
    except FileNotFoundError as exc:
        raise ConfigError(f"{option}: {exc}") from None


def _open_remote_library(cache: LibraryCache) -> Library:
    try:
        return cache.open()
    except FileNotFoundError as exc:
        raise ConfigError(f"--assets: {exc}") from None


def _hdr_files(cfg: DictConfig) -> list[str]:
    d = cfg.dome.hdr_dir
    if not d:
        return []
    root = Path(d).expanduser()
    if not root.is_dir():
        raise ConfigError(f"dome.hdr_dir: expected a folder of .hdr/.exr environment maps, got {str(root)!r} "
                          f"(no such folder)")
    files = sorted(str(p.resolve()) for p in root.iterdir() if p.suffix.lower() in (".hdr", ".exr"))
    if not files:
        raise ConfigError(f"dome.hdr_dir: expected a folder of .hdr/.exr environment maps, got {str(root)!r} "
                          f"(it holds none)")
    return files
