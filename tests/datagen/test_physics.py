"""Physics of the drop: the three assets that fell through the platform in a learning run settle on it.

Assets ``78cba8e600f4b55d``, ``6f8e394bdf708f0e`` and ``900b40afe179276e`` are the built-in procedural cup, book
and tray of seed 0 (their keys are content hashes of the generator's inputs, checked below): thin shapes (at
5 cm the book is 2.5 mm thick, the tray's bottom hulls 1 mm). Each of those scenes failed with "objects fell
through the platform". That check counted every object whose centre ended under the platform top, also one
thrown over the walls that then fell past the platform's edge; and the drop started the pile as a grid of cells
as large as the largest object, stacked far above the walls (the fast preset's 18-24 objects on a 0.3 m drop
area: one cell per layer, a column 4-5 m high against walls of 0.6 m), so objects hit the pile at up to 10 m/s
(16 mm per Bullet step) and the top of the column was free to leave over the walls. The failure did not recur
in 41 scenes of the old code rerun here, so which of the two it was is not known; both are gone: objects start
collision-free just above each other under walls that stand above the whole pile, and the check tells an object
that left over the walls from one that fell through the platform.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from assets import Library, build_library
from assets.sources import SourceAsset
from datagen.catalogue import build_catalogue
from datagen.config import load_generate_config
from datagen.scene_sampling import sample_scene

pytestmark = pytest.mark.blender

FELL_THROUGH = {"cup": "78cba8e600f4b55d", "book": "6f8e394bdf708f0e", "tray": "900b40afe179276e"}


@pytest.fixture(scope="module")
def thin_library(tmp_path_factory):
    root = tmp_path_factory.mktemp("thin_lib")
    assets = [SourceAsset("builtin", f"procedural/{c}/0000", c, "MIT", procedural=(c, 0)) for c in FELL_THROUGH]
    assert {a.category: a.content_key() for a in assets} == FELL_THROUGH
    summary = build_library(assets, root, workers=2, progress=False, hull_cache=root / "hull_cache")
    assert summary.added == 3, summary.lines()
    return Library.open(root)


def test_containment_tells_a_fall_through_from_an_object_over_the_walls():
    from datagen.blender.physics import check_containment

    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = [(0.0, 0.0, 0.02),     # on the platform
                       (0.1, 0.0, -0.05),    # under its top, inside its footprint: fell through
                       (0.4, 0.0, -3.0),     # over the wall and past the edge: outside, not through
                       (0.0, -0.35, 0.01)]   # beyond the wall, still up
    below, outside = check_containment(poses, platform_size=0.6)
    assert below.tolist() == [False, True, False, False]
    assert outside.tolist() == [False, False, True, True]


def test_the_assets_that_fell_through_settle_on_the_platform(thin_library):
    """A fast-preset pile of small cups, books and trays (5-8 cm: the thinnest, books 2.5-4 mm thick) stays on
    the platform, inside the walls, resting, with no hull under the platform top."""
    from datagen.blender.build import AssetMeshes, build_object, build_platform, reset_scene
    from datagen.blender.execute import _asset_files
    from datagen.blender.physics import check_containment, simulate

    cfg = load_generate_config("fast", ["objects.count=[16,16]", "objects.size=[0.05,0.08]",
                                        "objects.variant_ratio=0.0"])
    lib = thin_library
    catalogue = build_catalogue(lib, None, 0, 2, (0.05, 0.08))
    for scene in range(2):
        spec = sample_scene(cfg, 11, scene, catalogue)
        assert max(o.position[2] for o in spec.objects) < spec.platform.wall_height
        reset_scene()
        build_platform(spec.platform, spec.physics.collision_margin)
        meshes = AssetMeshes()
        built = [build_object(i, o, *_asset_files(lib, o.asset_key), spec.physics.collision_margin, meshes)
                 for i, o in enumerate(spec.objects)]
        result = simulate([b.obj for b in built], replace(spec.physics, max_seconds=6.0))
        below, outside = check_containment(result.poses, spec.platform.size)
        assert not below.any() and not outside.any(), (scene, below, outside)
        assert result.settled, (scene, result.max_lin_vel, result.max_ang_vel)
        for b, T in zip(built, result.poses):
            visual, _ = _asset_files(lib, b.spec.asset_key)
            v = trimesh.load(visual, force="mesh", process=False).vertices * b.spec.diameter
            lowest = (v @ T[:3, :3].T + T[:3, 3])[:, 2].min()
            assert lowest > -2e-3, (scene, b.spec.asset_key, lowest)


def _two_cubes(lower_z: float, upper_z: float):
    """A 4 cm cube resting on a 0.6 m platform and another one above it (Blender objects)."""
    from datagen.blender.build import _add_rigid_body, _box, build_platform, reset_scene
    from datagen.scene_spec import PlatformSpec

    reset_scene()
    build_platform(PlatformSpec(size=0.6, thickness=0.1, wall_height=0.3, base_color=(0.5, 0.5, 0.5),
                                color_2=(0.2, 0.2, 0.2), roughness=0.5, texture_kind="noise", texture_scale=5.0),
                   0.0005)
    cubes = []
    for i, z in enumerate((lower_z, upper_z)):
        cube = _box(f"cube_{i}", (0.04, 0.04, 0.04), (0.0, 0.0, z))
        _add_rigid_body(cube, "ACTIVE", "CONVEX_HULL", friction=0.8, mass=0.05)
        cubes.append(cube)
    return cubes


def test_a_frozen_object_stays_put_and_holds_up_a_moving_one():
    """A stage moves only its active objects: the frozen lower cube keeps its pose exactly, the upper one lands
    on it and rests there (its bottom on the lower cube's top, 4 cm up)."""
    from datagen.blender.physics import _bake, configure_world
    from datagen.scene_spec import PhysicsSpec

    phys = PhysicsSpec(fps=20, substeps=10, solver_iterations=10, max_seconds=3.0, min_seconds=0.0, check_every=4,
                       lin_vel_threshold=0.02, ang_vel_threshold=0.3, collision_margin=0.0005,
                       max_escaped_fraction=0.2, stage_seconds=3.0)
    cubes = _two_cubes(0.02, 0.15)
    configure_world(cubes, phys)
    poses, rested, seconds, _ = _bake(cubes, phys, 3.0, np.array([False, True]), 0.0)
    assert rested.all() and 0.2 <= seconds < 3.0
    expected = np.eye(4)
    expected[2, 3] = 0.02
    np.testing.assert_allclose(poses[0], expected, atol=1e-7)  # where it was put (float32)
    assert abs(poses[1][2, 3] - 0.06) < 2e-3, poses[1][:3, 3]
    assert np.abs(poses[1][:2, 3]).max() < 0.02  # over the lower one (cubes of 4 cm)


def test_a_support_hull_has_few_vertices_and_grown_by_its_reach_holds_the_whole_mesh():
    """The paper preset's collider of a convex object: at most 642 of a smooth mesh's thousands of hull vertices,
    inside its hull, and that hull grown by ``reach`` reaches as far as the mesh in every direction, within 0.1 %
    of the mesh's size (what the scene's collision margin covers)."""
    from datagen.collision_hulls import support_hull

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.5)  # 10242 vertices, all on its hull
    vertices = np.asarray(mesh.vertices) * [1.0, 0.6, 0.3]
    points, faces, reach = support_hull(vertices, 3)
    assert len(points) <= 642 and faces.max() < len(points)
    assert np.isin(points.view("f8,f8,f8"), vertices.view("f8,f8,f8")).all()  # a subset: inside the hull
    assert 0.0 < reach < 5e-3  # metres, of an object 1 m across
    directions = np.random.default_rng(0).normal(size=(5000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    beyond = (vertices @ directions.T).max(axis=0) - (points @ directions.T).max(axis=0)
    assert (beyond <= reach + 1e-3).all(), beyond.max()  # within 0.1 % of its size
    assert support_hull(np.c_[np.random.default_rng(1).random((50, 2)), np.zeros(50)], 3) is None  # flat
