"""The learning benchmark's held-out domain differs from its training domain where docs/learning_result.md says so.

Sampled scene specs (no Blender): camera distances, intrinsics and image size of LM-O against the training
cameras, warm area lights in a dim room against the training lights, no texture variants, sensor depth on. One tiny
Blender scene rendered twice, with and without the sensor: its depth is the exact depth plus noise that is present
and bounded by the sensor model, with holes, and the labels are the same.
"""
from __future__ import annotations

import numpy as np
import pytest

from datagen.catalogue import build_catalogue, variants_map
from datagen.config import load_generate_config
from datagen.scene_sampling import sample_scene
from datagen.sensor_depth import DepthSensorSpec
from dataset import read_bop_scene
from pipelines.learning_benchmark import TRAIN_DOMAIN

from tests.datagen.test_scene_spec import _library

SCENES = 20


def _specs(tmp_path, preset: str, overrides: list[str]):
    cfg = load_generate_config(preset, overrides)
    lib = _library(tmp_path, n=8, variants=1)
    cat = build_catalogue(lib, None, 0, int(cfg.objects.sizes_per_asset), tuple(cfg.objects.size))
    variants = variants_map(cat)
    variant_keys = {k for k, a in lib.assets.items() if a["variant_of"]}
    return [sample_scene(cfg, 1, i, cat, variants) for i in range(SCENES)], variant_keys


def test_heldout_cameras_lights_and_appearance_differ_from_training(tmp_path):
    train, variant_keys = _specs(tmp_path / "t", "fast", TRAIN_DOMAIN + ["cameras.count=8"])
    held, _ = _specs(tmp_path / "h", "heldout", [])
    t_cams = [c for s in train for c in s.cameras]
    h_cams = [c for s in held for c in s.cameras]
    # LM-O's camera: 640x480, fx 572, objects 0.7-1.3 m away; training: 256x192, 0.35-0.6 m
    assert {(c.width, c.height) for c in h_cams} == {(640, 480)} and {(c.width, c.height) for c in t_cams} == {(256, 192)}
    assert {c.K[0][0] for c in h_cams} == {572.0}
    assert min(c.radius for c in h_cams) >= 0.7 and max(c.radius for c in h_cams) <= 1.3
    assert max(c.radius for c in t_cams) <= 0.6
    # lights: 1-2 warm area lamps in a dim room; training: 0-5 point, area and spot lights of any colour, brighter dome
    h_lights = [l for s in held for l in s.lights]
    assert all(1 <= len(s.lights) <= 2 for s in held)
    assert {l.kind for l in h_lights} == {"area"} and max(l.color_temperature for l in h_lights) <= 4000
    t_lights = [l for s in train for l in s.lights]
    assert len({l.kind for l in t_lights}) > 1 and max(l.color_temperature for l in t_lights) > 4000
    assert max(s.dome.strength for s in held) <= 0.3 < max(s.dome.strength for s in train)
    # the objects' own appearance (no texture variants), sensor depth on; training: variants mixed in, exact depth
    assert all(s.depth_sensor == DepthSensorSpec() for s in held) and all(s.depth_sensor is None for s in train)
    assert not variant_keys & {o.asset_key for s in held for o in s.objects}
    assert variant_keys & {o.asset_key for s in train for o in s.objects}


HELD_TINY = ["image.width=160", "image.height=120", "objects.count=[4,4]", "render.samples=4", "render.denoise=false",
             "cameras.count=2", "physics.max_seconds=4.0"]


@pytest.fixture(scope="module")
def exact_and_sensor(tiny_library, tmp_path_factory):
    from datagen.generate import generate_dataset

    out = {}
    for name, extra in (("exact", ["depth_sensor.enabled=false"]), ("sensor", [])):
        folder = tmp_path_factory.mktemp(name) / "d"
        s = generate_dataset(folder, 1, assets=tiny_library, preset="heldout", overrides=HELD_TINY + extra,
                             workers=1, seed=4, split=None, progress=False)
        assert s.done_now == 1, s.lines()
        out[name] = read_bop_scene(folder / "scenes" / "000000")
    return out["exact"], out["sensor"]


@pytest.mark.blender
def test_heldout_depth_is_the_exact_depth_with_bounded_noise_and_holes(exact_and_sensor):
    spec = DepthSensorSpec()
    checked = 0
    for exact, sensor in zip(*exact_and_sensor):
        assert [i["T_cam_obj"].tolist() for i in exact["instances"]] == [i["T_cam_obj"].tolist() for i in sensor["instances"]]
        assert all((a["mask_visib"] == b["mask_visib"]).all() for a, b in zip(exact["instances"], sensor["instances"]))
        z, d = exact["depth"], sensor["depth"]
        seen = z > 0
        assert not (d[~seen] > 0).any()  # nothing measured where nothing was hit
        kept = seen & (d > 0)
        holes = 1 - kept.sum() / seen.sum()
        assert 0.005 < holes < 0.5, holes  # lost pixels, at least along the depth edges
        fb = float(sensor["K"][0, 0]) * spec.baseline
        sigma = spec.noise_base + spec.noise_quad * (z[kept] - spec.noise_z0) ** 2
        step = z[kept] ** 2 * spec.disparity_step / fb  # one disparity step in depth
        err = d[kept] - z[kept]
        assert (np.abs(err) <= 6 * sigma + step + 1e-3).all(), np.abs(err).max()  # bounded by the model
        assert np.median(np.abs(err) / sigma) > 0.3  # present: about 0.67 sigma for Gaussian noise
        checked += 1
    assert checked == 2
