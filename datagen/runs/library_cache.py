"""A node-local copy of an asset library that lives behind a URL (``--assets s3://bucket/lib``).

    cache = LibraryCache("s3://bucket/lib")
    lib = cache.open()                       # library.json, fetched fresh
    cache.ensure(["0098706c46af3651"])       # the folders of these assets' files, fetched once per node

Layout under the cache folder (default ``~/.cache/fpsynth/remote``)::

    assets/{folder}/...                  one folder of the library's ``assets/``, shared by every library
    libraries/{hash of the URL}/         what workers open as the library: library.json and a link to assets/

An asset folder is named by a content hash (``assets.library``: the key hashes the source mesh, its texture
and variant parameters), so a folder, once complete, never changes: each node fetches each folder once,
whichever library or run asks for it. A folder is fetched into a temporary name and renamed into place
(concurrent fetches on one node take turns on a lock file), so a folder that exists is complete.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

from assets.library import LIBRARY_FILE, Library
from dataset import storage


class LibraryCache:
    """The node-local copy of the library at ``url`` (module docstring)."""

    def __init__(self, url: str, cache_dir: str | os.PathLike | None = None):
        self.url = url.rstrip("/")
        self.cache_dir = Path(cache_dir) if cache_dir is not None else storage.cache_dir()
        self.store = self.cache_dir / "assets"
        self.root = self.cache_dir / "libraries" / hashlib.sha256(self.url.encode()).hexdigest()[:16]
        self._lib: Library | None = None

    def open(self) -> Library:
        """The library, its ``library.json`` fetched from the URL (a FileNotFoundError naming it when absent)."""
        self.store.mkdir(parents=True, exist_ok=True)
        self.root.mkdir(parents=True, exist_ok=True)
        try:
            storage.download(storage.join(self.url, LIBRARY_FILE), self.root / LIBRARY_FILE)
        except FileNotFoundError:
            raise FileNotFoundError(f"no asset library at {self.url} (missing {LIBRARY_FILE})") from None
        link = self.root / "assets"
        if not link.is_symlink():
            tmp = self.root / f".assets-{os.getpid()}"
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.store.resolve(), target_is_directory=True)
            os.replace(tmp, link)
        self._lib = Library.open(self.root)
        return self._lib

    def folders(self, keys: Iterable[str]) -> list[str]:
        """The ``assets/`` folders that the files of ``keys`` (and of the originals of texture variants) are in."""
        lib = self._lib or self.open()
        found = set()
        for key in keys:
            for k in (key, lib.assets[key].get("variant_of")):
                if k is None or k not in lib.assets:
                    continue
                for rel in lib.assets[k]["files"].values():
                    if rel:
                        parent = Path(rel).parent
                        if parent.parent.name == "assets":
                            found.add(parent.name)
        return sorted(found)

    def ensure(self, keys: Iterable[str]) -> None:
        """Fetch the folders of ``keys``' files that this node does not hold yet."""
        for folder in self.folders(keys):
            if not (self.store / folder).is_dir():
                self._fetch(folder)

    def _fetch(self, folder: str) -> None:
        with open(self.store / f".{folder}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if (self.store / folder).is_dir():  # fetched by another process meanwhile
                return
            tmp = Path(tempfile.mkdtemp(prefix=f".{folder}-", dir=self.store))
            try:
                files = storage.download_tree(storage.join(self.url, "assets", folder), tmp)
                if not files:
                    raise FileNotFoundError(f"{storage.join(self.url, 'assets', folder)}: no files (library.json "
                                            "names this folder)")
                os.replace(tmp, self.store / folder)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
