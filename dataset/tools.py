"""Dataset tools: merge output folders, split train/val by object, recompute the shard index.

Merge (:func:`merge_datasets`): scenes are renumbered 0.. in input order (scene ids ascending within an
input); models are merged by content: an obj_id is one (asset key, size), so the same asset at the same size
in several inputs gets one obj_id (the inputs must then hold the same model bytes, else the merge stops),
numbered in order of first appearance (the first input's ids stay as they were). ``scene_gt.json``,
``scene_gt_coco.json``, shard ``meta.json`` and ``scene.usda`` follow the new obj_ids; ``camera.json`` is kept
when every input has the same one; shards are rewritten one for one (image bytes copied,
keys and meta renumbered) as ``{split}-{n:06d}.tar`` numbered per split prefix across inputs. ``merge.json``
records where every scene and obj_id came from; the manifest holds ``seed: null`` so the generator never
resumes into a merged folder.

Split (:func:`split_by_object`): a view holds objects of both splits, so the split is per *instance*: the
unit is the original asset (its texture variants and sizes go with it), from ``objects.json`` (the library's
split) or drawn again with ``val_fraction``. It writes ``splits.json``::

    {"version": 1, "by": "object", "source": "library" | "val_fraction", "val_fraction", "seed",
     "assets": {"train": [original keys], "val": [...]}, "obj_ids": {"train": [...], "val": [...]},
     "samples": {"train": {"000017_000001": [instance indices], ...}, "val": {...}},
     "counts": {"train": {"samples": n, "instances": m}, "val": {...}}}

and, with ``shards=True``, per-split shards ``splits/{split}/{split}-{n:06d}.tar`` (+ ``index.json``) that a
trainer streams directly: the views with at least one instance of the split, unchanged except that
``meta.json`` gains ``"split"`` and ``"split_instances"`` (indices into ``instances`` to train or validate
on; the other instances stay as labelled occluders, so masks and ``inst.png`` remain consistent). Objects of
the other split can still appear in a view's background; for a held-out set that never shows the training
objects, generate separate datasets with ``--split train`` and ``--split val``.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dataset.io import read_json, write_json
from dataset.layout import SCENE_GT, SCENE_GT_COCO, SCENE_USD, DatasetLayout, shard_name, shard_prefix
from dataset.models import model_file_name, read_models_info, write_models_info
from dataset.ply import ply_comments, split_ply, texture_file_name
from dataset.shards import (ShardIndex, encode_meta, iter_shard_metas, parse_key, read_shard, recompute_index,
                            sample_key, shard_files, write_shard)
from dataset.usd import USD_MISSING, usd_available
from geometry.errors import ConfigError, DataError

SPLITS = ("train", "val")


# ---------------------------------------------------------------- reading a dataset folder

def _objects(root: Path) -> dict:
    path = DatasetLayout(root).objects
    data = read_json(path, "objects file")
    if "objects" not in data or "catalogue" not in data:
        raise DataError(f"{path} must hold 'objects' and 'catalogue'")
    return data


def _shard_names(root: Path) -> list[str]:
    shards = DatasetLayout(root).shards
    return [p.name for p in shard_files(shards)] if shards.is_dir() else []


# ---------------------------------------------------------------- merge

@dataclass
class MergeSummary:
    inputs: int = 0
    scenes: int = 0
    samples: int = 0
    obj_ids: int = 0
    shards: int = 0
    obj_id_maps: list[dict[int, int]] = field(default_factory=list)
    scene_maps: list[dict[int, int]] = field(default_factory=list)

    def lines(self) -> list[str]:
        return [f"merged {self.inputs} datasets: {self.scenes} scenes, {self.samples} samples in {self.shards} "
                f"shards, {self.obj_ids} obj_ids"]


def _model_digest(models: Path, obj_id: int) -> str | None:
    """Content hash of a BOP model (PLY without its TextureFile comment, plus the texture's bytes)."""
    ply = models / model_file_name(obj_id)
    if not ply.is_file():
        return None
    header, body, texture = _split_ply(ply)
    h = hashlib.sha256(b"\n".join(l for l in header.split(b"\n") if not l.startswith(b"comment TextureFile")))
    h.update(body)
    if texture is not None:
        h.update((models / texture).read_bytes())
    return h.hexdigest()


def _split_ply(path: Path) -> tuple[bytes, bytes, str | None]:
    """(header up to and including its 'end_header' line, body, texture file name or None) of a PLY file."""
    header, body = split_ply(path.read_bytes(), path)
    return header, body, texture_file_name(ply_comments(header))


def _copy_model(src: Path, old: int, dst: Path, new: int) -> None:
    """Copy obj ``old``'s PLY (and texture) from ``src`` to obj ``new`` in ``dst``, renaming the texture."""
    header, body, texture = _split_ply(src / model_file_name(old))
    if texture is not None:
        new_tex = model_file_name(new).replace(".ply", Path(texture).suffix)
        shutil.copyfile(src / texture, dst / new_tex)
        header = header.replace(f"comment TextureFile {texture}".encode(), f"comment TextureFile {new_tex}".encode())
    (dst / model_file_name(new)).write_bytes(header + body)


def merge_datasets(out: str | os.PathLike, inputs: list[str | os.PathLike], link: bool = False) -> MergeSummary:
    """Merge dataset folders ``inputs`` into a new folder ``out`` (see the module docstring).

    ``link``: hard-link image files instead of copying them (same filesystem only; label files are always
    written anew, so the inputs are never modified).
    """
    out, inputs = Path(out), [Path(p) for p in inputs]
    if not inputs:
        raise ConfigError("merge needs at least one input dataset")
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"merge output {out} exists and is not empty")
    for root in inputs:
        if not DatasetLayout(root).objects.is_file():
            raise FileNotFoundError(f"{root} is not a dataset folder (no {DatasetLayout(root).objects.name})")
    DatasetLayout(out).models.mkdir(parents=True, exist_ok=True)
    summary = MergeSummary(inputs=len(inputs))
    obj_maps, records, info = _merge_objects(out, inputs)
    summary.obj_id_maps, summary.obj_ids = obj_maps, len(records)
    scene_maps = _merge_scenes(out, inputs, obj_maps, link)
    summary.scene_maps, summary.scenes = scene_maps, sum(len(m) for m in scene_maps)
    index = _merge_shards(out, inputs, obj_maps, scene_maps)
    summary.samples, summary.shards = index.count, len(index.shards)
    _write_merge_manifest(out, inputs, obj_maps, scene_maps, index, len(info))
    return summary


