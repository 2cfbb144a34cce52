"""Tileable 2D noise and pattern fields on the UV square, for procedural textures.

Every field is a float32 array of shape (H, W) sampled at pixel centres; u runs left to right, v bottom to top
(image row 0 is v close to 1, as in OBJ texture coordinates). All fields are periodic in u and v with period 1,
so textures tile seamlessly across the UV square's borders. Randomness comes only from the ``rng`` argument.
"""
from __future__ import annotations

import numpy as np


def uv_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v), each (H, W) float32 in (0, 1), at pixel centres; row 0 is the top of the image (v near 1)."""
    u = (np.arange(w, dtype=np.float32) + 0.5) / w
    v = 1.0 - (np.arange(h, dtype=np.float32) + 0.5) / h
    return np.broadcast_to(u[None, :], (h, w)), np.broadcast_to(v[:, None], (h, w))


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6 - 15) + 10)


def value_noise(h: int, w: int, period: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Smooth value noise in [0, 1] on a random lattice of ``period`` = (cells along u, cells along v)."""
    pu, pv = int(period[0]), int(period[1])
    lattice = rng.random((pv, pu), dtype=np.float32)
    x = (np.arange(w, dtype=np.float32) + 0.5) / w * pu
    y = (np.arange(h, dtype=np.float32) + 0.5) / h * pv
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = _fade(x - x0)[None, :]
    fy = _fade(y - y0)[:, None]
    x0, x1 = x0 % pu, (x0 + 1) % pu
    y0, y1 = y0 % pv, (y0 + 1) % pv
    a = lattice[np.ix_(y0, x0)]
    b = lattice[np.ix_(y0, x1)]
    c = lattice[np.ix_(y1, x0)]
    d = lattice[np.ix_(y1, x1)]
    top = a + (b - a) * fx
    bottom = c + (d - c) * fx
    return (top + (bottom - top) * fy).astype(np.float32)


def fbm(h: int, w: int, rng: np.random.Generator, base_period: int = 4, octaves: int = 5, gain: float = 0.5,
        aspect: tuple[int, int] = (1, 1)) -> np.ndarray:
    """Fractal Brownian motion, standardised to zero mean and unit standard deviation.

    ``aspect`` multiplies the lattice period along (u, v): (1, 16) gives streaks running along u.
    """
    out = np.zeros((h, w), dtype=np.float32)
    amp = 1.0
    for o in range(octaves):
        p = base_period * 2 ** o
        pu = min(p * aspect[0], w)
        pv = min(p * aspect[1], h)
        out += amp * (value_noise(h, w, (pu, pv), rng) - 0.5)
        amp *= gain
    std = float(out.std())
    return (out - out.mean()) / (std if std > 1e-8 else 1.0)


def voronoi(h: int, w: int, cells: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cellular noise with one jittered feature point per cell of a ``cells`` x ``cells`` grid.

    Returns (F1, F2, cell_id): distances to the nearest and second-nearest point in cell units, and the flat index
    (int64) of the nearest point's cell.
    """
    g = int(cells)
    jitter = rng.random((g, g, 2), dtype=np.float32)
    x = (np.arange(w, dtype=np.float32) + 0.5) / w * g
    y = (np.arange(h, dtype=np.float32) + 0.5) / h * g
    X, Y = np.meshgrid(x, y)
    ix, iy = np.floor(X).astype(np.int64), np.floor(Y).astype(np.int64)
    f1 = np.full((h, w), np.inf, dtype=np.float32)
    f2 = np.full((h, w), np.inf, dtype=np.float32)
    cid = np.zeros((h, w), dtype=np.int64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            cx, cy = ix + dx, iy + dy
            wx, wy = cx % g, cy % g
            px = cx + jitter[wy, wx, 0]
            py = cy + jitter[wy, wx, 1]
            d = np.hypot(X - px, Y - py)
            closer = d < f1
            f2 = np.where(closer, f1, np.minimum(f2, d))
            cid = np.where(closer, wy * g + wx, cid)
            f1 = np.where(closer, d, f1)
    return f1, f2, cid


def stripes(h: int, w: int, count: int, width: float, direction: tuple[int, int] = (0, 1),
            soft: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Stripe mask in [0, 1] and the stripe index (int) along ``direction`` = integer (a, b) of a*u + b*v.

    ``count`` stripes per unit of a*u + b*v, each ``width`` (fraction of the period) wide; ``soft`` blurs edges.
    """
    u, v = uv_grid(h, w)
    t = (direction[0] * u + direction[1] * v) * count
    frac = t - np.floor(t)
    edge = max(soft, 0.5 / max(h, w) * count)
    mask = smoothstep(0.0, edge, frac) * (1.0 - smoothstep(width - edge, width, frac))
    return mask.astype(np.float32), np.floor(t).astype(np.int64)


def dots(h: int, w: int, count: int, radius: float, stagger: bool = True) -> np.ndarray:
    """Dot mask in [0, 1]: ``count`` x ``count`` dots of ``radius`` (cell units, < 0.5), rows offset by half."""
    count = count + (count % 2 if stagger else 0)   # an even count keeps staggered rows periodic
    u, v = uv_grid(h, w)
    x, y = u * count, v * count
    row = np.floor(y)
    if stagger:
        x = x + 0.5 * (row % 2)
    fx, fy = x - np.floor(x) - 0.5, y - row - 0.5
    d = np.hypot(fx, fy)
    aa = 1.0 * count / max(h, w)
    return (1.0 - smoothstep(radius - aa, radius + aa, d)).astype(np.float32)


def checks(h: int, w: int, count: int) -> np.ndarray:
    """Checkerboard in {0, 1} with ``count`` x ``count`` squares."""
    u, v = uv_grid(h, w)
    return ((np.floor(u * count) + np.floor(v * count)) % 2).astype(np.float32)


def wood_rings(h: int, w: int, rng: np.random.Generator, rings: int = 9, warp: float = 0.35) -> np.ndarray:
    """Wood figure in [0, 1]: 1 on the dark late-wood lines; growth lines run along u, warped by fBm."""
    u, v = uv_grid(h, w)
    t = v * rings + warp * fbm(h, w, rng, base_period=2, octaves=4, aspect=(1, 2))
    s = 0.5 + 0.5 * np.sin(2 * np.pi * t)
    return (s ** 6).astype(np.float32)


def streaks(h: int, w: int, rng: np.random.Generator, length: int = 32) -> np.ndarray:
    """Fine streaks along u (brushed metal, wood grain), zero mean, unit std; ``length`` is the u/v aspect."""
    return fbm(h, w, rng, base_period=2, octaves=5, aspect=(1, length))


def marble_veins(h: int, w: int, rng: np.random.Generator, count: int = 3, turbulence: float = 2.2,
                 width: float = 0.12) -> np.ndarray:
    """Marble veins in [0, 1] (1 on a vein), diagonal bands twisted by fBm turbulence."""
    u, v = uv_grid(h, w)
    t = (u + v) * count + turbulence * fbm(h, w, rng, base_period=2, octaves=6) / 2.0
    return np.exp(-(np.sin(np.pi * t) / width) ** 2).astype(np.float32)


def smoothstep(e0, e1, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``e0`` to 1 at ``e1``; edges may be scalars or arrays broadcasting with ``x``."""
    t = np.clip((x - e0) / np.maximum(np.asarray(e1) - e0, 1e-8), 0.0, 1.0)
    return t * t * (3 - 2 * t)
