"""The contact check of settled piles on meshes placed by hand (no Blender): it measures gaps and depths, and the
physics tests' assertion fails on objects sunk into one another, grown after settling, or left hovering."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.pile_check import depth_into, pair_depths
from tests.datagen.contacts import assert_contacts

R = 0.03  # ball radius, metres


def _ball(centre, radius: float = R) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    m.apply_translation(centre)
    m.ray = trimesh.ray.ray_triangle.RayMeshIntersector(m)  # the exact inside test, as pile_check.settled_pile
    return m


def _column(n: int = 4, gap: float = 1e-3) -> list[trimesh.Trimesh]:
    """``n`` balls resting on each other ``gap`` apart, as Bullet leaves them (two collision margins)."""
    return [_ball((0.0, 0.0, R + k * (2 * R + gap))) for k in range(n)]


def test_depths_and_gaps_of_ball_pairs():
    a = _ball((0.0, 0.0, 0.0))
    assert depth_into(a, [[0.0, 0.0, R - 0.004]]) == pytest.approx(0.004, abs=1e-4)
    assert depth_into(a, [[0.0, 0.0, R + 0.002], [0.0, 0.0, R + 0.01]]) == pytest.approx(-0.002, abs=1e-4)
    cases = {0.001: -0.001, -0.005: 0.005}  # gap between the surfaces -> depth
    for gap, depth in cases.items():
        d = pair_depths([a, _ball((2 * R + gap, 0.0, 0.0))], reach=0.002)
        assert list(d) == [(0, 1)] and d[(0, 1)] == pytest.approx(depth, abs=2e-4), (gap, d)
    far = _ball((2 * R + 0.01, 0.0, 0.0))
    assert pair_depths([a, far], reach=0.002) == {}  # 1 cm apart: no vertex of one near the other's box
    assert pair_depths([a, far], reach=0.02)[(0, 1)] == pytest.approx(-0.01, abs=2e-4)


def test_a_pair_is_measured_into_its_closed_meshes_only():
    a, b = _ball((0.0, 0.0, 0.0)), _ball((2 * R - 0.005, 0.0, 0.0))
    open_b = b.copy()
    open_b.update_faces(np.arange(len(b.faces)) != 0)  # one face gone: no inside
    assert not open_b.is_watertight
    assert pair_depths([a, open_b])[(0, 1)] == pytest.approx(0.005, abs=2e-4)  # b's vertices inside a
    open_a = a.copy()
    open_a.update_faces(np.arange(len(a.faces)) != 0)
    assert pair_depths([open_a, open_b]) == {}


def test_the_physics_assertion_passes_a_resting_column_and_fails_what_physics_must_not_leave():
    depths = assert_contacts(_column(), min_touching=3)
    assert sorted(p for p, d in depths.items() if d > -2e-3) == [(0, 1), (1, 2), (2, 3)]

    grown = _column()
    grown[1].apply_scale(1.2)  # about the origin: put it back on its centre, 6 mm more radius
    grown[1].apply_translation(_column()[1].centroid - grown[1].centroid)
    with pytest.raises(AssertionError, match=r"objects 0 and 1 interpenetrate by [45]\.\d mm"):
        assert_contacts(grown, min_touching=3)

    sunk = _column()
    sunk[2].apply_translation((0.0, 0.0, -0.005))  # 4 mm into the ball under it
    with pytest.raises(AssertionError, match=r"objects 1 and 2 interpenetrate by 4\.\d mm"):
        assert_contacts(sunk, min_touching=3)

    hovering = _column()
    for m in hovering[2:]:
        m.apply_translation((0.0, 0.0, 0.006))  # ball 2 held up by nothing, 7 mm above ball 1
    with pytest.raises(AssertionError, match=r"2 pairs touch \[\(0, 1\), \(2, 3\)\], expected at least 3"):
        assert_contacts(hovering, min_touching=3)
