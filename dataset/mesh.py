"""The one mesh type of the project, :class:`MeshModel` (metres), and its loaders and checks.

* :func:`mesh_model`: a model from arrays (vertices in metres), with its diameter and a content key;
* :func:`load_mesh`: from a ``trimesh.Trimesh``, a mesh file of any format trimesh reads, or a MeshModel;
* :func:`load_bop_model`: a BOP model of a dataset's ``models/`` (PLY in millimetres, converted here by
  :func:`dataset.ply.read_ply`'s reader and :func:`dataset.bop.mm_to_m`), with its texture or vertex colours.

Training (``training.data.meshes.ObjectModels``), evaluation (``dataset.reader.BopDataset.model``) and the
estimator (``inference.load_mesh``) all hold a :class:`MeshModel`; a render backend takes it as it is
(``posenet.render``). Every error is a :class:`geometry.errors.InputError` (``inference.InputError``) that names
the file or argument: a mesh in millimetres fails the scale check with "is it in millimetres?".

Source assets (any unit, any size, before normalization) are loaded by ``assets.normalize.load_asset_mesh``.
"""
from __future__ import annotations

import hashlib
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import ArrayLike
from PIL import Image

from dataset.bop import DatasetError, mm_to_m
from dataset.models import mesh_diameter, model_file_name
from dataset.ply import ply_model_arrays, read_ply
from geometry.errors import InputError, UserError

__all__ = ["MAX_DIAMETER_M", "MIN_DIAMETER_M", "MeshModel", "check_diameter", "check_mesh_read", "load_bop_model",
           "load_mesh", "mesh_model", "reading_mesh_file"]

MIN_DIAMETER_M: float = 0.005
"""Smallest mesh diameter accepted (5 mm); below it the mesh is probably not in metres."""

MAX_DIAMETER_M: float = 3.0
"""Largest mesh diameter accepted (3 m); above it the mesh is probably in millimetres."""


