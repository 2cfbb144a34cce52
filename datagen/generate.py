"""Generate a dataset: schedule scene workers, collect results, write models, shards and the manifest.

Every scene runs in a fresh ``python -m datagen.worker`` process (Blender grows in memory across scenes and a
crash must cost one scene only). Scene ``i`` is fully determined by (seed, i) and the config, so the dataset
does not depend on scheduling: scenes finish in any order, and shard ``n`` always holds the views of scenes
``[n*S, (n+1)*S)`` in order, written as soon as all of them are finished. Re-running into the same ``--out``
resumes: finished scenes and up-to-date shards are kept, the rest is done.

Two schedulers share this code path (:func:`run_scene_job` per scene, :func:`write_chunk_shard` per shard):
the local thread pool below, and Ray (``ray="local" | "auto" | ADDRESS``, see :mod:`datagen.distributed`),
where one task renders the scenes of one shard and writes that shard itself.

Before anything is written, every option and the whole config are validated (:mod:`datagen.config`), and an
existing dataset in ``out`` is checked to match (seed, split, config): a refused command leaves no folder and
no file behind, and the corrected command then works on the same folder. Errors a user can fix are
:class:`geometry.errors.ConfigError`.

Workers never outlive the run: each worker dies with the process that started it, however that process dies
(:mod:`datagen.worker`), Ctrl-C or SIGTERM (``KeyboardInterrupt`` from ``pipelines/cli.py``) kills every
running worker before the exception goes on, and a per-scene lock (``.work/locks/``, held by the worker's
process group) makes a re-run skip, and report as failed, a scene whose old worker is somehow still alive
rather than run it twice.
"""
from __future__ import annotations

import functools
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from assets.library import Library
from datagen.catalogue import build_catalogue, catalogue_from_json, catalogue_to_json, variants_map
from datagen.config import config_to_dict, format_value, load_generate_config
from dataset.io import read_json, write_bytes, write_json
from datagen.scene_spec import CatalogueEntry, sample_scene
from geometry.errors import ConfigError

DATASET_VERSION = 1
ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATASET = Path("out/dataset")
"""Where ``pipelines/generate.py`` writes without ``--dataset`` and ``pipelines/train.py`` reads without
``data.root`` (relative to the working directory)."""


@dataclass
class GenerateSummary:
    requested: int = 0
    done_before: int = 0
    done_now: int = 0
    failed: dict[int, str] = field(default_factory=dict)
    images: int = 0
    seconds: float = 0.0
    shards_written: int = 0
    out: Path | None = None         # the dataset folder

    @property
    def complete(self) -> bool:
        """Whether every requested scene is present (finished before or now)."""
        return self.done_before + self.done_now >= self.requested

    def incomplete_line(self) -> str:
        """What a run that left scenes missing says (with exit status 1 in ``pipelines/generate.py``)."""
        missing = self.requested - self.done_before - self.done_now
        where = f" (reasons in {self.out / 'failures.json'})" if self.out is not None else ""
        return (f"{missing} of {self.requested} requested scenes failed{where}; run the same command again to "
                f"retry them")

    def lines(self) -> list[str]:
        out = [f"{self.requested} scenes requested: {self.done_before} already done, {self.done_now} generated now, "
               f"{len(self.failed)} failed; {self.images} images this run in {self.seconds:.0f} s"
               + (f" ({self.images / self.seconds * 3600:.0f} images/hour)" if self.seconds > 0 and self.images else "")]
        out += [f"  scene {sid:06d} failed: {reason}" for sid, reason in sorted(self.failed.items())]
        return out


def default_library_dir() -> Path:
    """Where the built-in library is built on first use (override with FPSYNTH_LIBRARY)."""
    env = os.environ.get("FPSYNTH_LIBRARY")
    return Path(env) if env else Path.home() / ".cache" / "fpsynth" / "library-builtin"


def ensure_builtin_library(path: Path | None = None, limit: int | None = None, progress: bool = True) -> Path:
    from assets.build import build_library

    path = path or default_library_dir()
    done = path / BUILTIN_DONE
    if not done.exists():  # first use, or a first build that was interrupted: build_library resumes it
        summary = build_library("builtin", path, limit=limit, progress=progress)
        if limit is None:
            write_json(done, {"assets": summary.total, "rejected": len(summary.rejected)})
    return path


