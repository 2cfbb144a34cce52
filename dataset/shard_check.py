"""Whether one shard tar agrees with its ``shards/index.json`` entry, from the tar's member names alone.

Used by the training run's dataset check (``dataset.integrity``) and by the node-local shard cache
(``dataset.remote``), which checks every shard it fetches before anything reads it.
"""
from __future__ import annotations

import tarfile
from pathlib import Path

from dataset.layout import SHARD_INDEX as INDEX_FILE


def sample_fields(path: str | Path) -> tuple[dict[str, list[str]], str | None]:
    """{sample key: its fields (``rgb.jpg``, ...)} of a tar shard in file order, from the member names only (no
    data read), and the read error (None when the tar reads to its end)."""
    samples: dict[str, list[str]] = {}
    try:
        with tarfile.open(path, "r") as tar:
            for member in tar:
                if member.isfile():
                    key, _, name = Path(member.name).name.partition(".")
                    samples.setdefault(key, []).append(name)
    except (tarfile.TarError, OSError, EOFError) as exc:
        return samples, str(exc) or type(exc).__name__
    return samples, None


def shard_problem(path: Path, entry: dict) -> str | None:
    """One line describing how shard ``path`` disagrees with its index ``entry``, or None."""
    want_n, want_size = int(entry["count"]), entry.get("size")
    size = path.stat().st_size
    samples, error = sample_fields(path)
    keys = list(samples)
    says = f"{INDEX_FILE} says {want_n} samples" + (f", {want_size} bytes" if want_size is not None else "")
    if error is not None:
        return (f"{path}: {says}; the file has {size} bytes and is unreadable after {len(keys)} sample(s) "
                f"({error}): truncated or corrupted")
    if want_size is not None and int(want_size) != size:
        return f"{path}: {says}; the file has {size} bytes and {len(keys)} samples: truncated or replaced"
    if len(keys) != want_n:
        return f"{path}: {says}; the file holds {len(keys)} samples: truncated or replaced"
    if keys != list(entry["keys"]):
        first = next(i for i, (a, b) in enumerate(zip(keys, entry["keys"])) if a != b)
        return (f"{path}: sample {first} is {keys[first]!r}, {INDEX_FILE} says {entry['keys'][first]!r}: the file "
                "was replaced")
    fields = sorted(samples[keys[0]]) if keys else []
    for key in keys:
        if sorted(samples[key]) != fields:
            return (f"{path}: sample {key!r} has fields {sorted(samples[key])}, the first sample {fields}: "
                    "truncated or corrupted")
    return None