@dataclass(frozen=True, eq=False)
class MeshModel:
    """An object model ready to render, in metres (object frame = the mesh's frame).

    Attributes:
        vertices: (V, 3) float64 metres.
        faces: (F, 3) int64.
        uv: (V, 2) texture coordinates (OBJ convention, v = 1 at the texture's top row) or None.
        texture: (H, W, 3) uint8 or None (needs ``uv``).
        vertex_colors: (V, 3) uint8 or None (ignored when a texture is given).
        diameter: largest vertex distance, metres.
        key: content hash; two models with the same geometry and appearance share a key.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    diameter: float = field(default=0.0)
    key: str = ""

    @property
    def radius(self) -> float:
        """Half the diameter, metres (the unit of normalized xyz maps and of the refiner's ``dt``)."""
        return 0.5 * self.diameter


def mesh_model(vertices: ArrayLike, faces: ArrayLike, uv: ArrayLike | None = None, texture: ArrayLike | None = None,
               vertex_colors: ArrayLike | None = None, check_scale: bool = True, where: str = "mesh",
               diameter: float | None = None) -> MeshModel:
    """A :class:`MeshModel` from arrays in metres; with ``check_scale`` the diameter must lie in [5 mm, 3 m].

    ``diameter`` (metres): the model's known diameter (its ``models_info.json`` entry), which spares the search
    over vertex pairs (:func:`dataset.models.mesh_diameter`, a tenth of a second for a smooth 10k-vertex model);
    None: searched."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: vertices must be finite (V >= 3, 3) metres, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 1 or not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"{where}: faces must be an integer (F >= 1, 3) array of triangles, got {f.dtype} {f.shape}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{where}: face indices must lie in [0, {len(v) - 1}] (V = {len(v)} vertices), "
                         f"got [{f.min()}, {f.max()}]")
    tex = uvs = None
    if texture is not None and uv is not None:  # a texture without coordinates cannot be sampled
        tex = np.ascontiguousarray(np.asarray(texture, dtype=np.uint8)[..., :3])
        uvs = np.asarray(uv, dtype=np.float64)
    cols = None
    if vertex_colors is not None and tex is None:
        c = np.asarray(vertex_colors)
        if c.shape[0] == len(v) and c.ndim == 2 and c.shape[1] in (3, 4):
            cols = (np.clip(c[:, :3], 0, 1) * 255).round().astype(np.uint8) if c.dtype.kind == "f" else c[:, :3].astype(np.uint8)
    diameter = mesh_diameter(v) if diameter is None else float(diameter)
    if check_scale:
        check_diameter(diameter, where)
    h = hashlib.sha1()
    for a in (v, f, uvs, tex, cols):
        h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
    return MeshModel(v, f, uvs, tex, cols, float(diameter), h.hexdigest()[:16])


def check_diameter(diameter: float, where: str = "mesh") -> None:
    """Raise :class:`InputError` unless the diameter (metres) lies in [MIN_DIAMETER_M, MAX_DIAMETER_M]."""
    if diameter > MAX_DIAMETER_M:
        raise InputError(f"{where}: mesh diameter is {diameter:.4g} m — is it in millimetres? scale it by 0.001 "
                         f"(trimesh: mesh.apply_scale(0.001)); meshes must be in metres (accepted diameters "
                         f"{MIN_DIAMETER_M} .. {MAX_DIAMETER_M} m)")
    if diameter < MIN_DIAMETER_M:
        raise InputError(f"{where}: mesh diameter is {diameter:.4g} m — meshes must be in metres (accepted diameters "
                         f"{MIN_DIAMETER_M} .. {MAX_DIAMETER_M} m); is it in another unit, or degenerate?")


@contextmanager
def reading_mesh_file(path: str | os.PathLike, note: str = "") -> Iterator[None]:
    """Turn any error raised while parsing the mesh file ``path`` into an :class:`InputError` naming the
    file (the original exception chained); a :class:`geometry.errors.UserError` passes unchanged.

    A corrupt file can make a parser raise almost anything (ValueError, IndexError, KeyError,
    struct errors, UnicodeDecodeError ...), hence the broad catch. ``note`` is added to the message.
    """
    try:
        yield
    except UserError:
        raise
    except Exception as exc:
        detail = str(exc) if len(str(exc)) <= 300 else str(exc)[:300] + " ..."
        raise InputError(f"mesh file {path} could not be read as a mesh ({type(exc).__name__}: {detail}){note}; "
                         "expected a triangle mesh file (.ply, .obj, .stl, .glb, ...)") from exc


def check_mesh_read(path: str | os.PathLike, vertices: ArrayLike, faces: ArrayLike) -> None:
    """Raise :class:`InputError` naming ``path`` when what was read from it has no vertices or no faces."""
    nv, nf = len(np.asarray(vertices)), len(np.asarray(faces))
    if nv == 0 or nf == 0:
        raise InputError(f"mesh file {path} could not be read as a mesh: it holds {nv} vertices and {nf} faces "
                         "(empty, truncated, or a point cloud); expected a triangle mesh")


def load_mesh(mesh: Any, check_scale: bool = True) -> MeshModel:
    """A :class:`MeshModel` from a ``trimesh.Trimesh`` (metres), a mesh file path (any format trimesh reads),
    a :class:`MeshModel` (returned as it is), or any object with a ``to_mesh_model()`` method returning one (a
    reconstructed ``inference.ModelFreeObject``). Textures and vertex colours are kept.

    A file holds no unit: a BOP ``.ply`` in millimetres fails the scale check with a message saying
    so (read BOP models with :func:`load_bop_model`, which converts). A file that
    cannot be parsed, or holds no triangles, raises :class:`InputError` naming it.
    """
    if callable(getattr(mesh, "to_mesh_model", None)):
        mesh = mesh.to_mesh_model()
    if isinstance(mesh, MeshModel):
        if check_scale:
            check_diameter(mesh.diameter)
        return mesh
    import trimesh

    where = "mesh"
    if isinstance(mesh, (str, os.PathLike)):
        path = Path(mesh)
        if not path.is_file():
            raise InputError(f"mesh file not found: {path}")
        where = f"mesh {path}"
        with reading_mesh_file(path):
            mesh = trimesh.load(path, force="mesh", process=False)
            if not isinstance(mesh, trimesh.Trimesh):  # force="mesh" may still give a point cloud or an empty scene
                raise InputError(f"mesh file {path} could not be read as a mesh: trimesh read a "
                                 f"{type(mesh).__name__}, not a triangle mesh")
            check_mesh_read(path, mesh.vertices, mesh.faces)
            arrays = _trimesh_arrays(mesh)
        return mesh_model(*arrays, check_scale=check_scale, where=where)
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"mesh must be a trimesh.Trimesh (metres), a file path or a dataset.mesh.MeshModel, "
                         f"got {type(mesh).__name__}")
    return mesh_model(*_trimesh_arrays(mesh), check_scale=check_scale, where=where)


def _trimesh_arrays(mesh: Any) -> tuple[np.ndarray, np.ndarray, Any, Any, Any]:
    """``(vertices, faces, uv, texture, vertex_colors)`` of a ``trimesh.Trimesh`` (its visuals read here,
    where a corrupt texture of a file first shows up)."""
    uv = texture = colors = None
    visual = mesh.visual
    if getattr(visual, "kind", None) == "texture" and getattr(visual, "uv", None) is not None:
        image = getattr(visual.material, "image", None) or getattr(visual.material, "baseColorTexture", None)
        if image is not None:
            uv, texture = np.asarray(visual.uv), np.asarray(image.convert("RGB"))
    elif getattr(visual, "kind", None) in ("vertex", "face"):
        colors = np.asarray(visual.vertex_colors)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), uv, texture, colors


def load_bop_model(models_dir: str | os.PathLike, obj_id: int, check_scale: bool = True,
                   diameter: float | None = None) -> MeshModel:
    """A BOP model (PLY in mm, binary or ASCII) as a :class:`MeshModel` in metres, with its texture
    (``comment TextureFile``) or vertex colours when present.

    A file that neither the binary PLY reader nor trimesh can parse (random bytes, truncated, empty,
    no faces) raises :class:`geometry.errors.InputError` naming it, both readers' errors in the message.
    ``check_scale``: the diameter must lie in [5 mm, 3 m]; ``diameter``: the known one, metres (see :func:`mesh_model`).
    """
    path = Path(models_dir) / model_file_name(obj_id)
    if not path.is_file():
        raise DatasetError(f"model file not found: {path}")
    try:
        vert, faces, comments = read_ply(path)
        v, uv, tex_name, colors = ply_model_arrays(vert, comments)
    except Exception as ply_exc:  # ASCII or polygon PLY (or a corrupt one): let trimesh read it
        import trimesh

        with reading_mesh_file(path, note=f"; the binary PLY reader said: {type(ply_exc).__name__}: {ply_exc}"):
            m = trimesh.load(path, force="mesh", process=False)
            if not isinstance(m, trimesh.Trimesh):
                raise ValueError(f"trimesh read a {type(m).__name__}, not a triangle mesh")
            check_mesh_read(path, m.vertices, m.faces)
            colors = np.asarray(m.visual.vertex_colors) if getattr(m.visual, "kind", None) == "vertex" else None
            vertices, faces = np.asarray(m.vertices), np.asarray(m.faces)
        return mesh_model(mm_to_m(vertices), faces, vertex_colors=colors, check_scale=check_scale, where=str(path),
                          diameter=diameter)
    check_mesh_read(path, vert, faces)
    texture = None
    if tex_name and uv is not None:
        tex_path = path.parent / tex_name
        if not tex_path.is_file():
            raise DatasetError(f"{path} names texture {tex_name!r}, but {tex_path} does not exist")
        with Image.open(tex_path) as im:
            texture = np.asarray(im.convert("RGB"), dtype=np.uint8)
        colors = None
    return mesh_model(v, faces, uv if texture is not None else None, texture, colors, check_scale=check_scale,
                      where=str(path), diameter=diameter)
