"""A dataset's mirror: the models and the textures their PLY headers name come along."""
from __future__ import annotations

import numpy as np

from dataset.io import write_json
from dataset.models import models_info_entry, write_models_info
from dataset.ply import write_ply_model
from dataset.remote import mirror_dataset


def test_the_mirror_fetches_each_model_and_the_texture_it_names(tmp_path):
    src = tmp_path / "ds"
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.05
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    (src / "models").mkdir(parents=True)
    write_json(src / "dataset.json", {})
    write_ply_model(src / "models" / "obj_000001.ply", v, f, uv=np.zeros((4, 2)), texture_png_name="obj_000001.png")
    (src / "models" / "obj_000001.png").write_bytes(b"png")
    write_ply_model(src / "models" / "obj_000002.ply", v, f)
    write_models_info(src / "models", {1: models_info_entry(v), 2: models_info_entry(v)})
    root = mirror_dataset(str(src), cache_dir=tmp_path / "cache")
    assert sorted(p.name for p in (root / "models").iterdir()) == [
        "models_info.json", "obj_000001.ply", "obj_000001.png", "obj_000002.ply"]
