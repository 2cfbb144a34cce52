"""The check a training run makes of its dataset before the first step: folder, manifest, models, shard index, shards.

:func:`check_dataset` (called by ``training.train`` in the main process, for ``data.root`` and ``val_root``)
raises ``DataError`` with one line naming the folder or file, what is expected and what was found:

* the folder is missing, empty, or not a dataset (no ``dataset.json``, no ``models/``);
* ``shards/index.json`` is missing (with shards present: rebuild it with ``dataset_tools.py reindex``);
* no shard matches ``data.shards.pattern``; a matching shard is not in the index, or the index lists a
  shard whose file is gone;
* a shard disagrees with its index entry: file size (when the index records it, as ``generate.py`` does),
  sample count and keys, or a sample lacks a field the first one has. Samples are listed from the tar's
  member names only (no data is read or decoded), which also finds a truncated file: ``tarfile`` stops at
  a cut inside a member with "unexpected end of data", and a cut between members loses samples or fields.

The check reads tar headers only (about 4 per sample), in parallel threads for many shards.

:func:`data_manifest_hash` is the dataset's identity: what checkpoints and exports record as the data they were
trained on.
"""
from __future__ import annotations

import fnmatch
import hashlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from dataset import remote
from dataset.layout import MANIFEST, MODELS, SHARDS, DatasetLayout
from dataset.layout import SHARD_INDEX as INDEX_FILE
from dataset.shard_check import sample_fields, shard_problem  # noqa: F401  (sample_fields: re-exported)
from dataset.shards import ShardIndex
from geometry.errors import DataError


@dataclass(frozen=True)
class DatasetSummary:
    """What a run trains on: the dataset folder, its shards matching the pattern (names), their views."""

    root: Path
    shards: tuple[str, ...]
    views: int
    url: str | None = None          # a dataset URL, when ``root`` is its node-local mirror

    def describe(self) -> str:
        """``/data/ds (2 shards, 1000 views)``."""
        return f"{self.url or self.root} ({len(self.shards)} shard{'s' * (len(self.shards) != 1)}, {self.views} views)"


