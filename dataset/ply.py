"""BOP model meshes: PLY files in millimetres, read (binary or ASCII) and written (binary), in metres in memory.

PLY layout written (binary little-endian)::

    comment TextureFile NAME            only when a texture is given (the BOP convention)
    element vertex V: float x y z (mm), float nx ny nz, [float texture_u texture_v], [uchar red green blue]
    element face F:   list uchar int vertex_indices (triangles)

``texture_u``/``texture_v`` are passed through as given (the OBJ convention: v = 0 at the image's bottom row).
:func:`read_ply_model` and :func:`dataset.mesh.load_bop_model` give metres; :func:`read_ply` gives the values as
stored.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dataset.io import atomic_path
from geometry.errors import DataError
from geometry.normals import vertex_normals

__all__ = ["ply_comments", "ply_model_arrays", "ply_texture_name", "read_ply", "read_ply_header", "read_ply_model",
           "split_ply", "texture_file_name", "write_ply_model"]

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def write_ply_model(path: str | os.PathLike, vertices_m: np.ndarray, faces: np.ndarray,
                    uv: np.ndarray | None = None, texture_png_name: str | None = None,
                    vertex_colors: np.ndarray | None = None) -> Path:
    """Write a BOP model: vertices (V, 3) metres -> mm, faces (F, 3) int, optional per-vertex ``uv`` (V, 2)
    with ``texture_png_name`` (file name beside the PLY, written as ``comment TextureFile``), optional
    ``vertex_colors`` (V, 3) uint8. Normals are computed per vertex. Atomic; returns ``path``.
    """
    path = Path(path)
    v = np.asarray(vertices_m, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"{path.name}: vertices_m must be (V, 3) with V > 0, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{path.name}: faces must be (F, 3) integers (triangles), got {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{path.name}: face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    if texture_png_name is not None and uv is None:
        raise ValueError(f"{path.name}: texture_png_name {texture_png_name!r} given without uv")
    if texture_png_name is not None and ("\n" in texture_png_name or not texture_png_name.strip()):
        raise ValueError(f"{path.name}: texture_png_name must be a plain file name, got {texture_png_name!r}")

    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape != (len(v), 2):
            raise ValueError(f"{path.name}: uv must be ({len(v)}, 2) per vertex, got {uv.shape}")
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
    if vertex_colors is not None:
        vertex_colors = np.asarray(vertex_colors)
        if vertex_colors.shape != (len(v), 3) or vertex_colors.dtype != np.uint8:
            raise ValueError(f"{path.name}: vertex_colors must be ({len(v)}, 3) uint8, "
                             f"got {vertex_colors.shape} {vertex_colors.dtype}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]

    vert = np.empty(len(v), dtype=fields)
    for i, name in enumerate("xyz"):
        vert[name] = v[:, i] * 1000.0
    normals = vertex_normals(v, f)
    for i, name in enumerate(("nx", "ny", "nz")):
        vert[name] = normals[:, i]
    if uv is not None:
        vert["texture_u"], vert["texture_v"] = uv[:, 0], uv[:, 1]
    if vertex_colors is not None:
        for i, name in enumerate(("red", "green", "blue")):
            vert[name] = vertex_colors[:, i]
    face = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face["n"] = 3
    face["idx"] = f

    header = ["ply", "format binary_little_endian 1.0"]
    if texture_png_name is not None:
        header.append(f"comment TextureFile {texture_png_name}")
    header.append(f"element vertex {len(v)}")
    header += [f"property {'uchar' if dt == 'u1' else 'float'} {name}" for name, dt in fields]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vert.tobytes())
            fh.write(face.tobytes())
    return path


def split_ply(data: bytes, path: str | os.PathLike) -> tuple[bytes, bytes]:
    """(header up to and including its ``end_header`` line, body) of a PLY file's bytes; ``path`` names the file
    in the error."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    cut = data.index(b"\n", end) + 1
    return data[:cut], data[cut:]


def read_ply_header(path: str | os.PathLike) -> bytes:
    """A PLY file's header, up to and including its ``end_header`` line (as :func:`split_ply` cuts it), read
    without the body, which may be megabytes."""
    path = Path(path)
    data = b""
    with open(path, "rb") as f:
        while chunk := f.read(4096):
            data += chunk
            end = data.find(b"end_header")
            if end >= 0 and b"\n" in data[end:]:
                break
    return split_ply(data, path)[0]


def ply_texture_name(path: str | os.PathLike) -> str | None:
    """The texture file a PLY file's header names (``comment TextureFile NAME``, BOP's convention), or None."""
    return texture_file_name(ply_comments(read_ply_header(path)))


def ply_comments(header: bytes) -> list[str]:
    """The text of a PLY header's ``comment`` and ``obj_info`` lines (``comment TextureFile a.png`` gives
    ``TextureFile a.png``)."""
    comments = []
    for line in header.decode("ascii", errors="replace").splitlines()[1:]:
        words = line.split()
        if words and words[0] in ("comment", "obj_info"):
            comments.append(line.split(None, 1)[1] if len(words) > 1 else "")
    return comments


