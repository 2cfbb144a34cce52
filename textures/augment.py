"""Augment an asset library with texture variants: the whole tag -> description -> texture -> asset pipeline.

Stages, for every original asset and variant index i < ``variants``:

1. plan: seed = variant_seed(run seed, key, i); the variant key hashes (original, LLM backend + model, template,
   texture backend, seed). Variants already in the library (entry and visual file present) are skipped, which
   makes a re-run resume where the last one stopped.
2. describe (this process; threads for the ``openai`` backend): cached, validated answers (textures/describe.py).
3. texture (``workers`` processes, or this process when 1): UVs (asset or xatlas), texture synthesis, textured
   OBJ + MTL + PNG in LIB/assets/NEWKEY/.
4. record: library.json is re-read, extended and saved by this process only, every ``save_every`` finished
   original assets and at the end. Failures go to LIB/texture_failures.json (keyed by variant key, with the stage
   and the error) and are retried by the next run; a variant that then succeeds leaves that file.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import queue
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from tqdm import tqdm

from assets.library import Library
from dataset.io import read_json, write_json
from textures.config import load_config, to_dict
from textures.describe import AnswerCache, Description, describe, fill_level2
from textures.llm import LLMBackend, build_llm
from textures.synth import TextureBackend, build_texture_backend
from textures.variants import make_variant_entry, template_id, variant_key, variant_seed
from geometry.errors import ConfigError, DataError

FAILURES_FILE = "texture_failures.json"
CACHE_DIR = "textures_cache"


@dataclass
class VariantJob:
    """One variant to make; ``description`` is filled by the describe stage."""

    original: str
    index: int
    seed: int
    key: str
    tag: str
    description: Description | None = None
    texture_prompt: str = ""


@dataclass
class AugmentSummary:
    """What a run did. ``failures`` maps variant key -> {original, index, seed, stage, error}."""

    originals: int = 0
    planned: int = 0
    existing: int = 0
    made: int = 0
    failed: int = 0
    fallbacks: int = 0
    llm_calls: int = 0
    cache_hits: int = 0
    seconds: float = 0.0
    new_keys: list[str] = field(default_factory=list)
    failures: dict[str, dict[str, Any]] = field(default_factory=dict)

    def format(self) -> str:
        lines = [f"texture augmentation: {self.originals} original assets, {self.planned} variants planned",
                 f"  already in library (skipped): {self.existing}",
                 f"  made: {self.made}   failed: {self.failed}   fallback descriptions: {self.fallbacks}",
                 f"  language-model calls: {self.llm_calls}   cache hits: {self.cache_hits}",
                 f"  time: {self.seconds:.1f} s"]
        for key, f in sorted(self.failures.items())[:10]:
            lines.append(f"  failed {key} (asset {f['original']}, variant {f['index']}, {f['stage']}): "
                         f"{f['error'].splitlines()[0][:160]}")
        if len(self.failures) > 10:
            lines.append(f"  ... {len(self.failures) - 10} more in {FAILURES_FILE}")
        return "\n".join(lines)


# --- worker side (runs in the worker processes, or in this process when workers == 1) ------------------------------


def make_variant(task: dict[str, Any], backend: TextureBackend) -> dict[str, Any]:
    """Build one variant's files and return its library entry. ``task`` is plain data (see ``_task``)."""
    from assets.normalize import load_asset_mesh
    from textures.obj_io import write_textured_obj
    from textures.uv import ensure_uv

    root = Path(task["root"])
    original = task["original_entry"]
    visual = original["files"].get("visual")
    if not visual:
        raise DataError(f"asset {original['key']}: field files.visual is empty")
    mesh = ensure_uv(load_asset_mesh(root / visual), min_uv_area=task["min_uv_area"])
    tex = backend.synthesize(task["texture_prompt"], task["description"], task["seed"])
    out = root / "assets" / task["key"]
    paths = write_textured_obj(out / "visual.obj", mesh, tex.image, tex.roughness, tex.metallic)
    files = {"visual": paths["obj"].relative_to(root).as_posix(),
             "texture": paths["texture"].relative_to(root).as_posix()}
    fields = dict(task["fields"])
    fields.update({"texture_backend": backend.name, "uv_source": mesh.uv_source,
                   "texture_resolution": int(tex.image.shape[0]), "texture_meta": tex.meta,
                   "pbr": {"roughness": tex.roughness, "metallic": tex.metallic}})
    return make_variant_entry(original, task["key"], index=task["index"], files=files, fields=fields)


