"""Contact sheet: assets (rows) x original and texture variants (columns), rendered and captioned.

Each cell is a numpy-rasterised preview of the visual mesh (textures/raster.py) with the texture image inset in
its corner and the (shortened) description underneath, so a person can judge realism at a glance.
"""
from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np

from assets.library import Library
from assets.normalize import load_asset_mesh
from textures.raster import render_mesh
from textures.uv import mesh_uv


def _shorten(text: str, chars: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= chars else text[:chars - 1].rsplit(" ", 1)[0] + "\u2026"


def _texture_image(mesh) -> np.ndarray | None:
    image = getattr(getattr(mesh.visual, "material", None), "image", None)
    return None if image is None else np.asarray(image.convert("RGB"))


def render_asset(lib: Library, key: str, size: int = 256,
                 view_dir=(1.0, -1.3, 0.9)) -> tuple[np.ndarray, np.ndarray | None]:
    """(preview (size, size, 3) uint8, texture image or None) of asset ``key``'s visual mesh."""
    entry = lib.assets[key]
    mesh = load_asset_mesh(lib.path(key, "visual"))
    # trimesh invents a 2x2 grey image for UV meshes without a material: use an image only when the entry has one
    uv, tex = mesh_uv(mesh), (_texture_image(mesh) if entry["files"].get("texture") else None)
    pbr = entry.get("pbr") or {}
    img = render_mesh(mesh.vertices, mesh.faces, uv=uv, texture=tex, normals=mesh.vertex_normals,
                      roughness=float(pbr.get("roughness", 0.5)), metallic=float(pbr.get("metallic", 0.0)),
                      size=size, view_dir=view_dir)
    return img, tex


def contact_sheet(lib: Library | str | Path, keys: Sequence[str] | None, out_png: str | Path, *,
                  max_variants: int = 4, cell_px: int = 220, caption_chars: int = 120,
                  view_dir=(1.0, -1.3, 0.9)) -> Path:
    """Write a PNG of ``keys`` (original assets; a variant key stands for its original; None = all originals).

    Rows: assets; columns: the original, then up to ``max_variants`` texture variants, each captioned with its
    description shortened to ``caption_chars`` characters. Returns ``out_png``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    lib = lib if isinstance(lib, Library) else Library.open(lib)
    rows: list[str] = []
    for k in (keys if keys is not None else lib.keys(originals_only=True)):
        k = lib.assets[k].get("variant_of") or k
        if k not in rows:
            rows.append(k)
    if not rows:
        raise ValueError("contact_sheet: no assets to show")
    columns = [[k] + lib.variants_of(k)[:max_variants] for k in rows]
    n_cols = max(len(c) for c in columns)
    row_px = int(round(cell_px * 1.45))             # render on top, caption below
    # +0.5 px: Agg truncates the size in pixels, and 4.35 in * 100 dpi is 434.999...
    fig = Figure(figsize=((n_cols * cell_px + 0.5) / 100.0, (len(rows) * row_px + 0.5) / 100.0), dpi=100)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(rows), n_cols, hspace=0.05, wspace=0.04, left=0.01, right=0.99, top=0.99,
                            bottom=0.01)
    for r, keys_row in enumerate(columns):
        for c in range(n_cols):
            ax = fig.add_subplot(grid[r, c])
            ax.set_axis_off()
            if c >= len(keys_row):
                continue
            key = keys_row[c]
            entry = lib.assets[key]
            img, tex = render_asset(lib, key, size=cell_px, view_dir=view_dir)
            ax.imshow(img, extent=(0, 1, 0.42, 1.42))
            if tex is not None:
                ax.imshow(tex, extent=(0.72, 1.0, 0.42, 0.70))
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.42)
            if entry.get("variant_of"):
                head = f"{entry['category']} v{entry.get('variant_index', c - 1)} seed {entry.get('seed')}"
                body = _shorten(entry.get("description", ""), caption_chars)
                if entry.get("fallback"):
                    body += f" [fallback: {entry['fallback']}]"
            else:
                head = f"{entry['category']} (original)"
                body = f"key {key}"
            text = head + "\n" + "\n".join(textwrap.wrap(body, width=max(20, int(cell_px / 6.2))))
            ax.text(0.02, 0.40, text, fontsize=6.5, va="top", ha="left", family="DejaVu Sans", wrap=False)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100)
    return out_png
