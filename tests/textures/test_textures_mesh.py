"""UVs (asset or xatlas), the textured OBJ + MTL + PNG writer (trimesh and Blender read it), the preview raster."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from assets.library import Library
from textures import ensure_uv, write_textured_obj
from textures.raster import render_mesh
from assets.normalize import load_asset_mesh as load_mesh
from textures.uv import uv_area

ROUGH, METAL = 0.35, 1.0


def _image(h=32, w=48):
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def _visual(lib_root, category):
    lib = Library.open(lib_root)
    (key,) = [k for k in lib.keys() if lib.assets[k]["category"] == category]
    return lib.path(key, "visual")


def test_asset_uvs_are_kept(tiny_library):
    mesh = load_mesh(_visual(tiny_library, "box"))
    m = ensure_uv(mesh)
    assert m.uv_source == "asset"
    assert np.array_equal(m.uv, np.asarray(mesh.visual.uv))
    assert np.array_equal(m.vertices, np.asarray(mesh.vertices))
    assert abs(uv_area(m.uv, m.faces) - 6 * (0.3 * 0.45)) < 1e-6     # six cells of 0.9/3 x 0.9/2


def test_meshes_without_uvs_are_unwrapped(tiny_library):
    mesh = load_mesh(_visual(tiny_library, "can"))
    assert getattr(mesh.visual, "uv", None) is None
    m = ensure_uv(mesh)
    assert m.uv_source == "xatlas"
    assert m.uv.shape == (len(m.vertices), 2) and len(m.faces) == len(mesh.faces)
    assert m.uv.min() >= 0.0 and m.uv.max() <= 1.0
    assert uv_area(m.uv, m.faces) > 0.2                          # an atlas, not a degenerate map
    # same surface: every new vertex is one of the original vertices
    d = np.linalg.norm(m.vertices[:, None] - np.asarray(mesh.vertices)[None], axis=2).min(axis=1)
    assert d.max() < 1e-6


def test_degenerate_uvs_are_replaced(tiny_library):
    mesh = load_mesh(_visual(tiny_library, "box"))
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.zeros((len(mesh.vertices), 2)))
    assert ensure_uv(mesh).uv_source == "xatlas"


def test_textured_obj_round_trips_through_trimesh(tiny_library, tmp_path):
    m = ensure_uv(load_mesh(_visual(tiny_library, "can")))
    image = _image()
    paths = write_textured_obj(tmp_path / "v" / "visual.obj", m, image, ROUGH, METAL)
    assert {p.name for p in paths.values()} == {"visual.obj", "visual.mtl", "texture.png"}
    back = trimesh.load(paths["obj"], force="mesh", process=False)
    assert len(back.faces) == len(m.faces)
    assert np.allclose(back.vertices, m.vertices, atol=1e-7)
    assert np.allclose(back.visual.uv, m.uv, atol=1e-7)
    assert np.array_equal(np.asarray(back.visual.material.image.convert("RGB")), image)
    mtl = paths["mtl"].read_text()
    assert f"Pr {ROUGH:.4f}" in mtl and f"Pm {METAL:.4f}" in mtl and "map_Kd texture.png" in mtl


def test_preview_raster_samples_the_texture(tiny_library):
    """A square facing the camera, textured with one colour per half: the render shows both colours."""
    v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, :4] = (255, 0, 0)        # left half red (u < 0.5)
    tex[:, 4:] = (0, 0, 255)        # right half blue
    img = render_mesh(v, f, uv=uv, texture=tex, size=64, view_dir=(0, -1, 0), up=(0, 0, 1), roughness=1.0)
    left, right, corner = img[32, 18], img[32, 46], img[1, 1]
    assert left[0] > 150 and left[2] < 40 and right[2] > 150 and right[0] < 40
    assert tuple(corner) == (255, 255, 255)                     # background outside the inscribed square


@pytest.mark.blender
def test_blender_imports_textured_obj(tiny_library, tmp_path):
    bpy = pytest.importorskip("bpy")
    m = ensure_uv(load_mesh(_visual(tiny_library, "can")))
    paths = write_textured_obj(tmp_path / "visual.obj", m, _image(32, 48), ROUGH, METAL)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=str(paths["obj"]))
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    assert len(obj.data.polygons) == len(m.faces)
    assert len(obj.data.uv_layers) == 1
    nodes = obj.active_material.node_tree.nodes
    images = [n.image for n in nodes if n.type == "TEX_IMAGE" and n.image is not None]
    assert len(images) == 1 and tuple(images[0].size) == (48, 32)
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    assert abs(bsdf.inputs["Roughness"].default_value - ROUGH) < 1e-4
    assert abs(bsdf.inputs["Metallic"].default_value - METAL) < 1e-4
