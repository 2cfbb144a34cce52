"""Build or extend an asset library from a source, in parallel, idempotently.

Keys are content hashes, so a re-run only processes assets that are new; rejected assets are remembered with
their reason in ``rejected.json`` and not retried unless ``retry_rejected``. The library file is saved every few
assets, so an interrupted run keeps what it finished.

Worker processes (our own small pool, :class:`assets.build_pool.WorkerPool`; not ``concurrent.futures``, whose
``max_tasks_per_child`` deadlocks on CPython 3.11 after a few recycles): each worker takes one asset at a time
through its own pipe, so the parent always knows which asset a worker holds. That gives, per asset:

- a crash (a segfault in a mesh library, the OOM killer) costs only that asset: it is retried once, alone,
  in a fresh worker, then rejected with the worker's exit status as the reason;
- a time limit (``asset_timeout_s``): a stuck worker (V-HACD looping) is killed and its asset rejected with the
  reason "timed out after N s" (retried on a later run only with ``retry_rejected``);
- recycling: a worker is replaced after ``recycle_after`` assets, because the mesh libraries leak memory.

Workers die with the build (``assets.procutil.die_with_parent``), even when it is killed with SIGKILL. On
Ctrl-C (or SIGTERM turned into ``KeyboardInterrupt`` by ``pipelines/cli.py``) the build kills its workers,
removes their half-written ``assets/.KEY.*`` folders, saves what finished and re-raises. Hidden temporary
folders left by a build that was killed outright (half-built ``assets/.KEY.*``, worker scratch folders
``assets/.worker.*``) are removed when the next build of the library starts; a lock
file (``LIB/.build.lock``) makes a second build of the same library wait for the first instead of removing
its folders.
"""
from __future__ import annotations

import shutil
import sys
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from tqdm import tqdm

from assets.build_pool import WorkerPool, exit_description
from assets.decompose import default_cache_dir
from assets.library import Library
from assets.normalize import NormalizeOptions
from assets.sources import SourceAsset, list_source
from dataset.host import usable_cores
from geometry.errors import ConfigError

DEFAULT_ASSET_TIMEOUT_S = 600.0
"""Per-asset time limit (s), wall clock. Most built-in assets take under a second, but V-HACD on the procedural
plates can take minutes on busy cores (docs/performance.md, "Asset builds"), so the limit leaves room for a
loaded machine: a limit that trips on slow assets rejects them for good."""
DEFAULT_RECYCLE_AFTER = 50
"""Assets a worker process handles before it is replaced by a fresh one (the mesh libraries leak)."""
SECONDS_PER_BUILTIN_ASSET = 1.3
"""CPU-seconds per built-in asset, for the estimate printed before a build (an idle core per worker; the progress
bar's ETA follows the real pace): the measured mean with an empty hull cache, rounded up (docs/performance.md,
"Asset builds")."""
BUILD_LOCK = ".build.lock"


@dataclass
class BuildSummary:
    """What a build did: counts and the reasons of rejections."""

    total: int = 0
    added: int = 0
    skipped_existing: int = 0
    skipped_rejected: int = 0
    rejected: dict[str, str] = field(default_factory=dict)  # source_id -> reason
    seconds: float = 0.0

    def lines(self) -> list[str]:
        out = [f"{self.total} assets in source: {self.added} added, {self.skipped_existing} already in library, "
               f"{self.skipped_rejected} previously rejected, {len(self.rejected)} rejected now ({self.seconds:.1f} s)"]
        out += [f"  rejected {sid}: {reason}" for sid, reason in sorted(self.rejected.items())]
        return out


