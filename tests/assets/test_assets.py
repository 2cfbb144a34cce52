"""Asset normalization and library building on meshes the tests make."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from assets import Library, MeshRejected, build_library, list_source, load_asset_mesh, normalize_mesh, stable_split
from assets.normalize import geometry_only
from dataset.models import mesh_diameter, scale_symmetries


def _write(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def test_normalize_box_unit_diameter_centred_watertight():
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    box.apply_translation((5.0, -2.0, 1.0))
    n = normalize_mesh(box)
    assert n.diameter == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(n.visual.bounds.mean(axis=0), 0.0, atol=1e-9)
    # a box's diameter is its space diagonal
    diag = np.linalg.norm((0.3, 0.2, 0.1))
    assert n.scale_to_unit == pytest.approx(1 / diag)
    np.testing.assert_allclose(n.extents, np.array((0.3, 0.2, 0.1)) / diag, atol=1e-9)
    assert n.watertight and n.convex


def test_two_components_keeps_the_larger_one():
    big = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    small = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    small.apply_translation((3.0, 0.0, 0.0))
    both = trimesh.util.concatenate([big, small])
    n = normalize_mesh(both, )
    g = geometry_only(n.visual)
    assert len(g.split(only_watertight=False)) == 1
    # the kept part is the sphere: nearly isotropic extents, unit diameter
    assert max(n.extents) - min(n.extents) < 0.05
    assert n.diameter == pytest.approx(1.0, abs=1e-9)
    assert any("kept largest of 2" in note for note in n.notes)


def test_overlapping_watertight_parts_are_united():
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation((0.5, 0, 0))
    n = normalize_mesh(trimesh.util.concatenate([a, b]))
    assert n.watertight
    assert n.extents[0] / n.extents[1] == pytest.approx(1.5, rel=1e-6)


def test_open_surface_is_flagged_not_watertight_and_not_convex():
    cyl = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=32)
    keep = np.abs(cyl.face_normals[:, 2]) < 0.5  # drop the caps: an open tube
    cyl.update_faces(keep)
    n = normalize_mesh(cyl)
    assert not n.watertight and not n.convex


def test_hollow_cup_is_not_convex():
    outer = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=48)
    inner = trimesh.creation.cylinder(radius=0.4, height=1.0, sections=48)
    inner.apply_translation((0, 0, 0.15))
    cup = trimesh.boolean.difference([outer, inner], engine="manifold")
    n = normalize_mesh(cup)
    assert n.watertight and not n.convex


@pytest.mark.parametrize("content, reason", [
    (b"", "empty file"),
    (b"this is not a mesh\n", "no faces"),
    (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
    (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "zero surface area"),
    (b"v 0 0 0\nv 1e9 0 0\nv 0 1e9 0\nf 1 2 3\n", "max_abs_coordinate"),
])
def test_bad_meshes_are_rejected_with_reason(tmp_path, content, reason):
    path = tmp_path / "bad.obj"
    path.write_bytes(content)
    with pytest.raises(MeshRejected, match=reason):
        normalize_mesh(load_asset_mesh(path))


def test_diameter_of_points():
    pts = np.array([[0, 0, 0], [3, 4, 0], [1, 1, 1]], float)
    assert mesh_diameter(pts) == pytest.approx(5.0)


@pytest.fixture()
def mesh_folder(tmp_path):
    root = tmp_path / "meshes"
    _write(trimesh.creation.box(extents=(0.1, 0.05, 0.02)), root / "box" / "a.obj")
    _write(trimesh.creation.cylinder(radius=0.03, height=0.1), root / "can" / "b.ply")
    _write(trimesh.creation.icosphere(radius=0.04), root / "misc" / "c.stl")
    (root / "misc" / "corrupt.obj").write_text("v 1 2\nf 9 9 9\n")
    (root / "tags.csv").write_text("path,category\nmisc/c.stl,ball\n")
    return root


def test_folder_source_tags(mesh_folder):
    assets = {a.source_id: a for a in list_source(f"folder:{mesh_folder}")}
    assert assets["box/a.obj"].category == "box"
    assert assets["can/b.ply"].category == "can"
    assert assets["misc/c.stl"].category == "ball"  # from tags.csv


def test_missing_source_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        list_source(f"folder:{tmp_path / 'nope'}")
    with pytest.raises(ValueError, match="unknown asset source"):
        list_source("nosuch:thing")


def test_build_is_idempotent_and_records_rejections(mesh_folder, tmp_path):
    lib_dir = tmp_path / "lib"
    s1 = build_library(f"folder:{mesh_folder}", lib_dir, workers=2, progress=False)
    assert s1.added == 3 and len(s1.rejected) == 1
    lib = Library.open(lib_dir)
    assert len(lib) == 3
    rejected = json.loads((lib_dir / "rejected.json").read_text())
    assert any(r["source_id"] == "misc/corrupt.obj" for r in rejected.values())
    for entry in lib:
        assert entry["diameter"] == pytest.approx(1.0, abs=1e-6)
        visual = load_asset_mesh(lib.path(entry["key"], "visual"))
        np.testing.assert_allclose(visual.bounds.mean(axis=0), 0, atol=1e-6)
        assert lib.path(entry["key"], "collision").exists()
    stamp = (lib_dir / "library.json").read_text()
    s2 = build_library(f"folder:{mesh_folder}", lib_dir, workers=1, progress=False)
    assert s2.added == 0 and s2.skipped_existing == 3 and s2.skipped_rejected == 1
    assert (lib_dir / "library.json").read_text() == stamp
    # a new mesh is the only thing processed
    _write(trimesh.creation.capsule(radius=0.02, height=0.05), mesh_folder / "tube" / "d.obj")
    s3 = build_library(f"folder:{mesh_folder}", lib_dir, workers=1, progress=False)
    assert s3.added == 1 and s3.skipped_existing == 3


def test_split_is_stable_and_roughly_the_fraction():
    keys = [f"{i:016x}" for i in range(2000)]
    first = [stable_split(k, 0.1) for k in keys]
    assert first == [stable_split(k, 0.1) for k in keys]
    assert 0.07 < first.count("val") / len(keys) < 0.13
    assert [stable_split(k, 0.1, seed=1) for k in keys] != first
    # pinned: the same keys go to val as before (a library's split must not move when the code does)
    named = [f"asset_{i:02d}" for i in range(20)]
    assert [k for k in named if stable_split(k, 0.3) == "val"] == ["asset_08", "asset_11", "asset_19"]
    assert [k for k in named if stable_split(k, 0.3, seed=1) == "val"] == [
        "asset_03", "asset_05", "asset_08", "asset_09", "asset_10", "asset_11", "asset_16"]


def _turn_about_z_through(c) -> np.ndarray:
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    T[:3, 3] = np.asarray(c) - T[:3, :3] @ np.asarray(c)
    return T


def test_symmetry_offsets_follow_normalization():
    sym = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [1.0, 0, 0]}],
           "symmetries_discrete": [_turn_about_z_through((1.0, 0.0, 0.0)).reshape(-1).tolist()]}
    out = scale_symmetries(sym, scale=0.5, shift=np.array([-1.0, 0.0, 0.0]))
    assert out["symmetries_continuous"][0]["offset"] == [0.0, 0.0, 0.0]
    # a 180-deg turn about the vertical line through x=1 becomes a turn about the origin after shifting by -1
    T = np.asarray(out["symmetries_discrete"][0]).reshape(4, 4)
    np.testing.assert_allclose(T[:3, 3], 0, atol=1e-12)


def test_gso_layout(tmp_path):
    root = tmp_path / "gso"
    obj = root / "Threshold_Porcelain_Mug_White" / "meshes" / "model.obj"
    _write(trimesh.creation.cylinder(radius=0.04, height=0.1), obj)
    tex = root / "Threshold_Porcelain_Mug_White" / "materials" / "textures" / "texture.png"
    tex.parent.mkdir(parents=True)
    from PIL import Image
    Image.new("RGB", (4, 4), (200, 10, 10)).save(tex)
    (assets,) = list_source(f"gso:{root}")
    assert assets.category == "mug" and assets.texture_path == str(tex) and "CC-BY" in assets.license


def test_objaverse_offline_cache(tmp_path, monkeypatch):
    import gzip

    cache = tmp_path / "objaverse"
    (cache / "glbs" / "000-001").mkdir(parents=True)
    uid = "abc123"
    trimesh.creation.box(extents=(1, 2, 3)).export(cache / "glbs" / "000-001" / f"{uid}.glb")
    with gzip.open(cache / "lvis-annotations.json.gz", "wt") as f:
        json.dump({"Mug": [uid, "missing_uid"], "bowl": []}, f)
    with gzip.open(cache / "object-paths.json.gz", "wt") as f:
        json.dump({uid: f"glbs/000-001/{uid}.glb", "missing_uid": "glbs/000-001/missing_uid.glb"}, f)
    (cache / "metadata").mkdir()
    with gzip.open(cache / "metadata" / "000-001.json.gz", "wt") as f:
        json.dump({uid: {"license": "by"}}, f)
    (asset,) = list_source(f"objaverse:{cache}")  # the object not in the cache is not listed
    assert asset.source_id == uid and asset.category == "mug" and asset.license == "by"
    summary = build_library([asset], tmp_path / "lib", workers=1, progress=False)
    assert summary.added == 1
    with pytest.raises(FileNotFoundError, match="no LVIS annotations"):
        list_source(f"objaverse:{tmp_path / 'empty'}")
