"""Atomic file writes: a crash or Ctrl-C never leaves a half-written file under its final name.

The one implementation of atomic writes in the project (datasets, libraries, checkpoints and exports all
write through :func:`atomic_path`, and folders are put in place by :func:`replace_dir`); ``fsync=True`` also makes the new file and its name survive a power loss
(for checkpoints: the data is flushed to disk before the rename, and the folder after it).

Files and folders get the modes the user's umask gives (0644 / 0755 under umask 022), as ``open`` and
``mkdir`` would: ``tempfile`` creates 0600 files and 0700 folders, which teammates on shared storage cannot
read, so every temporary name is given the umask's mode before it is renamed onto its final name.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from geometry.errors import DataError


def current_umask() -> int:
    """This process's umask (read from /proc where possible, so no other thread sees it change)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def apply_umask(path: str | os.PathLike) -> None:
    """Give ``path`` the mode a plain ``open`` (file, 0666) or ``mkdir`` (folder, 0777) would under the umask."""
    base = 0o777 if os.path.isdir(path) else 0o666
    os.chmod(path, base & ~current_umask())


def make_temp_dir(parent: str | os.PathLike, prefix: str, suffix: str = "") -> Path:
    """A new hidden-by-convention temporary folder in ``parent`` with the umask's mode (to rename into place)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    apply_umask(tmp)
    return tmp


def replace_dir(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Rename the folder ``src`` onto ``dst`` (the one folder replacement: scene folders, library assets).

    An existing ``dst`` is renamed aside first (into a hidden ``.{name}.*.old`` folder beside it), put back if
    the rename of ``src`` fails, and deleted after: ``dst`` is always either the old folder or the new one,
    never missing or half deleted.
    """
    src, dst = Path(src), Path(dst)
    if not dst.exists():
        os.replace(src, dst)
        return
    old = make_temp_dir(dst.parent, prefix=f".{dst.name}.", suffix=".old")
    os.replace(dst, old / dst.name)
    try:
        os.replace(src, dst)
    except BaseException:
        os.replace(old / dst.name, dst)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None, fsync: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    ``suffix`` defaults to the target's suffix so writers that pick a format by extension still work.
    ``fsync``: flush the file's data to disk before the rename and the folder's entry after it (durable, at
    the cost of a disk round trip; without it the write is atomic but may be lost in a power cut).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        apply_umask(tmp_path)
        if fsync:
            _fsync(tmp_path)
        os.replace(tmp_path, path)
        if fsync:
            _fsync(path.parent)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _fsync(path: Path) -> None:
    """Flush a file's (or a folder's) data and metadata to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json(path: str | os.PathLike, data: Any, indent: int | None = 2) -> None:
    """Write JSON atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=indent, sort_keys=False) + "\n")


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write bytes atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """Read JSON with an error that names the file and the problem."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{what} {path} is not valid JSON: {exc}") from exc
