"""PLY headers: one reader (dataset.ply.read_ply_header) for the asset source, the remote fetch and the tools."""
from __future__ import annotations

import numpy as np
import pytest

from dataset.ply import ply_texture_name, read_ply_header, split_ply, write_ply_model
from geometry.errors import DataError


def _tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.05
    return v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_the_header_is_split_plys_and_names_the_texture(tmp_path):
    v, f = _tetrahedron()
    path = write_ply_model(tmp_path / "obj_000001.ply", v, f, uv=np.zeros((4, 2)), texture_png_name="obj_000001.png")
    header = read_ply_header(path)
    assert header == split_ply(path.read_bytes(), path)[0] and header.endswith(b"end_header\n")
    assert ply_texture_name(path) == "obj_000001.png"
    assert ply_texture_name(write_ply_model(tmp_path / "plain.ply", v, f)) is None


def test_a_long_header_is_read_to_its_end(tmp_path):
    """A header past the first 4 KiB (many comments) is read whole, its TextureFile comment included."""
    v, f = _tetrahedron()
    data = write_ply_model(tmp_path / "m.ply", v, f).read_bytes()
    header, body = split_ply(data, "m.ply")
    lines = header.split(b"\n")
    long = b"\n".join(lines[:2] + [b"comment filler %04d" % i for i in range(400)] + [b"comment TextureFile t.png"]
                      + lines[2:])
    assert len(long) > 8192
    (tmp_path / "long.ply").write_bytes(long + body)
    assert read_ply_header(tmp_path / "long.ply") == long
    assert ply_texture_name(tmp_path / "long.ply") == "t.png"


def test_not_a_ply_is_a_data_error(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    with pytest.raises(DataError, match="not a PLY file"):
        read_ply_header(tmp_path / "x.ply")
