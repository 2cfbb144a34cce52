"""Scene generation end to end on tiny Blender scenes: label geometry, physics, determinism, faults, resume.

One small dataset is generated once per test session (3 scenes, 128x96, a handful of procedural objects) and
every check reads it; the fault and resume tests make a few more scenes.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from assets import Library, build_library
from assets.sources import SourceAsset
from datagen.generate import generate_dataset
from datagen.pile_check import closed_models, settled_pile
from dataset import read_bop_scene
from dataset.ply import read_ply_model
from dataset.gt_info import mask_bbox
from dataset.shards import read_scene_samples, read_shard
from geometry.camera import depth_to_xyz
from geometry.render import MeshRenderer
from geometry.se3 import invert_T, transform_points

from tests.conftest import TINY
from tests.datagen import faults
from tests.datagen.contacts import assert_contacts

pytestmark = pytest.mark.blender

def _results(out: Path, sid: int) -> dict:
    return json.loads((out / ".work" / "results" / f"{sid:06d}.json").read_text())


def _models(out: Path) -> dict[int, trimesh.Trimesh]:
    meshes = {}
    for ply in sorted((out / "models").glob("obj_*.ply")):
        v, f, _, _ = read_ply_model(ply)
        meshes[int(ply.stem.split("_")[1])] = trimesh.Trimesh(v, f, process=False)
    return meshes


def test_dataset_layout(dataset):
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert manifest["counts"]["scenes"] == 3 and manifest["counts"]["images"] == 6
    assert manifest["seed"] == 5 and manifest["config"]["image"]["width"] == 128
    info = json.loads((dataset / "models" / "models_info.json").read_text())
    objects = json.loads((dataset / "objects.json").read_text())["objects"]
    for obj_id, entry in info.items():
        assert entry["diameter"] == pytest.approx(objects[obj_id]["diameter_m"] * 1000, rel=1e-6)
    index = json.loads((dataset / "shards" / "index.json").read_text())
    assert sorted(index["shards"]) == ["all-000000.tar", "all-000001.tar"]
    assert [index["shards"][n]["scenes"] for n in sorted(index["shards"])] == [[0, 1], [2]]


def _few(n_pixels) -> float:
    """How many pixels two pixel-centre samplings of one silhouette may disagree on, where a ray grazes an edge:
    2, or 2 % of the mask's pixels (none to one measured on the tiny dataset; a mask 1 px off differs along its
    whole outline)."""
    return max(2.0, 0.02 * float(n_pixels))


def test_visible_masks_match_our_renderer(dataset):
    """The BOP model rendered by our renderer at T_cam_obj with K is each instance's amodal mask, and its visible
    pixels lie on it: every instance of every view, hidden, occluded or truncated, not only those Bullet happened
    to leave in the open."""
    meshes = _models(dataset)
    renderer = MeshRenderer("cpu")
    for obj_id, m in meshes.items():
        renderer.add_mesh(obj_id, m.vertices, m.faces)
    checked = 0
    for sid in range(3):
        for view in read_bop_scene(dataset / "scenes" / f"{sid:06d}"):
            assert view["instances"]  # at least its camera's target: it aims at that object's centre
            for ins in view["instances"]:
                mask = renderer.render([ins["obj_id"]], ins["T_cam_obj"][None], view["K"], view["width"],
                                       view["height"], outputs=("mask",))["mask"][0]
                differ, off = int((mask ^ ins["mask"]).sum()), int((ins["mask_visib"] & ~mask).sum())
                where = (sid, view["view_id"], ins["obj_id"], int(ins["mask"].sum()))
                assert differ <= _few(ins["mask"].sum()) and off <= _few(ins["mask_visib"].sum()), (where, differ, off)
                checked += 1
    assert checked >= 6


def test_depth_lands_on_the_mesh_surface(dataset):
    """Blender's depth back-projected through K and T_cam_obj lies on the model surface (median < 1 mm), on the
    pixels Blender shows each object at (its index pass: there the depth is that object's), one pixel in from
    their edge (edge pixels mix surfaces at different depths); every object that shows a 3x3 block is checked."""
    meshes = _models(dataset)
    checked = 0
    for sid in range(3):
        for view in read_bop_scene(dataset / "scenes" / f"{sid:06d}"):
            xyz = depth_to_xyz(view["depth"], view["K"])
            for k, ins in enumerate(view["instances"]):
                m = view["inst"] == k + 1
                core = np.zeros_like(m)
                core[1:-1, 1:-1] = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
                if not core.any():
                    continue
                pts_obj = transform_points(invert_T(ins["T_cam_obj"]), xyz[core])
                _, dist, _ = trimesh.proximity.closest_point(meshes[ins["obj_id"]], pts_obj)
                assert np.median(dist) < 1e-3, (sid, ins["obj_id"], np.median(dist))
                checked += 1
    assert checked >= 6  # each view shows an object where its camera aims (5-16 cm objects, 6 px across or more)


def test_labels_are_consistent(dataset):
    """BOP's invariants on every instance: visible within amodal within the whole silhouette, visib_fract the
    ratio, boxes by calc_2d_bbox's rule on the masks; inst.png agrees with the visibility test (what Blender shows
    of an object passes it; the test may also claim pixels of another object touching it within 15 mm in front,
    never background); shard meta carries the very numbers of scene_gt_info.json."""
    checked = 0
    for sid in range(3):
        scene = dataset / "scenes" / f"{sid:06d}"
        for view in read_bop_scene(scene):
            for k, ins in enumerate(view["instances"]):
                assert not (ins["mask_visib"] & ~ins["mask"]).any()
                assert ins["px_count_visib"] == ins["mask_visib"].sum() <= ins["mask"].sum() <= ins["px_count_all"]
                assert ins["visib_fract"] == pytest.approx(ins["px_count_visib"] / ins["px_count_all"])
                hidden = ins["px_count_visib"] == 0
                assert ins["bbox_visib"] == ([-1] * 4 if hidden else mask_bbox(ins["mask_visib"]))
                if not hidden and ins["mask"].sum() == ins["px_count_all"]:  # not truncated: the box is the mask's
                    assert ins["bbox_obj"] == mask_bbox(ins["mask"])
                seen = view["inst"] == k + 1
                background = view["inst"] == 0
                not_visible, on_background = int((seen & ~ins["mask_visib"]).sum()), \
                    int((ins["mask_visib"] & background).sum())
                assert not_visible <= _few(seen.sum()) and on_background <= _few(ins["mask_visib"].sum()), \
                    (sid, view["view_id"], k, int(seen.sum()), not_visible, on_background)
                checked += int(seen.any())
                R = ins["T_cam_obj"][:3, :3]
                np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        info = json.loads((scene / "scene_gt_info.json").read_text())
        for s in read_scene_samples(scene, sid):
            meta = json.loads(s["meta.json"])
            for m, i in zip(meta["instances"], info[str(meta["view_id"])], strict=True):
                assert {k: m[k] for k in ("bbox_obj", "bbox_visib", "px_count_all", "px_count_visib",
                                          "visib_fract")} == {k: i[k] for k in m if k in i}
    assert checked >= 6  # each view shows at least one object (where its camera aims)


def test_scene_gt_lists_every_object_in_the_frustum(dataset):
    """Every settled object whose silhouette reaches into the image is in scene_gt.json (hidden ones too), in
    object order; the others are not."""
    meshes = _models(dataset)
    renderer = MeshRenderer("cpu")
    for obj_id, m in meshes.items():
        renderer.add_mesh(obj_id, m.vertices, m.faces)
    for sid in range(3):
        objects = _results(dataset, sid)["objects"]
        for view in read_bop_scene(dataset / "scenes" / f"{sid:06d}"):
            T_cam_world = invert_T(view["T_world_cam"])
            poses = np.stack([T_cam_world @ np.asarray(o["T_world_obj"]) for o in objects])
            masks = renderer.render([o["obj_id"] for o in objects], poses, view["K"], view["width"], view["height"],
                                    outputs=("mask",))["mask"]
            key = {(o["obj_id"], round(float(T[2, 3]), 6)): k for k, (o, T) in enumerate(zip(objects, poses))}
            listed = [key[(i["obj_id"], round(float(i["T_cam_obj"][2, 3]), 6))] for i in view["instances"]]
            assert listed == sorted(listed)  # object order
            pixels = masks.sum(axis=(1, 2))
            # the BOP models here are decimated, the labels rendered the full meshes: slivers of a few pixels
            # at the border may differ
            assert {k for k in range(len(objects)) if pixels[k] >= 5} <= set(listed)
            assert all(pixels[k] > 0 or view["instances"][n]["mask"].sum() < 5 for n, k in enumerate(listed))


def test_physics_settled_and_contained(dataset):
    """Every tiny scene at rest, nothing below the platform or outside the walls, and none of the pairs that
    happen to touch interpenetrate (which pairs touch is Bullet's chance: the next test arranges contact)."""
    models = closed_models(dataset)  # the PLY splits vertices along texture seams: merged, they are closed again
    manifest = json.loads((dataset / "dataset.json").read_text())
    for sid in range(3):
        res = _results(dataset, sid)
        assert res["physics"]["settled"], res["physics"]
        assert res["physics"]["max_lin_vel"] < manifest["config"]["physics"]["lin_vel_threshold"]
        world, half = settled_pile(dataset, res, models)
        # the exact inside test (Embree's, which trimesh takes when embreex is installed, reported false depths)
        assert all(isinstance(m.ray, trimesh.ray.ray_triangle.RayMeshIntersector) for m in world)
        for o, m in zip(res["objects"], world):
            assert m.vertices[:, 2].min() > -2e-3, f"scene {sid}: object {o['index']} below the platform"
            assert np.abs(m.vertices[:, :2]).max() < half + 0.02, f"scene {sid}: object outside the walls"
        assert sum(m.is_watertight for m in world) >= len(world) - 1
        assert_contacts(world)


BALL_WELL = ["objects.count=[4,4]", "objects.size=[0.06,0.06]", "objects.sizes_per_asset=1",
             "platform.size=[0.09,0.09]", "drop.area_fraction=1.0", "physics.stage_seconds=0.0"]
"""Four 6 cm balls dropped into a well of 9 cm: too narrow for two side by side, so they settle in a column."""


def test_physics_settled_contained_without_interpenetration(tmp_path_factory):
    """Contact by construction: balls of diameter d in a square well of side s < (1 + 1/sqrt 2) d cannot lie side
    by side (their centres, kept (s - d) / 2 from the walls, come at most (s - d) sqrt 2 < d apart across it), so
    at rest every ball but the lowest lies on the one under it, whatever the CPU: n balls, n - 1 touching pairs,
    none sunk into another. One bake: the staged settling freezes what rests, and a frozen ball can be left
    above one that settled further after it (``datagen.blender.physics.simulate``).

    The check fails on this very pile once one ball is grown by a fifth after settling (6 mm more radius)."""
    root = tmp_path_factory.mktemp("well")
    build_library([SourceAsset("builtin", "procedural/ball/0000", "ball", "MIT", procedural=("ball", 0))],
                  root / "lib", workers=1, progress=False)
    out = root / "d"
    summary = generate_dataset(out, 1, assets=root / "lib", preset="fast", overrides=TINY + BALL_WELL, workers=1,
                               seed=5, split=None, progress=False)
    assert summary.done_now == 1, summary.lines()
    res = _results(out, 0)
    assert res["physics"]["settled"], res["physics"]
    world, half = settled_pile(out, res, closed_models(out))
    d = min(m.extents.min() for m in world)
    assert len(world) == 4 and 2 * half < (1 + 1 / np.sqrt(2)) * d  # the construction holds
    assert all(m.is_watertight for m in world)
    for m in world:
        assert m.vertices[:, 2].min() > -2e-3 and np.abs(m.vertices[:, :2]).max() < half + 2e-3
    assert_contacts(world, min_touching=len(world) - 1)

    lowest = int(np.argmin([m.centroid[2] for m in world]))
    grown = [m.copy() for m in world]
    centre = grown[lowest].centroid.copy()
    grown[lowest].apply_translation(-centre)
    grown[lowest].apply_scale(1.2)
    grown[lowest].apply_translation(centre)
    with pytest.raises(AssertionError, match=rf"objects ({lowest} and \d|\d and {lowest}) interpenetrate by"):
        assert_contacts(grown, min_touching=len(world) - 1)


def test_same_seed_and_index_give_identical_labels(dataset, tiny_library, tmp_path):
    out = tmp_path / "again"
    generate_dataset(out, 1, assets=tiny_library, preset="fast", overrides=TINY, workers=1, seed=5, split=None,
                     start=1, progress=False)
    for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
        a = json.loads((dataset / "scenes" / "000001" / name).read_text())
        b = json.loads((out / "scenes" / "000001" / name).read_text())
        assert a == b, name
    rgb_a = read_bop_scene(dataset / "scenes" / "000001")[0]["rgb"].astype(float)
    rgb_b = read_bop_scene(out / "scenes" / "000001")[0]["rgb"].astype(float)
    assert np.abs(rgb_a - rgb_b).mean() < 1.0


def test_killed_worker_is_reported_and_resume_matches(dataset, tiny_library, tmp_path, monkeypatch):
    out = tmp_path / "faulty"
    machine_tmp = tmp_path / "machine_tmp"  # the machine's temporary folder, as this run sees it
    machine_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(machine_tmp))
    monkeypatch.setenv("TMPDIR", str(machine_tmp))
    s1 = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, workers=2, seed=5,
                          split=None, progress=False, worker=faults.kill_scenes_worker(1))
    assert s1.done_now == 2 and list(s1.failed) == [1] and "signal 9" in s1.failed[1]
    assert list(machine_tmp.iterdir()) == []  # nor the killed worker's scratch files (its renders, Blender's)
    assert json.loads((out / "failures.json").read_text()) == {"000001": s1.failed[1]}
    s2 = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, workers=2, seed=5,
                          split=None, progress=False)
    assert s2.done_before == 2 and s2.done_now == 1 and not s2.failed
    assert json.loads((out / "failures.json").read_text()) == {}
    for sid in range(3):
        for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
            a = (dataset / "scenes" / f"{sid:06d}" / name).read_text()
            assert a == (out / "scenes" / f"{sid:06d}" / name).read_text()
    for shard in ("all-000000.tar", "all-000001.tar"):
        keys_a = [s["__key__"] for s in read_shard(dataset / "shards" / shard)]
        keys_b = [s["__key__"] for s in read_shard(out / "shards" / shard)]
        assert keys_a == keys_b
        metas_a = [s["meta.json"] for s in read_shard(dataset / "shards" / shard)]
        assert metas_a == [s["meta.json"] for s in read_shard(out / "shards" / shard)]


