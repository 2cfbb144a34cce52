"""Build or extend an asset library from a source, in parallel, idempotently.

Keys are content hashes, so a re-run only processes assets that are new; rejected assets are remembered with
their reason in ``rejected.json`` and not retried unless ``retry_rejected``. The library file is saved every few
assets, so an interrupted run keeps what it finished.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from tqdm import tqdm

from datagen.assets.library import Library, stable_split
from datagen.assets.normalize import (MeshRejected, NormaliseOptions, convex_decomposition, decimate, load_mesh,
                                      normalise_mesh)
from datagen.assets.sources import SourceAsset, list_source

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


def scale_symmetries(sym: dict, scale: float, shift: np.ndarray) -> dict:
    """Express BOP symmetries after ``x -> (x + shift) * scale`` (the normalisation of the mesh)."""
    out = {"symmetries_continuous": [], "symmetries_discrete": []}
    for s in sym.get("symmetries_continuous", []):
        offset = (np.asarray(s.get("offset", [0, 0, 0]), float) + shift) * scale
        out["symmetries_continuous"].append({"axis": [float(a) for a in s["axis"]], "offset": offset.tolist()})
    for flat in sym.get("symmetries_discrete", []):
        T = np.asarray(flat, float).reshape(4, 4)
        # conjugate by the similarity S: x' = scale*(x+shift); S T S^-1 keeps R and maps t accordingly
        R, t = T[:3, :3], T[:3, 3]
        t_new = scale * (t + shift - R @ shift)
        T2 = np.eye(4)
        T2[:3, :3], T2[:3, 3] = R, t_new
        out["symmetries_discrete"].append(T2.reshape(-1).tolist())
    return out


def _load_source_mesh(asset: SourceAsset) -> tuple[trimesh.Trimesh, dict]:
    if asset.procedural is not None:
        from datagen.assets.procedural import generate

        obj = generate(*asset.procedural)
        return obj.mesh, obj.symmetries
    return load_mesh(asset.mesh_path), NO_SYMMETRIES


def has_texture_image(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh has UVs and a real texture image (trimesh puts a tiny placeholder on bare UVs)."""
    if getattr(mesh.visual, "uv", None) is None:
        return False
    material = getattr(mesh.visual, "material", None)
    image = getattr(material, "image", None)
    if image is None and hasattr(material, "baseColorTexture"):
        image = material.baseColorTexture
    return image is not None and min(image.size) > 4


def _export_obj(mesh: trimesh.Trimesh, directory: Path, stem: str) -> tuple[str, str | None]:
    """Write ``stem.obj`` (+ ``stem.mtl`` and ``stem.png`` when textured) in ``directory``."""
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
    plain = mesh.copy()
    if has_uv:  # keep UVs for later texturing, drop the material
        plain.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv)
    else:
        plain.visual = trimesh.visual.ColorVisuals()
    text = export_obj(plain, include_texture=False, include_normals=False, include_color=False)
    (directory / f"{stem}.obj").write_text(text)
    return f"{stem}.obj", None


def process_asset(asset: SourceAsset, lib_root: str, opts: NormaliseOptions, key: str,
                  val_fraction: float, split_seed: int) -> dict[str, Any]:
    """Normalise one asset and write ``assets/KEY/``; returns its library entry. Runs in a worker process."""
    t0 = time.perf_counter()
    mesh, symmetries = _load_source_mesh(asset)
    raw_center = mesh.bounds.mean(axis=0) if len(mesh.vertices) else np.zeros(3)
    norm = normalise_mesh(mesh, replace(opts, fuse_parts=opts.fuse_parts or asset.fuse_parts))
    final = Path(lib_root) / "assets" / key
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=final.parent))
    try:
        visual, texture = _export_obj(norm.visual, tmp, "visual")
        collision, _ = _export_obj(norm.collision, tmp, "collision")
        convex_parts = None
        n_hulls = 1
        if not norm.convex:
            # V-HACD's time grows with the input; a coarse copy is plenty for hulls
            coarse = decimate(norm.collision, opts.decomposition_faces, keep_uv=False)
            coarse.export(tmp / "coarse_for_hulls.obj")
            n_hulls = convex_decomposition(tmp / "coarse_for_hulls.obj", tmp / "convex_parts.obj")
            (tmp / "coarse_for_hulls.obj").unlink()
            convex_parts = "convex_parts.obj"
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    rel = f"assets/{key}/"
    return {
        "key": key, "category": asset.category, "source": asset.source, "source_id": asset.source_id,
        "license": asset.license,
        "files": {"visual": rel + visual, "texture": rel + texture if texture else None,
                  "collision": rel + collision, "convex_parts": rel + convex_parts if convex_parts else None},
        "diameter": norm.diameter, "scale_to_unit": norm.scale_to_unit, "extents": norm.extents,
        "watertight": norm.watertight, "convex": norm.convex, "n_convex_parts": n_hulls,
        "n_faces": int(len(norm.visual.faces)), "n_faces_collision": int(len(norm.collision.faces)),
        "split": stable_split(key, val_fraction, split_seed),
        "symmetries": scale_symmetries(symmetries, norm.scale_to_unit, -raw_center),
        "variant_of": None, "notes": norm.notes, "seconds": round(time.perf_counter() - t0, 2),
    }


