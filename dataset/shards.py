"""Webdataset tar shards: one sample per rendered view, plus ``shards/index.json``.

A sample (the schema, see DESIGN "Dataset contract")::

    "__key__":   "{scene_id:06d}_{view_id:06d}"
    "rgb.jpg" | "rgb.png":  encoded uint8 RGB
    "depth.png": uint16 PNG, metres = value * depth_scale / 1000 (0 = no hit): the BOP file's bytes. Decode it
                 to 16 bits (``numpy.asarray(PIL.Image.open(...))``); webdataset's stock image decoders
                 (``.decode("rgb8")`` ...) convert it to 8 bits (docs/dataset_format.md shows the handler)
    "inst.png":  uint16 PNG, 0 = background, i + 1 = meta["instances"][i] (Blender's object index pass: the
                 instance a ray through the pixel centre hits first)
    (one field per layer of ``dataset.layers.LAYERS`` with a shard key, encoded by the layer's codec)
    "meta.json": UTF-8 JSON {scene_id, view_id, width, height, K (3x3 nested), depth_scale, T_world_cam (4x4),
                 instances: [{obj_id, T_cam_obj (4x4, metres), bbox_obj, bbox_visib, px_count_all,
                 px_count_visib, visib_fract}]}: the scene's ``scene_gt.json`` / ``scene_gt_info.json`` entries
                 of the view, in their order (every object in the frustum, hidden ones with visib_fract 0;
                 the statistics by BOP's rules, ``dataset.gt_info``)

Shards are written with :mod:`tarfile` (fixed mtime, owner and mode) rather than ``webdataset.TarWriter`` so the
same samples always give the same bytes: a resumed run reproduces an uninterrupted one exactly.
``webdataset.WebDataset`` reads them as usual.

``index.json`` = ``{"version": 1, "shards": {"train-000000.tar": {"count": n, "keys": [...], "scenes": [...],
"size": bytes}}}``; ``size`` (the tar file's size) is recorded where the writer knows it; training checks
shards against count and size before it starts (``dataset.integrity``). Older indexes lack it.
"""
from __future__ import annotations

import io
import json
import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from dataset.bop import layer_file, parse_camera, parse_instances, read_scene_json, view_ids
from dataset.io import atomic_path, read_json, write_json
from dataset.layers import Encoding, RgbFormat, check_array, codec, image_size, shard_field, shard_layers
from dataset.layout import SHARD_INDEX as INDEX_FILE
from dataset.layout import shard_name
from geometry.errors import DataError

__all__ = ["INDEX_FILE", "ShardIndex", "decode_sample", "encode_meta", "iter_shard_metas", "make_meta", "parse_key",
           "read_scene_samples", "read_shard", "recompute_index", "sample_key", "shard_files", "shard_keys",
           "shard_name", "view_to_sample", "write_shard"]

INDEX_VERSION = 1
META_INSTANCE_FIELDS = ("obj_id", "T_cam_obj", "bbox_obj", "bbox_visib", "px_count_all", "px_count_visib",
                        "visib_fract")
_TAR_MTIME = 0  # fixed so shard bytes depend on content only


# ---------------------------------------------------------------- keys and names

def sample_key(scene_id: int, view_id: int) -> str:
    """``{scene_id:06d}_{view_id:06d}``."""
    return f"{int(scene_id):06d}_{int(view_id):06d}"


def parse_key(key: str) -> tuple[int, int]:
    """(scene_id, view_id) from a sample key."""
    parts = key.split("_")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise DataError(f"sample key {key!r} is not of the form SCENE_VIEW (digits, e.g. '000017_000001')")
    return int(parts[0]), int(parts[1])


# ---------------------------------------------------------------- building samples

