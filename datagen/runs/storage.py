"""Where a run's files go: a local dataset folder, or a dataset URL with no filesystem shared between nodes.

    storage = RunStorage.open("s3://bucket/ds")       # or a local folder: every method is then a no-op

With a local folder (``url`` None) everything is written in place, as it always was. With a URL, each
process works in a node-local folder (``local``: the driver's staging folder, a Ray task's scratch folder)
laid out like the dataset, and sends what it finishes to the URL:

* a scene: its BOP folder, then its ``.work`` spec and result; the result goes last, so a scene whose result
  is at the URL is complete (:meth:`push_scene`, :meth:`scene_done_remote`);
* a shard: the tar under a temporary key moved onto its name (``dataset.storage.upload``), then its index
  part (:meth:`push_shard`);
* the driver's own files (manifest, objects, failures, models, ``shards/index.json``) as it writes them
  (:meth:`push`). The driver alone writes those.

A resumed run starts by pulling the driver's files and the results of the requested scenes from the URL
(:meth:`pull_driver_files`); the scene folders stay in the bucket and are fetched only to write a shard that
no task wrote (:meth:`pull_scenes`). Layer rule: part of ``datagen``; object storage itself is
``dataset.storage``.
"""
from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from dataset import storage
from dataset.io import read_json
from dataset.layout import (CAMERA, FAILURES, MANIFEST, MODELS, MODELS_INFO, OBJECTS, SCENE_GT_INFO, SCENES, SHARD_INDEX,
                            SHARDS, WORK, DatasetLayout, scene_dir_name)


@dataclass(frozen=True)
class RunStorage:
    """A run's local folder and, for a dataset URL, that URL (module docstring). Plain and picklable."""

    local: Path
    url: str | None = None

    @classmethod
    def open(cls, out: str | Path) -> "RunStorage":
        """A local dataset folder as it is, or a URL with a fresh node-local staging folder."""
        if storage.is_url(out):
            if str(out).startswith("pipe:"):
                raise ValueError(f"{out}: a pipe: location can be read, not written (give an s3:// or other "
                                 "writable URL, or a folder)")
            return cls(Path(tempfile.mkdtemp(prefix="fpsynth_run_")), str(out).rstrip("/"))
        return cls(Path(out).resolve())

    @property
    def remote(self) -> bool:
        return self.url is not None

    @property
    def location(self) -> str:
        """What to show a user: the URL, or the folder."""
        return self.url or str(self.local)

    def _url(self, rel: str) -> str:
        return storage.join(self.url, rel)

    def _rel(self, path: Path) -> str:
        return Path(path).resolve().relative_to(self.local.resolve()).as_posix()

    # ------------------------------------------------------------------ the driver's files
    def pull_driver_files(self, wanted: Iterable[int]) -> None:
        """Fetch what the driver reads of an existing dataset: manifest, objects, failures, camera, models info,
        shard index and parts, and the results of the ``wanted`` scenes (nothing when the URL holds none)."""
        if not self.remote:
            return
        for rel in (MANIFEST, OBJECTS, FAILURES, CAMERA, f"{MODELS}/{MODELS_INFO}", f"{SHARDS}/{SHARD_INDEX}"):
            self._pull_if_there(rel)
        for folder in ("shard_index", "results"):
            names = storage.list_sizes(self._url(f"{WORK}/{folder}")) or {}
            if folder == "results":
                names = {n: s for n, s in names.items() if n[:-len(".json")].isdigit()
                         and int(n[:-len(".json")]) in set(wanted)}
            for name in sorted(names):
                self._pull_if_there(f"{WORK}/{folder}/{name}")

    def _pull_if_there(self, rel: str) -> None:
        try:
            storage.download(self._url(rel), self.local / rel)
        except FileNotFoundError:
            pass

    def push(self, paths: Iterable[Path]) -> None:
        """Send these files of the local folder to the URL (a no-op for a local dataset)."""
        if not self.remote:
            return
        for p in paths:
            storage.upload(p, self._url(self._rel(p)))

    def remove(self, paths: Iterable[Path]) -> None:
        """Delete these files' copies at the URL (a no-op for a local dataset)."""
        if not self.remote:
            return
        for p in paths:
            storage.remove(self._url(self._rel(p)))

    def has(self, path: Path) -> bool:
        """Whether the file ``path`` of the local folder exists here (local dataset) or at the URL."""
        return Path(path).exists() if not self.remote else storage.exists(self._url(self._rel(path)))

    def scene_count(self) -> int:
        """Scene folders of the dataset."""
        if not self.remote:
            return len(DatasetLayout(self.local).scene_ids())
        fs, path = storage.filesystem(self._url(SCENES))
        try:
            return sum(1 for e in fs.ls(path, detail=True) if e["name"].rstrip("/").rsplit("/", 1)[-1].isdigit())
        except FileNotFoundError:
            return 0

    # ------------------------------------------------------------------ scenes and shards
    def scene_done(self, sid: int) -> bool:
        """Whether scene ``sid`` finished: its result says ok and (locally) its folder's last file is there. With
        a URL the result is the scene's last upload, so a pulled ok result is enough."""
        layout = DatasetLayout(self.local)
        res = layout.result(sid)
        if not res.exists() or not (self.remote or (layout.scene(sid) / SCENE_GT_INFO).exists()):
            return False
        try:
            return read_json(res).get("status") == "ok"
        except ValueError:
            return False

    def scene_done_remote(self, sid: int) -> bool:
        """Whether scene ``sid`` is complete at the URL (fetching its result into the local folder if so)."""
        self._pull_if_there(f"{WORK}/results/{scene_dir_name(sid)}.json")
        return self.scene_done(sid)

    def push_scene(self, sid: int) -> None:
        """Send scene ``sid``'s folder, spec and log, then its result (last: it marks the scene complete)."""
        if not self.remote:
            return
        layout = DatasetLayout(self.local)
        storage.upload_tree(layout.scene(sid), self._url(f"{SCENES}/{scene_dir_name(sid)}"))
        for p in (layout.spec(sid), layout.log(sid), layout.result(sid)):
            if p.exists():
                self.push([p])

    def pull_scenes(self, sids: Iterable[int]) -> None:
        """Fetch the BOP folders of scenes ``sids`` that the local folder lacks (to write a shard from them)."""
        if not self.remote:
            return
        layout = DatasetLayout(self.local)
        for sid in sids:
            if not (layout.scene(sid) / SCENE_GT_INFO).exists():
                storage.download_tree(self._url(f"{SCENES}/{scene_dir_name(sid)}"), layout.scene(sid))

    def drop_scenes(self, sids: Iterable[int]) -> None:
        """Remove the local copies of scenes ``sids`` (their shard is written and sent): node-local disk stays
        small. A no-op for a local dataset."""
        if not self.remote:
            return
        for sid in sids:
            shutil.rmtree(DatasetLayout(self.local).scene(sid), ignore_errors=True)

    def push_shard(self, name: str) -> None:
        """Send shard ``name``, then its index part."""
        layout = DatasetLayout(self.local)
        self.push([layout.shard(name), layout.shard_index_part(name)])

    def close(self) -> None:
        """Remove the staging folder of a URL dataset (a local dataset's folder is the dataset: kept)."""
        if self.remote:
            shutil.rmtree(self.local, ignore_errors=True)
