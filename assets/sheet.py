"""Contact sheet of an asset library: every asset rendered by the project's renderer, captioned.

So a person can see at a glance what a library holds (shapes, textures, categories, splits).
"""
from __future__ import annotations

import colorsys
import zlib
from pathlib import Path

import numpy as np
import trimesh

from assets.library import Library
from dataset.figures import pyplot, save_figure
from geometry.camera import look_at
from geometry.render import MeshRenderer
from geometry.se3 import invert_T
from geometry.errors import DataError


def _category_colour(category: str) -> np.ndarray:
    h = (zlib.crc32(category.encode()) % 360) / 360.0
    return np.array(colorsys.hsv_to_rgb(h, 0.45, 0.9))


def _add(renderer: MeshRenderer, lib: Library, key: str) -> None:
    mesh = trimesh.load(lib.path(key, "visual"), force="mesh", process=False)
    uv = getattr(mesh.visual, "uv", None)
    image = getattr(getattr(mesh.visual, "material", None), "image", None)
    if uv is not None and image is not None and min(image.size) > 4 and lib.assets[key]["files"].get("texture"):
        renderer.add_mesh(key, mesh.vertices, mesh.faces, uv=uv, texture=np.asarray(image.convert("RGB")))
    else:
        colour = np.tile(_category_colour(lib.assets[key]["category"]), (len(mesh.vertices), 1))
        renderer.add_mesh(key, mesh.vertices, mesh.faces, vertex_colors=colour)


def asset_sheet(lib: Library | str | Path, out: str | Path, keys: list[str] | None = None, cell: int = 128,
                columns: int = 12, max_assets: int | None = None) -> Path:
    """Render ``keys`` (default: all, grouped by category) into a captioned grid PNG at ``out``."""
    plt = pyplot()
    lib = lib if isinstance(lib, Library) else Library.open(lib)
    keys = sorted(keys or lib.keys(), key=lambda k: (lib.assets[k]["category"], k))
    keys = keys[:max_assets] if max_assets else keys
    if not keys:
        raise DataError(f"library {lib.root} is empty")
    renderer = MeshRenderer("cpu")
    f = cell * 1.1
    K = np.array([[f, 0, cell / 2 - 0.5], [0, f, cell / 2 - 0.5], [0, 0, 1.0]])
    T_cam_obj = invert_T(look_at(np.array([1.3, -1.5, 1.1]), np.zeros(3)))
    images = []
    for key in keys:
        try:
            _add(renderer, lib, key)
            img = renderer.render([key], T_cam_obj[None], K, cell, cell, outputs=("rgb", "mask"), ambient=0.35)
            rgb = np.where(img["mask"][0][..., None], img["rgb"][0], 1.0)
        except Exception:  # show the failure in place rather than hide the asset
            rgb = np.full((cell, cell, 3), (1.0, 0.8, 0.8))
        images.append(rgb)
        if renderer.has_mesh(key):
            renderer.remove_mesh(key)
    rows = int(np.ceil(len(images) / columns))
    cols = min(columns, len(images))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 1.4, rows * 1.55), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, key, img in zip(axes.ravel(), keys, images):
        e = lib.assets[key]
        ax.imshow(np.clip(img, 0, 1))
        tag = e["category"] + (" (val)" if e.get("split") == "val" else "") + (" *" if e.get("variant_of") else "")
        ax.set_title(tag, fontsize=6)
    counts = lib.categories()
    fig.suptitle(f"{lib.root.name}: {len(lib)} assets, {len(counts)} categories (* texture variant)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, out)
