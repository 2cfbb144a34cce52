"""Labels by BOP's definitions on hand-placed scenes (no Blender): thin square plates facing the camera, whose
silhouettes have a closed form, stand in for objects; the "rendered" depth and index pass come from our own
renderer, as Blender's would.

Checked against ``calc_gt_info.py``'s rules: ``px_count_all`` and ``bbox_obj`` include the part beyond the image
border, ``visib_fract = px_count_visib / px_count_all``, boxes are ``[x, y, max - min, max - min]``, hidden
objects in the frustum are listed with ``visib_fract`` 0, objects outside it are not.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from datagen.labels import SceneMeshes, view_labels
from dataset.gt_info import calc_2d_bbox, mask_bbox
from geometry.render import MeshRenderer

W, H, F = 64, 48, 100.0
K = np.array([[F, 0.0, W / 2 - 0.5], [0.0, F, H / 2 - 0.5], [0.0, 0.0, 1.0]])
SIDE, THICK = 0.3, 1e-4  # metres: the plate's side and thickness


class _Lib:
    """The part of ``assets.Library`` the labels use: one mesh file per asset key."""

    def __init__(self, files: dict[str, Path]):
        self.files = files

    def path(self, key: str, kind: str) -> Path:
        assert kind == "visual"
        return self.files[key]


@pytest.fixture(scope="module", params=["default", "warp"])
def meshes(tmp_path_factory, request) -> SceneMeshes:
    """The labels' meshes with their default renderer (Embree where embreex is installed) and with warp's."""
    path = tmp_path_factory.mktemp("plate") / "plate.obj"
    trimesh.creation.box(extents=(SIDE, SIDE, THICK)).export(path)  # diameter 1: the labels scale by it
    return SceneMeshes(_Lib({"plate": path}), MeshRenderer("cpu") if request.param == "warp" else None)


def _pose(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _closed_form(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres (columns, rows) of the whole canvas inside the plate's projected front face."""
    x, y, z = T[:3, 3]
    zf = z - THICK / 2
    u = np.arange(-W, 2 * W)
    v = np.arange(-H, 2 * H)
    inside_u = np.abs((u - K[0, 2]) / F * zf - x) <= SIDE / 2
    inside_v = np.abs((v - K[1, 2]) / F * zf - y) <= SIDE / 2
    vv, uu = np.meshgrid(v[inside_v], u[inside_u], indexing="ij")
    return uu.ravel(), vv.ravel()


def _rendered_view(meshes: SceneMeshes, objects: list[dict]) -> dict:
    """What Blender would give: depth and object index of the nearest plate per pixel centre."""
    keys = [meshes.key(o["asset_key"], o["diameter"]) for o in objects]
    depth = meshes.renderer.render(keys, np.stack([o["T_world_obj"] for o in objects]), K, W, H,
                                   outputs=("depth",))["depth"]
    far = np.where(depth > 0, depth, np.inf)
    nearest = far.argmin(axis=0)
    hit = np.isfinite(far.min(axis=0))
    index = np.where(hit, np.array([o["index"] for o in objects])[nearest] + 1, 0).astype(np.int32)
    return {"view_id": 0, "K": K, "T_world_cam": np.eye(4), "width": W, "height": H,
            "rgb": np.zeros((H, W, 3), np.uint8), "depth": np.where(hit, far.min(axis=0), 0).astype(np.float32),
            "index": index}


def _plate(index: int, T: np.ndarray) -> dict:
    return {"index": index, "obj_id": index + 1, "asset_key": "plate", "diameter": 1.0, "T_world_obj": T}


def test_a_truncated_object_counts_its_whole_silhouette(meshes):
    T = _pose(0.30, -0.02, 1.0)  # centre at u = 61.5: 13 of its 30 columns lie beyond the right border
    labels = view_labels(_rendered_view(meshes, [_plate(0, T)]), [_plate(0, T)], meshes)
    (ins,) = labels["instances"]
    us, vs = _closed_form(T)
    in_image = (us >= 0) & (us < W) & (vs >= 0) & (vs < H)
    assert (us >= W).sum() > 0.3 * len(us)  # really truncated
    assert ins["px_count_all"] == pytest.approx(len(us), rel=0.01)
    assert ins["px_count_visib"] == pytest.approx(in_image.sum(), rel=0.01)
    assert ins["visib_fract"] == pytest.approx(in_image.sum() / len(us), rel=0.01)
    assert ins["visib_fract"] < 0.7
    assert np.abs(np.subtract(ins["bbox_obj"], calc_2d_bbox(us, vs))).max() <= 1
    assert ins["bbox_obj"][0] + ins["bbox_obj"][2] >= W  # the box reaches past the border
    assert ins["bbox_visib"] == mask_bbox(ins["mask_visib"])
    assert ins["bbox_visib"][0] + ins["bbox_visib"][2] == W - 1
    assert ins["mask"].sum() == ins["px_count_visib"]  # nothing occludes it
    assert np.array_equal(labels["inst"] == 1, ins["mask_visib"])