BUILTIN_DONE = ".builtin_complete.json"
"""Marker of a finished built-in library build (an interrupted first build has a partial library.json)."""


# -------------------------------------------------------------------------------------------- manifest
def _package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("fpsynth", "bpy", "numpy", "trimesh", "warp-lang", "webdataset", "OpenEXR"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def _open_existing(out: Path, cfg: DictConfig, lib: Library, seed: int,
                   split: str | None) -> tuple[dict, list[CatalogueEntry]] | None:
    """The manifest and catalogue of the dataset already in ``out``, or None when there is none yet.

    Refuses (ConfigError) a dataset made with another seed, split or config: its scenes would not match the
    new ones. Reads only, so a refused command leaves the folder as it was.
    """
    manifest_path = out / "dataset.json"
    if not manifest_path.exists():
        return None
    manifest = read_json(manifest_path, "dataset manifest")
    resolved = config_to_dict(cfg)
    differences = [f"{name} ({format_value(want)} here, {format_value(have)} in the dataset)"
                   for name, have, want in (("seed", manifest.get("seed"), seed),
                                            ("split", manifest.get("split"), split))
                   if have != want]
    if manifest.get("config") != resolved:
        keys = _config_differences(manifest.get("config") or {}, resolved)
        shown = "; ".join(keys[:3]) + ("; ..." if len(keys) > 3 else "")
        differences.append(f"config ({shown})" if keys else "config")
    if differences:
        finished = (out / "scenes").is_dir() and any((out / "scenes").iterdir())
        hint = ("resume with the same --seed, --split, --preset and overrides, or write to another folder"
                if finished else f"it holds no finished scene yet: delete {out} or write to another folder")
        raise ConfigError(f"{out} already holds a dataset made with a different {', '.join(differences)}", hint=hint)
    catalogue = catalogue_from_json(read_json(out / "objects.json", "objects file")["catalogue"])
    missing = sorted({e.asset_key for e in catalogue} - set(lib.assets))
    if missing:
        raise ConfigError(f"{out}/objects.json uses assets missing from library {lib.root}: {missing[:5]}",
                          hint="resume with the --assets library the dataset was made from")
    return manifest, catalogue


def _create(out: Path, cfg: DictConfig, lib: Library, seed: int, split: str | None,
            preset: str) -> tuple[dict, list[CatalogueEntry]]:
    """Write the catalogue (``objects.json``) and the manifest (``dataset.json``) of a new dataset."""
    catalogue = build_catalogue(lib, split, seed, int(cfg.objects.sizes_per_asset), tuple(cfg.objects.size),
                                cfg.objects.max_assets)
    objects = {"catalogue": catalogue_to_json(catalogue),
               "objects": {str(e.obj_id): _object_record(lib, e) for e in catalogue}}
    write_json(out / "objects.json", objects, indent=1)
    manifest = {"format_version": DATASET_VERSION, "preset": preset, "seed": seed, "split": split,
                "library": str(lib.root.resolve()), "config": config_to_dict(cfg), "versions": _package_versions(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "counts": {}}
    write_json(out / "dataset.json", manifest)
    return manifest, catalogue


def _config_differences(have: dict, want: dict, prefix: str = "") -> list[str]:
    """``key: new here, old in the dataset`` for every leaf that differs."""
    out = []
    for key in sorted(set(have) | set(want)):
        a, b = have.get(key), want.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {format_value(b)} here, {format_value(a)} in the dataset")
    return out


def _object_record(lib: Library, e: CatalogueEntry) -> dict[str, Any]:
    a = lib.assets[e.asset_key]
    rec = {"asset_key": e.asset_key, "original_key": e.original_key, "category": e.category, "split": e.split,
           "size_index": e.size_index, "diameter_m": e.scale, "largest_extent_m": e.largest_extent,
           "source": a.get("source"), "source_id": a.get("source_id"), "variant": e.asset_key != e.original_key}
    for k in ("prompt", "description", "llm_backend", "texture_backend", "seed"):
        if k in a:
            rec[f"texture_{k}" if k != "seed" else "texture_seed"] = a[k]
    return rec


# ---------------------------------------------------------------------------------------------- models
class ModelWriter:
    """Writes BOP models (mm) for obj_ids as scenes start using them, and keeps models_info.json current."""

    def __init__(self, out: Path, lib: Library, catalogue: list[CatalogueEntry]):
        from dataset.models import read_models_info

        self.dir = out / "models"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.lib = lib
        self.by_id = {e.obj_id: e for e in catalogue}
        self.info = {int(k): v for k, v in read_models_info(self.dir).items()} if (self.dir / "models_info.json").exists() else {}
        self.usd = usd_available()
        self._usd_done: set[int] = set()

    def ensure(self, obj_ids) -> None:
        from assets.build import scale_symmetries
        from dataset.models import model_file_name, models_info_entry, write_models_info, write_ply_model

        new = [i for i in obj_ids if i not in self.info]
        for obj_id in new:
            e = self.by_id[obj_id]
            entry = self.lib.assets[e.asset_key]
            mesh = self._model_mesh(e.asset_key, entry)
            v = np.asarray(mesh.vertices) * e.scale
            uv = getattr(mesh.visual, "uv", None)
            tex_src = self.lib.path(e.asset_key, "texture")
            tex_name = None
            if tex_src is not None and tex_src.exists() and uv is not None:
                tex_name = model_file_name(obj_id).replace(".ply", tex_src.suffix)
                shutil.copyfile(tex_src, self.dir / tex_name)
            write_ply_model(self.dir / model_file_name(obj_id), v, np.asarray(mesh.faces),
                            uv=np.asarray(uv) if tex_name else None, texture_png_name=tex_name)
            sym = scale_symmetries(entry.get("symmetries") or {}, e.scale, np.zeros(3))
            self.info[obj_id] = models_info_entry(v, sym, {"asset_key": e.asset_key, "category": e.category,
                                                           "variant": e.asset_key != e.original_key,
                                                           "source": entry.get("source")})
        if new:
            write_models_info(self.dir, self.info)
        if self.usd:
            self._ensure_usd(obj_ids)

    def _model_mesh(self, key: str, entry: dict):
        """The mesh a model PLY is written from: the asset's decimated copy (``collision``, at most the
        normalisation's face budget), unless the asset has a texture that only its visual mesh carries UVs
        for. Texture variants share the original's untextured copy, so without this their models would
        render grey while Blender renders them textured, and the training renders of hypotheses would not
        look like the observed objects. Visual meshes above the face budget keep the untextured copy."""
        import trimesh

        from assets.normalize import NormaliseOptions

        mesh = trimesh.load(self.lib.path(key, "collision"), force="mesh", process=False)
        tex, visual = self.lib.path(key, "texture"), self.lib.path(key, "visual")
        if (getattr(mesh.visual, "uv", None) is None and tex is not None and tex.exists() and visual is not None
                and int(entry.get("n_faces", 0)) <= NormaliseOptions().face_budget):
            textured = trimesh.load(visual, force="mesh", process=False)
            if getattr(textured.visual, "uv", None) is not None:
                return textured
        return mesh

    def _ensure_usd(self, obj_ids) -> None:
        """``obj_XXXXXX.usda`` beside each PLY (the mesh that ``scene.usda`` files reference)."""
        from dataset.models import model_file_name
        from datagen.writers.usd import model_usd_name, write_model_usd

        for obj_id in obj_ids:
            if obj_id in self._usd_done:
                continue
            if not (self.dir / model_usd_name(obj_id)).exists():
                write_model_usd(self.dir / model_file_name(obj_id), self.dir / model_usd_name(obj_id))
            self._usd_done.add(obj_id)


def rewrite_models(out: str | os.PathLike) -> list[int]:
    """Write the BOP models of dataset ``out`` again from its library (the ``library`` of ``dataset.json``):
    every obj_id in ``models/models_info.json`` gets its PLY, texture, info entry and USD rewritten.

    For datasets made before texture variants' models carried their textures; scenes, shards and
    labels are untouched (they never depend on the model files). Returns the rewritten obj_ids.
    """
    from dataset.models import read_models_info
    from datagen.writers.usd import model_usd_name

    out = Path(out)
    manifest = read_json(out / "dataset.json", "dataset manifest")
    lib = Library.open(manifest["library"])
    catalogue = catalogue_from_json(read_json(out / "objects.json", "objects file")["catalogue"])
    writer = ModelWriter(out, lib, catalogue)
    obj_ids = sorted(int(k) for k in writer.info)
    unknown = [i for i in obj_ids if i not in writer.by_id]
    if unknown:
        raise ValueError(f"{out}/models/models_info.json lists obj_ids {unknown[:5]} missing from objects.json")
    writer.info = {}
    for obj_id in obj_ids:
        (writer.dir / model_usd_name(obj_id)).unlink(missing_ok=True)
    writer.ensure(obj_ids)
    return obj_ids


def usd_available() -> bool:
    """Whether usd-core (``pxr``) imports; without it scenes are written without ``scene.usda`` (with a warning)."""
    global _USD_WARNED
    try:
        import pxr  # noqa: F401
    except ImportError:
        if not _USD_WARNED:
            warnings.warn("usd-core is not installed: scene.usda files are skipped (pip install -e '.[datagen]')",
                          stacklevel=2)
            _USD_WARNED = True
        return False
    return True


_USD_WARNED = False


# ---------------------------------------------------------------------------------------------- shards
def write_chunk_shard(out: Path, split: str, n: int, scenes: list[int]) -> tuple[str, dict]:
    """Write shard ``n`` of ``out`` from the BOP folders of ``scenes`` (the chunk's finished scenes, ascending).

    Returns (shard file name, index entry). Used by the local scheduler and by Ray chunk tasks alike, so a
    shard's bytes depend only on its scenes. The entry is also saved to ``.work/shard_index/{name}.json``
    so that it survives a driver that dies before merging it into ``shards/index.json``.
    """
    from dataset.shards import ShardIndex, read_scene_samples, shard_name, write_shard

    name = shard_name(split, n)
    samples = [smp for s in scenes for smp in read_scene_samples(out / "scenes" / f"{s:06d}", s)]
    write_shard(out / "shards" / name, samples)
    entry = ShardIndex().add(name, [smp["__key__"] for smp in samples], size=(out / "shards" / name).stat().st_size)
    entry["scenes"] = list(scenes)
    write_json(out / ".work" / INDEX_PARTS / f"{name}.json", {"name": name, "entry": entry})
    return name, entry


INDEX_PARTS = "shard_index"


class ShardScheduler:
    """Writes shard n (scenes [n*S, (n+1)*S) that succeeded, in order) once every scene in it is finished."""

    def __init__(self, out: Path, split: str, scenes_per_shard: int, wanted: list[int]):
        from dataset.shards import ShardIndex

        self.out, self.split, self.S = out, split, scenes_per_shard
        self.dir = out / "shards"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index = ShardIndex.load(self.dir)
        self.members: dict[int, list[int]] = {}
        for sid in wanted:
            self.members.setdefault(sid // self.S, []).append(sid)
        self.written = 0
        if self._merge_parts():
            self.save()

    def _parts(self) -> list[tuple[Path, dict]]:
        paths = sorted((self.out / ".work" / INDEX_PARTS).glob("*.json"))
        return [(p, read_json(p, "shard index part")) for p in paths]

    def _merge_parts(self) -> int:
        """Take index entries that chunk writers saved but no driver merged (their shard file must exist)."""
        merged = 0
        for _, part in self._parts():
            if (self.dir / part["name"]).exists():
                self.index.shards[part["name"]] = part["entry"]
                merged += 1
        return merged

    def record(self, name: str, entry: dict) -> None:
        """Take the index entry of a shard written elsewhere (a Ray task); saved by :meth:`save`."""
        self.index.shards[name] = entry
        self.written += 1

    def save(self) -> None:
        """Write ``shards/index.json`` and drop the per-shard parts it now holds."""
        self.index.save(self.dir)
        for p, part in self._parts():
            if self.index.shards.get(part["name"]) == part["entry"]:
                p.unlink(missing_ok=True)

    def up_to_date(self, n: int, scenes: list[int]) -> bool:
        from dataset.shards import shard_name

        name = shard_name(self.split, n)
        have = self.index.shards.get(name)
        return have is not None and have.get("scenes") == scenes and (self.dir / name).exists()

    def flush(self, ok: set[int], finished: set[int]) -> None:
        for n, sids in sorted(self.members.items()):
            if not all(s in finished for s in sids):
                continue
            scenes = [s for s in sids if s in ok]
            if self.up_to_date(n, scenes):
                continue
            name, entry = write_chunk_shard(self.out, self.split, n, scenes)
            self.index.shards[name] = entry
            self.written += 1
            self.save()


# ------------------------------------------------------------------------------------------- scheduling
def scene_done(out: Path, sid: int) -> bool:
    """Whether scene ``sid`` of ``out`` finished: an ok result and its BOP folder's last file."""
    res = out / ".work" / "results" / f"{sid:06d}.json"
    if not res.exists() or not (out / "scenes" / f"{sid:06d}" / "scene_gt_info.json").exists():
        return False
    try:
        return read_json(res).get("status") == "ok"
    except ValueError:
        return False


class WorkerSet:
    """The scene worker processes one scheduler waits on, so that it can stop them all at once.

    Shared by the threads of the local pool (or the loop of a Ray chunk task). After :meth:`stop_all` no worker
    is started any more, and one that a thread starts in the meantime is killed as soon as it is added.
    """

    def __init__(self) -> None:
        self._procs: dict[int, subprocess.Popen] = {}
        self._lock = threading.Lock()
        self._stopping = False

    @property
    def stopping(self) -> bool:
        return self._stopping

    def add(self, sid: int, proc: subprocess.Popen) -> None:
        with self._lock:
            if not self._stopping:
                self._procs[sid] = proc
                return
        kill_worker(proc)

    def remove(self, sid: int) -> None:
        with self._lock:
            self._procs.pop(sid, None)

    def stop_all(self) -> None:
        """SIGKILL every worker's process group (Blender included) and reap them."""
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for proc in procs:
            kill_worker(proc)


def run_scene_job(out: Path, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
                  workers: WorkerSet, fpsynth_env: dict[str, str] | None = None) -> dict[str, Any]:
    """One scene, wherever it runs: the worker process, then ``scene.usda`` if it succeeded. Returns the result.

    ``fpsynth_env`` (a Ray task passes the driver's ``FPSYNTH_*`` variables) replaces this process's
    ``FPSYNTH_*`` variables in the worker's environment, so fault injection and settings follow the driver.
    """
    result = _run_worker(out, lib_root, spec_json, sid, timeout, threads, workers, fpsynth_env)
    if result.get("status") == "ok" and usd_available():
        from datagen.writers.usd import write_scene_usd_from_run

        try:
            write_scene_usd_from_run(out, sid)
        except Exception as exc:  # a bad USD file must cost this scene only
            result = {"scene_id": sid, "status": "failed", "reason": f"USD writer: {type(exc).__name__}: {exc}"}
            write_json(out / ".work" / "results" / f"{sid:06d}.json", result)
    return result


LOCKS = "locks"


def _claim_scene(work: Path, sid: int) -> int | None:
    """An open descriptor holding the exclusive ``flock`` of ``.work/locks/{sid:06d}.lock``, or None when a
    worker of scene ``sid`` still holds it (one whose scheduler was killed, or one of a concurrent run).

    The descriptor is passed to the worker, whose whole process group inherits it, so the lock is held exactly
    as long as any process of that worker lives, and a re-run never starts a second worker for the scene.
    (Workers also die with their scheduler, see :mod:`datagen.worker`; the lock covers what that cannot: a
    scheduler that is still alive, on this node or another one sharing the folder.)
    """
    import fcntl

    path = work / LOCKS / f"{sid:06d}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _lock_holder(work: Path, sid: int) -> str:
    try:
        text = (work / LOCKS / f"{sid:06d}.lock").read_text().split()
    except OSError:
        text = []
    return f"pid {text[1]} on {text[0]}" if len(text) == 2 else "another process"


def _run_worker(out: Path, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
                workers: WorkerSet, fpsynth_env: dict[str, str] | None = None) -> dict[str, Any]:
    work = out / ".work"
    spec_path = work / "specs" / f"{sid:06d}.json"
    result_path = work / "results" / f"{sid:06d}.json"
    log_path = work / "logs" / f"{sid:06d}.log"
    if workers.stopping:
        return {"scene_id": sid, "status": "failed", "reason": "not started: the run was stopped"}
    lock_fd = _claim_scene(work, sid)
    if lock_fd is None:  # its files belong to that worker: touch none of them
        return {"scene_id": sid, "status": "failed",
                "reason": f"not started: an earlier worker ({_lock_holder(work, sid)}) is still running this scene "
                          f"(lock {work / LOCKS / f'{sid:06d}.lock'})"}
    try:
        write_bytes(spec_path, spec_json.encode())
        if result_path.exists():
            result_path.unlink()
        env = dict(os.environ)
        if fpsynth_env is not None:
            env = {k: v for k, v in env.items() if not k.startswith("FPSYNTH_")} | dict(fpsynth_env)
        env.update(FPSYNTH_RENDER_THREADS=str(threads),
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        # --parent-pid: the worker dies with this process. Linux's parent-death signal fires when the *thread*
        # that started the worker ends, so the thread that starts a worker is the one that waits for it (below)
        cmd = [sys.executable, "-m", "datagen.worker", "--spec", str(spec_path), "--library", str(lib_root),
               "--out", str(out / "scenes" / f"{sid:06d}"), "--result", str(result_path),
               "--parent-pid", str(os.getpid())]
        t_start = time.perf_counter()
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT), env=env,
                                    start_new_session=True, pass_fds=(lock_fd,))
        os.ftruncate(lock_fd, 0)
        os.write(lock_fd, f"{platform.node() or 'localhost'} {proc.pid}\n".encode())
    finally:
        os.close(lock_fd)  # the worker's copy holds the lock from here on
    workers.add(sid, proc)
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_worker(proc)
        return {"scene_id": sid, "status": "failed", "reason": f"timed out after {timeout:.0f} s (log: {log_path})"}
    finally:
        workers.remove(sid)
    result = {}
    if result_path.exists():
        try:
            result = read_json(result_path)
        except ValueError:
            result = {}
    if rc == 0 and result.get("status") == "ok":
        result["wall_s"] = time.perf_counter() - t_start  # includes process start and imports
        write_json(result_path, result)
        return result
    if not result.get("reason"):
        how = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
        result = {"scene_id": sid, "status": "failed", "reason": f"worker process {how} (log: {log_path})"}
    result["status"] = "failed"
    write_json(result_path, result)
    return result


def kill_worker(proc: subprocess.Popen) -> None:
    """SIGKILL a worker's whole process group (Blender included) and reap it."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


@dataclass(frozen=True)
class SceneJobs:
    """What every scene job of a run needs; plain and picklable, so it travels to Ray tasks as it is.

    A scene's spec is drawn here, by :meth:`spec_json`, from (seed, scene id, config, catalogue): the same
    bytes wherever the job runs.
    """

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

    @functools.cached_property
    def _cfg(self) -> DictConfig:
        return OmegaConf.create(self.config)

    def spec_json(self, sid: int) -> str:
        return sample_scene(self._cfg, self.seed, sid, list(self.catalogue), self.variants,
                            list(self.hdr_files)).to_json()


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


def generate_dataset(out: str | Path, n_scenes: int, assets: str | Path | None = None, preset: str = "paper",
                     overrides: list[str] | None = None, workers: int | None = None, seed: int = 0,
                     split: str | None = "train", start: int = 0, progress: bool = True,
                     ray: str | None = None) -> GenerateSummary:
    """Generate scenes ``start .. start+n_scenes-1`` into ``out`` (resuming whatever is already there).

    ``ray``: None runs scenes in a local pool of ``workers`` processes; ``"local"`` starts Ray on this machine
    (or uses the Ray instance this process already started), ``"auto"`` joins the running cluster, any other
    string is a cluster address (``ray://host:10001`` or ``host:6379``). With Ray, ``out`` must be a path
    every node sees (a shared filesystem); ``workers`` is unused (the cluster's CPUs decide) and each scene
    renders with ``render.threads`` threads (1 when 0) on as many CPUs. The dataset is the same either way.
    """
    t0 = time.time()
    _check_arguments(n_scenes, start, workers, seed, split, ray)
    out = Path(out).resolve()
    cfg = load_generate_config(preset, overrides)
    hdr_files = _hdr_files(cfg)
    lib = _open_library(Path(assets) if assets else ensure_builtin_library(progress=progress))
    lib_root = lib.root
    existing = _open_existing(out, cfg, lib, seed, split)
    # everything above only reads: a refused command leaves no folder and no file behind
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("specs", "results", "logs", INDEX_PARTS, LOCKS):
        (out / ".work" / sub).mkdir(parents=True, exist_ok=True)
    manifest, catalogue = existing or _create(out, cfg, lib, seed, split, preset)
    wanted = list(range(start, start + n_scenes))
    summary = GenerateSummary(requested=n_scenes, out=out)
    done = {s for s in wanted if scene_done(out, s)}
    summary.done_before = len(done)
    todo = [s for s in wanted if s not in done]
    models = ModelWriter(out, lib, catalogue)
    shards = ShardScheduler(out, split or "all", int(cfg.writer.scenes_per_shard), wanted)
    for s in done:
        models.ensure(read_json(out / ".work" / "results" / f"{s:06d}.json").get("obj_ids", []))
        if models.usd and not (out / "scenes" / f"{s:06d}" / "scene.usda").exists():
            _backfill_usd(out, s)
    shards.flush(set(done), set(done))

    cores = os.cpu_count() or 1
    workers = max(1, min(workers or cores, len(todo) or 1))
    if ray is None:
        threads = max(1, cores // workers) if int(cfg.render.threads) == 0 else int(cfg.render.threads)
    else:
        threads = int(cfg.render.threads) or 1
    jobs = SceneJobs(out=out, lib_root=lib_root, config=config_to_dict(cfg), seed=seed, catalogue=tuple(catalogue),
                     variants=variants_map(catalogue), hdr_files=tuple(hdr_files),
                     timeout=float(cfg.writer.scene_timeout_s), threads=threads, split=split or "all",
                     scenes_per_shard=int(cfg.writer.scenes_per_shard))
    state = RunState(summary, models, wanted, done, progress, t0)
    try:
        if ray is None:
            _run_local(jobs, todo, workers, state, shards)
        else:
            from datagen.distributed import run_on_ray

            run_on_ray(ray, jobs, todo, state, shards)
    finally:
        state.bar.close()
    summary.images = state.images
    summary.shards_written = shards.written
    summary.seconds = time.time() - t0
    _finish_manifest(out, manifest, wanted, state.ok, summary)
    return summary


def _backfill_usd(out: Path, sid: int) -> None:
    """``scene.usda`` of a scene finished by a version that did not write one (a warning if that fails)."""
    from datagen.writers.usd import write_scene_usd_from_run

    try:
        write_scene_usd_from_run(out, sid)
    except Exception as exc:
        warnings.warn(f"scene {sid:06d}: cannot write scene.usda ({type(exc).__name__}: {exc})", stacklevel=2)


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


def _open_library(root: Path) -> Library:
    try:
        return Library.open(root.resolve())
    except FileNotFoundError as exc:
        raise ConfigError(f"--assets: {exc}") from None


def _run_local(jobs: SceneJobs, todo: list[int], workers: int, state: RunState, shards: ShardScheduler) -> None:
    """Scenes in a pool of ``workers`` threads, each waiting on its scene's worker process.

    Ctrl-C, or SIGTERM turned into ``KeyboardInterrupt`` by ``pipelines/cli.py``, kills every running worker
    (and its process group) before the exception goes on: finished scenes are kept, the rest is done on resume.
    """
    running = WorkerSet()
    pool = ThreadPoolExecutor(max_workers=workers)
    futures = {}
    try:
        for sid in todo:
            futures[pool.submit(run_scene_job, jobs.out, jobs.lib_root, jobs.spec_json(sid), sid, jobs.timeout,
                                jobs.threads, running)] = sid
        pending = set(futures)
        while pending:
            finished_now, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished_now:
                state.add(futures[fut], fut.result())
            shards.flush(state.ok, state.finished)
    except BaseException:
        running.stop_all()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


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


def _finish_manifest(out: Path, manifest: dict, wanted: list[int], ok: set[int], summary: GenerateSummary) -> None:
    failures_path = out / "failures.json"
    failures = read_json(failures_path) if failures_path.exists() else {}
    for sid in ok:
        failures.pop(f"{sid:06d}", None)
    failures.update({f"{sid:06d}": reason for sid, reason in summary.failed.items()})
    write_json(failures_path, dict(sorted(failures.items())))
    scenes = sorted(int(p.name) for p in (out / "scenes").iterdir() if p.is_dir() and p.name.isdigit()) \
        if (out / "scenes").exists() else []
    from dataset.shards import ShardIndex

    index = ShardIndex.load(out / "shards")
    manifest["counts"] = {"scenes": len(scenes), "images": index.count, "failed_scenes": len(failures),
                          "obj_ids_used": len(read_json(out / "models" / "models_info.json"))
                          if (out / "models" / "models_info.json").exists() else 0}
    manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    write_json(out / "dataset.json", manifest)
