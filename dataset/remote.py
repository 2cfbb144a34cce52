"""A dataset behind a URL, for training: a node-local mirror of its small files, and its shards streamed.

    root = mirror_dataset("s3://bucket/ds")          # ~/.cache/fpsynth/remote/datasets/<hash>/
    shard_locations(root, ["train-000000.tar"])      # ["s3://bucket/ds/shards/train-000000.tar"]
    open_shard("s3://bucket/ds/shards/train-000000.tar")

Training reads a dataset's small files from a folder (``dataset.json``, ``objects.json``, ``models/``,
``shards/index.json`` and, for the epoch estimate, the labels and RGB files of a few scenes), so
:func:`mirror_dataset` copies them into a node-local folder laid out like the dataset, with a ``source.json``
naming the URL; every later reader takes the mirror for the dataset. The shards stay where they are: webdataset reads them through the
URL (s3://, gs://, https://, ``pipe:``, see ``dataset.storage``), each DataLoader worker of each rank
streaming its own share. The files are named by the dataset's own indexes (``models_info.json``, the PLYs'
``TextureFile``, ``shards/index.json``), so a location that cannot list (``https://``, ``pipe:``) works too.

With ``cache_shards`` the mirror's ``shards/`` is also a node-local shard cache: the shard locations are the
mirror's own paths, and :func:`open_shard` fetches a missing one there first (a temporary name, checked
against its ``index.json`` entry: size, sample keys, fields; then renamed into place, one fetch per node at a
time), so a shard crosses the network once per node however many epochs read it.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path
from typing import IO

from dataset import storage
from dataset.io import read_json, write_json
from dataset.layers import Encoding, codec, file_name, layer
from dataset.layout import (MANIFEST, MODELS, MODELS_INFO, OBJECTS, SCENE_CAMERA, SCENE_GT, SCENE_GT_INFO, SCENES,
                            SHARD_INDEX, SHARDS, model_file_name, scene_dir_name)
from dataset.ply import ply_texture_name
from dataset.shard_check import shard_problem
from geometry.errors import DataError

SOURCE = "source.json"
"""The file of a mirror that names its URL: ``{"url": ..., "cache_shards": bool}``."""
ESTIMATE_SCENES = 50
"""Scenes whose labels a mirror holds (what ``training.trainer.dataset_stats`` reads for the epoch estimate)."""
ESTIMATE_VIEWS = 200
"""... and at most about this many views of them: the estimate reads each view's RGB header for the image size,
so the mirror holds those RGB files too (100 for 50 paper scenes, a few scenes of a sequence; their size:
docs/performance.md, "Dataset mirrors")."""


def mirror_root(url: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """Where the mirror of ``url`` lives on this node."""
    base = Path(cache_dir) if cache_dir is not None else storage.cache_dir()
    return base / "datasets" / hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:16]


def source(root: str | os.PathLike) -> dict | None:
    """The ``source.json`` of a mirror, or None for a dataset folder."""
    path = Path(root) / SOURCE
    return read_json(path, "dataset mirror source") if path.is_file() else None


def mirror_dataset(url: str, cache_dir: str | os.PathLike | None = None, cache_shards: bool = False,
                   key: str = "data.root") -> Path:
    """Copy the small files of the dataset at ``url`` into its node-local mirror (module docstring); its path.

    The manifest, objects, models info and shard index are fetched every time (a dataset that is still being
    generated grows); model files, scene labels and RGB files only when the mirror lacks them (they never change).
    A location with no ``dataset.json`` is a ``DataError`` naming ``key``.
    """
    url = url.rstrip("/")
    root = mirror_root(url, cache_dir)
    (root / SHARDS).mkdir(parents=True, exist_ok=True)
    try:
        storage.download(storage.join(url, MANIFEST), root / MANIFEST)
    except FileNotFoundError:
        raise DataError(f"{key}={url}: not a dataset: {MANIFEST} not found (expected a dataset written by "
                        "pipelines/generate.py)", hint="write one with: python pipelines/generate.py --scenes N "
                                                       "--dataset URL") from None
    for rel in (OBJECTS, f"{MODELS}/{MODELS_INFO}", f"{SHARDS}/{SHARD_INDEX}"):
        try:
            storage.download(storage.join(url, rel), root / rel)
        except FileNotFoundError:  # check_dataset names what is missing
            (root / rel).unlink(missing_ok=True)
    if (root / MODELS / MODELS_INFO).is_file():
        for obj_id in read_json(root / MODELS / MODELS_INFO, "models info"):
            _fetch_model(url, root, int(obj_id))
    if (root / SHARDS / SHARD_INDEX).is_file():
        views = 0
        for sid in _first_scenes(root, ESTIMATE_SCENES):
            if views >= ESTIMATE_VIEWS:
                break
            views += _fetch_scene_labels(url, root, sid)
    write_json(root / SOURCE, {"url": url, "cache_shards": bool(cache_shards)})
    return root


def _fetch_model(url: str, root: Path, obj_id: int) -> None:
    """The PLY of ``obj_id`` and the texture its header names (``comment TextureFile``), unless present."""
    ply = root / MODELS / model_file_name(obj_id)
    if not ply.is_file():
        storage.download(storage.join(url, MODELS, ply.name), ply)
    texture = ply_texture_name(ply)
    tex = root / MODELS / texture if texture else None
    if tex is not None and not tex.is_file():
        storage.download(storage.join(url, MODELS, tex.name), tex)


def _fetch_scene_labels(url: str, root: Path, sid: int) -> int:
    """The label files of scene ``sid`` and its views' RGB files (the estimate reads their image size), unless
    present; the number of views."""
    scene = f"{SCENES}/{scene_dir_name(sid)}"
    for name in (SCENE_CAMERA, SCENE_GT, SCENE_GT_INFO):
        if not (root / scene / name).is_file():
            storage.download(storage.join(url, scene, name), root / scene / name)
    rgb = layer("rgb")
    try:  # the dataset's own format first, then the others the reader takes
        first = read_json(root / MANIFEST, "dataset manifest")["config"]["render"]["rgb_format"]
    except (KeyError, TypeError):
        first = None
    exts = sorted(codec(rgb).exts, key=lambda e: e != first)
    view_ids = [int(v) for v in read_json(root / scene / SCENE_CAMERA, SCENE_CAMERA)]
    for vid in view_ids:
        names = [file_name(rgb, vid, Encoding(rgb_format=e)) for e in exts]
        if any((root / scene / rgb.bop_folder / n).is_file() for n in names):
            continue
        for n in names:
            try:
                storage.download(storage.join(url, scene, rgb.bop_folder, n), root / scene / rgb.bop_folder / n)
                break
            except FileNotFoundError:
                pass
    return len(view_ids)


def _first_scenes(root: Path, n: int) -> list[int]:
    """The first ``n`` scene ids the shard index lists (its entries record their scenes)."""
    index = read_json(root / SHARDS / SHARD_INDEX, "shard index")
    scenes = sorted({int(s) for e in index.get("shards", {}).values() for s in e.get("scenes", [])})
    return scenes[:n]


def _shard_source(root: str | os.PathLike, name: str) -> str:
    return storage.join(source(root)["url"], SHARDS, name)


def shard_url(root: str | os.PathLike, name: str) -> str:
    """Where shard ``name`` of the mirrored dataset is read from (a webdataset URL)."""
    url = _shard_source(root, name)
    return storage.pipe_url(url) if url.startswith("pipe:") else url


def shard_locations(root: str | os.PathLike, names: list[str]) -> list[str]:
    """The shards ``names`` of a mirror: its own paths with ``cache_shards``, else their URLs."""
    src = source(root)
    if src.get("cache_shards"):
        return [str(Path(root) / SHARDS / n) for n in names]
    return [shard_url(root, n) for n in names]


def remote_shard_sizes(root: str | os.PathLike) -> dict[str, int] | None:
    """{name: bytes} of the shards at the mirror's URL, or None when the location cannot list."""
    sizes = storage.list_sizes(storage.join(source(root)["url"], SHARDS))
    return None if sizes is None else {n: s for n, s in sizes.items() if n.endswith(".tar")}