def test_corrupt_asset_does_not_crash_the_run(tiny_library, tmp_path):
    lib_copy = tmp_path / "lib"
    shutil.copytree(tiny_library, lib_copy)
    lib = Library.open(lib_copy)
    victim = lib.keys()[0]
    lib.path(victim, "visual").write_text("this is not an OBJ file\nf 1 2 3\n")
    summary = generate_dataset(tmp_path / "out", 1, assets=lib_copy, preset="fast",
                               overrides=TINY + ["objects.count=[8,8]"], workers=1, seed=1, split=None,
                               progress=False)
    assert summary.done_now + len(summary.failed) == 1
    if summary.done_now:
        res = _results(tmp_path / "out", 0)
        assert any(victim in reason for reason in res["skipped"].values())


def test_a_rerun_that_finds_every_scene_done_leaves_the_dataset_as_it_was(dataset, tiny_library, monkeypatch):
    """Nothing to do, nothing written: the manifest keeps its bytes, so the dataset keeps its identity (what
    checkpoints record and the learning benchmark's stages key on: a finished stage is not trained again)."""
    import datagen.runs.manifest as manifests
    from dataset.integrity import data_manifest_hash

    monkeypatch.setattr(manifests.time, "strftime", lambda *a: "2099-01-01T00:00:00")  # a later second
    manifest = (dataset / "dataset.json").read_bytes()
    identity = data_manifest_hash(dataset)
    summary = generate_dataset(dataset, 3, assets=tiny_library, preset="fast", overrides=TINY, seed=5, split=None,
                               progress=False)
    assert summary.done_now == 0 and summary.done_before == 3
    assert (dataset / "dataset.json").read_bytes() == manifest and data_manifest_hash(dataset) == identity