def make_meta(scene_id: int, view_id: int, width: int, height: int, K: Any, depth_scale: float,
              T_world_cam: Any, instances: list[dict]) -> dict:
    """The ``meta.json`` dict: metres, nested lists, only the fields of the contract."""
    return {
        "scene_id": int(scene_id), "view_id": int(view_id), "width": int(width), "height": int(height),
        "K": np.asarray(K, dtype=np.float64).reshape(3, 3).tolist(), "depth_scale": float(depth_scale),
        "T_world_cam": np.asarray(T_world_cam, dtype=np.float64).reshape(4, 4).tolist(),
        "instances": [_meta_instance(ins, i, view_id) for i, ins in enumerate(instances)],
    }


def _meta_instance(ins: dict, i: int, view_id: int) -> dict:
    missing = [k for k in META_INSTANCE_FIELDS if k not in ins]
    if missing:
        raise ValueError(f"view {view_id} instance {i} lacks field(s) {missing}")
    return {"obj_id": int(ins["obj_id"]),
            "T_cam_obj": np.asarray(ins["T_cam_obj"], dtype=np.float64).reshape(4, 4).tolist(),
            "bbox_obj": [int(x) for x in ins["bbox_obj"]], "bbox_visib": [int(x) for x in ins["bbox_visib"]],
            "px_count_all": int(ins["px_count_all"]), "px_count_visib": int(ins["px_count_visib"]),
            "visib_fract": float(ins["visib_fract"])}


def encode_meta(meta: dict) -> bytes:
    """The ``meta.json`` bytes of a sample (compact UTF-8 JSON)."""
    return json.dumps(meta, separators=(",", ":")).encode("utf-8")


def view_to_sample(scene_id: int, view: dict, depth_scale: float = 0.1, rgb_format: RgbFormat = "jpg",
                   jpg_quality: int = 95) -> dict[str, Any]:
    """Encode an in-memory view (see ``dataset.bop``) as a shard sample.

    The image codecs are those of the BOP writer, so this gives the same image bytes as
    :func:`read_scene_samples` on the scene folder written from the same view. Prefer that path when the
    scene is already on disk: it re-encodes nothing.
    """
    enc = Encoding(depth_scale=depth_scale, rgb_format=rgb_format, jpg_quality=jpg_quality)
    vid = view["view_id"]
    meta = make_meta(scene_id, vid, view["width"], view["height"], view["K"], depth_scale,
                     view["T_world_cam"], view["instances"])
    sample: dict[str, Any] = {"__key__": sample_key(scene_id, vid)}
    for lay in shard_layers():
        array = check_array(lay, view[lay.name], int(view["height"]), int(view["width"]), f"view {vid}")
        sample[shard_field(lay, enc)] = codec(lay).encode(array, enc, f"view {vid}")
    sample["meta.json"] = encode_meta(meta)
    return sample


def read_scene_samples(scene_dir: str | os.PathLike, scene_id: int) -> list[dict[str, Any]]:
    """Shard samples of every view of a BOP scene folder, ascending view id, straight from its files.

    The image bytes of every shard layer are copied as they are (no re-encoding); meta comes from the JSONs
    (mm converted back to metres) and width/height from the first layer's (RGB) file header.
    """
    scene_dir = Path(scene_dir)
    cams, gts, infos = read_scene_json(scene_dir)
    samples = []
    for vid in view_ids(cams):
        K, T_world_cam, depth_scale = parse_camera(scene_dir, cams[str(vid)], vid)
        sample: dict[str, Any] = {"__key__": sample_key(scene_id, vid)}
        for lay in shard_layers():
            path = layer_file(scene_dir, lay, vid)
            sample[f"{lay.shard_key}{path.suffix}"] = _read_file(path)
        width, height = image_size(sample[next(k for k in sample if k != "__key__")])
        meta = make_meta(scene_id, vid, width, height, K, depth_scale, T_world_cam,
                         parse_instances(scene_dir, gts, infos, vid))
        sample["meta.json"] = encode_meta(meta)
        samples.append(sample)
    return samples