def open_shard(location: str) -> IO[bytes]:
    """A binary stream of the shard at ``location``: a local file (fetched first when it belongs to a shard-caching
    mirror and is missing), a ``pipe:`` command's output (webdataset), or any other URL (fsspec)."""
    if location.startswith("pipe:"):
        import webdataset as wds

        return wds.gopen(location)
    if storage.is_url(location):
        fs, path = storage.filesystem(location)
        return fs.open(path, "rb")
    path = Path(location)
    if not path.exists() and path.parent.name == SHARDS and source(path.parent.parent) is not None:
        _fetch_shard(path)
    return open(path, "rb")


def _fetch_shard(path: Path) -> None:
    """Fetch the cached mirror's shard ``path`` from its URL, checked against its index entry."""
    root = path.parent.parent
    with open(path.parent / f".{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():  # another worker of this node fetched it meanwhile
            return
        tmp = path.parent / f".{path.name}.part{os.getpid()}"
        try:
            storage.download(_shard_source(root, path.name), tmp)
            entry = read_json(root / SHARDS / SHARD_INDEX, "shard index")["shards"].get(path.name)
            problem = shard_problem(tmp, entry) if entry is not None else f"{path.name} is not in {SHARD_INDEX}"
            if problem:
                raise DataError(f"{shard_url(root, path.name)} (fetched into the node's shard cache): "
                                f"{problem.replace(str(tmp), path.name)}")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
