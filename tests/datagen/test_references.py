"""Reference views made with Blender (``pipelines/make_references.py``): the folder, its frame, and (slow) a
full-size reconstruction of a built-in object scored against the true mesh with the issue's thresholds."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from dataset.models import mesh_diameter
from geometry.camera import depth_to_xyz
from geometry.se3 import invert_T, transform_points
from posenet.modelfree import chamfer, color_error, read_references

pytestmark = pytest.mark.blender

TINY = ["image.width=128", "image.height=96", "render.samples=4", "render.denoise=false"]


@pytest.fixture(scope="module")
def mug_key(tiny_library):
    from assets import Library

    lib = Library.open(tiny_library)
    return next(k for k in lib.keys() if lib.assets[k]["category"] == "mug")


@pytest.fixture(scope="module")
def references(tiny_library, mug_key, tmp_path_factory):
    from pipelines import make_references

    out = tmp_path_factory.mktemp("refs") / "mug"
    rc = make_references.main(["--assets", str(tiny_library), "--asset", mug_key, "--views", "8", "--out", str(out),
                               "--size", "0.12", *TINY])
    assert rc == 0
    return out


def test_reference_folder(references, mug_key):
    info = json.loads((references / "references.json").read_text())
    assert info["asset_key"] == mug_key and len(info["views"]) == 8
    refs = read_references(references)  # checked: masks, depth, poses agree
    assert len(refs) == 8 and refs.shape == (96, 128)
    # the object fills about FILL of the short side in every view
    heights = [np.ptp(np.nonzero(m.any(1))[0]) for m in refs.mask]
    assert 0.25 * 96 < np.median(heights) < 0.9 * 96


def test_depth_lands_on_the_true_model(references):
    """The poses are in the frame of true_model.ply: masked depth back-projected through them lies on it."""
    from trimesh.proximity import closest_point

    refs = read_references(references)
    true = trimesh.load(references / "true_model.ply", force="mesh", process=False)
    assert mesh_diameter(np.asarray(true.vertices)) == pytest.approx(json.loads(
        (references / "references.json").read_text())["diameter_m"], rel=1e-6)
    for n in range(len(refs)):
        xyz = depth_to_xyz(refs.depth[n], refs.K[n])[refs.mask[n] & (refs.depth[n] > 0)]
        pts = transform_points(invert_T(refs.T_cam_ref[n]), xyz[:: max(1, len(xyz) // 300)])
        _, d, _ = closest_point(true, pts)
        assert np.median(d) < 0.001, (n, np.median(d))


def test_bad_asset_is_a_user_error(tiny_library, tmp_path, capsys):
    from pipelines import make_references

    rc = make_references.main(["--assets", str(tiny_library), "--asset", "nope", "--out", str(tmp_path / "r")])
    assert rc == 2
    assert "'nope' is not in the library" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
@pytest.mark.timeout(7200)  # Blender, then the field: minutes on 2 idle cores, far more on a shared machine
def test_full_size_reconstruction_meets_the_thresholds(tiny_library, mug_key, tmp_path):
    """16 views at 320x240 of a built-in mug, the default field: Chamfer < 2 % of the diameter, diameter within 3 %,
    median colour error < 0.1 (the issue's "Done means")."""
    from pipelines import make_references, reconstruct
    from inference import ModelFreeObject

    refs_dir, out = tmp_path / "refs", tmp_path / "recon"
    assert make_references.main(["--assets", str(tiny_library), "--asset", mug_key, "--views", "16", "--out",
                                 str(refs_dir), "image.width=320", "image.height=240"]) == 0
    assert reconstruct.main(["--refs", str(refs_dir), "--out", str(out)]) == 0
    obj = ModelFreeObject.load(out)
    true = trimesh.load(refs_dir / "true_model.ply", force="mesh", process=False)
    d_true = mesh_diameter(np.asarray(true.vertices))
    cd = chamfer(obj.mesh.vertices, obj.mesh.faces, np.asarray(true.vertices), np.asarray(true.faces))
    assert cd < 0.02 * d_true, (cd, d_true)
    assert abs(obj.diameter - d_true) < 0.03 * d_true, (obj.diameter, d_true)
    refs = read_references(refs_dir)
    assert color_error(refs, obj.mesh.vertices, obj.mesh.faces, obj.mesh.vertex_colors) < 0.1
    assert (out / "preview.png").is_file() and (out / "models" / "models_info.json").is_file()
