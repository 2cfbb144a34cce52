"""Dataset writers: BOP scene folders, webdataset shards and their index, BOP PLY models and models_info."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
import webdataset as wds
from PIL import Image
from scipy.spatial.transform import Rotation

from dataset import (BopFormatError, ShardIndex, decode_sample, depth_to_uint16, mesh_diameter,
                             models_info_entry, parse_key, read_bop_scene, read_models_info, read_ply_model,
                             read_scene_samples, recompute_index, sample_key, shard_name, uint16_to_depth,
                             view_to_sample, write_bop_scene, write_models_info, write_ply_model, write_shard)
from dataset.ply import read_ply

H, W = 24, 32
SCALE = 0.1  # mm per depth unit


def _pose(rng: np.random.Generator, t_range: tuple[float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(*t_range, size=3)
    return T


def _view(rng: np.random.Generator, view_id: int, n_inst: int = 3) -> dict:
    """A synthetic view: random amodal masks, a random visible layering, random depth (some 0) and poses."""
    masks = rng.random((n_inst, H, W)) < 0.4
    inst = np.zeros((H, W), np.uint16)
    for i in rng.permutation(n_inst):  # paint in random order: later instances occlude earlier ones
        inst[masks[i] & (rng.random((H, W)) < 0.8)] = i + 1
    depth = rng.uniform(0.2, 3.0, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.1] = 0.0
    instances = []
    for i in range(n_inst):
        vis = inst == i + 1
        ys, xs = np.nonzero(masks[i])
        instances.append({
            "obj_id": int(rng.integers(1, 50)), "T_cam_obj": _pose(rng, (-0.5, 1.5)),
            "bbox_obj": [int(xs.min()), int(ys.min()), int(np.ptp(xs)), int(np.ptp(ys))],
            "bbox_visib": [1, 2, 3, 4], "px_count_all": int(masks[i].sum()),
            "px_count_valid": int((masks[i] & (depth > 0)).sum()), "px_count_visib": int(vis.sum()),
            "visib_fract": float(vis.sum() / masks[i].sum()), "mask": masks[i], "mask_visib": vis,
        })
    K = np.array([[40.0 + view_id, 0, W / 2 - 0.5], [0, 41.5, H / 2 - 0.5], [0, 0, 1]])
    return {"view_id": view_id, "width": W, "height": H, "K": K, "T_world_cam": _pose(rng, (-2, 2)),
            "rgb": rng.integers(0, 256, (H, W, 3), dtype=np.uint8), "depth": depth, "inst": inst,
            "instances": instances}


@pytest.fixture
def views() -> list[dict]:
    rng = np.random.default_rng(7)
    return [_view(rng, 0), _view(rng, 1)]


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


# ---------------------------------------------------------------- BOP

def test_bop_round_trip_png(tmp_path, views):
    scene = write_bop_scene(tmp_path / "000003", views, depth_scale=SCALE, rgb_format="png")
    back = read_bop_scene(scene)
    assert [v["view_id"] for v in back] == [0, 1]
    for a, b in zip(views, back):
        assert (b["width"], b["height"]) == (W, H)
        np.testing.assert_allclose(b["K"], a["K"], atol=1e-12)
        np.testing.assert_allclose(b["T_world_cam"], a["T_world_cam"], atol=1e-9)
        np.testing.assert_array_equal(b["rgb"], a["rgb"])
        assert b["depth"].dtype == np.float32
        assert np.abs(b["depth"] - a["depth"]).max() <= SCALE / 1000 / 2 + 1e-7  # + float32 rounding
        np.testing.assert_array_equal(b["depth"] == 0, a["depth"] == 0)
        np.testing.assert_array_equal(b["inst"], a["inst"])
        assert len(b["instances"]) == 3
        for ia, ib in zip(a["instances"], b["instances"]):
            np.testing.assert_allclose(ib["T_cam_obj"], ia["T_cam_obj"], atol=1e-9)
            for k in ("obj_id", "bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib",
                      "visib_fract"):
                assert ib[k] == ia[k], k
            assert ib["mask"].dtype == bool
            np.testing.assert_array_equal(ib["mask"], ia["mask"])
            np.testing.assert_array_equal(ib["mask_visib"], ia["mask_visib"])


def test_bop_jpg_and_file_layout(tmp_path, views):
    scene = write_bop_scene(tmp_path / "s", views, depth_scale=SCALE, rgb_format="jpg", jpg_quality=95)
    names = {str(p.relative_to(scene)) for p in scene.rglob("*") if p.is_file()}
    expected = {"scene_camera.json", "scene_gt.json", "scene_gt_info.json", "scene_gt_coco.json"}
    for v in (0, 1):
        expected |= {f"rgb/{v:06d}.jpg", f"depth/{v:06d}.png", f"inst/{v:06d}.png"}
        expected |= {f"{d}/{v:06d}_{i:06d}.png" for d in ("mask", "mask_visib") for i in range(3)}
    assert names == expected
    with Image.open(scene / "depth/000000.png") as im:
        assert im.mode == "I;16"
    with Image.open(scene / "mask/000001_000002.png") as im:
        assert im.mode == "L" and set(np.unique(np.asarray(im))) <= {0, 255}
    back = read_bop_scene(scene)
    # quality 95 without chroma subsampling keeps even uniform noise close (4:2:0 would err by about 47)
    assert np.abs(back[0]["rgb"].astype(int) - views[0]["rgb"]).mean() < 8


def test_bop_json_layout(tmp_path, views):
    scene = write_bop_scene(tmp_path / "s", views, depth_scale=SCALE)
    cam = json.loads((scene / "scene_camera.json").read_text())
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    assert list(cam) == list(gt) == list(info) == ["0", "1"]
    v = views[1]
    c = cam["1"]
    assert set(c) == {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
    assert c["depth_scale"] == SCALE and len(c["cam_K"]) == 9 and c["cam_K"][2] == v["K"][0, 2]
    R_wc, t_wc = v["T_world_cam"][:3, :3], v["T_world_cam"][:3, 3]
    assert c["cam_R_w2c"][1] == pytest.approx(R_wc[1, 0], abs=1e-15)  # row-major: element (0, 1) of R_wc^T
    np.testing.assert_allclose(c["cam_t_w2c"], -R_wc.T @ t_wc * 1000.0, atol=1e-9)
    g = gt["1"][2]
    ins = v["instances"][2]
    assert set(g) == {"obj_id", "cam_R_m2c", "cam_t_m2c"} and g["obj_id"] == ins["obj_id"]
    assert g["cam_R_m2c"] == ins["T_cam_obj"][:3, :3].ravel().tolist()
    np.testing.assert_allclose(g["cam_t_m2c"], ins["T_cam_obj"][:3, 3] * 1000.0, rtol=1e-15)
    assert set(info["1"][0]) == {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib",
                                 "visib_fract"}
    assert info["1"][0]["bbox_visib"] == [1, 2, 3, 4]


def _decode_rle(rle: dict) -> np.ndarray:
    """A minimal decoder of COCO's uncompressed RLE (column-major runs, zeros first), independent of ours."""
    flat = np.zeros(rle["size"][0] * rle["size"][1], bool)
    pos = 0
    for k, n in enumerate(rle["counts"]):
        flat[pos:pos + n] = k % 2 == 1
        pos += n
    return flat.reshape(rle["size"], order="F")


