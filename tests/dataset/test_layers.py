"""The layer table: every consumer loops over it, so a new row (here: surface normals) flows through the BOP
writer and reader, the shard writer and reader and the labels without a change in any of them."""
from __future__ import annotations

import numpy as np
import pytest

from dataset import layers
from dataset.bop import read_bop_scene, write_bop_scene
from dataset.layers import LAYERS, Codec, Encoding, Layer, bop_layers, codec, encode_png, rendered, shard_layers
from dataset.shards import decode_sample, read_scene_samples, view_to_sample

H, W = 12, 16
NORMAL = Layer("normal", "render", blender_pass="use_pass_normal", exr_channels=("Normal.X", "Normal.Y", "Normal.Z"),
               dtype="float32", channels=3, bop_folder="normal", shard_key="normal", codec="unit_vector")


def _unit_vector_codec() -> Codec:
    """Unit vectors as an 8-bit RGB PNG of (n + 1) / 2 (what a normals layer might use)."""
    def encode(a, enc, what):
        return encode_png(np.round((np.asarray(a, np.float64) + 1.0) * 127.5).astype(np.uint8))

    def decode(b, enc, what):
        return (layers.decode_image(b, what).astype(np.float32) / 127.5 - 1.0).astype(np.float32)

    return Codec(("png",), encode, decode)


@pytest.fixture
def with_normals(monkeypatch):
    monkeypatch.setattr(layers, "LAYERS", LAYERS + (NORMAL,))
    monkeypatch.setitem(layers.CODECS, "unit_vector", _unit_vector_codec())


def _view(rng: np.random.Generator, view_id: int, normals: bool) -> dict:
    inst = np.zeros((H, W), np.uint16)
    inst[2:6, 3:9] = 1
    mask = inst == 1
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.7]
    view = {"view_id": view_id, "width": W, "height": H, "K": np.array([[20.0, 0, W / 2 - 0.5], [0, 20.0, H / 2 - 0.5],
                                                                        [0, 0, 1]]),
            "T_world_cam": np.eye(4), "rgb": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            "depth": rng.uniform(0.5, 1.0, (H, W)).astype(np.float32), "inst": inst,
            "instances": [{"obj_id": 3, "T_cam_obj": T, "bbox_obj": [3, 2, 6, 4], "bbox_visib": [3, 2, 6, 4],
                           "px_count_all": 24, "px_count_valid": 24, "px_count_visib": 24, "visib_fract": 1.0,
                           "mask": mask, "mask_visib": mask}]}
    if normals:
        n = rng.normal(size=(H, W, 3))
        view["normal"] = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
    return view


def test_the_table_is_consistent():
    names = [lay.name for lay in LAYERS]
    assert len(set(names)) == len(names)
    folders = [lay.bop_folder for lay in LAYERS if lay.bop_folder]
    assert len(set(folders)) == len(folders)
    for lay in LAYERS:
        assert (lay.codec is None) == (lay.bop_folder is None and lay.shard_key is None), lay.name
        if lay.codec is not None:
            assert lay.codec in layers.CODECS, lay.name
        assert (lay.source == "render") == bool(lay.exr_channels), lay.name
        if lay.shard_key:
            assert not lay.per_instance, lay.name
    assert [lay.name for lay in rendered()] == ["rgb", "depth", "index"]
    assert [lay.name for lay in bop_layers(per_instance=False)] == ["rgb", "depth", "inst"]
    assert [lay.name for lay in bop_layers(per_instance=True)] == ["mask", "mask_visib"]
    assert [lay.name for lay in shard_layers()] == ["rgb", "depth", "inst"]


@pytest.mark.parametrize("name", ["rgb", "depth", "inst", "mask"])
def test_codecs_round_trip(name):
    rng = np.random.default_rng(1)
    lay = layers.layer(name)
    enc = Encoding(depth_scale=0.1, rgb_format="png")
    a = {"rgb": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
         "depth": np.round(rng.uniform(0.2, 3.0, (H, W)) * 1e4) / 1e4,
         "inst": rng.integers(0, 9, (H, W)).astype(np.uint16), "mask": rng.random((H, W)) < 0.5}[name]
    back = codec(lay).decode(codec(lay).encode(a, enc, "test"), enc, "test")
    np.testing.assert_allclose(back, a, atol=1e-6)


def test_a_new_layer_flows_through_bop_and_shards(tmp_path, with_normals):
    rng = np.random.default_rng(0)
    views = [_view(rng, 0, True), _view(rng, 1, True)]
    scene = write_bop_scene(tmp_path / "000004", views, depth_scale=0.1, rgb_format="png")
    assert sorted(p.name for p in (scene / "normal").iterdir()) == ["000000.png", "000001.png"]
    for a, b in zip(views, read_bop_scene(scene)):
        np.testing.assert_allclose(b["normal"], a["normal"], atol=1 / 127.5)
    for sample, v in zip(read_scene_samples(scene, 4), views):
        assert sample["normal.png"] == (scene / "normal" / f"{v['view_id']:06d}.png").read_bytes()
        np.testing.assert_allclose(decode_sample(sample)["normal"], v["normal"], atol=1 / 127.5)
    direct = view_to_sample(4, views[0], depth_scale=0.1, rgb_format="png")
    assert list(direct) == ["__key__", "rgb.png", "depth.png", "inst.png", "normal.png", "meta.json"]


def test_a_view_without_a_layer_of_the_table_is_refused(tmp_path, with_normals):
    with pytest.raises(ValueError, match="view 0 lacks field 'normal'"):
        write_bop_scene(tmp_path / "s", [_view(np.random.default_rng(0), 0, False)])


def test_the_labels_carry_a_new_rendered_layer(with_normals):
    """``datagen.labels.view_labels`` passes every stored rendered layer through (a view with no object in it)."""
    from datagen.labels import view_labels

    rng = np.random.default_rng(0)
    rendered_view = {"view_id": 0, "K": np.eye(3), "T_world_cam": np.eye(4), "width": W, "height": H,
                     "rgb": np.zeros((H, W, 3), np.uint8), "depth": np.zeros((H, W), np.float32),
                     "index": np.zeros((H, W), np.int32), "normal": rng.normal(size=(H, W, 3)).astype(np.float32)}
    labelled = view_labels(rendered_view, [], meshes=None)
    assert labelled["normal"] is rendered_view["normal"] and labelled["instances"] == []
    assert "index" not in labelled  # an input of the labels only (no BOP folder)


@pytest.mark.blender
def test_the_exr_reader_reads_a_new_layer(tmp_path, with_normals):
    """Blender's multilayer EXR -> arrays: a row without registered post-processing is its channels, stacked."""
    OpenEXR = pytest.importorskip("OpenEXR")
    from datagen.blender.render import exr_to_arrays

    rng = np.random.default_rng(0)
    channels = {f"ViewLayer.{c}": rng.random((H, W)).astype(np.float32)
                for lay in rendered() for c in lay.exr_channels}
    path = tmp_path / "view.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 dict(channels)).write(str(path))
    arrays = exr_to_arrays(path)
    assert set(arrays) == {"rgb", "depth", "index", "normal"}
    np.testing.assert_array_equal(arrays["normal"], np.stack([channels[f"ViewLayer.Normal.{a}"] for a in "XYZ"], -1))
    assert arrays["rgb"].dtype == np.uint8 and arrays["index"].dtype == np.int32
