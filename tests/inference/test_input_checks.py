"""Input checks of the inference entry points: corrupt mesh files, soft masks, bad poses handed to the
tracker, and options / intrinsics that cannot be right. Each error is an InputError that names the
argument (or file, or object) and what was expected."""
from __future__ import annotations

import numpy as np
import pytest

from dataset.ply import write_ply_model
from geometry.errors import UserError
from geometry.rotations import viewpoint_rotations
from inference import InputError, NetInput, PoseEstimator, PoseTracker, detection_mask, load_mesh, mesh_model
from dataset.mesh import load_bop_model
from inference.inputs import check_pose
from tests.inference.standins import (H_TEST, K_TEST, W_TEST, AgreementRanker, ICPRefiner, asymmetric_mesh, pose,
                                      render_frames)

SHAPE = (H_TEST, W_TEST)


def _estimator(**kw) -> PoseEstimator:
    args = dict(n_views=6, n_inplane=2, iterations=1)
    args.update(kw)
    return PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2), NetInput(64, 1.1), **args)


@pytest.fixture(scope="module")
def est() -> PoseEstimator:
    return _estimator()


def _flat_frame():
    """A frame with valid depth everywhere (0.5 m): enough for every check that runs before a network."""
    return np.zeros(SHAPE + (3,), np.uint8), np.full(SHAPE, 0.5, np.float32)


# ------------------------------------------------------------------------------------ corrupt meshes


def _good_bytes(tmp_path, suffix: str) -> bytes:
    m = asymmetric_mesh()
    path = tmp_path / f"good{suffix}"
    m.export(path)
    return path.read_bytes()


def _corrupt(tmp_path, kind: str, suffix: str):
    path = tmp_path / f"{kind}{suffix}"
    if kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(2000))
    elif kind == "truncated":
        good = _good_bytes(tmp_path, suffix)
        path.write_bytes(good[: len(good) // 2])
    elif kind == "truncated_header":
        path.write_bytes(_good_bytes(tmp_path, suffix)[:60])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "no_faces":
        v = "".join(f"v {x} {y} {z}\n" for x, y, z in np.random.default_rng(1).uniform(-0.05, 0.05, (10, 3)))
        if suffix == ".obj":
            path.write_text(v)
        else:
            path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                            "property float z\nend_header\n0 0 0\n0.1 0 0\n0 0.1 0\n")
    return path


CORRUPT = [(k, s) for k in ("random", "truncated", "truncated_header", "empty", "no_faces") for s in (".ply", ".obj")]


@pytest.mark.parametrize("kind, suffix", CORRUPT)
def test_corrupt_mesh_file_names_the_file(tmp_path, kind, suffix):
    path = _corrupt(tmp_path, kind, suffix)
    with pytest.raises(InputError, match="could not be read as a mesh") as info:
        load_mesh(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, UserError) and isinstance(info.value, ValueError)


def test_parser_error_is_chained(tmp_path):
    path = _corrupt(tmp_path, "random", ".ply")
    with pytest.raises(InputError) as info:
        load_mesh(path)
    assert info.value.__cause__ is not None  # the parser's own exception is kept for a traceback


@pytest.mark.parametrize("kind", ["random", "empty"])
def test_register_and_tracker_with_a_corrupt_mesh_path(tmp_path, est, kind):
    path = _corrupt(tmp_path, kind, ".ply")
    rgb, depth = _flat_frame()
    with pytest.raises(InputError, match="could not be read as a mesh") as info:
        est.register(rgb, depth, K_TEST, [100, 80, 40, 40], path)
    assert str(path) in str(info.value)
    tracker = PoseTracker(est)
    with pytest.raises(InputError, match="could not be read as a mesh"):
        tracker.add("a", path, pose=pose(np.eye(3), [0, 0, 0.5]))
    assert tracker.states == {}


@pytest.mark.parametrize("kind", ["random", "truncated", "empty", "header_only"])
def test_corrupt_bop_model_names_the_file(tmp_path, kind):
    m = asymmetric_mesh()
    path = tmp_path / "obj_000001.ply"
    write_ply_model(path, m.vertices * 1000.0, m.faces)
    good = path.read_bytes()
    if kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(500))
    elif kind == "truncated":
        path.write_bytes(good[: len(good) - 50])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "header_only":  # a vertex element and no face element
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n"
                         b"property float y\nproperty float z\nend_header\n")
    with pytest.raises(InputError, match="could not be read as a mesh") as info:
        load_bop_model(tmp_path, 1)
    assert str(path) in str(info.value)


