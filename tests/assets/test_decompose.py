"""Convex decomposition for physics: a budget of hulls and vertices, a time limit with recorded fallbacks, a
cache by content, and the thin shapes whose V-HACD voxel grid used to explode (plates: minutes each)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from assets import Library, build_library
from assets.decompose import HullBudget, decompose, merge_hulls, outside_distance, read_convex_parts, reduce_vertices
from assets.normalize import decimate, normalize_mesh
from assets.procedural import generate
from assets.sources import SourceAsset


def _unit(category: str, seed: int = 0) -> trimesh.Trimesh:
    n = normalize_mesh(generate(category, seed).mesh)
    return decimate(n.collision, 3000, keep_uv=False)


def _outside_union(points: np.ndarray, hulls: list[trimesh.Trimesh]) -> np.ndarray:
    """How far each point lies outside every hull (0 inside one), from the hulls' face planes."""
    return np.maximum(np.min([outside_distance(points, h) for h in hulls], axis=0), 0.0)


def test_a_thin_plate_decomposes_in_seconds_within_the_budget(tmp_path):
    """A plate is 10x wider than thick: V-HACD 2.2's grid had 64 voxels across its thickness (26 M in all)."""
    plate = _unit("plate", 10)
    budget = HullBudget(max_hulls=8, max_vertices=24)
    record = decompose(plate, tmp_path / "parts.obj", budget)
    assert record["method"] == "vhacd" and record["fallback"] is None, record
    hulls = [trimesh.Trimesh(v, f) for v, f in read_convex_parts(tmp_path / "parts.obj")]
    assert 2 <= len(hulls) == record["hulls"] <= 8
    assert all(len(h.vertices) <= 24 for h in hulls) and record["vertices"] == sum(len(h.vertices) for h in hulls)
    assert all(h.is_convex and h.volume > 0 for h in hulls)
    surface, _ = trimesh.sample.sample_surface(plate, 2000, seed=0)
    assert np.percentile(_outside_union(surface, hulls), 99) < 0.01  # the hulls cover the plate


def test_past_its_time_limit_it_falls_back_and_records_why(tmp_path):
    cup = _unit("cup")
    record = decompose(cup, tmp_path / "a.obj", HullBudget(timeout_s=0.01))
    assert record["method"] == "convex_hull" and record["hulls"] == 1
    assert record["fallback"]["to"] == "convex_hull"
    assert "vhacd: timed out after 0.01 s" in record["fallback"]["because"]
    assert "vhacd-coarse: timed out" in record["fallback"]["because"]
    (hull,) = [trimesh.Trimesh(v, f) for v, f in read_convex_parts(tmp_path / "a.obj")]
    assert hull.volume == pytest.approx(cup.convex_hull.volume, rel=0.05)


def test_the_cpu_time_limit_holds_on_a_loaded_machine_too(tmp_path):
    """The limit counts V-HACD's CPU seconds, so how busy the machine is does not change which assets fall back."""
    cup = _unit("cup")
    heavy = HullBudget(resolution=2_000_000, depth=12, concavity=1e-6, cpu_limit_s=1, coarse_resolution=2_000_000,
                       coarse_depth=12)
    record = decompose(cup, tmp_path / "a.obj", heavy)
    assert record["method"] == "convex_hull", record
    assert "vhacd: ran past its CPU time limit of 1 s" in record["fallback"]["because"]


def test_the_cache_makes_a_second_decomposition_of_the_same_mesh_free(tmp_path):
    book = _unit("book")
    first = decompose(book, tmp_path / "a.obj", cache_dir=tmp_path / "cache")
    again = decompose(book, tmp_path / "b.obj", cache_dir=tmp_path / "cache")
    assert not first["cached"] and again["cached"]
    assert (tmp_path / "a.obj").read_bytes() == (tmp_path / "b.obj").read_bytes()
    assert {k: v for k, v in again.items() if k not in ("cached", "seconds")} == \
           {k: v for k, v in first.items() if k not in ("cached", "seconds")}
    other = decompose(book, tmp_path / "c.obj", HullBudget(max_hulls=2), cache_dir=tmp_path / "cache")
    assert not other["cached"]  # another budget is another key


