"""Build or extend an asset library from a source, in parallel, idempotently.

Keys are content hashes, so a re-run only processes assets that are new; rejected assets are remembered with
their reason in ``rejected.json`` and not retried unless ``retry_rejected``. The library file is saved every few
assets, so an interrupted run keeps what it finished.

Worker processes (our own small pool, :class:`_WorkerPool`; not ``concurrent.futures``, whose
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

import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import trimesh
from tqdm import tqdm

from assets.library import Library, stable_split
from assets.decompose import decompose, default_cache_dir
from assets.normalize import MeshRejected, NormalizeOptions, decimate, load_asset_mesh, normalize_mesh
from assets.sources import SourceAsset, list_source
from assets.procutil import die_with_parent, reset_signals_in_worker
from dataset.host import usable_cores
from dataset.io import make_temp_dir, replace_dir
from dataset.models import scale_symmetries
from geometry.errors import ConfigError

DEFAULT_ASSET_TIMEOUT_S = 600.0
"""Per-asset time limit (s), wall clock. Most built-in assets take under a second; V-HACD on the procedural
plates took 40 s to 4 min on 2 busy cores, and 5 of the 13 plates ran past 300 s there (plate 0 alone: 166 s),
so the limit leaves room for a loaded machine: a limit that trips on slow assets rejects them for good."""
DEFAULT_RECYCLE_AFTER = 50
"""Assets a worker process handles before it is replaced by a fresh one (the mesh libraries leak)."""
SECONDS_PER_BUILTIN_ASSET = 1.3
"""CPU-seconds per built-in asset, for the estimate printed before a build (an idle core per worker; the progress
bar's ETA follows the real pace). Measured with the bounded decomposition (assets.decompose) and an empty hull
cache: the 272 assets took 344 CPU-seconds in all (user + system, every process), 1.26 each."""
BUILD_LOCK = ".build.lock"
NO_SYMMETRIES = {"symmetries_continuous": [], "symmetries_discrete": []}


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


def _load_source_mesh(asset: SourceAsset) -> tuple[trimesh.Trimesh, dict]:
    """The source mesh and its symmetries in its own units and frame (BOP: mm, from ``models_info.json``)."""
    if asset.procedural is not None:
        from assets.procedural import generate

        obj = generate(*asset.procedural)
        return obj.mesh, obj.symmetries
    mesh = load_asset_mesh(asset.mesh_path)
    if asset.bop is not None:
        info = asset.bop.info
        return mesh, {k: info.get(k) or [] for k in NO_SYMMETRIES}
    return mesh, NO_SYMMETRIES


def _bop_record(asset: SourceAsset, diameter_source: float) -> dict[str, Any]:
    """The library entry's ``bop`` field: obj_id, dataset, true diameter in metres (the model's, BOP models being in
    mm). A ``models_info.json`` diameter far from the model's means the model is not in mm: rejected."""
    listed = float(asset.bop.info.get("diameter") or 0.0)
    if listed > 0 and not 0.95 < diameter_source / listed < 1.05:
        raise MeshRejected(f"{Path(asset.mesh_path).name}: the mesh's diameter is {diameter_source:.6g} units, "
                           f"models_info.json says {listed:.6g} mm: BOP models are in millimetres")
    return {"dataset": asset.bop.dataset, "obj_id": asset.bop.obj_id, "diameter_m": diameter_source / 1000.0,
            "models_info_diameter_mm": listed or None}


def has_texture_image(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh has UVs and a real texture image (trimesh puts a tiny placeholder on bare UVs)."""
    if getattr(mesh.visual, "uv", None) is None:
        return False
    material = getattr(mesh.visual, "material", None)
    image = getattr(material, "image", None)
    if image is None and hasattr(material, "baseColorTexture"):
        image = material.baseColorTexture
    return image is not None and min(image.size) > 4


def has_vertex_colors(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh carries per-vertex colours (BOP models without a texture, e.g. LINEMOD's)."""
    return getattr(mesh.visual, "kind", None) == "vertex"


def _export_obj(mesh: trimesh.Trimesh, directory: Path, stem: str, colors: bool = False) -> tuple[str, str | None]:
    """Write ``stem.obj`` (+ ``stem.mtl`` and ``stem.png`` when textured) in ``directory``; ``colors``: an untextured
    mesh's vertex colours too (``v x y z r g b``, which Blender imports as its ``Color`` attribute)."""
    from trimesh.exchange.obj import export_obj

    textured = has_texture_image(mesh)
    if textured:
        material = mesh.visual.material
        if not isinstance(material, trimesh.visual.material.SimpleMaterial):
            material = material.to_simple()
        mesh = mesh.copy()
        mesh.visual.material = material
        material.name = stem
        text, files = export_obj(mesh, include_texture=True, return_texture=True, mtl_name=f"{stem}.mtl",
                                 include_normals=False)
        texture_name = None
        for name, data in files.items():
            if name.endswith(".mtl"):
                continue
            texture_name = f"{stem}{Path(name).suffix or '.png'}"
            (directory / texture_name).write_bytes(data)
            mtl = files[f"{stem}.mtl"].decode().replace(name, texture_name)
            files[f"{stem}.mtl"] = mtl.encode()
        (directory / f"{stem}.mtl").write_bytes(files[f"{stem}.mtl"])
        (directory / f"{stem}.obj").write_text(text)
        return f"{stem}.obj", texture_name
    has_uv = getattr(mesh.visual, "uv", None) is not None
    keep_colors = colors and not has_uv and has_vertex_colors(mesh)
    plain = mesh.copy()
    if has_uv:  # keep UVs for later texturing, drop the material
        plain.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv)
    elif not keep_colors:
        plain.visual = trimesh.visual.ColorVisuals()
    text = export_obj(plain, include_texture=False, include_normals=False, include_color=keep_colors)
    (directory / f"{stem}.obj").write_text(text)
    return f"{stem}.obj", None