def test_face_indices_outside_the_vertices_are_refused():
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], float)
    with pytest.raises(InputError, match=r"face indices must lie in \[0, 2\]"):
        mesh_model(v, [[0, 1, 7]], where="mesh test")


# ---------------------------------------------------------------------------------------- soft masks


def _blob() -> np.ndarray:
    m = np.zeros(SHAPE, bool)
    m[80:140, 120:200] = True
    return m


def test_binary_masks_of_every_dtype_give_the_same_mask():
    m = _blob()
    for a in (m, m.astype(np.uint8), m.astype(np.uint8) * 255, m.astype(np.int64) * 3, m.astype(np.float32),
              m.astype(np.float64)):
        np.testing.assert_array_equal(detection_mask(a, SHAPE), m)


@pytest.mark.parametrize("case, match", [
    ("probability", r"float mask must be binary .* threshold it first, e.g. mask > 0.5"),
    ("float_255", r"float mask must be binary"),
    ("nan", r"NaN"),
    ("id_map", r"integer mask must hold 0 .* one positive value .* instance-id"),
    ("negative", r"integer mask must hold 0"),
])
def test_soft_or_ambiguous_masks_are_refused(case, match):
    m = _blob()
    if case == "probability":  # a network's output: small but non-zero almost everywhere
        yy, xx = np.mgrid[:H_TEST, :W_TEST]
        a = np.exp(-((yy - 110) ** 2 + (xx - 160) ** 2) / (2 * 30.0 ** 2)).astype(np.float32)
        assert (a > 0).mean() > 0.99  # what `a > 0` used to make of it: nearly the whole image
    elif case == "float_255":
        a = m.astype(np.float32) * 255
    elif case == "nan":
        a = m.astype(np.float32)
        a[0, 0] = np.nan
    elif case == "id_map":
        a = m.astype(np.uint16)
        a[:10, :10] = 2
    else:
        a = m.astype(np.int32)
        a[0, 0] = -1
    with pytest.raises(InputError, match=match):
        detection_mask(a, SHAPE)


def test_a_batched_box_is_not_read_as_a_mask():
    with pytest.raises(InputError, match=r"shape \(1, 4\): one box of a batch"):
        detection_mask(np.array([[100, 80, 40, 40]]), SHAPE)


def test_register_refuses_a_soft_mask(est):
    rgb, depth = _flat_frame()
    soft = _blob().astype(np.float32) * 0.9 + 0.05
    with pytest.raises(InputError, match="mask_or_bbox: a float mask must be binary"):
        est.register(rgb, depth, K_TEST, soft, asymmetric_mesh())


def test_tracker_refuses_a_soft_mask_naming_the_object(est):
    soft = _blob().astype(np.float32) * 0.9 + 0.05
    tracker = PoseTracker(est)
    with pytest.raises(InputError, match=r"PoseTracker.add\('mug'\): mask_or_bbox: a float mask"):
        tracker.add("mug", asymmetric_mesh(), mask_or_bbox=soft)
    assert "mug" not in tracker.states
    # a detector's soft mask is caught at track time, naming the object
    tracker = PoseTracker(est, detector=lambda rgb, depth, K, obj_id: soft)
    tracker.add("cup", asymmetric_mesh())
    rgb, depth = _flat_frame()
    with pytest.raises(InputError, match=r"object 'cup': detection from the detector: a float mask"):
        tracker.track(rgb, depth, K_TEST)