def _run_task(task: dict[str, Any], backend: TextureBackend) -> tuple[str, dict | None, str | None]:
    """(key, entry, None) or (key, None, error text); never raises, so one bad asset cannot stop the run."""
    try:
        return task["key"], make_variant(task, backend), None
    except Exception as exc:  # noqa: BLE001  (recorded and skipped by design)
        return task["key"], None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"


def _run_share(tasks: list[dict[str, Any]], backend_spec: tuple[str, dict, int], results: Any) -> None:
    """One worker process's share of the tasks: build the texture backend once from ``backend_spec`` (name,
    config section, resolution; passed explicitly, no module state) and put each task's result on ``results``."""
    try:
        backend = build_texture_backend(*backend_spec)
    except Exception as exc:  # noqa: BLE001  (every task of this share fails with the reason)
        for task in tasks:
            results.put((task["key"], None, f"texture backend {backend_spec[0]!r}: {type(exc).__name__}: {exc}"))
        return
    for task in tasks:
        results.put(_run_task(task, backend))


def _run_in_processes(tasks: list[dict[str, Any]], backend_spec: tuple[str, dict, int], workers: int,
                      record: Any, bar: Any) -> None:
    """Run ``tasks`` in ``workers`` spawned processes (each builds its own backend once, :func:`_run_share`),
    calling ``record(key, entry, error)`` as results arrive; tasks of a process that died are recorded failed."""
    ctx = multiprocessing.get_context("spawn")   # no fork after torch/threads were started here
    results = ctx.Queue()
    shares = [tasks[i::workers] for i in range(workers) if tasks[i::workers]]
    procs = [ctx.Process(target=_run_share, args=(share, backend_spec, results)) for share in shares]
    for proc in procs:
        proc.start()
    pending = {task["key"] for task in tasks}
    try:
        while pending:
            try:
                key, entry, error = results.get(timeout=0.5)
            except queue.Empty:
                if any(proc.is_alive() for proc in procs):
                    continue
                try:  # every process has exited: take what is still in the queue, then stop waiting
                    key, entry, error = results.get(timeout=0.5)
                except queue.Empty:
                    break
            pending.discard(key)
            record(key, entry, error)
            bar.update(1)
        codes = sorted({proc.exitcode for proc in procs if proc.exitcode})
        for key in sorted(pending):
            record(key, None, f"worker crashed (exit code {', '.join(map(str, codes)) or 'unknown'})")
            bar.update(1)
    finally:
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join()


# --- main process -------------------------------------------------------------------------------------------------

def _plan(lib: Library, c: dict, llm: LLMBackend, tid: str, texture_name: str) -> tuple[list[VariantJob], int, int]:
    keys = lib.keys(originals_only=True)
    splits = c.get("splits")
    if splits:
        keys = [k for k in keys if lib.assets[k].get("split") in set(splits)]
    if c.get("limit") is not None:
        keys = keys[:int(c["limit"])]
    jobs, existing = [], 0
    for k in keys:
        for i in range(int(c["variants"])):
            seed = variant_seed(int(c["seed"]), k, i)
            key = variant_key(k, llm.name, llm.model, tid, texture_name, seed)
            entry = lib.assets.get(key)
            if entry is not None and (lib.root / entry["files"]["visual"]).exists():
                existing += 1
                continue
            jobs.append(VariantJob(original=k, index=i, seed=seed, key=key, tag=lib.assets[k]["category"]))
    return jobs, existing, len(keys)


