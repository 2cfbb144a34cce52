"""Datasets and libraries behind URLs: the one module that talks to object storage (fsspec).

A location is either a local path or a URL: ``s3://bucket/prefix`` (s3fs; AWS S3, MinIO, Ceph, GCS's S3
interoperability endpoint, with the usual ``AWS_*`` variables: ``AWS_ENDPOINT_URL`` for a server other than
AWS), any other protocol fsspec knows (``gs://`` with gcsfs installed, ``https://`` read only, ``file://``),
or, for reading only, webdataset's ``pipe:COMMAND`` form with ``{path}`` where the file's path goes
(``pipe:curl -s https://host/ds/{path}``: each file is read from the command's standard output).

Writes are atomic for readers: :func:`upload` puts a file under a temporary key beside its target
(``.tmp-<random>-<name>``) and then moves it onto the target, so a reader sees the old object, the new one or
none, never half of one (S3 itself never shows a partial object; the move makes the same true of backends
that would). Readers skip names that start with a dot.

Directory listings are not cached (``use_listings_cache=False``): a resumed run and a second node must see
what another process wrote a moment ago.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import uuid
from pathlib import Path
from typing import Any

from dataset.io import atomic_path
from geometry.errors import DataError, UserError

CLOUD_EXTRA = "pip install -e '.[cloud]'"


class MissingBackend(UserError, ImportError):
    """A URL whose protocol needs a package that is not installed (a user error: one line and what to install)."""

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def cache_dir() -> Path:
    """The node-local cache of what was fetched from URLs (asset folders, dataset mirrors, shards):
    ``~/.cache/fpsynth/remote``, or ``$FPSYNTH_REMOTE_CACHE`` (a node's local disk, as ``FPSYNTH_LIBRARY`` places
    the built-in library)."""
    env = os.environ.get("FPSYNTH_REMOTE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fpsynth" / "remote"


def is_url(location: Any) -> bool:
    """Whether ``location`` is a URL (``s3://...``, ``https://...``, ``pipe:...``) rather than a local path."""
    return isinstance(location, str) and (bool(_SCHEME.match(location)) or location.startswith("pipe:"))


def join(url: str, *parts: str) -> str:
    """``url/part/part``; for a ``pipe:`` URL, its command with ``{path}`` filled by the joined parts later."""
    rel = "/".join(p.strip("/") for p in parts if p)
    if url.startswith("pipe:"):
        return url if not rel else f"{url}\0{rel}"  # resolved by _pipe_command
    return url.rstrip("/") + ("/" + rel if rel else "")


def pipe_url(url: str) -> str:
    """The webdataset ``pipe:`` URL of a joined pipe location (its command with ``{path}`` filled)."""
    return "pipe:" + _pipe_command(url)


def _pipe_command(url: str) -> str:
    template, _, rel = url[len("pipe:"):].partition("\0")
    if "{path}" not in template:
        raise DataError(f"{template!r}: a pipe: dataset location needs {{path}} where each file's path goes "
                        "(e.g. pipe:curl -s https://host/ds/{path})")
    return template.replace("{path}", shlex.quote(rel) if rel else "")


def filesystem(url: str):
    """``(fsspec filesystem, path inside it)`` of ``url``; a :class:`MissingBackend` naming what to install when
    its protocol needs a package that is missing."""
    try:
        import fsspec
    except ImportError as exc:
        raise MissingBackend(f"{url}: URLs as dataset or library locations need fsspec", hint=CLOUD_EXTRA) from exc
    try:
        return fsspec.core.url_to_fs(url, use_listings_cache=False)
    except ImportError as exc:
        raise MissingBackend(f"{url}: {exc}", hint=f"{CLOUD_EXTRA} (installs s3fs, for s3:// URLs)") from exc


def read_bytes(url: str) -> bytes:
    """The bytes of the file at ``url``; FileNotFoundError when there is none."""
    if url.startswith("pipe:"):
        done = subprocess.run(_pipe_command(url), shell=True, capture_output=True)
        if done.returncode != 0:
            raise FileNotFoundError(f"{pipe_url(url)}: exit status {done.returncode}: "
                                    f"{done.stderr.decode(errors='replace').strip()[-300:]}")
        return done.stdout
    fs, path = filesystem(url)
    try:
        return fs.cat_file(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{url}: not found") from None


def exists(url: str) -> bool:
    if url.startswith("pipe:"):
        try:
            read_bytes(url)
        except FileNotFoundError:
            return False
        return True
    fs, path = filesystem(url)
    return fs.exists(path)


def list_sizes(url: str) -> dict[str, int] | None:
    """{name: size} of the files directly in the folder ``url`` (names starting with a dot skipped); {} when it
    is missing; None when the protocol cannot list (``pipe:``, ``https://``)."""
    if url.startswith("pipe:") or url.split("://", 1)[0] in ("http", "https"):
        return None
    fs, path = filesystem(url)
    try:
        entries = fs.ls(path, detail=True)
    except FileNotFoundError:
        return {}
    out = {}
    for e in entries:
        name = e["name"].rstrip("/").rsplit("/", 1)[-1]
        if e.get("type") == "file" and not name.startswith("."):
            out[name] = int(e.get("size") or 0)
    return out


def size(url: str) -> int | None:
    """The size in bytes of the file at ``url`` (None when unknown: ``pipe:``)."""
    if url.startswith("pipe:"):
        return None
    fs, path = filesystem(url)
    return int(fs.info(path)["size"])


def download(url: str, dest: str | os.PathLike) -> Path:
    """Copy the file at ``url`` to the local ``dest`` (atomically: a temporary name, then a rename)."""
    dest = Path(dest)
    with atomic_path(dest) as tmp:
        if url.startswith("pipe:"):
            tmp.write_bytes(read_bytes(url))
        else:
            fs, path = filesystem(url)
            try:
                fs.get_file(path, str(tmp))
            except FileNotFoundError:
                raise FileNotFoundError(f"{url}: not found") from None
    return dest


def download_tree(url: str, dest: str | os.PathLike) -> list[Path]:
    """Copy every file under the folder ``url`` into ``dest`` (same relative paths); the files written."""
    fs, path = filesystem(url)
    root = path.rstrip("/")
    written = []
    for key in sorted(fs.find(root)):
        rel = key[len(root):].lstrip("/")
        if rel and not any(part.startswith(".") for part in rel.split("/")):
            written.append(download(join(url, rel), Path(dest) / rel))
    return written


def upload(src: str | os.PathLike, url: str) -> None:
    """Put the local file ``src`` at ``url`` atomically for readers (module docstring)."""
    fs, path = filesystem(url)
    parent, _, name = path.rstrip("/").rpartition("/")
    tmp = f"{parent}/.tmp-{uuid.uuid4().hex[:12]}-{name}"
    fs.put_file(str(src), tmp)
    try:
        fs.mv(tmp, path)
    finally:
        if fs.exists(tmp):
            fs.rm_file(tmp)


def upload_tree(src: str | os.PathLike, url: str, last: tuple[str, ...] = ()) -> None:
    """Upload every file under the local folder ``src`` to the folder ``url``; the relative paths in ``last`` go
    after all others (the file whose presence says the rest is complete)."""
    src = Path(src)
    files = sorted(p.relative_to(src).as_posix() for p in src.rglob("*") if p.is_file())
    for rel in sorted(files, key=lambda r: r in last):
        upload(src / rel, join(url, rel))


def remove(url: str) -> None:
    """Delete the file at ``url`` (nothing when it is gone already)."""
    fs, path = filesystem(url)
    try:
        fs.rm_file(path)
    except FileNotFoundError:
        pass
