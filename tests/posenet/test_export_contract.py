"""config.json's input contract (posenet.export): render backend and profile recorded and read back, the depth
filters and normalisers inference repeats, and refusals that name the key."""
from __future__ import annotations

import json

import pytest
import torch

from posenet.depth import DepthFilterSpec
from posenet.export import ExportedModelError, ExportError, export, read_export_config
from posenet.net_input import NetInput, input_extra
from posenet.models import create_model

DEPTH = {"erode": True, "erode_radius": 1, "erode_diff_thresh": 0.002, "erode_ratio_thresh": 0.7, "bilateral": False,
         "bilateral_radius": 2, "bilateral_sigma_spatial": 2.0, "bilateral_sigma_range": 0.01}
EXTRA = {"crop_ratio": 1.1, "data_manifest_hash": None,
         "normalisers": {"rgb": {"mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]}, "xyz": {"zero_beyond": 1.5},
                         "depth": DEPTH}}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    torch.manual_seed(0)
    net = create_model("ranker", width=0.0625, input_size=32)
    return export(net, tmp_path_factory.mktemp("x") / "ranker", {**EXTRA, "render_backend": "warp",
                                                                 "profile": "fpsynth"})


def test_input_records_backend_and_profile_and_reads_back(folder):
    cfg = read_export_config(folder)
    assert cfg["input"]["render_backend"] == "warp" and cfg["input"]["profile"] == "fpsynth"
    inp = NetInput.from_export_config(cfg)
    assert (inp.size, inp.crop_ratio, inp.xyz_clip) == (32, 1.1, 1.5)
    assert inp.rgb_mean == (0.5, 0.5, 0.5) and inp.rgb_std == (0.25, 0.25, 0.25)
    assert inp.depth == DepthFilterSpec(**DEPTH) and inp.depth.margin == 1
    crops = torch.ones(2, 6, 4, 4)
    out = inp.normalise(crops)
    torch.testing.assert_close(out[:, :3], torch.full((2, 3, 4, 4), 2.0))
    torch.testing.assert_close(out[:, 3:], crops[:, 3:])


def test_export_refuses_unknown_backend_or_profile(tmp_path):
    net = create_model("ranker", width=0.0625, input_size=32)
    for key, value in (("render_backend", "opengl"), ("profile", "nope")):
        with pytest.raises(ExportError, match=f"{key} must be one of"):
            export(net, tmp_path / key, {**EXTRA, key: value})
        assert not (tmp_path / key / "config.json").exists()


def test_reader_refuses_unknown_backend_or_profile(folder, tmp_path):
    for key in ("render_backend", "profile"):
        cfg = json.loads((folder / "config.json").read_text())
        cfg["input"][key] = "from-the-future"
        dst = tmp_path / key
        dst.mkdir()
        (dst / "config.json").write_text(json.dumps(cfg))
        with pytest.raises(ExportedModelError, match=rf"input\.{key} 'from-the-future' is not one of"):
            read_export_config(dst)


def test_bad_depth_settings_are_named(folder):
    cfg = read_export_config(folder)
    cfg["input"]["normalisers"]["depth"] = {"erode": True, "radius_typo": 3}
    with pytest.raises(ExportedModelError, match="normalisers.depth"):
        NetInput.from_export_config(cfg)


def test_input_extra_is_what_the_reader_reads(tmp_path):
    depth = DepthFilterSpec(**DEPTH)
    extra = {**input_extra(1.2, 1.5, depth, "warp", "fpsynth", rgb_mean=(0.1, 0.2, 0.3)), "data_manifest_hash": "h"}
    out = export(create_model("refiner", width=0.0625, input_size=32), tmp_path / "r", extra)
    inp = NetInput.from_export_config(read_export_config(out))
    assert inp == NetInput(32, 1.2, (0.1, 0.2, 0.3), (1.0, 1.0, 1.0), 1.5, depth, "warp", "fpsynth")