def _merge_objects(out: Path, inputs: list[Path]) -> tuple[list[dict[int, int]], dict[int, dict], dict[int, dict]]:
    """obj_id maps per input, the merged objects.json records and models_info (models copied into ``out``)."""
    by_key: dict[tuple[str, float], int] = {}
    digests: dict[int, tuple[str, Path]] = {}
    records: dict[int, dict] = {}
    catalogue: dict[int, dict] = {}
    info: dict[int, dict] = {}
    maps = []
    dst = DatasetLayout(out)
    for root in inputs:
        objects = _objects(root)
        cat = {int(e["obj_id"]): e for e in objects["catalogue"]}
        models = DatasetLayout(root).models
        root_info = read_models_info(models) if DatasetLayout(root).models_info.is_file() else {}
        m: dict[int, int] = {}
        for old in sorted(int(k) for k in objects["objects"]):
            rec = objects["objects"][str(old)]
            key = (rec["asset_key"], float(rec["diameter_m"]))
            new = by_key.setdefault(key, len(by_key) + 1)
            m[old] = new
            if new in records and records[new].get("split") != rec.get("split"):
                raise DataError(f"{DatasetLayout(root).objects}: asset {rec['asset_key']} is in split "
                                f"{rec.get('split')!r} but an earlier input puts it in {records[new].get('split')!r}")
            records.setdefault(new, rec)
            if old in cat:
                catalogue.setdefault(new, dict(cat[old], obj_id=new))
            digest = _model_digest(models, old)
            if digest is None:
                continue
            if new in digests:
                if digests[new][0] != digest:
                    raise DataError(f"{models / model_file_name(old)} differs from {digests[new][1]}, the model of "
                                     f"the same asset {key[0]} at the same size: were the inputs made from "
                                     f"different asset libraries?")
                continue
            digests[new] = (digest, models / model_file_name(old))
            _copy_model(models, old, dst.models, new)
            if old in root_info:
                info[new] = root_info[old]
        maps.append(m)
    write_models_info(dst.models, info)
    _write_model_usds(dst.models, sorted(info))
    write_json(dst.objects, {"catalogue": [catalogue[k] for k in sorted(catalogue)],
                             "objects": {str(k): records[k] for k in sorted(records)}}, indent=1)
    return maps, records, info