# ------------------------------------------------------------------------------------ poses (tracker)


def _bad_pose(case: str) -> np.ndarray:
    T = pose(viewpoint_rotations(6, 2)[3], [0.0, 0.0, 0.5])
    if case == "tz_zero":
        T[2, 3] = 0.0
    elif case == "behind":
        T[2, 3] = -0.4
    elif case == "nan":
        T[0, 3] = np.nan
    elif case == "scaled":
        T[:3, :3] *= 1.01
    elif case == "reflection":
        T[:3, 0] *= -1
    elif case == "last_row":
        T[3, 2] = 0.5
    elif case == "shape":
        T = T[:3]
    elif case == "mm":
        T[:3, 3] = [10.0, -20.0, 500.0]
    return T


POSE_CASES = [
    ("tz_zero", r"t_z = T\[2, 3\] = 0 m .* behind the camera plane; T_cam_obj must have t_z > 0 \(metres"),
    ("behind", r"t_z = T\[2, 3\] = -0.4 m"),
    ("nan", "must be finite"),
    ("scaled", r"orthonormal \(\|R\^T R - I\| <= 0.0001\).* singular values .* scale folded into R"),
    ("reflection", "det -1"),
    ("last_row", r"last row .* \(0, 0, 0, 1\)"),
    ("shape", r"\(4, 4\) T_cam_obj, got shape \(3, 4\)"),
    ("mm", "millimetres"),
]


@pytest.mark.parametrize("case, match", POSE_CASES)
def test_check_pose(case, match):
    with pytest.raises(InputError, match=match):
        check_pose(_bad_pose(case), "pose")


def test_check_pose_accepts_float32_round_off():
    T = pose(viewpoint_rotations(6, 2)[5], [0.01, 0.02, 0.6]).astype(np.float32)
    out = check_pose(T)
    assert out.dtype == np.float64 and out is not T


@pytest.mark.parametrize("case, match", POSE_CASES)
def test_tracker_add_refuses_a_bad_pose_naming_the_object(est, case, match):
    tracker = PoseTracker(est)
    good = pose(viewpoint_rotations(6, 2)[3], [0.0, 0.0, 0.5])
    tracker.add("a", asymmetric_mesh(), pose=good)
    with pytest.raises(InputError, match=match) as info:
        tracker.add("b", asymmetric_mesh(), pose=_bad_pose(case))
    assert "PoseTracker.add('b'): pose" in str(info.value)
    assert list(tracker.states) == ["a"]
    np.testing.assert_array_equal(tracker.states["a"].pose, good)


def test_a_bad_pose_does_not_corrupt_the_other_objects(est):
    """A bad pose set on a state is caught before the frame changes anything; the good object tracks on."""
    m = asymmetric_mesh()
    T = pose(viewpoint_rotations(6, 2)[3], [0.0, 0.0, 0.5])
    rgb, depth, _ = render_frames([m], T[None])
    tracker = PoseTracker(est)
    given = T.copy()
    tracker.add("a", m, pose=given)
    given[2, 3] = 0.0  # the tracker keeps its own copy
    tracker.add("b", m, pose=T)
    tracker.states["b"].pose = _bad_pose("tz_zero")
    with pytest.raises(InputError, match=r"PoseTracker.track: object 'b': pose .* t_z"):
        tracker.track(rgb, depth, K_TEST)
    assert tracker.frame == 0
    np.testing.assert_array_equal(tracker.states["a"].pose, T)
    tracker.remove("b")
    poses = tracker.track(rgb, depth, K_TEST)
    assert set(poses) == {"a"} and np.linalg.norm(poses["a"][:3, 3] - T[:3, 3]) < 0.01


# ------------------------------------------------------------------------------ options and intrinsics


