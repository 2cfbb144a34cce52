"""Shard scheduling: shard ``n`` holds the views of scenes ``[n*S, (n+1)*S)`` that succeeded, in order, and is
written as soon as every one of those scenes is finished (``S`` = ``writer.scenes_per_shard``).

:func:`write_chunk_shard` writes one shard from the scenes' BOP folders (the local scheduler and Ray chunk
tasks alike, so a shard's bytes depend only on its scenes) and saves its index entry to
``.work/shard_index/{name}.json``, so that the entry survives a driver that dies before merging it into
``shards/index.json``; :class:`ShardScheduler` decides which shards are due, merges the entries and saves
the index. For a dataset URL the scheduler fetches the scenes it needs, and sends each shard and the index
there (``datagen.runs.storage``).
"""
from __future__ import annotations

from pathlib import Path

from datagen.runs.storage import RunStorage
from dataset.io import read_json, write_json
from dataset.layout import DatasetLayout, shard_name
from dataset.shards import ShardIndex, read_scene_samples, write_shard


def write_chunk_shard(out: Path, split: str, n: int, scenes: list[int]) -> tuple[str, dict]:
    """Write shard ``n`` of ``out`` from the BOP folders of ``scenes`` (the chunk's finished scenes, ascending).

    Returns (shard file name, index entry).
    """
    layout = DatasetLayout(out)
    name = shard_name(split, n)
    samples = [smp for s in scenes for smp in read_scene_samples(layout.scene(s), s)]
    write_shard(layout.shard(name), samples)
    entry = ShardIndex().add(name, [smp["__key__"] for smp in samples], size=layout.shard(name).stat().st_size)
    entry["scenes"] = list(scenes)
    write_json(layout.shard_index_part(name), {"name": name, "entry": entry})
    return name, entry


class ShardScheduler:
    """Writes shard n (scenes [n*S, (n+1)*S) that succeeded, in order) once every scene in it is finished."""

    def __init__(self, out: Path, split: str, scenes_per_shard: int, wanted: list[int],
                 storage: RunStorage | None = None):
        self.layout = DatasetLayout(out)
        self.out, self.split, self.S = out, split, scenes_per_shard
        self.storage = storage or RunStorage(out)
        self._present: set[str] = set()  # shards seen where they belong (asked once each)
        self.dir = self.layout.shards
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index = ShardIndex.load(self.dir)
        self.members: dict[int, list[int]] = {}
        for sid in wanted:
            self.members.setdefault(sid // self.S, []).append(sid)
        self.written = 0
        if self._merge_parts():
            self.save()

    def _parts(self) -> list[tuple[Path, dict]]:
        paths = sorted(self.layout.shard_index_parts.glob("*.json"))
        return [(p, read_json(p, "shard index part")) for p in paths]

    def _merge_parts(self) -> int:
        """Take index entries that chunk writers saved but no driver merged (their shard file must exist)."""
        merged = 0
        for _, part in self._parts():
            if self._exists(part["name"]):
                self.index.shards[part["name"]] = part["entry"]
                merged += 1
        return merged

    def record(self, name: str, entry: dict) -> None:
        """Take the index entry of a shard written elsewhere (a Ray task); saved by :meth:`save`."""
        self.index.shards[name] = entry
        self.written += 1

    def _exists(self, name: str) -> bool:
        if name not in self._present and self.storage.has(self.layout.shard(name)):
            self._present.add(name)
        return name in self._present

    def save(self) -> None:
        """Write ``shards/index.json`` and drop the per-shard parts it now holds."""
        self.index.save(self.dir)
        self.storage.push([self.layout.shard_index])
        for p, part in self._parts():
            if self.index.shards.get(part["name"]) == part["entry"]:
                self.storage.remove([p])
                p.unlink(missing_ok=True)

    def up_to_date(self, n: int, scenes: list[int]) -> bool:
        name = shard_name(self.split, n)
        have = self.index.shards.get(name)
        return have is not None and have.get("scenes") == scenes and self._exists(name)

    def flush(self, ok: set[int], finished: set[int]) -> None:
        """Write every shard whose scenes are all ``finished`` and that is not up to date (``ok`` ones in it)."""
        for n, sids in sorted(self.members.items()):
            if not all(s in finished for s in sids):
                continue
            scenes = [s for s in sids if s in ok]
            if self.up_to_date(n, scenes):
                continue
            self.storage.pull_scenes(scenes)
            name, entry = write_chunk_shard(self.out, self.split, n, scenes)
            self.storage.push_shard(name)
            self.storage.drop_scenes(sids)
            self._present.add(name)
            self.index.shards[name] = entry
            self.written += 1
            self.save()