def _write_model_usds(models: Path, obj_ids: list[int]) -> None:
    if not usd_available():
        warnings.warn(USD_MISSING, stacklevel=3)
        return
    from dataset.usd import write_model_usd  # usd-core: optional

    for obj_id in obj_ids:
        write_model_usd(models / model_file_name(obj_id))


def _merge_scenes(out: Path, inputs: list[Path], obj_maps: list[dict[int, int]], link: bool) -> list[dict[int, int]]:
    """Copy every input's scene folders under new ids; returns old -> new scene id per input."""
    maps, next_id = [], 0
    copy = os.link if link else shutil.copy2
    for root, omap in zip(inputs, obj_maps):
        scene_ids = DatasetLayout(root).scene_ids()
        ids = sorted(set(scene_ids) | _shard_scene_ids(root))
        m = {old: next_id + i for i, old in enumerate(ids)}
        next_id += len(ids)
        maps.append(m)
        for old in scene_ids:
            src, dst = DatasetLayout(root).scene(old), DatasetLayout(out).scene(m[old])
            shutil.copytree(src, dst, copy_function=copy)
            gt_path = dst / SCENE_GT
            if gt_path.is_file():
                gt = read_json(gt_path, SCENE_GT)
                for entries in gt.values():
                    for e in entries:
                        e["obj_id"] = omap[int(e["obj_id"])]
                write_json(gt_path, gt)  # atomic: replaces a hard link instead of writing into the input
            coco_path = dst / SCENE_GT_COCO
            if coco_path.is_file():
                coco = read_json(coco_path, SCENE_GT_COCO)
                for a in coco["annotations"]:
                    a["category_id"] = omap[int(a["category_id"])]
                coco["categories"] = sorted(({**c, "id": omap[int(c["id"])], "name": str(omap[int(c["id"])])}
                                             for c in coco["categories"]), key=lambda c: c["id"])
                write_json(coco_path, coco, indent=None)
            usd = dst / SCENE_USD
            if usd.is_file() and usd_available():
                from dataset.usd import retarget_model_references  # usd-core: optional

                retarget_model_references(usd, omap, scene_id=m[old])
    return maps


def _shard_scene_ids(root: Path) -> set[int]:
    layout = DatasetLayout(root)
    if not layout.shard_index.is_file():
        return set()
    return ShardIndex.load(layout.shards).scene_ids()


def _merge_shards(out: Path, inputs: list[Path], obj_maps: list[dict[int, int]],
                  scene_maps: list[dict[int, int]]) -> ShardIndex:
    """Rewrite every input shard into ``out/shards`` with new keys, scene ids and obj_ids."""
    index = ShardIndex()
    counters: dict[str, int] = {}
    dst = DatasetLayout(out)
    for root, omap, smap in zip(inputs, obj_maps, scene_maps):
        for name in _shard_names(root):
            prefix = shard_prefix(name)
            new_name = shard_name(prefix, counters.get(prefix, 0))
            counters[prefix] = counters.get(prefix, 0) + 1
            src = DatasetLayout(root).shard(name)
            samples = (_renumber_sample(s, omap, smap, src) for s in read_shard(src))
            keys: list[str] = []
            write_shard(dst.shard(new_name), (keys.append(s["__key__"]) or s for s in samples))
            index.add(new_name, keys)
    index.save(dst.shards)
    return index


