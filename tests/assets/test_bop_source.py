"""``--source bop:DIR``: a BOP dataset's objects become assets that keep their obj_id, frame, true size,
symmetries and vertex colours, tagged with the dataset's name."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from assets import Library, build_library, list_source
from dataset.models import read_models_info, scale_symmetries
from geometry.errors import ConfigError, DataError

from tests.bop_set import OBJ_IDS, bop_meshes, write_bop_objects


@pytest.fixture(scope="module")
def bop_library(tmp_path_factory):
    root = write_bop_objects(tmp_path_factory.mktemp("bop") / "tinybop")
    lib = tmp_path_factory.mktemp("lib") / "targets"
    summary = build_library(f"bop:{root}", lib, workers=2, progress=False, hull_cache=None)
    assert summary.added == 3 and not summary.rejected, summary.lines()
    return root, Library.open(lib)


def test_bop_objects_keep_obj_id_true_size_frame_and_symmetries(bop_library):
    root, lib = bop_library
    info = read_models_info(root / "models")
    by_id = {e["bop"]["obj_id"]: e for e in lib}
    assert sorted(by_id) == list(OBJ_IDS)
    for obj_id, mesh in bop_meshes().items():
        e = by_id[obj_id]
        assert e["source"] == "bop" and e["bop"]["dataset"] == "tinybop" and e["split"] == "train"
        assert e["bop"]["diameter_m"] == pytest.approx(info[obj_id]["diameter"] / 1000.0, rel=1e-6)
        unit = trimesh.load(lib.path(e["key"], "visual"), force="mesh", process=False)
        # the unit-diameter mesh times the true diameter is the BOP model itself, in its own frame (metres)
        np.testing.assert_allclose(unit.bounds * e["bop"]["diameter_m"], mesh.bounds, atol=2e-6)
        assert e["symmetries"] == scale_symmetries(
            {k: info[obj_id].get(k, []) for k in ("symmetries_continuous", "symmetries_discrete")},
            1.0 / info[obj_id]["diameter"], np.zeros(3))
    assert len(by_id[7]["symmetries"]["symmetries_continuous"]) == 1
    assert len(by_id[12]["symmetries"]["symmetries_discrete"]) == 2
    assert by_id[3]["vertex_colors"] and not by_id[12]["vertex_colors"]
    ell = trimesh.load(lib.path(by_id[3]["key"], "visual"), force="mesh", process=False)
    assert ell.visual.kind == "vertex"  # the look of the model goes into the scenes
    assert ell.visual.vertex_colors[:, :3].std() > 10
    assert np.abs(bop_meshes()[3].bounds.mean(axis=0)).max() > 1e-3  # so the bounds above show the frame is kept


def test_a_rebuild_adds_nothing_and_models_eval_is_its_own_set(bop_library, tmp_path):
    root, lib = bop_library
    again = build_library(f"bop:{root}", lib.root, workers=1, progress=False, hull_cache=None)
    assert again.added == 0 and again.skipped_existing == 3
    write_bop_objects(root, "models_eval")
    assets = list_source(f"bop:{root}", models="models_eval")
    assert [a.bop.obj_id for a in assets] == list(OBJ_IDS) and all("models_eval/" in a.source_id for a in assets)


def test_bad_bop_folders_say_what_is_wrong(tmp_path):
    with pytest.raises(DataError, match="no models_cad/ folder"):
        list_source(f"bop:{write_bop_objects(tmp_path / 'a')}", models="models_cad")
    with pytest.raises(ConfigError, match="--models: expected one of models, models_eval, models_cad"):
        list_source(f"bop:{tmp_path / 'a'}", models="meshes")
    root = write_bop_objects(tmp_path / "b")
    (root / "models" / "obj_000007.ply").unlink()
    with pytest.raises(DataError, match="lists obj_id 7, but .*obj_000007.ply does not exist"):
        list_source(f"bop:{root}")


def test_a_textured_model_offers_the_texture_its_header_names(tmp_path):
    from dataset.ply import write_ply_model

    root = write_bop_objects(tmp_path / "c")
    ply = root / "models" / f"obj_{OBJ_IDS[0]:06d}.ply"
    mesh = trimesh.load(ply, process=False)
    write_ply_model(ply, mesh.vertices / 1000.0, mesh.faces, uv=np.zeros((len(mesh.vertices), 2)),
                    texture_png_name="obj_tex.png")
    assert [a.texture_path for a in list_source(f"bop:{root}")] == [None, None, None]  # named, but no such file
    (root / "models" / "obj_tex.png").write_bytes(b"png")
    assert [a.texture_path for a in list_source(f"bop:{root}")] == [str(root / "models" / "obj_tex.png"), None, None]


def test_a_model_in_metres_is_rejected_naming_the_units(tmp_path):
    root = write_bop_objects(tmp_path / "m")
    path = root / "models" / "models_info.json"
    info = json.loads(path.read_text())
    info["3"]["diameter"] /= 1000.0  # as if the PLY were in metres and models_info in mm
    path.write_text(json.dumps(info))
    summary = build_library(f"bop:{root}", tmp_path / "lib", workers=1, progress=False, hull_cache=None)
    assert summary.added == 2
    (reason,) = summary.rejected.values()
    assert "BOP models are in millimetres" in reason


def test_prepare_assets_cli_with_a_bop_source(tmp_path, capsys):
    from pipelines.prepare_assets import main

    root = write_bop_objects(tmp_path / "cli")
    assert main(["--source", f"bop:{root}", "--assets", str(tmp_path / "lib"), "--workers", "1"]) == 0
    assert "3 added" in capsys.readouterr().out
    assert main(["--source", "builtin", "--assets", str(tmp_path / "x"), "--models", "models_eval"]) == 2
    assert "--models: only for a bop:DIR source" in capsys.readouterr().err