def _failure(job: VariantJob, stage: str, error: str) -> dict[str, Any]:
    return {"original": job.original, "index": job.index, "seed": job.seed, "stage": stage, "error": error}


def _describe_all(jobs: list[VariantJob], llm: LLMBackend, c: dict, cache: AnswerCache, level1: str,
                  level2: str, progress: bool) -> tuple[list[VariantJob], dict[str, dict]]:
    prompts, lc = c["prompts"], c["llm"]

    def one(job: VariantJob) -> VariantJob:
        d = describe(llm, job.tag, job.seed, template=level1, system=prompts.get("system", ""), cache=cache,
                     validation=lc.get("validation"))
        return replace(job, description=d, texture_prompt=fill_level2(level2, d.text))

    # only the HTTP backend is worth threads; local models run one request at a time
    threads = int(lc.get("concurrency", 1)) if llm.name == "openai" else 1
    done, failed = [], {}
    with tqdm(total=len(jobs), desc="describe", unit="variant", disable=not progress) as bar, \
            cf.ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        futures = {pool.submit(one, job): job for job in jobs}
        for fut in cf.as_completed(futures):
            job = futures[fut]
            try:
                done.append(fut.result())
            except Exception as exc:  # noqa: BLE001  (an answer that fails is recorded and skipped)
                failed[job.key] = _failure(job, "describe", f"{type(exc).__name__}: {exc}")
            bar.update(1)
    done.sort(key=lambda j: (j.original, j.index))
    return done, failed


def _task(lib: Library, job: VariantJob, llm: LLMBackend, tid: str, min_uv_area: float) -> dict[str, Any]:
    d = job.description
    assert d is not None
    return {"root": str(lib.root), "key": job.key, "index": job.index, "seed": job.seed,
            "original_entry": lib.assets[job.original], "description": d.text,
            "texture_prompt": job.texture_prompt, "min_uv_area": min_uv_area,
            "fields": {"prompt": d.prompt, "description": d.text, "texture_prompt": job.texture_prompt,
                       "llm_backend": llm.name, "llm_model": llm.model, "template": tid, "seed": job.seed,
                       "fallback": d.fallback}}


def _flush(root: Path, new_entries: dict[str, dict], failures: dict[str, dict]) -> None:
    lib = Library.open(root)           # re-read: the file may have changed since this run started
    lib.assets.update(new_entries)
    lib.save()
    write_json(root / FAILURES_FILE, dict(sorted(failures.items())))
    new_entries.clear()


def _templates(prompts: dict) -> tuple[str, str, str]:
    """The level-1 template named by ``prompts.template``, the level-2 template and their template id."""
    name = prompts["template"]
    if name not in prompts["level1"]:
        raise ConfigError(f"prompts.template is {name!r}; expected one of {sorted(prompts['level1'])}")
    level1, level2 = prompts["level1"][name], prompts["level2"]
    return level1, level2, template_id(name, level1, level2)


def _describe_stage(jobs: list[VariantJob], llm: LLMBackend, c: dict, root: Path, level1: str, level2: str,
                    progress: bool, summary: AugmentSummary) -> tuple[list[VariantJob], dict[str, dict]]:
    """Describe every job (answers cached in ``llm.cache_dir`` or LIB/textures_cache); the failures and the LLM
    counts (fallbacks, cache hits, calls) go into ``summary``."""
    lc = c["llm"]
    cache = AnswerCache(lc.get("cache_dir") or root / CACHE_DIR)
    described, describe_failed = _describe_all(jobs, llm, c, cache, level1, level2, progress)
    summary.failures.update(describe_failed)
    summary.fallbacks = sum(j.description.fallback is not None for j in described)
    summary.cache_hits = sum(j.description.cached for j in described)
    summary.llm_calls = len(described) + len(describe_failed) - summary.cache_hits
    return described, describe_failed