def _renumber_sample(sample: dict[str, Any], omap: dict[int, int], smap: dict[int, int], where: Path) -> dict:
    sid, vid = parse_key(sample["__key__"])
    if sid not in smap:
        raise DataError(f"{where}: sample {sample['__key__']} is of scene {sid}, which the dataset does not list")
    meta = json.loads(sample["meta.json"])
    meta["scene_id"] = smap[sid]
    for ins in meta["instances"]:
        ins["obj_id"] = omap[int(ins["obj_id"])]
    return dict(sample, __key__=sample_key(smap[sid], vid), **{"meta.json": encode_meta(meta)})


def _write_merge_manifest(out: Path, inputs: list[Path], obj_maps: list[dict[int, int]],
                          scene_maps: list[dict[int, int]], index: ShardIndex, n_models: int) -> None:
    manifests = [read_json(DatasetLayout(r).manifest, "dataset manifest") if DatasetLayout(r).manifest.is_file()
                 else {} for r in inputs]
    splits = {m.get("split") for m in manifests}
    sources = [{"path": str(r.resolve()), **{k: m.get(k) for k in ("seed", "preset", "split", "format_version", "counts")}}
               for r, m in zip(inputs, manifests)]
    manifest = {"format_version": manifests[0].get("format_version", 1), "preset": None, "seed": None,
                "split": splits.pop() if len(splits) == 1 else None, "config": None, "merged_from": sources,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "counts": {"scenes": sum(len(m) for m in scene_maps), "images": index.count, "failed_scenes": 0,
                           "obj_ids_used": n_models}}
    dst = DatasetLayout(out)
    write_json(dst.manifest, manifest)
    write_json(dst.failures, {})
    cameras = [read_json(DatasetLayout(r).camera, "camera file") if DatasetLayout(r).camera.is_file() else None
               for r in inputs]
    if cameras[0] is not None and all(c == cameras[0] for c in cameras):  # BOP's camera.json: only when shared
        write_json(dst.camera, cameras[0])
    write_json(dst.merge_file, {
        "inputs": [str(r.resolve()) for r in inputs],
        "scenes": {f"{new:06d}": [k, old] for k, m in enumerate(scene_maps) for old, new in m.items()},
        "obj_ids": [{str(old): new for old, new in m.items()} for m in obj_maps]}, indent=None)


# ---------------------------------------------------------------- split