def texture_file_name(comments: list[str]) -> str | None:
    """The texture file a BOP PLY names (``comment TextureFile NAME``, of :func:`ply_comments`), or None."""
    return next((c.split(None, 1)[1].strip() for c in comments
                 if c.startswith("TextureFile") and len(c.split(None, 1)) > 1), None)


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read a triangle PLY, binary or ASCII (some BOP datasets' models, e.g. T-LESS's, are ASCII): (vertex
    structured array with the file's properties, faces (F, 3) int64, header comments). Values are as stored (mm
    for BOP models)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PLY file not found: {path}")
    data = path.read_bytes()
    header, _ = split_ply(data, path)
    body = len(header)
    endian, comments, elements = "<", ply_comments(header), []
    for line in header.decode("ascii", errors="replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] == "end_header":
            continue
        if words[0] == "format":
            if words[1] not in ("binary_little_endian", "binary_big_endian", "ascii"):
                raise DataError(f"{path}: unknown PLY format {words[1]!r} (expected ascii or binary)")
            endian = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "ascii"}[words[1]]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            elements[-1][2].append(words[1:])
    if endian == "ascii":
        return (*_read_ascii_elements(path, data[body:], elements), comments)
    offset = body
    vertices, faces = None, None
    for name, count, props in elements:
        dtype = _element_dtype(path, name, props, endian)
        arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        offset += dtype.itemsize * count
        if name == "vertex":
            vertices = arr
        elif name == "face":
            list_field = next(p[-1] for p in props if p[0] == "list")
            if count and (arr[f"{list_field}_n"] != 3).any():
                raise DataError(f"{path}: only triangle faces are read here")
            faces = arr[list_field].astype(np.int64)
    if vertices is None or faces is None:
        raise DataError(f"{path}: PLY lacks a 'vertex' or 'face' element")
    return vertices, faces, comments


def _read_ascii_elements(path: Path, body: bytes, elements: list) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces (F, 3) int64) of an ASCII PLY's body: one line per element, in header order; a face line
    starts with its vertex count (3) and indices."""
    rows = body.decode("ascii", errors="replace").splitlines()
    pos, vertices, faces = 0, None, None
    for name, count, props in elements:
        lines = rows[pos:pos + count]
        pos += count
        if len(lines) < count:
            raise DataError(f"{path}: the ASCII body ends inside element {name!r} ({len(lines)} of {count} lines)")
        if name == "vertex":
            if any(p[0] == "list" for p in props):
                raise DataError(f"{path}: a list property in the vertex element is not read here")
            try:
                values = np.array([line.split()[:len(props)] for line in lines], dtype=np.float64).reshape(count, -1)
            except ValueError as exc:
                raise DataError(f"{path}: bad vertex line ({exc})") from None
            vertices = np.empty(count, dtype=_element_dtype(path, name, props, "<"))
            for i, p in enumerate(props):
                vertices[p[1]] = values[:, i]
        elif name == "face":
            if not props or props[0][0] != "list":
                raise DataError(f"{path}: the face element's first property must be its vertex index list")
            try:
                values = np.array([line.split()[:4] for line in lines], dtype=np.int64).reshape(count, -1)
            except ValueError as exc:
                raise DataError(f"{path}: bad face line (only triangles are read here; {exc})") from None
            if count and (values.shape[1] != 4 or (values[:, 0] != 3).any()):
                raise DataError(f"{path}: only triangle faces are read here")
            faces = values[:, 1:4]
    if vertices is None or faces is None:
        raise DataError(f"{path}: PLY lacks a 'vertex' or 'face' element")
    return vertices, faces


def _element_dtype(path: Path, name: str, props: list[list[str]], endian: str) -> np.dtype:
    """Structured dtype of one element; a list property is read as a fixed-length triangle list."""
    fields = []
    for p in props:
        if p[0] == "list":
            fields += [(f"{p[3]}_n", endian + _ply_type(path, p[1])), (p[3], endian + _ply_type(path, p[2]), (3,))]
        else:
            fields.append((p[1], endian + _ply_type(path, p[0])))
    return np.dtype(fields)


def _ply_type(path: Path, name: str) -> str:
    if name not in _PLY_TYPES:
        raise DataError(f"{path}: unknown PLY property type {name!r}")
    return _PLY_TYPES[name]


def ply_model_arrays(vert: np.ndarray, comments: list[str]) -> tuple[np.ndarray, np.ndarray | None, str | None,
                                                                    np.ndarray | None]:
    """(vertices (V, 3) metres, uv (V, 2) or None, texture file name or None, vertex colours (V, 3) uint8 or
    None) of a BOP PLY's vertex element and header comments (as :func:`read_ply` returns them)."""
    names = vert.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise DataError(f"the PLY's vertices lack x, y, z (they have {list(names)})")
    v = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64) / 1000.0
    uv = (np.stack([vert["texture_u"], vert["texture_v"]], axis=1).astype(np.float64)
          if "texture_u" in names and "texture_v" in names else None)
    texture = texture_file_name(comments)
    colors = (np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.uint8)
              if all(c in names for c in ("red", "green", "blue")) else None)
    return v, uv, texture, colors


def read_ply_model(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str | None]:
    """(vertices (V, 3) metres, faces (F, 3) int64, uv (V, 2) or None, texture file name or None) of a BOP PLY.

    For a model with its texture image and vertex colours loaded, see :func:`dataset.mesh.load_bop_model`.
    """
    vert, faces, comments = read_ply(path)
    v, uv, texture, _ = ply_model_arrays(vert, comments)
    return v, faces, uv, texture