def test_scene_gt_coco_round_trips(tmp_path, views):
    """BOP'23 COCO annotations: one per visible instance, RLE of the visible (and amodal) mask, the amodal box,
    category = obj_id; decoded with pycocotools when installed, else with a minimal decoder."""
    views[1]["instances"][1]["mask_visib"] = np.zeros((H, W), bool)  # a hidden instance gets no annotation
    views[1]["instances"][1].update(px_count_visib=0, visib_fract=0.0)
    scene = write_bop_scene(tmp_path / "000004", views, depth_scale=SCALE)
    coco = json.loads((scene / "scene_gt_coco.json").read_text())
    assert [im["id"] for im in coco["images"]] == [0, 1]
    assert coco["images"][0]["file_name"] == "rgb/000000.jpg" and (scene / coco["images"][0]["file_name"]).is_file()
    assert {c["id"] for c in coco["categories"]} == {i["obj_id"] for v in views for i in v["instances"]}
    anns = coco["annotations"]
    assert [a["id"] for a in anns] == list(range(1, 6)) and [a["inst"] for a in anns] == [0, 1, 2, 0, 2]
    try:
        from pycocotools import mask as mask_utils
    except ImportError:
        mask_utils = None
    for a in anns:
        ins = views[a["image_id"]]["instances"][a["inst"]]
        assert a["category_id"] == ins["obj_id"] and a["area"] == ins["mask_visib"].sum()
        assert a["ignore"] == (ins["visib_fract"] < 0.1)
        for key, want in (("segmentation", ins["mask_visib"]), ("segmentation_amodal", ins["mask"])):
            if mask_utils is not None:
                got = mask_utils.decode(mask_utils.frPyObjects(a[key], H, W)).astype(bool)
            else:
                got = _decode_rle(a[key])
            np.testing.assert_array_equal(got, want)
        ys, xs = np.nonzero(ins["mask"])
        assert a["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]  # COCO's extent


def test_rle_runs_are_those_of_a_plain_column_major_scan():
    """Masks of every kind (empty, full, touching the first or last column or not, set in the first or last
    pixel or not): the counts are the run lengths of the column-major pixels, zeros first, none of length 0
    but a leading one, and they decode back to the mask."""
    from dataset.coco import binary_mask_to_rle

    rng = np.random.default_rng(3)
    masks = [np.zeros((4, 6), bool), np.ones((4, 6), bool), np.eye(5, dtype=bool)]
    for _ in range(500):
        h, w = rng.integers(1, 9, 2)
        m = rng.random((h, w)) < rng.random()
        if rng.random() < 0.5:
            m[:, :rng.integers(0, w + 1)] = False
        if rng.random() < 0.5:
            m[:, rng.integers(0, w + 1):] = False
        masks.append(m)
    for m in masks:
        flat = m.ravel(order="F").tolist()
        runs, value, n = [], False, 0
        for px in flat:
            if px != value:
                runs.append(n)
                value, n = px, 0
            n += 1
        runs.append(n)
        rle = binary_mask_to_rle(m)
        assert rle == {"size": list(m.shape), "counts": runs}, m.astype(int)
        np.testing.assert_array_equal(_decode_rle(rle), m)


def test_depth_quantisation_and_clipping(tmp_path, views):
    d = np.array([[0.0, 1.23456, 7.0, np.nan], [0.00004, 6.5535, 6.55356, 0.5]], np.float32)
    q, n_clipped = depth_to_uint16(d, 0.1)
    assert q.dtype == np.uint16
    assert q.tolist() == [[0, 12346, 65535, 0], [0, 65535, 65535, 5000]]
    assert n_clipped == 2  # 7.0 and 6.55356 m; 6.5535 m is exactly 65535
    np.testing.assert_allclose(uint16_to_depth(q, 0.1)[0, 1], 1.2346, atol=1e-7)
    q1, _ = depth_to_uint16(d, 1.0)  # 1 mm per unit
    assert q1[0, 2] == 7000 and q1[1, 3] == 500
    with pytest.raises(ValueError, match=">= 0"):
        depth_to_uint16(np.array([-0.1]), 0.1)
    views[0]["depth"][0, 0] = 9.0
    with pytest.warns(UserWarning, match="1 depth pixels"):
        write_bop_scene(tmp_path / "s", views, depth_scale=SCALE)
    assert read_bop_scene(tmp_path / "s")[0]["depth"][0, 0] == pytest.approx(6.5535, abs=1e-6)


def test_bop_errors_name_file_and_field(tmp_path, views):
    scene = write_bop_scene(tmp_path / "s", views)
    (scene / "mask_visib" / "000001_000002.png").unlink()
    with pytest.raises(FileNotFoundError, match="mask_visib/000001_000002.png"):
        read_bop_scene(scene)
    scene = write_bop_scene(tmp_path / "s", views)
    gt = json.loads((scene / "scene_gt.json").read_text())
    del gt["0"][1]["cam_t_m2c"]
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(BopFormatError, match=r"scene_gt\.json view '0' instance 1 lacks field 'cam_t_m2c'"):
        read_bop_scene(scene)
    (scene / "scene_camera.json").unlink()
    with pytest.raises(FileNotFoundError, match="scene_camera.json"):
        read_bop_scene(scene)
    del views[1]["instances"][0]["px_count_valid"]
    with pytest.raises(BopFormatError, match="view 1 instance 0 lacks field 'px_count_valid'"):
        write_bop_scene(tmp_path / "t", views)
    views[1]["instances"][0]["px_count_valid"] = 1
    views[1]["T_world_cam"][:3, :3] *= 1.1
    with pytest.raises(BopFormatError, match="view 1 T_world_cam rotation is not orthonormal"):
        write_bop_scene(tmp_path / "t", views)


def test_bop_scene_write_is_atomic(tmp_path, views):
    target = tmp_path / "000001"
    bad = [views[0], dict(views[1], inst=views[1]["inst"][:5])]  # fails after view 0's files are written
    with pytest.raises(BopFormatError, match="view 1 inst must be"):
        write_bop_scene(target, bad)
    assert not target.exists() and _leftovers(tmp_path) == []

    write_bop_scene(target, views[:1])
    before = {p.relative_to(target): p.read_bytes() for p in target.rglob("*") if p.is_file()}
    with pytest.raises(BopFormatError):
        write_bop_scene(target, bad)
    after = {p.relative_to(target): p.read_bytes() for p in target.rglob("*") if p.is_file()}
    assert after == before and _leftovers(tmp_path) == []

    write_bop_scene(target, views)  # a complete rewrite replaces the old folder
    assert [v["view_id"] for v in read_bop_scene(target)] == [0, 1] and _leftovers(tmp_path) == []


# ---------------------------------------------------------------- shards

def _wds_samples(path: Path) -> list[dict]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # webdataset warns about shardshuffle defaults
        return list(wds.WebDataset(str(path), shardshuffle=False))


def test_shard_reads_with_webdataset_and_decodes_exactly(tmp_path, views):
    samples = [view_to_sample(17, v, depth_scale=SCALE, rgb_format="png") for v in views]
    path = tmp_path / shard_name("train", 0)
    assert write_shard(path, samples) == 2
    got = _wds_samples(path)
    assert [s["__key__"] for s in got] == ["000017_000000", "000017_000001"]
    assert parse_key(got[1]["__key__"]) == (17, 1) and sample_key(17, 1) == "000017_000001"
    for s, v in zip(got, views):
        assert {k for k in s if not k.startswith("__")} == {"rgb.png", "depth.png", "inst.png", "meta.json"}
        d = decode_sample(s)
        np.testing.assert_array_equal(d["rgb"], v["rgb"])
        q, _ = depth_to_uint16(v["depth"], SCALE)
        np.testing.assert_array_equal(d["depth"], uint16_to_depth(q, SCALE))
        np.testing.assert_array_equal(d["inst"], v["inst"])
        m = d["meta"]
        assert set(m) == {"scene_id", "view_id", "width", "height", "K", "depth_scale", "T_world_cam", "instances"}
        assert (m["scene_id"], m["view_id"], m["width"], m["height"], m["depth_scale"]) == (17, v["view_id"], W, H,
                                                                                            SCALE)
        assert m["K"] == v["K"].tolist() and m["T_world_cam"] == v["T_world_cam"].tolist()
        for mi, vi in zip(m["instances"], v["instances"]):
            assert set(mi) == {"obj_id", "T_cam_obj", "bbox_obj", "bbox_visib", "px_count_all", "px_count_visib",
                               "visib_fract"}
            assert mi["T_cam_obj"] == vi["T_cam_obj"].tolist() and mi["obj_id"] == vi["obj_id"]
            assert mi["visib_fract"] == vi["visib_fract"] and mi["bbox_obj"] == vi["bbox_obj"]


def test_scene_samples_copy_bop_bytes(tmp_path, views):
    scene = write_bop_scene(tmp_path / "000005", views, depth_scale=SCALE, rgb_format="jpg")
    samples = read_scene_samples(scene, 5)
    direct = [view_to_sample(5, v, depth_scale=SCALE, rgb_format="jpg") for v in views]
    for s, d, v in zip(samples, direct, views):
        vid = v["view_id"]
        assert s["__key__"] == f"000005_{vid:06d}"
        assert s["rgb.jpg"] == (scene / f"rgb/{vid:06d}.jpg").read_bytes() == d["rgb.jpg"]
        assert s["depth.png"] == (scene / f"depth/{vid:06d}.png").read_bytes() == d["depth.png"]
        assert s["inst.png"] == (scene / f"inst/{vid:06d}.png").read_bytes() == d["inst.png"]
        ms, md = json.loads(s["meta.json"]), json.loads(d["meta.json"])
        assert (ms["width"], ms["height"], ms["depth_scale"]) == (W, H, SCALE)
        np.testing.assert_allclose(ms["T_world_cam"], md["T_world_cam"], atol=1e-9)
        for a, b in zip(ms["instances"], md["instances"]):
            np.testing.assert_allclose(a["T_cam_obj"], b["T_cam_obj"], atol=1e-9)
            assert {k: a[k] for k in a if k != "T_cam_obj"} == {k: b[k] for k in b if k != "T_cam_obj"}


def test_index_counts_and_recompute(tmp_path, views):
    shards = tmp_path / "shards"
    index = ShardIndex()
    s1 = [view_to_sample(1, v, SCALE) for v in views]
    s2 = [view_to_sample(2, views[0], SCALE), view_to_sample(3, views[1], SCALE), view_to_sample(3, views[0], SCALE)]
    for n, samples in enumerate((s1, s2)):
        name = shard_name("train", n)
        write_shard(shards / name, samples)
        index.add(name, [s["__key__"] for s in samples], size=(shards / name).stat().st_size)
    index.save(shards)
    (shards / ".train-000002.tar.tmp.tar").write_bytes(b"junk")  # a stale temporary is not a shard
    data = json.loads((shards / "index.json").read_text())
    assert data["version"] == 1 and list(data["shards"]) == ["train-000000.tar", "train-000001.tar"]
    e = data["shards"]["train-000001.tar"]
    assert e == {"count": 3, "keys": ["000002_000000", "000003_000001", "000003_000000"], "scenes": [2, 3],
                 "size": (shards / "train-000001.tar").stat().st_size}
    assert index.count == 5 and index.scene_ids() == {1, 2, 3}
    assert ShardIndex.load(shards) == index
    assert recompute_index(shards) == index
    assert ShardIndex.load(tmp_path / "nowhere") == ShardIndex()


def test_shard_write_is_atomic(tmp_path, views):
    path = tmp_path / "train-000000.tar"

    def failing():
        yield view_to_sample(1, views[0], SCALE)
        raise RuntimeError("render died")

    with pytest.raises(RuntimeError):
        write_shard(path, failing())
    assert not path.exists() and list(tmp_path.iterdir()) == []
    write_shard(path, [view_to_sample(1, v, SCALE) for v in views])
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        write_shard(path, failing())
    assert path.read_bytes() == before and _leftovers(tmp_path) == []
    with pytest.raises(ValueError, match="appears twice"):
        write_shard(tmp_path / "dup.tar", [view_to_sample(1, views[0], SCALE)] * 2)
    # same samples, same bytes: a resumed run can reproduce a shard exactly
    write_shard(tmp_path / "again.tar", [view_to_sample(1, v, SCALE) for v in views])
    assert (tmp_path / "again.tar").read_bytes() == before


# ---------------------------------------------------------------- models

def _octahedron(s: float) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * s
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def test_ply_round_trip_and_trimesh(tmp_path):
    rng = np.random.default_rng(3)
    v, f = _octahedron(0.08)
    v = v + np.array([0.01, -0.02, 0.003])
    uv = rng.random((len(v), 2))
    Image.fromarray(rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)).save(tmp_path / "obj_000001.png")
    path = write_ply_model(tmp_path / "obj_000001.ply", v, f, uv=uv, texture_png_name="obj_000001.png")
    assert b"format binary_little_endian 1.0\ncomment TextureFile obj_000001.png\n" in path.read_bytes()[:200]
    v2, f2, uv2, tex = read_ply_model(path)
    np.testing.assert_allclose(v2, v, atol=1e-8)  # float32 mm
    np.testing.assert_array_equal(f2, f)
    np.testing.assert_allclose(uv2, uv, atol=1e-7)
    assert tex == "obj_000001.png"
    vert, _, _ = read_ply(path)
    np.testing.assert_allclose(vert["x"], v[:, 0] * 1000, rtol=1e-6)
    normals = np.stack([vert["nx"], vert["ny"], vert["nz"]], axis=1)
    np.testing.assert_allclose(normals, _octahedron(1.0)[0], atol=1e-6)  # outward, symmetric closed form

    mesh = trimesh.load(path, process=False)
    np.testing.assert_allclose(mesh.vertices, v * 1000, rtol=1e-6)
    np.testing.assert_array_equal(mesh.faces, f)
    assert mesh.visual.kind == "texture"
    np.testing.assert_allclose(mesh.visual.uv, uv, atol=1e-7)
    assert mesh.visual.material.image.size == (8, 8)

    colors = rng.integers(0, 256, (len(v), 3), dtype=np.uint8)
    path = write_ply_model(tmp_path / "obj_000002.ply", v, f, vertex_colors=colors)
    assert read_ply_model(path)[2:] == (None, None)
    mesh = trimesh.load(path, process=False)
    np.testing.assert_array_equal(mesh.visual.vertex_colors[:, :3], colors)
    with pytest.raises(ValueError, match="without uv"):
        write_ply_model(tmp_path / "x.ply", v, f, texture_png_name="t.png")
    with pytest.raises(ValueError, match="face indices"):
        write_ply_model(tmp_path / "x.ply", v, f + 3)