def split_rank(key: str, seed: int = 0) -> float:
    """A number in [0, 1) from a hash of (seed, key): the order in which assets go to the val split (the asset
    library's split and :func:`asset_splits`)."""
    digest = hashlib.sha256(f"{seed}:{key}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


def asset_splits(objects: dict, val_fraction: float | None = None, seed: int = 0) -> dict[str, str]:
    """original asset key -> "train" | "val".

    ``val_fraction`` None: the library's split recorded in ``objects.json``. Otherwise exactly
    ``round(val_fraction * n)`` of the n original assets (at least one when > 0, never all) are val, ranked
    by a hash of (seed, key): stable, and independent of the order of ``objects.json``.
    """
    recs = objects["objects"].values()
    originals = sorted({r.get("original_key", r["asset_key"]) for r in recs})
    if val_fraction is None:
        out: dict[str, str] = {}
        for r in recs:
            key = r.get("original_key", r["asset_key"])
            split = r.get("split")
            if split not in SPLITS:
                raise DataError(f"objects.json: asset {r['asset_key']} has split {split!r}; expected train or val "
                                 f"(or pass val_fraction)")
            if out.setdefault(key, split) != split:
                raise DataError(f"objects.json: the variants of asset {key} disagree on the split")
        return out
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = round(val_fraction * len(originals))
    if val_fraction > 0 and len(originals) > 1:
        n_val = min(max(n_val, 1), len(originals) - 1)
    ranked = sorted(originals, key=lambda k: (split_rank(k, seed), k))
    val = set(ranked[:n_val])
    return {k: "val" if k in val else "train" for k in originals}


def split_by_object(root: str | os.PathLike, val_fraction: float | None = None, seed: int = 0,
                    shards: bool = False) -> dict:
    """Write ``root/splits.json`` (and with ``shards`` the per-split shards); returns the splits dict."""
    root = Path(root)
    objects = _objects(root)
    by_asset = asset_splits(objects, val_fraction, seed)
    obj_split = {int(k): by_asset[r.get("original_key", r["asset_key"])] for k, r in objects["objects"].items()}
    samples: dict[str, dict[str, list[int]]] = {s: {} for s in SPLITS}
    names = _shard_names(root)
    if not names:
        raise FileNotFoundError(f"{root}/shards holds no shard to split")
    for name in names:
        for key, meta in iter_shard_metas(DatasetLayout(root).shard(name)):
            for i, ins in enumerate(meta["instances"]):
                split = obj_split.get(int(ins["obj_id"]))
                if split is None:
                    raise DataError(f"{DatasetLayout(root).shard(name)}: sample {key} has obj_id {ins['obj_id']}, "
                                    f"which {DatasetLayout(root).objects.name} does not list")
                samples[split].setdefault(key, []).append(i)
    result = {"version": 1, "by": "object", "source": "library" if val_fraction is None else "val_fraction",
              "val_fraction": val_fraction, "seed": seed,
              "assets": {s: sorted(k for k, v in by_asset.items() if v == s) for s in SPLITS},
              "obj_ids": {s: sorted(i for i, v in obj_split.items() if v == s) for s in SPLITS},
              "samples": samples,
              "counts": {s: {"samples": len(samples[s]), "instances": sum(len(v) for v in samples[s].values())}
                         for s in SPLITS}}
    write_json(DatasetLayout(root).splits_file, result, indent=None)
    if shards:
        _write_split_shards(root, names, samples)
    return result


def _write_split_shards(root: Path, names: list[str], samples: dict[str, dict[str, list[int]]]) -> None:
    layout = DatasetLayout(root)
    for split in SPLITS:
        d = layout.split_shards(split)
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        index, n = ShardIndex(), 0
        for name in names:
            chosen = [s for s in read_shard(layout.shard(name)) if s["__key__"] in samples[split]]
            if not chosen:
                continue
            for s in chosen:
                meta = json.loads(s["meta.json"])
                meta["split"], meta["split_instances"] = split, samples[split][s["__key__"]]
                s["meta.json"] = encode_meta(meta)
            out_name = shard_name(split, n)
            write_shard(d / out_name, chosen)
            index.add(out_name, [s["__key__"] for s in chosen])
            n += 1
        index.save(d)


# ---------------------------------------------------------------- reindex

def reindex(root: str | os.PathLike) -> ShardIndex:
    """Recompute ``root/shards/index.json`` (and each ``root/splits/*/index.json``) from the shard files.

    Updates the manifest's image count. Returns the index of ``root/shards``.
    """
    layout = DatasetLayout(root)
    if not layout.shards.is_dir():
        raise FileNotFoundError(f"{layout.shards} does not exist")
    index = recompute_index(layout.shards)
    index.save(layout.shards)
    for d in sorted(layout.splits.glob("*")) if layout.splits.is_dir() else []:
        if d.is_dir():
            recompute_index(d).save(d)
    manifest_path = layout.manifest
    if manifest_path.is_file():
        manifest = read_json(manifest_path, "dataset manifest")
        manifest.setdefault("counts", {})["images"] = index.count
        write_json(manifest_path, manifest)
    return index