def process_asset(asset: SourceAsset, lib_root: str, opts: NormalizeOptions, key: str,
                  val_fraction: float, split_seed: int, hull_cache: str | None = None) -> dict[str, Any]:
    """Normalize one asset and write ``assets/KEY/``; returns its library entry. Runs in a worker process.

    ``hull_cache``: the folder of cached convex decompositions (:mod:`assets.decompose`; None = no cache)."""
    t0 = time.perf_counter()
    mesh, symmetries = _load_source_mesh(asset)
    reference = asset.bop is not None  # a dataset's own model: frame, parts and look kept
    raw_center = mesh.bounds.mean(axis=0) if len(mesh.vertices) and not reference else np.zeros(3)
    norm = normalize_mesh(mesh, replace(opts, fuse_parts=opts.fuse_parts or asset.fuse_parts,
                                        keep_model=opts.keep_model or reference))
    bop = _bop_record(asset, 1.0 / norm.scale_to_unit) if reference else None
    final = Path(lib_root) / "assets" / key
    tmp = make_temp_dir(final.parent, prefix=f".{key}.")
    try:
        visual, texture = _export_obj(norm.visual, tmp, "visual", colors=reference)
        collision, _ = _export_obj(norm.collision, tmp, "collision")
        convex_parts = None
        decomposition = {"method": "convex_hull", "fallback": None, "hulls": 1, "vertices": None, "seconds": 0.0,
                         "cached": False}  # a convex shape collides as its own hull
        if not norm.convex:
            # V-HACD's time grows with the input; a coarse copy is plenty for hulls
            coarse = decimate(norm.collision, opts.decomposition_faces, keep_uv=False)
            decomposition = decompose(coarse, tmp / "convex_parts.obj", opts.hull_budget,
                                      Path(hull_cache) if hull_cache else None)
            convex_parts = "convex_parts.obj"
        replace_dir(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    rel = f"assets/{key}/"
    entry = {
        "key": key, "category": asset.category, "source": asset.source, "source_id": asset.source_id,
        "license": asset.license,
        "files": {"visual": rel + visual, "texture": rel + texture if texture else None,
                  "collision": rel + collision, "convex_parts": rel + convex_parts if convex_parts else None},
        "diameter": norm.diameter, "scale_to_unit": norm.scale_to_unit, "extents": norm.extents,
        "bounding_radius": float(np.linalg.norm(np.asarray(norm.visual.vertices), axis=1).max()),
        "watertight": norm.watertight, "convex": norm.convex, "n_convex_parts": decomposition["hulls"],
        "decomposition": decomposition,
        "n_faces": int(len(norm.visual.faces)), "n_faces_collision": int(len(norm.collision.faces)),
        "split": "train" if reference else stable_split(key, val_fraction, split_seed),
        "symmetries": scale_symmetries(symmetries, norm.scale_to_unit, -raw_center),
        "variant_of": None, "notes": norm.notes, "seconds": round(time.perf_counter() - t0, 2),
    }
    if bop is not None:  # a BOP dataset's object: its obj_id, true size, dataset tag, and vertex colours
        entry.update(bop=bop, vertex_colors=has_vertex_colors(norm.visual) and texture is None,
                     box_center=[float(c) for c in norm.visual.bounds.mean(axis=0)])
    return entry


def _safe_process(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache=None):
    """Worker entry point: never raises, returns (key, entry | None, reason | None)."""
    try:
        return key, process_asset(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache), None
    except MeshRejected as exc:
        return key, None, exc.reason
    except Exception as exc:  # a bad file must never stop the run
        return key, None, f"{type(exc).__name__}: {exc}"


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


# ------------------------------------------------------------------------------------------ worker pool
def _worker_main(conn, parent_pid: int, scratch: str, lib_root: str, opts: NormalizeOptions, val_fraction: float,
                 split_seed: int, hull_cache: str | None = None) -> None:
    """A worker process: asset after asset from ``conn`` until it reads ``None`` or the pipe closes."""
    die_with_parent(parent_pid)
    reset_signals_in_worker()
    tempfile.tempdir = scratch  # V-HACD's scratch files: removed by the parent even when this worker is killed
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        key, asset = task
        conn.send(_safe_process(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache))


@dataclass(eq=False)
class _Worker:
    process: Any                   # multiprocessing.Process
    conn: Any                      # our end of its pipe
    scratch: Path                  # its tempfile.tempdir
    finished: int = 0              # assets it has returned
    key: str | None = None         # the asset it holds now
    started: float = 0.0           # time.monotonic() when it got that asset


class _WorkerPool:
    """Up to ``size`` worker processes, each replaced after ``recycle_after`` assets or when it dies."""

    def __init__(self, size: int, recycle_after: int, scratch_root: Path, worker_args: tuple):
        # fork where it is the platform's way: workers start in milliseconds with the libraries already imported
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        self._ctx = multiprocessing.get_context(method)
        if method == "fork":
            _preload_worker_modules()
        self._recycle_after = recycle_after
        self._scratch_root = scratch_root
        self._args = worker_args
        self.slots: list[_Worker | None] = [None] * size

    def busy(self) -> list[_Worker]:
        return [w for w in self.slots if w is not None and w.key is not None]

    def submit(self, key: str, asset: SourceAsset) -> bool:
        """Give ``key`` to an idle slot (starting or replacing its worker as needed); False when none is idle."""
        for i, w in enumerate(self.slots):
            if w is not None and w.key is not None:
                continue
            for _ in range(2):  # a worker that died while idle breaks the pipe: replace it and try again
                if w is None or w.finished >= self._recycle_after or not w.process.is_alive():
                    if w is not None:
                        self.stop(w)
                    w = self.slots[i] = self._start()
                try:
                    w.conn.send((key, asset))
                except (BrokenPipeError, OSError):
                    w.finished = self._recycle_after
                    continue
                w.key, w.started = key, time.monotonic()
                return True
            raise RuntimeError(f"could not start an asset worker process (exit status {w.process.exitcode})")
        return False

    def _start(self) -> _Worker:
        # hidden, in the library: what a killed build leaves there, the next build removes
        scratch = make_temp_dir(self._scratch_root, prefix=".worker.")
        ours, theirs = self._ctx.Pipe()
        process = self._ctx.Process(target=_worker_main, args=(theirs, os.getpid(), str(scratch), *self._args),
                                    name="fpsynth-asset-worker", daemon=True)
        process.start()
        theirs.close()
        return _Worker(process, ours, scratch)

    def stop(self, w: _Worker, kill: bool = False) -> None:
        """End ``w`` (politely after its current asset, or with SIGKILL) and remove its scratch folder."""
        if w.process.is_alive():
            if not kill:
                try:
                    w.conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
                w.process.join(5)
            if w.process.is_alive():
                w.process.kill()
        w.process.join()
        w.conn.close()
        shutil.rmtree(w.scratch, ignore_errors=True)
        self.slots = [None if s is w else s for s in self.slots]

    def wait(self, timeout: float | None) -> list[_Worker]:
        """Busy workers that returned a result or died, waiting at most ``timeout`` seconds."""
        busy = self.busy()
        handles = {}
        for w in busy:
            handles[id(w.conn)] = w
            handles[w.process.sentinel] = w
        ready = wait_ready([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout)
        out = []
        for r in ready:
            w = handles[r if isinstance(r, int) else id(r)]
            if w not in out:
                out.append(w)
        return out

    def close(self) -> None:
        """Kill every worker (the build is over or interrupted); their assets' temp folders are the caller's."""
        for w in [w for w in self.slots if w is not None]:
            self.stop(w, kill=w.key is not None)


def _preload_worker_modules() -> None:
    """Import once, here, what every worker imports, so that forked workers start with it, and pybullet's
    banner (written to stderr from C on import) appears never instead of once per worker."""
    import assets.procedural  # noqa: F401

    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


def _exit_description(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"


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
    pool = _WorkerPool(workers, recycle_after, assets_dir, (str(lib.root), opts, val_fraction, split_seed,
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
                                          f"({_exit_description(w.process.exitcode)}), twice")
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
