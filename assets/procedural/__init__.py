"""Procedural generator of everyday objects: seeded, watertight, UV-mapped meshes in metres.

``generate(category, seed)`` draws a few continuous shape parameters from
``np.random.default_rng(seed)`` and builds one closed mesh of plausible real-world size
(largest extent 3-40 cm). Three techniques are used:

* revolved profiles (can, bottle, bowl, cup, plate, vase, wine glass, ball, donut, and the bodies of
  mug, jar, bucket, spray can): a polyline in the (r, z) half-plane swept about +z; the mesh keeps a
  seam-split UV column, u = angle / 2pi and v = normalized arc length along the profile;
* swept rings (box, tray, toothpaste tube, the boards of a book, block bodies): a stack of closed
  2D outlines (rounded rectangles, ellipses) with the same vertex count, u = arc-length fraction
  around the outline, v = normalized arc length along the stack;
* boolean unions for parts that meet (mug handle, jar lid, toy-block studs, bucket bail and lugs,
  spray-can actuator and nozzle, book covers + spine + pages) with manifold3d, the engine behind
  ``trimesh.boolean.union(..., engine="manifold")``, called directly in float64 (trimesh's wrapper
  rounds to float32) and simplified to 1 um so no sliver triangles survive; their UVs come from
  xatlas (``Trimesh.unwrap``).

Hollow containers (cup, bowl, mug, bucket, vase, wine glass, tray) are one closed surface: outer
wall, rim, inner wall, with a real wall thickness (``params["wall"]``); a plate is a closed slab.
Closed containers (jar, bottle, can, spray can) are solid, so every object is a single connected,
watertight component.

Frame: the origin is the axis-aligned bounding-box centre; revolved objects have their axis on +z
(through the origin). Symmetries follow the BOP convention (proper rotations only, 4x4 row-major,
translations in metres; all symmetry axes here pass through the origin, so translations are 0):

* continuous about z for revolved objects whose handle/nozzle does not break it. A ball is
  invariant under every rotation, which BOP cannot express: it is listed as continuous about z
  plus the 180-deg flip about x (the most a BOP entry can say; a consumer that knows the category
  may treat it as fully symmetric). The donut is listed the same way, since its cross-section is
  symmetric in z;
* discrete: the proper rotations of the bounding box that map the mesh onto itself, without the
  identity (box: 180 deg about x, y, z; square-based block: 90/180/270 deg about z, and the flips
  when top and bottom match; bucket and toothpaste tube: 180 deg about z; book: 180 deg about the
  axis across the spine);
* none for the mug and the spray can (handle / nozzle).

Shapes are sized so that unequal extents differ by at least ~8 %, so a near-symmetry never passes
for a symmetry that is not listed.

Layout: ``mesh`` (the toolkit: ring grids, revolves, sweeps, tubes, 2D outlines), ``boolean`` (unions),
``symmetry`` (BOP symmetry groups), and one module per shape family: ``revolved``, ``assembled`` (revolved
bodies with parts joined by a union), ``swept``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

from assets.procedural.assembled import _build_bucket, _build_jar, _build_mug, _build_spray_can
from assets.procedural.mesh import _Shape
from assets.procedural.revolved import (_build_ball, _build_bottle, _build_bowl, _build_can, _build_cup,
                                       _build_donut, _build_plate, _build_vase, _build_wine_glass)
from assets.procedural.swept import _build_block, _build_book, _build_box, _build_tray, _build_tube
from assets.procedural.symmetry import _symmetry_dict

CATEGORIES: tuple[str, ...] = (
    "can", "box", "bottle", "bowl", "mug", "cup", "plate", "jar", "ball", "tube",
    "block", "vase", "wine_glass", "bucket", "tray", "donut", "book", "spray_can",
)


@dataclass(frozen=True)
class ProceduralObject:
    """One generated object.

    mesh: vertices in metres, origin at the bounding-box centre, outward winding; per-vertex UVs in
        ``mesh.visual.uv`` (N, 2) in [0, 1]; vertices are split along UV seams, so merge by
        position to get the watertight geometry.
    category, seed: what ``generate`` was called with.
    params: the sampled shape parameters (floats in metres/radians, ints), JSON-serialisable.
    symmetries: BOP convention, object frame, metres: ``{"symmetries_continuous": [{"axis", "offset"}],
        "symmetries_discrete": [[16 floats, row-major 4x4], ...]}`` (identity not listed).
    name: ``f"{category}_{seed:04d}"``.
    """

    mesh: trimesh.Trimesh
    category: str
    seed: int
    params: dict
    symmetries: dict
    name: str


_BUILDERS: dict[str, Callable[[np.random.Generator], _Shape]] = {
    "can": _build_can, "box": _build_box, "bottle": _build_bottle, "bowl": _build_bowl,
    "mug": _build_mug, "cup": _build_cup, "plate": _build_plate, "jar": _build_jar,
    "ball": _build_ball, "tube": _build_tube, "block": _build_block, "vase": _build_vase,
    "wine_glass": _build_wine_glass, "bucket": _build_bucket, "tray": _build_tray,
    "donut": _build_donut, "book": _build_book, "spray_can": _build_spray_can,
}
assert tuple(_BUILDERS) == CATEGORIES


def _json_params(params: dict) -> dict:
    """Sampled parameters as plain bool / int / float values (JSON-serialisable)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out


def generate(category: str, seed: int) -> ProceduralObject:
    """Build one object of ``category`` from ``np.random.default_rng(seed)``.

    Deterministic: the same (category, seed) gives identical vertices, faces and UVs. Raises
    ValueError for an unknown category (the message lists the valid ones).
    """
    if category not in _BUILDERS:
        raise ValueError(f"procedural: unknown category {category!r}; valid categories: "
                         f"{', '.join(CATEGORIES)}")
    seed = int(seed)
    shape = _BUILDERS[category](np.random.default_rng(seed))
    mesh = shape.mesh
    mesh.vertices = mesh.vertices - mesh.bounds.mean(axis=0)
    return ProceduralObject(mesh=mesh, category=category, seed=seed,
                            params=_json_params(shape.params),
                            symmetries=_symmetry_dict(shape.continuous_z, shape.discrete),
                            name=f"{category}_{seed:04d}")


def builtin_catalogue(n_per_category: int = 13) -> list[tuple[str, int]]:
    """(category, seed) pairs of the built-in set: seeds 0 .. n_per_category - 1 per category."""
    if int(n_per_category) != n_per_category or n_per_category < 0:
        raise ValueError(f"procedural: n_per_category must be a non-negative int, got {n_per_category!r}")
    return [(c, s) for c in CATEGORIES for s in range(int(n_per_category))]