def _read_file(path: Path) -> bytes:
    if not path.is_file():
        raise FileNotFoundError(f"BOP scene file not found: {path}")
    return path.read_bytes()


def decode_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """Decode a sample of bytes (as ``webdataset.WebDataset`` yields it, or as written).

    Returns ``{"__key__": str, "rgb": (H, W, 3) uint8, "depth": (H, W) float32 metres, "inst": (H, W) uint16,
    "meta": dict}``: one array per shard layer of ``dataset.layers.LAYERS``.
    """
    key = sample.get("__key__", "?")
    fields = {}
    for lay in shard_layers():
        names = [f"{lay.shard_key}.{ext}" for ext in codec(lay).exts]
        fields[lay.name] = next((n for n in names if n in sample), names[0])
    for f in (*fields.values(), "meta.json"):
        if f not in sample:
            raise DataError(f"sample {key!r} lacks field {f!r} (has {sorted(sample)})")
        if not isinstance(sample[f], (bytes, bytearray)):
            raise DataError(f"sample {key!r} field {f!r} was already decoded (got {type(sample[f]).__name__}): "
                            "pass the samples' bytes (webdataset.WebDataset without .decode(), or with the depth "
                            "handler of docs/dataset_format.md); stock image decoders cut 16-bit depth to 8 bits")
    try:
        meta = json.loads(sample["meta.json"])
    except json.JSONDecodeError as exc:
        raise DataError(f"sample {key!r} meta.json is not valid JSON: {exc}") from exc
    enc = Encoding(depth_scale=meta["depth_scale"])
    out: dict[str, Any] = {"__key__": key}
    for lay in shard_layers():
        try:
            out[lay.name] = codec(lay).decode(sample[fields[lay.name]], enc, f"sample {key!r} {fields[lay.name]}")
        except ValueError as exc:
            raise DataError(str(exc)) from None
    out["meta"] = meta
    return out


def iter_shard_metas(path: str | os.PathLike) -> Iterator[tuple[str, dict]]:
    """(key, meta dict) of every sample of a shard, reading only the ``meta.json`` members."""
    with tarfile.open(path, "r") as tar:
        for member in tar:
            if member.isfile() and member.name.endswith(".meta.json"):
                key = Path(member.name).name.split(".", 1)[0]
                yield key, json.loads(tar.extractfile(member).read())


# ---------------------------------------------------------------- tar files

def write_shard(path: str | os.PathLike, samples: Iterable[dict[str, Any]]) -> int:
    """Write samples (``__key__`` plus ``field: bytes``) to a tar shard atomically; returns the sample count.

    ``samples`` is consumed lazily, so a generator streams. If it raises, nothing appears under ``path``
    (an existing shard there stays as it was).
    """
    count = 0
    seen: set[str] = set()
    with atomic_path(path) as tmp:
        with tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tar:
            for sample in samples:
                key = sample.get("__key__")
                if not isinstance(key, str) or not key or "." in key or "/" in key:
                    raise ValueError(f"sample {count} in {path}: __key__ must be a non-empty str without '.' "
                                     f"or '/', got {key!r}")
                if key in seen:
                    raise ValueError(f"sample key {key!r} appears twice in {path}")
                seen.add(key)
                for name, data in sample.items():
                    if name.startswith("__"):
                        continue
                    if not isinstance(data, (bytes, bytearray)):
                        raise TypeError(f"sample {key!r} field {name!r} must be bytes, got {type(data).__name__}")
                    _add_member(tar, f"{key}.{name}", bytes(data))
                count += 1
    return count


def _add_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = _TAR_MTIME
    info.mode = 0o444
    tar.addfile(info, io.BytesIO(data))


def shard_keys(path: str | os.PathLike) -> list[str]:
    """Sample keys of a tar shard in file order, from member names only (no data is decoded)."""
    keys: list[str] = []
    try:
        with tarfile.open(path, "r") as tar:
            for member in tar:
                if member.isfile():
                    key = Path(member.name).name.split(".", 1)[0]
                    if not keys or keys[-1] != key:
                        keys.append(key)
    except (tarfile.TarError, OSError) as exc:
        raise DataError(f"cannot read shard {path}: {exc}") from exc
    return keys


