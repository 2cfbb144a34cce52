"""BOP ``models/``: PLY meshes in millimetres, ``models_info.json``, object sizes and symmetries.

PLY layout written (binary little-endian)::

    comment TextureFile NAME            only when a texture is given (the BOP convention)
    element vertex V: float x y z (mm), float nx ny nz, [float texture_u texture_v], [uchar red green blue]
    element face F:   list uchar int vertex_indices (triangles)

``texture_u``/``texture_v`` are passed through as given (the OBJ convention: v = 0 at the image's bottom row).
In memory everything is metres; the mm conversion of models lives here only: :func:`read_ply_model` and
:func:`dataset.mesh.load_bop_model` give metres, :func:`model_info` reads a ``models_info.json`` entry as
metres (:class:`ModelInfo`), :func:`models_info_entry` writes one in mm.

One diameter (:func:`mesh_diameter`, the largest vertex distance) serves the asset normalizer's unit
diameter, ``models_info.json`` and :class:`dataset.mesh.MeshModel`; one function expands symmetries into
rotations (:func:`symmetry_rotations`, one density parameter ``continuous_steps``) for training, evaluation
and the estimator, on top of :func:`geometry.metrics.symmetry_transforms` (BOP's expansion, in metres:
:func:`model_symmetry_transforms` reads an entry's millimetres).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from dataset.io import atomic_path, read_json, write_json
from dataset.layout import MODELS_INFO, model_file_name
from geometry.errors import DataError
from geometry.metrics import BOP_MAX_SYM_DISC_STEP, symmetry_transforms

__all__ = ["BOP_INFO_KEYS", "MODELS_INFO", "ModelInfo", "mesh_diameter", "model_file_name", "model_info",
           "model_symmetry_transforms", "models_info_entry", "ply_comments", "ply_model_arrays", "read_model_infos",
           "read_models_info", "read_ply", "read_ply_model", "scale_symmetries", "split_ply", "symmetry_rotations",
           "texture_file_name", "vertex_normals", "write_models_info", "write_ply_model"]

BOP_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z",
                 "symmetries_continuous", "symmetries_discrete")

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


# ---------------------------------------------------------------- PLY

def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: area-weighted sum of the incident faces' normals (counter-clockwise = outward).

    A vertex touched by no face (or only degenerate ones) gets (0, 0, 0).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], face_n)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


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


# ---------------------------------------------------------------- models_info

def mesh_diameter(vertices: np.ndarray, block: int = 2048) -> float:
    """Largest distance between two vertices (same units as ``vertices``), searched over convex hull vertices."""
    v = np.unique(np.asarray(vertices, dtype=np.float64), axis=0)
    if len(v) < 2:
        return 0.0
    if len(v) > 4:
        try:
            v = v[ConvexHull(v).vertices]
        except QhullError:  # flat or degenerate: joggle so qhull accepts it; the indices stay exact points
            v = v[ConvexHull(v, qhull_options="QJ").vertices]
    best = 0.0
    for s in range(0, len(v), block):  # blocked so a large hull never needs an (h, h) matrix
        d = np.linalg.norm(v[s:s + block, None, :] - v[None, :, :], axis=-1)
        best = max(best, float(d.max()))
    return best


def models_info_entry(vertices_m: np.ndarray, symmetries: Mapping[str, Any] | None = None,
                      extras: Mapping[str, Any] | None = None) -> dict:
    """A BOP ``models_info.json`` entry in mm for a model with vertices (V, 3) in metres.

    ``symmetries`` in the BOP convention, object frame of these vertices, metres:
    ``{"symmetries_continuous": [{"axis": [3], "offset": [3] m}], "symmetries_discrete": [16 floats or (4, 4)]}``
    (either key optional); the output keeps a key only when it has entries, as BOP does, with offsets and
    translations in mm. ``extras`` (asset key, category, variant, source, ...) are merged in and may not
    reuse a BOP key.
    """
    v = np.asarray(vertices_m, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices_m must be (V, 3) with V > 0, got {v.shape}")
    mm = v * 1000.0
    lo, hi = mm.min(axis=0), mm.max(axis=0)
    entry: dict[str, Any] = {"diameter": mesh_diameter(mm)}
    for i, axis in enumerate("xyz"):
        entry[f"min_{axis}"] = float(lo[i])
    for i, axis in enumerate("xyz"):
        entry[f"size_{axis}"] = float(hi[i] - lo[i])
    entry.update(_symmetries_mm(symmetries or {}))
    for key, value in (extras or {}).items():
        if key in BOP_INFO_KEYS:
            raise ValueError(f"models_info extras may not set the BOP key {key!r}")
        entry[key] = _plain(value)
    return entry


def _symmetries_mm(sym: Mapping[str, Any]) -> dict:
    unknown = set(sym) - {"symmetries_continuous", "symmetries_discrete"}
    if unknown:
        raise ValueError(f"symmetries has unknown keys {sorted(unknown)}; expected symmetries_continuous/_discrete")
    out: dict[str, Any] = {}
    cont = []
    for i, s in enumerate(sym.get("symmetries_continuous") or []):
        if "axis" not in s:
            raise ValueError(f"symmetries_continuous[{i}] lacks field 'axis'")
        axis = np.asarray(s["axis"], dtype=np.float64)
        offset = np.asarray(s.get("offset", [0.0, 0.0, 0.0]), dtype=np.float64)
        if axis.shape != (3,) or offset.shape != (3,) or np.linalg.norm(axis) == 0:
            raise ValueError(f"symmetries_continuous[{i}]: axis must be a non-zero 3-vector and offset a 3-vector")
        cont.append({"axis": axis.tolist(), "offset": (offset * 1000.0).tolist()})
    disc = []
    for i, s in enumerate(sym.get("symmetries_discrete") or []):
        T = np.asarray(s, dtype=np.float64).reshape(-1)
        if T.shape != (16,):
            raise ValueError(f"symmetries_discrete[{i}] must be 16 floats (row-major 4x4), got {T.size}")
        T = T.reshape(4, 4)
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError(f"symmetries_discrete[{i}] is not a rigid transform (orthonormal R, last row 0 0 0 1)")
        T = T.copy()
        T[:3, 3] *= 1000.0
        disc.append(T.reshape(-1).tolist())
    if cont:
        out["symmetries_continuous"] = cont
    if disc:
        out["symmetries_discrete"] = disc
    return out


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy arrays and scalars to lists and Python numbers, recursively."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def write_models_info(models_dir: str | os.PathLike, entries: Mapping[int, dict]) -> Path:
    """Write ``models_dir/models_info.json`` atomically, keys as strings of the obj ids in ascending order."""
    path = Path(models_dir) / MODELS_INFO
    write_json(path, {str(int(k)): _plain(entries[k]) for k in sorted(entries, key=int)})
    return path


def read_models_info(models_dir: str | os.PathLike) -> dict[int, dict]:
    """``models_info.json`` keyed by int obj id."""
    data = read_json(Path(models_dir) / MODELS_INFO, "models_info.json")
    return {int(k): v for k, v in data.items()}


def model_info(entry: Mapping[str, Any]) -> "ModelInfo":
    """A ``models_info.json`` entry (mm) as :class:`ModelInfo` (metres)."""
    try:
        lo = np.array([entry[f"min_{a}"] for a in "xyz"], dtype=np.float64) / 1000.0
        size = np.array([entry[f"size_{a}"] for a in "xyz"], dtype=np.float64) / 1000.0
        diameter = float(entry["diameter"]) / 1000.0
    except KeyError as exc:
        raise DataError(f"models_info entry lacks field {exc.args[0]!r} (has {sorted(entry)})") from None
    return ModelInfo(diameter=diameter, box_min=lo, box_size=size, entry=dict(entry))


@dataclass(frozen=True, eq=False)
class ModelInfo:
    """One ``models_info.json`` entry in metres.

    Attributes:
        diameter: largest vertex distance, metres (``radius`` = half of it: the unit of normalized xyz maps
            and of the refiner's ``dt``).
        box_min, box_size: (3,) the axis-aligned bounding box in the object frame, metres.
        entry: the entry as stored (BOP, mm), with our extras (asset key, category, ...).
    """

    diameter: float
    box_min: np.ndarray
    box_size: np.ndarray
    entry: dict

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    def box_corners(self) -> np.ndarray:
        """(8, 3) corners of the box in metres, object frame; bit k of the index = max on axis k."""
        bits = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64)
        return self.box_min + bits * self.box_size

    def symmetries(self, continuous_steps: int) -> np.ndarray:
        """:func:`symmetry_rotations` of this entry."""
        return symmetry_rotations(self.entry, continuous_steps)


def read_model_infos(models_dir: str | os.PathLike) -> dict[int, ModelInfo]:
    """``models_info.json`` of ``models_dir`` read as metres, keyed by int obj id."""
    return {obj_id: model_info(e) for obj_id, e in read_models_info(models_dir).items()}


# ---------------------------------------------------------------- symmetries

def symmetry_rotations(entry: Mapping[str, Any], continuous_steps: int) -> np.ndarray:
    """Object-frame symmetry rotations (S, 3, 3) of a BOP ``models_info.json`` entry, the identity first.

    ``symmetries_discrete`` give their rotation parts; a continuous symmetry is sampled at ``continuous_steps``
    angles ``360 k / continuous_steps`` degrees (k = 0 .. continuous_steps - 1), and every product with the
    discrete ones is included. Only rotations (offsets of an axis move points, not orientations). An entry
    without symmetries gives the identity alone, (1, 3, 3). The expansion is BOP's
    (:func:`geometry.metrics.symmetry_transforms`), with its step set so that it draws exactly
    ``continuous_steps`` angles.
    """
    n = int(continuous_steps)
    if n < 1 or n != continuous_steps:
        raise ValueError(f"continuous_steps must be an integer >= 1, got {continuous_steps!r}")
    # ceil(pi / step) angles: a step of pi / (n - 0.5) gives n exactly, where pi / n may round up to n + 1
    return symmetry_transforms(_symmetries_m(entry), max_sym_disc_step=np.pi / (n - 0.5))[:, :3, :3]


def model_symmetry_transforms(entry: Mapping[str, Any], max_sym_disc_step: float = BOP_MAX_SYM_DISC_STEP) -> np.ndarray:
    """BOP's symmetry transforms (S, 4, 4), metres, of a ``models_info.json`` entry (mm): its symmetries read as
    metres and expanded by :func:`geometry.metrics.symmetry_transforms` (the identity first). As in BOP's
    toolkit, an entry with continuous symmetries must carry its positive ``diameter``."""
    if entry.get("symmetries_continuous") and not ("diameter" in entry and float(entry["diameter"]) > 0):
        raise ValueError("models_info entry with symmetries_continuous needs a positive 'diameter' (mm)")
    return symmetry_transforms(_symmetries_m(entry), max_sym_disc_step)


def _symmetries_m(entry: Mapping[str, Any]) -> dict[str, list]:
    """The symmetries of a ``models_info.json`` entry with their translations and offsets in metres (the values
    are checked by :func:`geometry.metrics.symmetry_transforms`; a malformed one is passed on as it is)."""
    disc = []
    for flat in entry.get("symmetries_discrete") or []:
        T = np.asarray(flat, dtype=np.float64).reshape(-1)
        if T.size == 16:
            T = T.reshape(4, 4).copy()
            T[:3, 3] /= 1000.0  # mm -> m
        disc.append(T)
    cont = []
    for sym in entry.get("symmetries_continuous") or []:
        sym = dict(sym)
        if "offset" in sym:
            sym["offset"] = np.asarray(sym["offset"], dtype=np.float64) / 1000.0
        cont.append(sym)
    return {"symmetries_discrete": disc, "symmetries_continuous": cont}


def scale_symmetries(sym: Mapping[str, Any], scale: float, shift: np.ndarray) -> dict:
    """BOP symmetries (metres, object frame) expressed after ``x -> (x + shift) * scale`` (a normalization of
    the mesh, or the scaling of a unit-diameter asset to an object's size)."""
    out: dict[str, list] = {"symmetries_continuous": [], "symmetries_discrete": []}
    for s in sym.get("symmetries_continuous", []):
        offset = (np.asarray(s.get("offset", [0, 0, 0]), float) + shift) * scale
        out["symmetries_continuous"].append({"axis": [float(a) for a in s["axis"]], "offset": offset.tolist()})
    for flat in sym.get("symmetries_discrete", []):
        T = np.asarray(flat, float).reshape(4, 4)
        # conjugate by the similarity S: x' = scale*(x+shift); S T S^-1 keeps R and maps t accordingly
        R, t = T[:3, :3], T[:3, 3]
        t_new = scale * (t + shift - R @ shift)
        T2 = np.eye(4)
        T2[:3, :3], T2[:3, 3] = R, t_new
        out["symmetries_discrete"].append(T2.reshape(-1).tolist())
    return out
