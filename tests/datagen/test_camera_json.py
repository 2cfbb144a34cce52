"""BOP's root camera.json: written exactly when every view of the dataset will have its K (no Blender needed: the
views' K come from the scene specs)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from assets.library import Library
from datagen.config import load_generate_config
from datagen.runs import manifest as manifests
from datagen.scene_sampling import sample_scene
from dataset.layout import DatasetLayout

from tests.conftest import TINY


@pytest.mark.parametrize("fx, shared", [("[600,600]", True), ("[450,550]", False)])
def test_camera_json_only_when_every_view_shares_K(tiny_library, tmp_path, fx, shared):
    lib = Library.open(tiny_library)
    cfg = load_generate_config("fast", TINY + [f"cameras.fx={fx}"])
    catalogue = manifests.new_catalogue(cfg, lib, 0, None)
    manifests.create(tmp_path, cfg, lib, 0, None, "fast", catalogue)
    Ks = {tuple(np.ravel(c.K)) for i in range(4) for c in sample_scene(cfg, 0, i, catalogue).cameras}
    path = DatasetLayout(tmp_path).camera
    assert path.is_file() == shared and (len(Ks) == 1) == shared
    if shared:
        cam = json.loads(path.read_text())
        (K,) = Ks
        assert [cam["fx"], 0, cam["cx"], 0, cam["fy"], cam["cy"], 0, 0, 1] == list(K)
        assert (cam["width"], cam["height"], cam["depth_scale"]) == (128, 96, 0.1)
