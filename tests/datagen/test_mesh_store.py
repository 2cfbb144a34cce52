"""A serving worker's later scenes append the meshes its earlier scenes imported (``datagen.blender.mesh_store``):
the same geometry, UVs and materials bit for bit, no import, and a file changed on disk imported again."""
from __future__ import annotations

import os

import numpy as np
import pytest

from assets.library import Library
from assets.normalize import load_asset_mesh
from textures import ensure_uv, write_textured_obj

pytestmark = pytest.mark.blender


def _arrays(mesh) -> dict[str, np.ndarray]:
    """Everything of a Blender mesh that the render and the physics read, as arrays."""
    out = {}
    for name, seq, attr, n, dtype in (("co", mesh.vertices, "co", 3, np.float32),
                                      ("poly", mesh.polygons, "vertices", None, np.int32),
                                      ("loop_start", mesh.polygons, "loop_start", 1, np.int32),
                                      ("smooth", mesh.polygons, "use_smooth", 1, bool),
                                      ("normals", mesh.loops, "normal", 3, np.float32)):
        size = len(mesh.loops) if name == "poly" else len(seq) * n
        a = np.empty(size, dtype)
        seq.foreach_get(attr, a)
        out[name] = a
    for layer in mesh.uv_layers:
        a = np.empty(len(mesh.loops) * 2, np.float32)
        layer.data.foreach_get("uv", a)
        out[f"uv:{layer.name}"] = a
    for i, mat in enumerate(mesh.materials):
        nodes = [] if mat is None or mat.node_tree is None else mat.node_tree.nodes
        out[f"mat{i}"] = np.array(sorted((n.type, n.image.filepath if getattr(n, "image", None) else "")
                                         for n in nodes), dtype=object)
    return out


@pytest.fixture
def asset_files(tiny_library, tmp_path):
    """The tiny library's visual OBJs and a textured OBJ (MTL + PNG) made from its can."""
    lib = Library.open(tiny_library)
    files = [lib.path(k, "visual") for k in sorted(lib.keys())]
    can = next(lib.path(k, "visual") for k in lib.keys() if lib.assets[k]["category"] == "can")
    image = np.random.default_rng(0).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    textured = write_textured_obj(tmp_path / "textured" / "visual.obj", ensure_uv(load_asset_mesh(can)), image,
                                  0.4, 0.0)["obj"]
    return files + [textured]


def test_a_later_scene_appends_what_an_earlier_one_imported(asset_files, tmp_path, monkeypatch):
    from datagen.blender import build
    from datagen.blender.build import AssetMeshes, reset_scene
    from datagen.blender.mesh_store import MeshStore

    store = MeshStore(tmp_path / "store")
    reset_scene()
    first = AssetMeshes(store)
    first.preload(asset_files)  # nothing stored yet: imported below
    made = {p: _arrays(first.visual(p, 0.07)) for p in asset_files}
    first.keep()
    assert len(list((tmp_path / "store").glob("*.blend"))) == 1

    imports = []
    real_import = build._import_obj
    monkeypatch.setattr(build, "_import_obj", lambda path, scene: imports.append(path) or real_import(path, scene))
    reset_scene()
    second = AssetMeshes(store)
    second.preload(asset_files)
    for p in asset_files:
        again = _arrays(second.visual(p, 0.07))
        assert again.keys() == made[p].keys(), p
        for name in again:
            assert np.array_equal(again[name], made[p][name]), (p, name)
    assert imports == []  # every mesh came from the store
    textured = second.visual(asset_files[-1], 0.07).materials[0]
    assert any(n.type == "TEX_IMAGE" and n.image is not None and n.image.size[0] == 24
               for n in textured.node_tree.nodes)

    changed = asset_files[0]
    st = os.stat(changed)
    os.utime(changed, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    reset_scene()
    third = AssetMeshes(store)
    third.preload(asset_files)
    third.visual(changed, 0.07)
    third.visual(asset_files[1], 0.07)
    assert imports == [changed]  # the changed file is imported again, the others are not


def test_a_missing_file_fails_its_object_only(asset_files, tmp_path):
    from datagen.blender.build import AssetMeshes, reset_scene
    from datagen.blender.mesh_store import MeshStore

    reset_scene()
    meshes = AssetMeshes(MeshStore(tmp_path / "store"))
    missing = tmp_path / "gone" / "visual.obj"
    meshes.preload([missing, asset_files[0]])
    assert meshes.visual(asset_files[0], 0.05) is not None
    with pytest.raises(RuntimeError, match="Cannot open file"):  # as without a store: the scene skips it
        meshes.visual(missing, 0.05)
