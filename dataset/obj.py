"""Triangle geometry of plain OBJ files, read in bulk: what scene workers need of each library asset.

A paper scene needs the vertices and triangles of some 80 library meshes (the labels' renders) and the convex
parts of most of them (the colliders), each worker reading every new asset once. Line-by-line parsing (ours
before, ``trimesh.load`` with its materials and textures) spends most of that time in Python; here the ``v`` and
``f`` lines are gathered with one regular expression each and converted in one numpy call.
:func:`read_obj_triangles` reads the library's visual meshes (written by trimesh's exporter,
:mod:`assets.asset_folder`) and returns None for anything else, which ``trimesh.load`` then reads;
:func:`read_obj_objects` reads an OBJ of several ``o`` objects (the convex parts, :mod:`assets.decompose`).
Values are what the line parsers gave: vertices parsed to the nearest float64, faces as vertex indices.
"""
from __future__ import annotations

import os
import re

import numpy as np

_V = re.compile(rb"^v (.*)$", re.M)
_F = re.compile(rb"^f (.*)$", re.M)
_O = re.compile(rb"^o .*$\n?", re.M)
_SLASHED = re.compile(rb"/\S*")  # the /vt/vn part of a face corner "v/vt/vn"
_GROUP = re.compile(rb"^[og] ", re.M)
_OTHER = re.compile(rb"^(?:l|p|cstype|curv|surf) ", re.M)  # elements these readers do not take


class _NotPlain(ValueError):
    """A ``v`` or ``f`` line that is not three numbers."""


def _triangles(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64 one-based as written) of the ``v`` and ``f`` lines of
    ``data``; raises _NotPlain unless each has exactly three entries."""
    v_lines, f_lines = _V.findall(data), _F.findall(data)
    f = b" ".join(f_lines)
    try:
        vertices = np.array(b" ".join(v_lines).split(), dtype=np.float64)
        faces = np.array((_SLASHED.sub(b"", f) if b"/" in f else f).split(), dtype=np.int64)
    except ValueError as exc:
        raise _NotPlain(str(exc)) from exc
    if vertices.size != 3 * len(v_lines) or faces.size != 3 * len(f_lines):
        raise _NotPlain("a v or f line without exactly three entries")
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def read_obj_triangles(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3) float64, faces (F, 3) int64, zero-based) of an OBJ of ``v x y z`` and triangle ``f`` lines
    (``vt``, ``vn``, ``mtllib``, ``usemtl``, ``s`` and comment lines are skipped, and one ``o`` or ``g`` line
    before the first vertex): the arrays ``trimesh.load(path, force="mesh", process=False)`` gives. None when the
    file holds anything else (several objects or groups, vertex colours, polygons, negative or out-of-range
    indices, lines), which trimesh then reads."""
    with open(path, "rb") as fh:
        data = fh.read()
    groups = [m.start() for m in _GROUP.finditer(data)]
    first_v = _V.search(data)
    if len(groups) > 1 or (groups and first_v and first_v.start() < groups[0]) or _OTHER.search(data):
        return None
    try:
        vertices, faces = _triangles(data)
    except _NotPlain:
        return None
    if not len(faces) or faces.min() < 1 or faces.max() > len(vertices):
        return None
    return vertices, faces - 1


def read_obj_objects(path: str | os.PathLike) -> list[tuple[np.ndarray, np.ndarray]]:
    """(vertices (V, 3) float64, faces (F, 3) int64, zero-based within the object) of each ``o`` object of a
    triangle OBJ, in file order; vertices before the first ``o`` line form an object of their own, and objects
    without faces are left out. Raises ValueError (naming the file) for a ``v`` or ``f`` line that is not three
    entries."""
    with open(path, "rb") as fh:
        data = fh.read()
    out, offset = [], 0
    for chunk in _O.split(data):
        try:
            vertices, faces = _triangles(chunk)
        except _NotPlain as exc:
            raise ValueError(f"{path}: not an OBJ of triangles ({exc})") from exc
        if len(faces):
            out.append((vertices, faces - 1 - offset))
        offset += len(vertices)
    return out