@pytest.mark.parametrize("kw, match", [
    ({"iterations": -1}, r"PoseEstimator: iterations .* integer >= 0, got -1"),
    ({"iterations": 2.5}, r"PoseEstimator: iterations .* integer >= 0, got 2.5"),
    ({"n_views": 0}, r"PoseEstimator: n_views .* integer >= 1, got 0"),
    ({"n_inplane": 0}, r"PoseEstimator: n_inplane .* integer >= 1, got 0"),
    ({"batch_size": 0}, r"PoseEstimator: batch_size .* integer >= 1, got 0"),
    ({"batch_size": -4}, r"PoseEstimator: batch_size .* integer >= 1, got -4"),
    ({"device": "gpu"}, r"PoseEstimator: device must be 'cpu', 'cuda' or 'cuda:N', got 'gpu'"),
    ({"ambient": 2.0}, r"PoseEstimator: ambient .* \[0, 1\]"),
    ({"box_format": "cxcywh"}, r"PoseEstimator: box_format must be 'xywh'"),
])
def test_estimator_options_are_checked(kw, match):
    with pytest.raises(InputError, match=match):
        _estimator(**kw)


def test_unavailable_cuda_device_is_refused():
    import torch

    if torch.cuda.is_available():
        with pytest.raises(InputError, match="cuda:99"):
            _estimator(device="cuda:99")
    else:
        with pytest.raises(InputError, match=r"device is 'cuda' but torch sees no CUDA GPU .* use device='cpu'"):
            _estimator(device="cuda")


@pytest.mark.parametrize("kw, match", [
    ({"iterations": 0}, r"PoseTracker: iterations must be an integer >= 1"),
    ({"loss_threshold": float("nan")}, r"PoseTracker: loss_threshold must be finite"),
    ({"detector": "yolo"}, r"PoseTracker: detector must be callable"),
])
def test_tracker_options_are_checked(est, kw, match):
    with pytest.raises(InputError, match=match):
        PoseTracker(est, **kw)


@pytest.mark.parametrize("case, match", [
    ("pp_outside", r"principal point \(cx, cy\) = \(639.5, 479.5\) px lies outside the 320x240 .* another resolution"),
    ("pp_negative", r"principal point .* lies outside"),
    ("normalised", r"field of view over 170 degrees: is K normalised"),
])
def test_K_must_fit_the_image(est, case, match):
    rgb, depth = _flat_frame()
    K = K_TEST.copy()
    if case == "pp_outside":  # K of a 640x480 camera with its 320x240 images
        K[0, 2], K[1, 2] = 639.5, 479.5
    elif case == "pp_negative":
        K[0, 2] = -50.0
    else:
        K = np.array([[1.2, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    with pytest.raises(InputError, match=match):
        est.observe(rgb, depth, K)
    est.observe(rgb, depth, K_TEST)  # the test camera fits


def test_a_bad_detection_for_a_lost_object_leaves_the_others_refined(est):
    """Every refined pose of a frame is stored before lost objects are re-registered, so one object's bad
    detection cannot leave the others without this frame's update."""
    m = asymmetric_mesh()
    Ta = pose(viewpoint_rotations(6, 2)[3], [-0.08, 0.0, 0.5])
    Tb = pose(viewpoint_rotations(6, 2)[3], [0.08, 0.0, 0.5])
    rgb, depth, _ = render_frames([m, m], np.stack([Ta, Tb]))
    soft = _blob().astype(np.float32) * 0.5
    tracker = PoseTracker(est, loss_threshold=1e9, detector=lambda rgb, depth, K, obj_id: soft)  # every object is lost
    tracker.add("a", m, pose=Ta)
    tracker.add("b", m, pose=Tb)
    with pytest.raises(InputError, match="object 'a': detection from the detector"):
        tracker.track(rgb, depth, K_TEST)
    assert tracker.states["b"].score is not None and tracker.states["b"].lost
