"""Scene sampling is pure and seeded: same (seed, index) -> same spec, JSON round trip, catalogue rules."""
from __future__ import annotations

import numpy as np
import pytest

from assets.library import Library
from datagen.catalogue import build_catalogue, variants_map
from datagen.config import load_generate_config
from datagen.scene_sampling import sample_scene, world_half_extents
from datagen.scene_spec import SceneSpec, resolve_camera


def _library(tmp_path, n=6, variants=0) -> Library:
    lib = Library(root=tmp_path)
    for i in range(n):
        key = f"{i:016x}"
        lib.assets[key] = {"key": key, "category": f"cat{i % 3}", "split": "val" if i == 0 else "train",
                           "extents": [1.0, 0.5, 0.25], "files": {}, "variant_of": None}
        for v in range(variants):
            vk = f"{i:08x}{v + 1:08x}"
            lib.assets[vk] = dict(lib.assets[key], key=vk, variant_of=key)
    return lib


def test_same_seed_and_index_same_spec_json_round_trip(tmp_path):
    cfg = load_generate_config("paper")
    cat = build_catalogue(_library(tmp_path), None, 3, 3, (0.05, 0.30))
    a = sample_scene(cfg, 3, 17, cat)
    assert a == sample_scene(cfg, 3, 17, cat)
    assert a != sample_scene(cfg, 3, 18, cat)
    assert SceneSpec.from_json(a.to_json()) == a
    assert 70 <= len(a.objects) <= 90 and len(a.cameras) == 2 and 0 <= len(a.lights) <= 5
    assert 1.0 <= a.platform.size <= 1.5


def test_paper_preset_is_the_default_and_overrides_are_checked():
    cfg = load_generate_config()
    assert cfg.image.width == 640 and list(cfg.objects.count) == [70, 90]
    assert load_generate_config("fast", ["render.samples=3"]).render.samples == 3
    with pytest.raises(ValueError, match="bad override"):
        load_generate_config("fast", ["render.nonexistent=3"])
    with pytest.raises(ValueError, match="unknown preset"):
        load_generate_config("huge")


def test_catalogue_sizes_and_split(tmp_path):
    lib = _library(tmp_path, variants=2)
    cat = build_catalogue(lib, "train", 0, 3, (0.05, 0.30))
    assert {e.split for e in cat} == {"train"}
    assert [e.obj_id for e in cat] == list(range(1, len(cat) + 1))
    for e in cat:
        assert 0.05 <= e.largest_extent <= 0.30
        assert e.diameter == pytest.approx(e.largest_extent / 1.0)
    # variants share their original's size pool
    by_orig = {}
    for e in cat:
        by_orig.setdefault((e.original_key, e.size_index), set()).add(e.largest_extent)
    assert all(len(v) == 1 for v in by_orig.values())
    assert cat == build_catalogue(lib, "train", 0, 3, (0.05, 0.30))
    assert cat != build_catalogue(lib, "train", 1, 3, (0.05, 0.30))


def test_variant_ratio_mixes_originals_and_variants(tmp_path):
    lib = _library(tmp_path, variants=2)
    cat = build_catalogue(lib, None, 0, 1, (0.05, 0.30))
    cfg = load_generate_config("paper", ["objects.variant_ratio=0.5"])
    spec = sample_scene(cfg, 0, 0, cat, variants_map(cat))
    originals = {e.asset_key for e in cat if e.asset_key == e.original_key}
    used = [o.asset_key for o in spec.objects]
    share = np.mean([k not in originals for k in used])
    assert 0.3 < share < 0.7
    none = sample_scene(load_generate_config("paper", ["objects.variant_ratio=0.0"]), 0, 0, cat, variants_map(cat))
    assert all(o.asset_key in originals for o in none.objects)