def test_merging_keeps_the_budget_and_joins_what_costs_least():
    boxes = [trimesh.creation.box((1, 1, 1)).apply_translation((x, 0, 0)) for x in (0.0, 1.0, 5.0)]
    merged = merge_hulls(boxes, max_hulls=2, max_added_volume=0.0)
    assert sorted(round(h.volume, 6) for h in merged) == [1.0, 2.0]  # the touching pair, not the far box
    assert len(merge_hulls(boxes, max_hulls=3, max_added_volume=1e-6)) == 2  # a free merge is taken anyway
    sphere = trimesh.creation.icosphere(3)
    small = reduce_vertices(sphere, 20)
    assert len(small.vertices) <= 20 and small.volume > 0.6 * sphere.volume


def test_the_library_records_hulls_vertices_radius_and_fallback(tmp_path):
    assets = [SourceAsset("builtin", f"procedural/{c}/0000", c, "MIT", procedural=(c, 0)) for c in ("tray", "box")]
    build_library(assets, tmp_path / "lib", workers=1, progress=False, hull_cache=tmp_path / "cache")
    lib = Library.open(tmp_path / "lib")
    by_cat = {e["category"]: e for e in lib}
    tray, box = by_cat["tray"], by_cat["box"]
    assert tray["decomposition"]["method"] == "vhacd" and tray["decomposition"]["fallback"] is None
    assert tray["n_convex_parts"] == tray["decomposition"]["hulls"] <= HullBudget().max_hulls
    parts = read_convex_parts(lib.path(tray["key"], "convex_parts"))
    assert tray["decomposition"]["vertices"] == sum(len(v) for v, _ in parts)
    assert box["convex"] and box["decomposition"]["method"] == "convex_hull" and box["n_convex_parts"] == 1
    for e in (tray, box):
        visual = trimesh.load(lib.path(e["key"], "visual"), force="mesh")
        assert e["bounding_radius"] == pytest.approx(np.linalg.norm(visual.vertices, axis=1).max(), rel=1e-6)
    # a second library of the same meshes takes its hulls from the cache
    build_library(assets, tmp_path / "lib2", workers=1, progress=False, hull_cache=tmp_path / "cache")
    tray2 = json.loads((tmp_path / "lib2" / "library.json").read_text())["assets"][tray["key"]]
    assert tray2["decomposition"]["cached"] and tray2["decomposition"]["hulls"] == tray["decomposition"]["hulls"]


@pytest.mark.parametrize("category", ["can", "donut", "vase"])
def test_the_hulls_hold_the_surface_so_nothing_sinks_into_the_platform(tmp_path, category):
    """V-HACD's hulls follow its voxels, up to a voxel inside the surface, and a can's hull cut to 32 vertices
    lost a flat rim: objects then rested up to 6 mm deep in the platform. Each mesh vertex now lies in a hull,
    up to what the vertex budget cuts off (a fraction of a percent of the diameter)."""
    mesh = _unit(category, 3)
    budget = HullBudget()
    record = decompose(mesh, tmp_path / "parts.obj", budget)
    hulls = [trimesh.Trimesh(v, f) for v, f in read_convex_parts(tmp_path / "parts.obj")]
    assert record["vertices"] <= max(budget.vertex_budget, 4 * len(hulls))
    assert all(len(h.vertices) <= record["vertices_per_hull"] <= budget.max_vertices for h in hulls)
    gap = _outside_union(np.asarray(mesh.vertices), hulls)  # the unit-diameter mesh: a fraction of it
    assert gap.max() < 0.01, f"{category}: a vertex {gap.max():.4f} outside every hull"