def read_shard(path: str | os.PathLike) -> Iterator[dict[str, Any]]:
    """Samples of a tar shard as dicts of bytes, like ``webdataset.WebDataset`` yields them (without ``__url__``)."""
    with tarfile.open(path, "r") as tar:
        current: dict[str, Any] = {}
        for member in tar:
            if not member.isfile():
                continue
            key, _, name = Path(member.name).name.partition(".")
            if current and current["__key__"] != key:
                yield current
                current = {}
            current.setdefault("__key__", key)
            current[name] = tar.extractfile(member).read()
        if current:
            yield current


# ---------------------------------------------------------------- index

@dataclass
class ShardIndex:
    """``shards/index.json``: shard file name -> {"count": int, "keys": [str], "scenes": [int], "size": int}."""

    shards: dict[str, dict] = field(default_factory=dict)

    def add(self, name: str, keys: Iterable[str], size: int | None = None) -> dict:
        """Record (or replace) the entry of shard ``name`` from its sample keys (and file size in bytes, when
        given); returns the entry."""
        keys = list(keys)
        entry = {"count": len(keys), "keys": keys, "scenes": sorted({parse_key(k)[0] for k in keys})}
        if size is not None:
            entry["size"] = int(size)
        self.shards[name] = entry
        return entry

    @property
    def count(self) -> int:
        """Samples over all shards."""
        return sum(e["count"] for e in self.shards.values())

    def scene_ids(self) -> set[int]:
        """Every scene id with at least one sample in a shard."""
        return {s for e in self.shards.values() for s in e["scenes"]}

    def to_json(self) -> dict:
        return {"version": INDEX_VERSION, "shards": {k: self.shards[k] for k in sorted(self.shards)}}

    def save(self, shards_dir: str | os.PathLike) -> Path:
        """Write ``shards_dir/index.json`` atomically; returns its path."""
        path = Path(shards_dir) / INDEX_FILE
        write_json(path, self.to_json(), indent=1)
        return path

    @classmethod
    def load(cls, shards_dir: str | os.PathLike) -> "ShardIndex":
        """Read ``shards_dir/index.json``; an empty index when the file does not exist."""
        path = Path(shards_dir) / INDEX_FILE
        if not path.exists():
            return cls()
        data = read_json(path, "shard index")
        if not isinstance(data, dict) or data.get("version") != INDEX_VERSION:
            raise DataError(f"{path}: field 'version' must be {INDEX_VERSION}, got "
                             f"{data.get('version') if isinstance(data, dict) else data!r}")
        shards = data.get("shards")
        if not isinstance(shards, dict):
            raise DataError(f"{path}: field 'shards' must be an object of shard name -> entry")
        for name, entry in shards.items():
            for f in ("count", "keys", "scenes"):
                if f not in entry:
                    raise DataError(f"{path}: shard {name!r} lacks field {f!r}")
            if entry["count"] != len(entry["keys"]):
                raise DataError(f"{path}: shard {name!r} count {entry['count']} != {len(entry['keys'])} keys")
        return cls(shards=dict(shards))


def shard_files(shards_dir: str | os.PathLike) -> list[Path]:
    """The finished ``*.tar`` shards of a folder, sorted by name (hidden temporary files are skipped)."""
    return sorted(p for p in Path(shards_dir).glob("*.tar") if not p.name.startswith(".") and p.is_file())


def recompute_index(shards_dir: str | os.PathLike) -> ShardIndex:
    """Rebuild the index by reading every shard's member names; does not save it (call ``.save``)."""
    index = ShardIndex()
    for path in shard_files(shards_dir):
        index.add(path.name, shard_keys(path), size=path.stat().st_size)
    return index