def test_models_info_entry_and_file(tmp_path):
    s = 0.07
    cube = trimesh.creation.box(extents=(1, 1, 1)).vertices * s
    e = models_info_entry(cube, symmetries={
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0.002]}],
        "symmetries_discrete": [np.array([[-1, 0, 0, 0.01], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])]},
        extras={"asset_key": "abc", "category": "box", "variant": 2, "scale": np.float64(s)})
    assert e["diameter"] == pytest.approx(np.sqrt(3) * 1000 * s, rel=1e-12)
    assert e["min_x"] == pytest.approx(-500 * s) and e["size_z"] == pytest.approx(1000 * s)
    assert e["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 2.0]}]
    assert e["symmetries_discrete"][0][3] == pytest.approx(10.0) and len(e["symmetries_discrete"][0]) == 16
    assert e["category"] == "box" and e["variant"] == 2
    assert "symmetries_discrete" not in models_info_entry(cube)
    with pytest.raises(ValueError, match="BOP key 'diameter'"):
        models_info_entry(cube, extras={"diameter": 1.0})
    path = write_models_info(tmp_path / "models", {12: e, 3: models_info_entry(cube * 2)})
    data = json.loads(path.read_text())
    assert list(data) == ["3", "12"] and data["12"]["scale"] == s
    assert read_models_info(tmp_path / "models")[3]["diameter"] == pytest.approx(np.sqrt(3) * 2000 * s)


def test_mesh_diameter_flat_and_many_points():
    sq = np.array([[0, 0, 0], [3, 0, 0], [3, 4, 0], [0, 4, 0], [1, 1, 0], [2, 2, 0]], float)
    assert mesh_diameter(sq) == pytest.approx(5.0)  # coplanar: qhull needs the joggle fallback
    pts = np.random.default_rng(0).normal(size=(3000, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    pts[0], pts[1] = [2, 0, 0], [-2, 0, 0]
    assert mesh_diameter(pts, block=64) == pytest.approx(4.0)