def test_resume_refuses_a_different_config(dataset, tiny_library):
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(dataset, 3, assets=tiny_library, preset="fast", overrides=TINY + ["render.samples=8"],
                         seed=5, split=None, progress=False)


def test_tiny_sphere_lands_where_K_projects_it(tmp_path):
    """The generator's own camera set-up (intrinsics, pose, pixel filter) puts a world point where K says."""
    import bpy

    from datagen.blender.build import reset_scene
    from datagen.blender.render import add_camera, exr_to_arrays, render_view, setup_cycles
    from datagen.scene_spec import RenderSpec
    from geometry.camera import look_at, project

    W, H = 96, 72
    K = np.array([[300.0, 0, W / 2 - 0.5], [0, 300.0, H / 2 - 0.5], [0, 0, 1]])
    reset_scene()
    setup_cycles(RenderSpec(samples=1, adaptive_threshold=0.0, denoise=False, max_bounces=0, exposure=0.0,
                            threads=1, rgb_format="png", depth_scale=0.1), W, H)
    T_world_cam = look_at(np.array([0.3, -0.4, 0.5]), np.zeros(3), roll=0.2)
    cam = add_camera("cam", K, W, H, T_world_cam)
    points = np.array([[0.0, 0.0, 0.0], [0.05, 0.02, 0.01], [-0.04, 0.03, -0.02]])
    for i, p in enumerate(points):
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.01, location=tuple(p), segments=48, ring_count=24)
        bpy.context.active_object.pass_index = i + 1
    render_view(cam, tmp_path / "s.exr")
    arrays = exr_to_arrays(tmp_path / "s.exr")
    uv_expected = project(K, transform_points(invert_T(T_world_cam), points))
    for i, uv in enumerate(uv_expected):
        ys, xs = np.nonzero(arrays["index"] == i + 1)
        assert len(xs) > 20
        assert np.hypot(xs.mean() - uv[0], ys.mean() - uv[1]) < 0.25, (i, xs.mean(), ys.mean(), uv)