def build_library(source: str | list[SourceAsset], out: str | Path, limit: int | None = None,
                  workers: int | None = None, opts: NormalizeOptions | None = None, val_fraction: float = 0.1,
                  split_seed: int = 0, retry_rejected: bool = False, progress: bool = True,
                  save_every: int = 10, asset_timeout_s: float | None = DEFAULT_ASSET_TIMEOUT_S,
                  recycle_after: int = DEFAULT_RECYCLE_AFTER, hull_cache: str | Path | None = "default",
                  **source_kwargs) -> BuildSummary:
    """Add the assets of ``source`` (a spec such as ``builtin`` or ``folder:DIR``, or a list) to the library at ``out``.

    ``limit``: take only the first N assets of the source (``None``: all). ``workers``: worker processes
    (``None``: one per usable core). ``save_every``: write library.json after every N finished assets.
    ``asset_timeout_s``: seconds one asset may take before its worker is killed and the asset rejected
    (``None``: no limit). ``recycle_after``: assets per worker process before it is replaced. ``progress``: a
    tqdm bar and a first line that says what is built where and about how long it takes (stderr).
    ``hull_cache``: the folder where convex decompositions are cached by content (:mod:`assets.decompose`),
    ``"default"`` for :func:`assets.decompose.default_cache_dir`, None for no cache.
    """
    _check_int("limit", limit, minimum=0, allow_none=True, expected="None (all assets) or an integer >= 0")
    _check_int("workers", workers, minimum=1, allow_none=True, expected="None (one per core) or an integer >= 1")
    _check_int("save_every", save_every, minimum=1, expected="an integer >= 1")
    _check_int("recycle_after", recycle_after, minimum=1, expected="an integer >= 1")
    if asset_timeout_s is not None and not (isinstance(asset_timeout_s, (int, float)) and asset_timeout_s > 0):
        raise ConfigError(f"asset_timeout_s is {asset_timeout_s!r}; expected None (no limit) or seconds > 0")
    t0 = time.time()
    opts = opts or NormalizeOptions()
    cache = default_cache_dir() if hull_cache == "default" else hull_cache
    assets = list_source(source, **source_kwargs) if isinstance(source, str) else list(source)
    if limit is not None:
        assets = assets[:limit]
    (Path(out) / "assets").mkdir(parents=True, exist_ok=True)
    with _build_lock(Path(out)):
        _remove_temp_folders(Path(out) / "assets")  # left by a build that was killed outright
        lib = Library.open(out, create=True)
        rejected = lib.load_rejected()
        summary = BuildSummary(total=len(assets))
        todo: list[tuple[str, SourceAsset]] = []
        seen: set[str] = set()
        for asset in assets:
            try:
                key = asset.content_key()
            except OSError as exc:
                summary.rejected[asset.source_id] = f"unreadable: {exc}"
                rejected[asset.source_id] = {"source": asset.source, "reason": summary.rejected[asset.source_id]}
                continue
            if key in seen:
                summary.skipped_existing += 1  # the same content twice in one source
                continue
            seen.add(key)
            if key in lib.assets and (lib.root / lib.assets[key]["files"]["visual"]).exists():
                summary.skipped_existing += 1
            elif key in rejected and not retry_rejected:
                summary.skipped_rejected += 1
            else:
                todo.append((key, asset))
        workers = max(1, min(workers or usable_cores(), len(todo) or 1))
        if progress and todo:
            print(_announcement(source, lib.root, len(todo), workers, asset_timeout_s), file=sys.stderr, flush=True)
        try:
            _run_pool(todo, lib, opts, val_fraction, split_seed, workers, progress, save_every, rejected, summary,
                      asset_timeout_s, recycle_after, None if hull_cache is None else str(cache))
        finally:  # interrupted too: keep what finished
            lib.save()
            lib.save_rejected(rejected)
    summary.seconds = time.time() - t0
    return summary


