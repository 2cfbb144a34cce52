"""Object models read as metres (ModelInfo) and the one symmetry expansion (symmetry_rotations)."""
from __future__ import annotations

import numpy as np
import pytest

from dataset.models import model_info, model_symmetry_transforms, models_info_entry, symmetry_rotations
from geometry.metrics import symmetry_transforms
from geometry.rotations import symmetric_distance
from geometry.se3 import geodesic_distance, rotation_about_axis


def _cube(half: float = 0.05) -> np.ndarray:
    return np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])


def test_model_info_reads_metres():
    entry = models_info_entry(_cube() + [0.01, 0.0, 0.0])
    info = model_info(entry)
    assert info.diameter == pytest.approx(0.1 * np.sqrt(3)) and info.radius == pytest.approx(0.05 * np.sqrt(3))
    np.testing.assert_allclose(info.box_min, [-0.04, -0.05, -0.05])
    np.testing.assert_allclose(info.box_size, [0.1, 0.1, 0.1])
    corners = info.box_corners()
    np.testing.assert_allclose(corners.min(0), info.box_min)
    np.testing.assert_allclose(corners.max(0), info.box_min + 0.1)


@pytest.mark.parametrize("steps", [1, 36, 61, 72, 360])
def test_continuous_symmetry_gives_exactly_the_steps_asked(steps):
    """One density parameter: ``steps`` angles 360 k / steps about the axis, the identity first (a step of
    pi / steps would give steps + 1 angles for some steps, e.g. 61, through BOP's ceil)."""
    entry = {"diameter": 100.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    R = symmetry_rotations(entry, steps)
    assert R.shape == (steps, 3, 3)
    np.testing.assert_array_equal(R[0], np.eye(3))
    want = rotation_about_axis(np.array([0.0, 0.0, 1.0]), 2 * np.pi * np.arange(steps) / steps)
    np.testing.assert_allclose(R, want, atol=1e-12)


def test_discrete_and_continuous_combine_and_match_bop():
    flip = np.eye(4)
    flip[:3, :3] = rotation_about_axis(np.array([1.0, 0, 0]), np.pi)
    flip[:3, 3] = [0, 0, 10.0]  # mm: translations do not matter for rotations
    entry = {"diameter": 80.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 5.0]}],
             "symmetries_discrete": [flip.reshape(-1).tolist()]}
    R = symmetry_rotations(entry, 12)
    assert R.shape == (24, 3, 3)
    np.testing.assert_allclose(R, model_symmetry_transforms(entry, max_sym_disc_step=np.pi / 11.5)[:, :3, :3])
    # a rotated cylinder with a flip: every symmetric pose is at distance 0 from the ground truth
    rng = np.random.default_rng(0)
    R_gt = rotation_about_axis(rng.normal(size=3), 0.7)
    for S in R:
        assert symmetric_distance(R_gt, R_gt @ S, R) == pytest.approx(0.0, abs=1e-9)
    assert geodesic_distance(R[0], np.eye(3)) == 0.0


def test_no_symmetries_is_the_identity():
    np.testing.assert_array_equal(symmetry_rotations({"diameter": 10.0}, 36), np.eye(3)[None])
    with pytest.raises(ValueError, match="continuous_steps"):
        symmetry_rotations({}, 0)


def test_ascii_ply_models_read_as_binary_ones(tmp_path):
    """Some BOP datasets ship ASCII PLY models (T-LESS): read as the same vertices, faces and colours."""
    import trimesh

    from dataset.mesh import load_bop_model
    from dataset.ply import read_ply, write_ply_model

    m = trimesh.creation.cylinder(radius=30.0, height=90.0, sections=12)  # mm, as BOP stores it
    colors = (np.arange(len(m.vertices) * 3) % 250).reshape(-1, 3).astype(np.uint8)
    binary = tmp_path / "bin" / "obj_000001.ply"
    binary.parent.mkdir()
    write_ply_model(binary, m.vertices / 1000.0, m.faces, vertex_colors=colors)
    ascii_ply = tmp_path / "asc" / "obj_000001.ply"
    ascii_ply.parent.mkdir()
    m.visual.vertex_colors = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], 1)
    ascii_ply.write_bytes(m.export(file_type="ply", encoding="ascii"))
    assert b"format ascii" in ascii_ply.read_bytes()[:100]
    vb, fb, _ = read_ply(binary)
    va, fa, _ = read_ply(ascii_ply)
    np.testing.assert_array_equal(fa, fb)
    for name in ("x", "y", "z", "red", "green", "blue"):
        np.testing.assert_allclose(va[name], vb[name], rtol=1e-6, atol=1e-6)
    a, b = load_bop_model(ascii_ply.parent, 1), load_bop_model(binary.parent, 1)
    np.testing.assert_allclose(a.vertices, b.vertices, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(a.vertex_colors, b.vertex_colors)


def test_model_symmetry_transforms_read_models_info_millimetres():
    assert model_symmetry_transforms({"diameter": 50.0}).shape == (1, 4, 4)
    T_mm = np.eye(4)
    T_mm[:3, :3], T_mm[:3, 3] = rotation_about_axis(np.array([0.0, 0.0, 1.0]), np.pi), [20.0, 0.0, 0.0]
    T_m = T_mm.copy()
    T_m[:3, 3] /= 1000.0
    entry = {"diameter": 80.0, "symmetries_discrete": [T_mm.reshape(-1).tolist()],
             "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [10.0, 0.0, 0.0]}]}
    in_metres = {"symmetries_discrete": [T_m.reshape(-1).tolist()],
                 "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0.01, 0.0, 0.0]}]}
    S = model_symmetry_transforms(entry)
    assert S.shape == (630, 4, 4)  # BOP's 315 continuous samples, times the flip
    np.testing.assert_allclose(S, symmetry_transforms(in_metres), atol=1e-15)
    flip_only = model_symmetry_transforms({**entry, "symmetries_continuous": []})
    np.testing.assert_allclose(flip_only[1, :3, 3], [0.02, 0.0, 0.0])
    with pytest.raises(ValueError, match="diameter"):
        model_symmetry_transforms({"symmetries_continuous": entry["symmetries_continuous"]})
    with pytest.raises(ValueError, match="16 numbers"):
        model_symmetry_transforms({"symmetries_discrete": [[1.0, 0.0, 0.0]]})
