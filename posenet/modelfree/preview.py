"""The reconstruction seen from the reference cameras: renders, the colour error, and a preview image.

Renders are ``geometry.render.MeshRenderer``'s with ``ambient=1`` (the vertex colours unshaded, as the reference
images carry their own shading), so a rendered pixel compares directly with the reference pixel.
"""
from __future__ import annotations

import numpy as np

from geometry.render import MeshRenderer
from posenet.modelfree.references import References

__all__ = ["color_error", "preview_image", "render_views"]


def render_views(refs: References, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
                 device: str = "cpu") -> dict[str, np.ndarray]:
    """``{"rgb": (N, H, W, 3) float32 in [0, 1], "mask": (N, H, W) bool, "depth": (N, H, W) float32 m}``: the
    mesh (reference frame, metres; ``colors`` (V, 3) uint8 or None for grey) from every reference camera."""
    h, w = refs.shape
    r = MeshRenderer(device)
    r.add_mesh("recon", vertices, faces, vertex_colors=colors)
    return r.render(["recon"] * len(refs), refs.T_cam_ref, refs.K, w, h, outputs=("rgb", "mask", "depth"),
                    ambient=1.0)


def color_error(refs: References, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                device: str = "cpu") -> float:
    """Median absolute colour error, on [0, 1], over the pixels inside both the reference mask and the rendered
    reconstruction (per pixel: the mean over R, G, B of |rendered - reference|)."""
    out = render_views(refs, vertices, faces, colors, device)
    both = refs.mask & out["mask"]
    if not both.any():
        return float("inf")
    diff = np.abs(out["rgb"] - refs.rgb.astype(np.float32) / 255.0).mean(-1)
    return float(np.median(diff[both]))


def preview_image(refs: References, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                  n_views: int = 4, device: str = "cpu") -> np.ndarray:
    """(H', W', 3) uint8: ``n_views`` reference views (evenly spread over ``refs``) in the top row, the
    reconstruction rendered from the same cameras below, each cropped to the object's box."""
    idx = np.unique(np.linspace(0, len(refs) - 1, min(n_views, len(refs))).round().astype(int))
    sub = refs.subset(idx)
    out = render_views(sub, vertices, faces, colors, device)
    h, w = sub.shape
    tiles_ref, tiles_rec = [], []
    for k in range(len(sub)):
        m = sub.mask[k] | out["mask"][k]
        ys, xs = np.nonzero(m)
        pad = 4
        y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + 1 + pad)
        x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + 1 + pad)
        side = max(y1 - y0, x1 - x0)
        tiles_ref.append(_square(sub.rgb[k, y0:y1, x0:x1], side))
        rec = (out["rgb"][k] * 255).round().astype(np.uint8)
        tiles_rec.append(_square(rec[y0:y1, x0:x1], side))
    size = max(t.shape[0] for t in tiles_ref)
    tiles_ref = [_resize(t, size) for t in tiles_ref]
    tiles_rec = [_resize(t, size) for t in tiles_rec]
    gap = np.full((size, 2, 3), 255, np.uint8)
    row = lambda tiles: np.concatenate(sum(([t, gap] for t in tiles), [])[:-1], axis=1)  # noqa: E731
    top, bottom = row(tiles_ref), row(tiles_rec)
    return np.concatenate([top, np.full((2, top.shape[1], 3), 255, np.uint8), bottom], axis=0)


def _square(img: np.ndarray, side: int) -> np.ndarray:
    out = np.zeros((side, side, 3), np.uint8)
    h, w = img.shape[:2]
    out[(side - h) // 2:(side - h) // 2 + h, (side - w) // 2:(side - w) // 2 + w] = img
    return out


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    from PIL import Image

    if img.shape[0] == size:
        return img
    return np.asarray(Image.fromarray(img).resize((size, size), Image.BILINEAR))