def test_sequence_with_moving_object_has_exact_labels_per_frame(tiny_library, tmp_path):
    """The moving object is where its motion puts it in every frame's labels (its centre is in view in every
    frame, so every frame lists it, hidden or not), and wherever Blender shows it, its pixels lie on the labels'
    silhouette. Which frames show it is Bullet's (what lies in front of it); that it is in view is the spec's:
    the cameras aim at its settled centre, and where its lift takes it from there follows from the seed."""
    from datagen.scene_spec import SceneSpec, object_motion

    out = tmp_path / "seq"
    s = generate_dataset(out, 1, assets=tiny_library, preset="fast", split=None, progress=False, workers=1,
                         overrides=TINY + ["sequence.frames=4", "sequence.moving_object=true"])
    assert s.done_now == 1
    views = read_bop_scene(out / "scenes" / "000000")
    assert len(views) == 4
    centres = np.array([v["T_world_cam"][:3, 3] for v in views])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert steps.max() < 0.5 and steps.min() > 0  # a smooth path, not jumps
    spec = SceneSpec.from_json((out / ".work" / "specs" / "000000.json").read_text())
    mover = spec.sequence.moving_object
    assert spec.cameras[0].target_object == mover
    mover_obj = next(o for o in _results(out, 0)["objects"] if o["index"] == mover)
    T_settled = np.asarray(mover_obj["T_world_obj"])
    meshes = _models(out)
    renderer = MeshRenderer("cpu")
    m = meshes[mover_obj["obj_id"]]
    renderer.add_mesh(0, m.vertices, m.faces)
    heights = []
    for v in views:
        M = object_motion(spec.sequence, v["view_id"])
        expected = T_settled.copy()
        expected[:3, :3] = M[:3, :3] @ T_settled[:3, :3]
        expected[:3, 3] += M[:3, 3]
        centre = invert_T(v["T_world_cam"]) @ expected[:, 3]
        u, w = (v["K"] @ centre[:3])[:2] / centre[2]
        assert centre[2] > 0 and 0 <= u < v["width"] and 0 <= w < v["height"], (v["view_id"], u, w)  # in view
        same = [i for i in v["instances"] if i["obj_id"] == mover_obj["obj_id"]]
        errs = [np.abs(v["T_world_cam"] @ i["T_cam_obj"] - expected).max() for i in same]
        assert errs and min(errs) < 1e-5, (v["view_id"], errs)
        ins = same[int(np.argmin(errs))]
        heights.append((v["T_world_cam"] @ ins["T_cam_obj"])[2, 3])
        if ins["px_count_visib"] >= 30:
            mask = renderer.render([0], ins["T_cam_obj"][None], v["K"], v["width"], v["height"],
                                   outputs=("mask",))["mask"][0]
            assert (mask & ins["mask_visib"]).sum() / ins["mask_visib"].sum() >= 0.95, v["view_id"]
    assert max(heights) - min(heights) > 0.5 * spec.sequence.lift  # it really moved between frames