def _safe_process(asset, lib_root, opts, key, val_fraction, split_seed):
    """Worker entry point: never raises, returns (key, entry | None, reason | None)."""
    try:
        return key, process_asset(asset, lib_root, opts, key, val_fraction, split_seed), None
    except MeshRejected as exc:
        return key, None, exc.reason
    except Exception as exc:  # a bad file must never stop the run
        return key, None, f"{type(exc).__name__}: {exc}"


def build_library(source: str | list[SourceAsset], out: str | Path, limit: int | None = None,
                  workers: int | None = None, opts: NormaliseOptions | None = None, val_fraction: float = 0.1,
                  split_seed: int = 0, retry_rejected: bool = False, progress: bool = True,
                  save_every: int = 10, **source_kwargs) -> BuildSummary:
    """Add the assets of ``source`` (a spec such as ``builtin`` or ``folder:DIR``, or a list) to the library at ``out``."""
    t0 = time.time()
    opts = opts or NormaliseOptions()
    assets = list_source(source, **source_kwargs) if isinstance(source, str) else list(source)
    if limit is not None:
        assets = assets[:limit]
    lib = Library.open(out, create=True)
    (lib.root / "assets").mkdir(parents=True, exist_ok=True)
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
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    _run_pool(todo, lib, opts, val_fraction, split_seed, workers, progress, save_every, rejected, summary)
    lib.save()
    lib.save_rejected(rejected)
    summary.seconds = time.time() - t0
    return summary


def _run_pool(todo, lib, opts, val_fraction, split_seed, workers, progress, save_every, rejected, summary):
    """Process ``todo`` over a process pool; a crashed worker (e.g. a segfault in a mesh library) costs only its asset."""
    by_key = dict(todo)
    pending = list(by_key)
    crashes: dict[str, int] = {}
    processed: set[str] = set()
    bar = tqdm(total=len(pending), desc="assets", unit="asset", disable=not progress, dynamic_ncols=True)
    done_since_save = 0
    while pending:
        with ProcessPoolExecutor(max_workers=workers, max_tasks_per_child=50) as pool:
            futures = {pool.submit(_safe_process, by_key[k], str(lib.root), opts, k, val_fraction, split_seed): k
                       for k in pending}
            pending = []
            not_done = set(futures)
            try:
                while not_done:
                    done, not_done = wait(not_done, return_when=FIRST_COMPLETED)
                    for fut in done:
                        key, entry, reason = fut.result()
                        processed.add(key)
                        asset = by_key[key]
                        if entry is not None:
                            lib.assets[key] = entry
                            summary.added += 1
                            rejected.pop(key, None)
                        else:
                            summary.rejected[asset.source_id] = reason
                            rejected[key] = {"source_id": asset.source_id, "source": asset.source, "reason": reason}
                        bar.update(1)
                        done_since_save += 1
                        if done_since_save >= save_every:
                            lib.save()
                            lib.save_rejected(rejected)
                            done_since_save = 0
            except BrokenProcessPool:
                for key in (k for k in futures.values() if k not in processed):
                    crashes[key] = crashes.get(key, 0) + 1
                    if crashes[key] >= 2:
                        asset = by_key[key]
                        reason = "worker process crashed while processing this asset"
                        summary.rejected[asset.source_id] = reason
                        rejected[key] = {"source_id": asset.source_id, "source": asset.source, "reason": reason}
                        processed.add(key)
                        bar.update(1)
                    else:
                        pending.append(key)
                workers = 1  # isolate the culprit on the retry
    bar.close()