def _check_int(name: str, value: Any, minimum: int, expected: str, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{name} is {value!r}; expected {expected}")


def _announcement(source: Any, root: Path, n_todo: int, workers: int, timeout_s: float | None) -> str:
    """One line that says what a build does, where, and about how long it takes."""
    if source == "builtin":
        what = f"the built-in asset library ({n_todo} assets)"
        # an average over the whole library (a few plates take minutes, most assets a second): said only for a
        # large share of it, as on first use
        minutes = n_todo * SECONDS_PER_BUILTIN_ASSET / workers / 60
        eta = f", about {minutes:.0f} min" if n_todo >= 50 else ""
    else:
        name = source if isinstance(source, str) else "the given assets"
        what, eta = f"an asset library from {name} ({n_todo} assets)", ""
    limit = f"; an asset taking over {timeout_s:g} s is skipped" if timeout_s else ""
    return f"building {what} at {root}{eta} on {workers} worker process{'es' if workers > 1 else ''}{limit}"


@contextmanager
def _build_lock(root: Path) -> Iterator[None]:
    """Hold ``root/.build.lock`` for the build; a second build of the same library waits (and says so)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    with open(root / BUILD_LOCK, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"another build of the asset library at {root} is running; waiting for it to finish",
                  file=sys.stderr, flush=True)
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _remove_temp_folders(assets_dir: Path, key: str | None = None) -> None:
    """Remove the hidden half-built folders (``.KEY.xxxxxx``) of one asset, or of all assets."""
    pattern = f".{key}.*" if key else ".*"
    for path in assets_dir.glob(pattern):
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)


def _run_pool(todo, lib, opts, val_fraction, split_seed, workers, progress, save_every, rejected, summary,
              timeout_s: float | None = DEFAULT_ASSET_TIMEOUT_S, recycle_after: int = DEFAULT_RECYCLE_AFTER,
              hull_cache: str | None = None):
    """Process ``todo`` (``[(key, asset)]``) over ``workers`` processes, recording into ``lib``, ``rejected`` and
    ``summary``; see the module docstring for crashes, time limits and recycling."""
    by_key = dict(todo)
    queue = deque(by_key)
    retry: deque[str] = deque()  # crashed once: run again alone, in case the crash came from memory pressure
    crashes: dict[str, int] = {}
    assets_dir = lib.root / "assets"
    pool = WorkerPool(workers, recycle_after, assets_dir, (str(lib.root), opts, val_fraction, split_seed,
                                                            hull_cache))
    bar = tqdm(total=len(queue), desc="assets", unit="asset", disable=not progress, dynamic_ncols=True)
    since_save = 0

    def record(key: str, entry: dict | None, reason: str | None) -> None:
        nonlocal since_save
        asset = by_key[key]
        if entry is not None:
            lib.assets[key] = entry
            summary.added += 1
            rejected.pop(key, None)
        else:
            summary.rejected[asset.source_id] = reason
            rejected[key] = {"source_id": asset.source_id, "source": asset.source, "reason": reason}
        bar.update(1)
        since_save += 1
        if since_save >= save_every:
            lib.save()
            lib.save_rejected(rejected)
            since_save = 0

    try:
        while queue or retry or pool.busy():
            while queue and pool.submit(queue[0], by_key[queue[0]]):
                queue.popleft()
            if not queue and retry and not pool.busy():
                pool.submit(retry[0], by_key[retry[0]])
                retry.popleft()
            busy = pool.busy()
            timeout = None
            if timeout_s is not None:
                timeout = max(0.0, min(w.started + timeout_s for w in busy) - time.monotonic())
            ready = pool.wait(timeout)
            for w in busy:
                key = w.key
                if w in ready and w.conn.poll():
                    try:
                        _, entry, reason = w.conn.recv()
                    except (EOFError, OSError):
                        pass  # it died: below
                    else:
                        w.key = None
                        w.finished += 1
                        record(key, entry, reason)
                        continue
                if w in ready or not w.process.is_alive():  # it died holding ``key``
                    w.process.join(2)  # reap it, so that its exit status is its own and not our SIGKILL
                    pool.stop(w, kill=True)
                    _remove_temp_folders(assets_dir, key)
                    crashes[key] = crashes.get(key, 0) + 1
                    if crashes[key] < 2:
                        retry.append(key)
                    else:
                        record(key, None, f"worker process crashed while processing this asset "
                                          f"({exit_description(w.process.exitcode)}), twice")
                elif timeout_s is not None and time.monotonic() >= w.started + timeout_s:
                    pool.stop(w, kill=True)
                    _remove_temp_folders(assets_dir, key)
                    record(key, None, f"timed out after {timeout_s:g} s")
    finally:
        in_flight = [w.key for w in pool.busy()]
        pool.close()
        for key in in_flight:
            _remove_temp_folders(assets_dir, key)
        bar.close()
