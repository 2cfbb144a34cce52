"""The meshes a serving worker imported in its earlier scenes, kept in ``.blend`` files so that later scenes
append them instead of importing them again.

Every scene starts from Blender's factory settings (:func:`datagen.blender.build.reset_scene`), which frees all
data, without the store each scene would import its ~80 OBJ files anew; appending the same meshes from a
``.blend`` costs a fraction of that (docs/performance.md, "Meshes a worker keeps"). The appended mesh is the one
written, datablock for datablock (Blender's own file format: vertices, faces, UVs, normals and materials bit for
bit), so a scene is the same whether its meshes were imported or appended, and after how many scenes.

A key holds the file's size and modification time (:func:`file_stamp`), so a file changed on disk is imported
again. Each scene's new meshes go into a file of their own (written once, under a temporary name, then renamed);
the files live in the worker's scratch folder and go with it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Hashable, Iterable

from datagen.blender import require_bpy

bpy = require_bpy()


def file_stamp(path: Path) -> tuple[str, int, int]:
    """(path, mtime_ns, size): a key part that changes when the file does."""
    st = Path(path).stat()
    return str(path), st.st_mtime_ns, st.st_size


class MeshStore:
    """Lists of meshes by key, written after the scene that made them, appended by later scenes."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._stored: dict[Hashable, tuple[Path, tuple[str, ...]]] = {}  # key -> (.blend, mesh names there)
        self._files = 0

    def load(self, keys: Iterable[Hashable]) -> dict[Hashable, list]:
        """``{key: meshes}`` for the stored ones among ``keys``, appended into the current Blender file with one
        read of each ``.blend`` involved."""
        by_file: dict[Path, list[Hashable]] = {}
        for key in dict.fromkeys(keys):
            if key in self._stored:
                by_file.setdefault(self._stored[key][0], []).append(key)
        out = {}
        for blend, group in by_file.items():
            names = [n for k in group for n in self._stored[k][1]]
            with bpy.data.libraries.load(str(blend), link=False) as (_, dst):
                dst.meshes = names
            meshes = list(dst.meshes)
            if len(meshes) != len(names) or any(m is None for m in meshes):
                raise RuntimeError(f"{blend} lacks meshes it was written with: {names}")
            at = 0
            for key in group:
                n = len(self._stored[key][1])
                out[key] = meshes[at:at + n]
                at += n
        return out

    def save(self, groups: dict[Hashable, list]) -> None:
        """Write ``{key: meshes}`` (the keys not stored yet) to a new ``.blend`` in the folder. Renames the
        meshes (names unique within the file, so that :meth:`load` finds each one)."""
        groups = {k: v for k, v in groups.items() if k not in self._stored}
        if not groups:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        blend = self.folder / f"meshes_{self._files:04d}.blend"
        blocks, records = set(), {}
        for key, meshes in groups.items():
            names = []
            for m in meshes:
                m.name = f"stored_{self._files:04d}_{len(blocks):05d}"
                blocks.add(m)
                names.append(m.name)
            records[key] = (blend, tuple(names))
        self._files += 1
        tmp = blend.with_name(blend.name + ".tmp")
        bpy.data.libraries.write(str(tmp), blocks, path_remap="NONE", fake_user=False, compress=False)
        tmp.replace(blend)
        self._stored.update(records)