def test_hidden_and_outside_objects(meshes):
    front, behind = _pose(0.0, 0.0, 1.0), _pose(0.02, 0.0, 1.3)  # the far plate is wholly behind the near one
    outside = _pose(1.2, 0.0, 1.0)  # in BOP's 3x canvas, but no pixel of it in the image
    objects = [_plate(0, front), _plate(1, behind), _plate(2, outside)]
    labels = view_labels(_rendered_view(meshes, objects), objects, meshes)
    assert [i["scene_index"] for i in labels["instances"]] == [0, 1]
    near, hidden = labels["instances"]
    assert near["visib_fract"] == pytest.approx(1.0)
    assert hidden["visib_fract"] == 0.0 and hidden["px_count_visib"] == 0 and not hidden["mask_visib"].any()
    assert hidden["px_count_all"] > 0 and hidden["mask"].any()
    assert hidden["bbox_obj"] == [-1, -1, -1, -1] and hidden["bbox_visib"] == [-1, -1, -1, -1]  # as the toolkit
    assert set(np.unique(labels["inst"])) == {0, 1}


def test_boxes_follow_calc_2d_bbox():
    mask = np.zeros((10, 12), bool)
    mask[2:5, 3:9] = True
    ys, xs = np.nonzero(mask)
    assert mask_bbox(mask) == calc_2d_bbox(xs, ys) == [3, 2, 5, 2]
    assert mask_bbox(mask, x0=-4, y0=7) == [-1, 9, 5, 2]
    one = np.zeros((4, 4), bool)
    one[1, 2] = True
    assert mask_bbox(one) == [2, 1, 0, 0]
    assert mask_bbox(np.zeros((4, 4), bool)) == [-1, -1, -1, -1]


def test_an_object_across_the_camera_plane_counts_its_silhouette_to_the_canvas_border(meshes):
    """A plate reaching behind the camera: its projection is unbounded, so it is counted to the border of the
    toolkit's 3x canvas."""
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))[:3, :3]  # edge-on, along z
    T[:3, 3] = (0.0, 0.05, 0.1)  # spans z = -0.05 .. 0.25
    labels = view_labels(_rendered_view(meshes, [_plate(0, T)]), [_plate(0, T)], meshes)
    (ins,) = labels["instances"]
    assert ins["px_count_all"] >= ins["px_count_visib"] > 0
    assert ins["bbox_obj"][1] + ins["bbox_obj"][3] >= H  # reaches below the image, counted on the canvas


def test_visibility_reads_the_depth_as_stored(meshes):
    """With the writer's depth_scale the test sees the quantised depth the BOP file holds (what the toolkit reads)."""
    from dataset.layers import depth_to_uint16, uint16_to_depth

    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(1.2, (0, 1, 0))[:3, :3]  # steep: depth varies across it
    T[:3, 3] = (0.0, 0.0, 1.0)
    view = _rendered_view(meshes, [_plate(0, T)])
    scale = 40.0  # mm per unit: steps of 4 cm, coarser than the 15 mm tolerance
    stored = dict(view, depth=uint16_to_depth(depth_to_uint16(view["depth"], scale)[0], scale))
    a = view_labels(view, [_plate(0, T)], meshes, depth_scale=scale)["instances"][0]
    b = view_labels(stored, [_plate(0, T)], meshes)["instances"][0]
    c = view_labels(view, [_plate(0, T)], meshes)["instances"][0]
    assert a["px_count_visib"] == b["px_count_visib"] < c["px_count_visib"]


def test_the_window_holds_the_whole_silhouette_wherever_the_object_is():
    """Random poses around the camera plane, wholly behind it included: the window render has every pixel of the
    whole-canvas render (and no window when that render is empty), and an object across the plane off to one side
    gets less than the canvas."""
    from dataset.gt_info import canvas, silhouette_window
    from geometry.se3 import transform_points

    rng = np.random.default_rng(3)
    box = trimesh.creation.box(extents=(0.3, 0.12, 0.05))
    r = MeshRenderer("cpu")
    r.add_mesh("box", box.vertices, box.faces)
    full = canvas(W, H)
    smaller = behind = 0
    for _ in range(120):
        T = np.eye(4)
        T[:3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        T[:3, 3] = rng.uniform([-0.6, -0.6, -0.3], [0.6, 0.6, 0.4])
        everything = r.render(["box"], T[None], full.K(K), full.width, full.height, outputs=("mask",))["mask"][0]
        window = silhouette_window(transform_points(T, box.vertices), K, W, H)
        if window is None:
            assert not everything.any(), T
            behind += transform_points(T, box.vertices)[:, 2].max() <= 0
            continue
        part = r.render(["box"], T[None], window.K(K), window.width, window.height, outputs=("mask",))["mask"][0]
        assert part.sum() == everything.sum(), T
        z = transform_points(T, box.vertices)[:, 2]
        smaller += bool((z <= 0).any() and (z > 0).any() and window.width * window.height < full.width * full.height)
    assert behind > 5 and smaller > 0  # both cases really met
    side = np.eye(4)  # its long side along z, across the camera plane, right of the camera: the right part only
    side[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))[:3, :3]
    side[:3, 3] = (0.1, 0.0, 0.12)
    window = silhouette_window(transform_points(side, box.vertices), K, W, H)
    assert window.x0 > full.x0 and window.x0 + window.width == full.x0 + full.width