class _Recorder:
    """The record stage: finished variants go into library.json and failures into texture_failures.json, saved
    every ``save_every`` finished original assets (every variant of it made or failed) and by :meth:`flush`."""

    def __init__(self, root: Path, jobs: list[VariantJob], failures: dict[str, dict], summary: AugmentSummary,
                 save_every: int) -> None:
        self.root, self.failures, self.summary, self.save_every = root, failures, summary, save_every
        self.by_key = {j.key: j for j in jobs}
        self.remaining: dict[str, int] = {}
        for job in jobs:
            self.remaining[job.original] = self.remaining.get(job.original, 0) + 1
        self.new_entries: dict[str, dict] = {}
        self.finished_assets = 0

    def record(self, key: str, entry: dict | None, error: str | None) -> None:
        """One variant's texture result: its library entry, or the error that stopped it."""
        job = self.by_key[key]
        if entry is not None:
            self.new_entries[key] = entry
            self.failures.pop(key, None)
            self.summary.new_keys.append(key)
        else:
            self.failures[key] = self.summary.failures[key] = _failure(job, "texture", error or "unknown error")
        if self._one_done(job) and self.finished_assets % self.save_every == 0:
            self.flush()

    def skip(self, keys) -> None:
        """Variants that failed to be described count as done, so that their assets still finish."""
        for key in keys:
            self._one_done(self.by_key[key])

    def _one_done(self, job: VariantJob) -> bool:
        """Count one variant of ``job.original`` done; True when it was that asset's last."""
        self.remaining[job.original] -= 1
        if self.remaining[job.original] == 0:
            self.finished_assets += 1
            return True
        return False

    def flush(self) -> None:
        _flush(self.root, self.new_entries, self.failures)


def augment_library(root: str | Path, cfg: DictConfig | dict | None = None, *, llm: LLMBackend | None = None,
                    texture: TextureBackend | None = None, progress: bool = True) -> AugmentSummary:
    """Add texture variants to the library at ``root``; returns what was done.

    ``cfg`` is configs/textures.yaml (see :func:`textures.load_config`); ``llm`` and ``texture`` replace the
    configured backends (``texture`` only with ``workers`` = 1, since pool workers build their own).
    """
    t0 = time.perf_counter()
    c = to_dict(cfg if cfg is not None else load_config())
    root = Path(root)
    lib = Library.open(root)
    level1, level2, tid = _templates(c["prompts"])
    lc, tc = c["llm"], c["texture"]
    if llm is None:
        llm = build_llm(lc["backend"], lc.get(lc["backend"]) or {})
    tex_name = texture.name if texture is not None else tc["backend"]
    workers = int(c.get("workers", 1))
    if texture is not None and workers > 1:
        raise ValueError("an injected texture backend needs workers=1 (pool workers build their own)")

    summary = AugmentSummary()
    jobs, summary.existing, summary.originals = _plan(lib, c, llm, tid, tex_name)
    summary.planned = len(jobs) + summary.existing
    failures: dict[str, dict] = read_json(root / FAILURES_FILE, "texture failures") \
        if (root / FAILURES_FILE).exists() else {}
    if not jobs:
        summary.seconds = time.perf_counter() - t0
        return summary

    described, describe_failed = _describe_stage(jobs, llm, c, root, level1, level2, progress, summary)
    failures.update(describe_failed)
    min_area = float(c.get("uv", {}).get("min_uv_area", 1e-6))
    tasks = [_task(lib, j, llm, tid, min_area) for j in described]
    recorder = _Recorder(root, jobs, failures, summary, max(1, int(c.get("save_every", 8))))
    recorder.skip(describe_failed)
    with tqdm(total=len(tasks), desc="texture", unit="variant", disable=not progress) as bar:
        if workers <= 1:
            backend = texture or build_texture_backend(tex_name, tc.get(tex_name) or {}, int(tc["resolution"]))
            for task in tasks:
                recorder.record(*_run_task(task, backend))
                bar.update(1)
        else:
            _run_in_processes(tasks, (tex_name, tc.get(tex_name) or {}, int(tc["resolution"])), workers,
                              recorder.record, bar)
    recorder.flush()
    summary.made = len(summary.new_keys)
    summary.failed = len(summary.failures)
    summary.seconds = time.perf_counter() - t0
    return summary
