"""The bulk OBJ readers give the arrays the line parsers gave, and hand anything else back to trimesh."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from assets.decompose import convex_parts_text, read_convex_parts
from dataset.obj import read_obj_objects, read_obj_triangles


@pytest.mark.parametrize("textured", [False, True])
def test_a_trimesh_export_reads_as_trimesh_reads_it(tmp_path, textured):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.37)
    mesh.vertices += np.random.default_rng(0).normal(0.0, 1e-3, mesh.vertices.shape)  # digits that need float64
    if textured:  # "vt" lines and "f v/vt" corners, as the library's textured assets have
        uv = np.random.default_rng(1).random((len(mesh.vertices), 2))
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(np.zeros((4, 4, 3), np.uint8)))
    path = tmp_path / "visual.obj"
    text = trimesh.exchange.obj.export_obj(mesh, include_texture=textured)
    path.write_text(text)
    assert ("vt " in text) == textured
    ref = trimesh.load(path, force="mesh", process=False)
    got = read_obj_triangles(path)
    assert got is not None
    np.testing.assert_array_equal(got[0], np.asarray(ref.vertices))
    np.testing.assert_array_equal(got[1], np.asarray(ref.faces))
    assert got[1].dtype == np.int64 and got[0].dtype == np.float64


@pytest.mark.parametrize("text", [
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\n",              # a polygon
    "v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n",        # vertex colours
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n",                         # relative indices
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",                            # out of range
    "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\no b\nv 0 0 1\nf 1 2 4\n",  # two objects
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n",                     # a line element
    "v 0 0 0\no a\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",                       # a vertex before the object line
])
def test_anything_else_is_left_to_trimesh(tmp_path, text):
    path = tmp_path / "odd.obj"
    path.write_text(text)
    assert read_obj_triangles(path) is None


def test_one_leading_object_line_is_fine(tmp_path):
    path = tmp_path / "one.obj"
    path.write_text("# a comment\no Cube\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    v, f = read_obj_triangles(path)
    np.testing.assert_array_equal(f, [[0, 1, 2]])
    np.testing.assert_array_equal(v, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_convex_parts_read_back_what_was_written(tmp_path):
    parts = [trimesh.creation.box(extents=(0.1, 0.2, 0.3)),
             trimesh.creation.icosphere(subdivisions=1, radius=0.05)]
    parts[1].apply_translation((0.3, 0.0, 0.0))
    path = tmp_path / "convex_parts.obj"
    path.write_text(convex_parts_text(parts))
    got = read_convex_parts(path)
    assert len(got) == 2
    for (v, f), p in zip(got, parts):
        np.testing.assert_allclose(v, p.vertices, atol=1e-9)  # written with 9 significant digits
        np.testing.assert_array_equal(f, p.faces)  # indices within each part


def test_vertices_before_the_first_object_and_objects_without_faces(tmp_path):
    path = tmp_path / "parts.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\no empty\nv 5 5 5\no last\nv 0 0 1\nv 1 0 1\nv 0 1 1\n"
                    "f 5 6 7\n")
    got = read_obj_objects(path)
    assert [f.tolist() for _, f in got] == [[[0, 1, 2]], [[0, 1, 2]]]
    np.testing.assert_array_equal(got[1][0][:, 2], [1, 1, 1])


def test_a_broken_parts_file_names_itself(tmp_path):
    path = tmp_path / "broken.obj"
    path.write_text("o a\nv 0 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="broken.obj"):
        read_obj_objects(path)