def data_manifest_hash(root: str | Path) -> str:
    """Hex SHA-256 of a dataset's ``dataset.json`` and ``shards/index.json`` bytes (in that order, each followed by a
    NUL byte): a dataset regenerated or reindexed gets another hash."""
    layout = DatasetLayout(root)
    h = hashlib.sha256()
    for p in (layout.manifest, layout.shard_index):
        if not p.is_file():
            raise DataError(f"{p} not found: data.root must be a dataset written by pipelines/generate.py")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def check_dataset(root: str | Path, pattern: str = "*.tar", key: str = "data.root", verify_shards: bool = True,
                  hint: str | None = None, workers: int = 8) -> DatasetSummary:
    """Check the dataset folder ``root`` (module docstring); returns its summary.

    ``key`` names the config key in messages (``data.root``, ``val_root``); ``hint`` replaces the default
    hint of a missing or empty folder; ``verify_shards=False`` skips reading the shards (index checks only).
    """
    root = Path(root)
    where = f"{key}={root}"
    make = hint or "write one with: python pipelines/generate.py --scenes N --dataset DIR"
    if not root.exists():
        raise DataError(f"{where}: no such folder (expected a dataset written by pipelines/generate.py)", hint=make)
    if not root.is_dir():
        raise DataError(f"{where}: not a folder (expected a dataset written by pipelines/generate.py)", hint=make)
    if not any(root.iterdir()):
        raise DataError(f"{where}: the folder is empty (expected a dataset written by pipelines/generate.py)",
                        hint=make)
    shards_dir = root / SHARDS
    mirror = remote.source(root)  # a node-local mirror of a dataset URL (dataset.remote): its shards are there
    if mirror:
        where = f"{key}={mirror['url']}"
    shards_at = f"{mirror['url']}/{SHARDS}" if mirror else str(shards_dir)
    if not (root / MANIFEST).is_file():
        raise DataError(f"{where}: not a dataset: {MANIFEST} not found (expected a folder written by "
                        "pipelines/generate.py: dataset.json, models/, scenes/, shards/)", hint=make)
    if not (root / MODELS).is_dir():
        raise DataError(f"{where}: {root / MODELS} not found (the object models training renders)",
                        hint="re-run the same pipelines/generate.py command: it resumes and completes the dataset")
    if mirror:
        sizes = remote.remote_shard_sizes(root)  # None: the location cannot list (https://, pipe:)
        tars = sorted(sizes) if sizes is not None else []
    else:
        sizes = None
        tars = sorted(p.name for p in shards_dir.glob("*.tar") if not p.name.startswith(".")) \
            if shards_dir.is_dir() else []
    if not (shards_dir / INDEX_FILE).is_file():
        if tars:
            raise DataError(f"{where}: {shards_at}/{INDEX_FILE} not found ({len(tars)} shard file(s) without "
                            "an index)", hint=f"rebuild it: python pipelines/dataset_tools.py reindex --dataset {root}")
        raise DataError(f"{where}: no shards: {shards_at}/{INDEX_FILE} not found (generation writes shards once "
                        "every scene of a shard is done: writer.scenes_per_shard)",
                        hint="let pipelines/generate.py finish (re-running it resumes)")
    index = ShardIndex.load(shards_dir)
    listed = sorted(n for n in index.shards if fnmatch.fnmatch(n, pattern))
    found = [n for n in tars if fnmatch.fnmatch(n, pattern)] if not (mirror and sizes is None) else listed
    if not listed and not found:
        have = ", ".join(sorted(index.shards)[:3]) + (", ..." if len(index.shards) > 3 else "")
        raise DataError(f"{where}: no shards match {shards_at}/{pattern} (data.shards.pattern={pattern!r}); "
                        f"{INDEX_FILE} lists {len(index.shards)}" + (f": {have}" if have else ""))
    unlisted = sorted(set(found) - set(listed))
    if unlisted:
        raise DataError(f"{shards_at}/{unlisted[0]}: not in {shards_at}/{INDEX_FILE} ({len(unlisted)} shard(s) "
                        "the index does not know)",
                        hint=f"rebuild the index: python pipelines/dataset_tools.py reindex --dataset {root}")
    gone = sorted(set(listed) - set(found))
    if gone:
        raise DataError(f"{shards_at}/{gone[0]}: listed in {INDEX_FILE} ({index.shards[gone[0]]['count']} samples) "
                        f"but the file is missing ({len(gone)} missing shard(s))",
                        hint=f"re-run pipelines/generate.py into {root}, or rebuild the index: "
                             f"python pipelines/dataset_tools.py reindex --dataset {root}")
    if verify_shards and mirror:
        _check_remote_sizes(index, listed, sizes or {}, shards_at, root)
    elif verify_shards:
        paths = [shards_dir / n for n in listed]
        if len(paths) > 4 and workers > 1:
            with ThreadPoolExecutor(max_workers=min(workers, len(paths))) as pool:
                problems = list(pool.map(lambda p: shard_problem(p, index.shards[p.name]), paths))
        else:
            problems = [shard_problem(p, index.shards[p.name]) for p in paths]
        bad = [p for p in problems if p]
        if bad:
            more = f" ({len(bad)} shards disagree with the index)" if len(bad) > 1 else ""
            raise DataError(bad[0] + more, hint=f"re-generate the dataset's damaged shards (delete them and re-run "
                                                f"pipelines/generate.py into {root}: it resumes), or set "
                                                "data.errors=skip to train on without them")
    return DatasetSummary(root, tuple(listed), sum(int(index.shards[n]["count"]) for n in listed),
                          mirror["url"] if mirror else None)


def _check_remote_sizes(index: ShardIndex, listed: list[str], sizes: dict[str, int], shards_at: str, root: Path) -> None:
    """The shards at a dataset URL against their index entries, by size (from the listing; the samples are
    checked as each shard is fetched into a node-local cache, ``dataset.remote``)."""
    for name in listed:
        want = index.shards[name].get("size")
        if name in sizes and want is not None and int(want) != sizes[name]:
            raise DataError(f"{shards_at}/{name}: {INDEX_FILE} says {want} bytes; the object has {sizes[name]}: "
                            "truncated or replaced", hint=f"re-generate the dataset's damaged shards, or set "
                                                          "data.errors=skip to train on without them")
