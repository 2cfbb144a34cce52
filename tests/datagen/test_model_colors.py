"""An untextured object is painted one colour per asset, and its BOP model carries that colour: a hypothesis
rendered from ``models/`` (training, inference) then looks like the object it is compared with."""
from __future__ import annotations

import json

import numpy as np
import pytest

from datagen.scene_sampling import asset_color, display_color
from dataset.mesh import load_bop_model

pytestmark = pytest.mark.blender


def test_untextured_models_carry_the_colour_blender_paints(dataset):
    info = json.loads((dataset / "models" / "models_info.json").read_text())
    painted = {}
    for spec in sorted((dataset / ".work" / "specs").glob("*.json")):
        for o in json.loads(spec.read_text())["objects"]:
            assert o["base_color"] == pytest.approx(list(asset_color(o["asset_key"])))
            painted[o["obj_id"]] = o["base_color"]
    checked = 0
    for obj_id, entry in info.items():
        model = load_bop_model(dataset / "models", int(obj_id))
        if model.texture is not None:
            continue
        colors = np.asarray(model.vertex_colors)[:, :3]
        want = display_color(asset_color(entry["asset_key"]))
        assert (colors == want).all(), (obj_id, np.unique(colors, axis=0)[:3], want)
        if int(obj_id) in painted:
            np.testing.assert_array_equal(want, display_color(painted[int(obj_id)]))
            checked += 1
    assert checked >= 1


def test_asset_colour_is_fixed_per_asset_and_varied_across_assets():
    assert asset_color("a1b2") == asset_color("a1b2")
    colors = np.array([asset_color(f"asset{i}") for i in range(200)])
    assert colors.min() >= 0 and colors.max() <= 1
    assert np.ptp(colors, axis=0).min() > 0.5  # every channel spans most of its range over 200 assets
    assert display_color((1.0, 0.0, 0.5 ** 2.2)).tolist() == [255, 0, 128]