def test_a_texture_variant_alone_is_the_object_of_its_reference_scene(tmp_path):
    """``make_references --asset VARIANT``: the catalogue holds the variant only (not its original); the
    reference scene's one object is that variant (it raised KeyError on the original's key)."""
    from datagen.references import reference_spec
    from datagen.scene_spec import CatalogueEntry

    lib = _library(tmp_path, n=1, variants=1)
    (variant,) = [k for k, a in lib.assets.items() if a["variant_of"]]
    entry = CatalogueEntry(obj_id=1, asset_key=variant, original_key=lib.assets[variant]["variant_of"], size_index=0,
                           diameter=0.15, largest_extent=0.15, category="cat0", split="val")
    cfg = load_generate_config("fast", ["objects.count=[1,1]", "sequence.frames=0"])
    spec = reference_spec(cfg, entry, 4)
    assert [o.asset_key for o in spec.objects] == [variant] and len(spec.cameras) == 4


def test_drop_positions_do_not_overlap(tmp_path):
    """Start poses are collision-free whatever the shapes (the objects' turned bounding boxes apart by the
    clearance), each box rests on the base plane or on a box below it (a pile, no metre-high gaps to fall), and
    the walls stand above the pile."""
    cfg = load_generate_config("paper")
    cat = build_catalogue(_library(tmp_path), None, 0, 3, (0.05, 0.30))
    by_id = {e.obj_id: e for e in cat}
    spec = sample_scene(cfg, 0, 5, cat)
    p = np.array([o.position for o in spec.objects])
    h = np.array([world_half_extents(by_id[o.obj_id], o.quaternion) for o in spec.objects])
    c = cfg.drop.clearance
    gap = np.abs(p[:, None] - p[None]) - h[:, None] - h[None]  # (N, N, 3): > 0 where apart along that axis
    apart = (gap >= c - 1e-9).any(axis=-1)
    np.fill_diagonal(apart, True)
    assert apart.all()
    assert np.all(np.abs(p[:, :2]) + h[:, :2] <= spec.platform.size * cfg.drop.area_fraction / 2 + 1e-9)
    below = (gap[..., :2] < c).all(axis=-1) & (p[None, :, 2] < p[:, None, 2])  # [i, j]: j under i
    support = np.where(below, p[None, :, 2] + h[None, :, 2] + h[:, None, 2] + c, cfg.drop.base_height + h[:, None, 2])
    assert np.allclose(p[:, 2], support.max(axis=1))
    assert spec.platform.wall_height >= (p[:, 2] + h[:, 2]).max()


def test_camera_looks_at_its_target(tmp_path):
    cat = build_catalogue(_library(tmp_path), None, 0, 3, (0.05, 0.30))
    spec = sample_scene(load_generate_config("paper"), 0, 1, cat)
    positions = np.array([o.position for o in spec.objects])
    for cam in spec.cameras:
        T = resolve_camera(cam, positions)
        target = positions[cam.target_object] + np.asarray(cam.target_jitter)
        p_cam = T[:3, :3].T @ (target - T[:3, 3])
        assert p_cam[2] > 0 and np.hypot(p_cam[0], p_cam[1]) < 1e-6 * p_cam[2] + 1e-9
        assert 0.2 - 1e-9 <= np.linalg.norm(T[:3, 3] - target) <= 3.0 + 1e-9 or T[2, 3] == pytest.approx(0.02)


def test_catalogues_written_before_the_diameter_rename_still_read():
    """objects.json of a dataset made with spec version 1 says ``scale`` where it means the diameter."""
    from datagen.catalogue import catalogue_from_json, catalogue_to_json
    from datagen.scene_spec import CatalogueEntry

    e = CatalogueEntry(obj_id=3, asset_key="a", original_key="a", size_index=0, diameter=0.12, largest_extent=0.1,
                       category="mug", split="train")
    old = {("scale" if k == "diameter" else k): v for k, v in catalogue_to_json([e])[0].items()}
    assert catalogue_from_json([old]) == [e] == catalogue_from_json(catalogue_to_json([e]))
