"""The ``procedural`` texture backend: description -> :class:`Appearance` -> noise-based UV texture + PBR scalars.

The image is built as ``tint * shade``: the material sets a tint (colour field) and a shade (brightness field:
wood figure, brushed streaks, weave, pebbling...), patterns repaint the tint (stripes, dots, checks, marble,
speckle, a printed label band) so they keep the material's shading, and wear darkens, fades and scratches.
Every random choice comes from one Generator seeded by (seed, description): same inputs, same bytes.
All fields are periodic on the UV square (textures/noise.py), so the image tiles.
"""
from __future__ import annotations

import colorsys
import hashlib

import numpy as np

from textures import noise as N
from textures.appearance import RGB, Appearance, parse_description
from textures.synth import TEXTURE_BACKENDS, Texture

# (roughness, metallic) before finish and wear adjustments.
MATERIAL_PBR: dict[str, tuple[float, float]] = {
    "wood": (0.6, 0.0), "metal": (0.35, 1.0), "plastic": (0.45, 0.0), "ceramic": (0.22, 0.0),
    "fabric": (0.9, 0.0), "paper": (0.85, 0.0), "glass": (0.06, 0.0)}
RUST = np.array([0.52, 0.25, 0.11], dtype=np.float32)


def _rng(description: str, seed: int) -> np.random.Generator:
    h = int.from_bytes(hashlib.sha256(description.encode()).digest()[:8], "big")
    return np.random.default_rng([int(seed) & 0xFFFFFFFFFFFFFFFF, h])


def _luma(rgb) -> float:
    r, g, b = rgb
    return 0.299 * r + 0.587 * g + 0.114 * b


def _jitter(rgb: RGB, rng: np.random.Generator) -> np.ndarray:
    """A small seeded hue/saturation/value jitter: seeds give slightly different shades of one colour name."""
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    h = (h + rng.uniform(-0.012, 0.012)) % 1.0
    s = float(np.clip(s * rng.uniform(0.92, 1.08), 0, 1))
    v = float(np.clip(v * rng.uniform(0.94, 1.06), 0, 1))
    return np.array(colorsys.hsv_to_rgb(h, s, v), dtype=np.float32)


def _contrast(rgb: np.ndarray) -> np.ndarray:
    """A colour that reads against ``rgb``: a deep shade of a light colour, a pale tint of a dark one."""
    return rgb * 0.3 if _luma(rgb) > 0.5 else rgb + (1.0 - rgb) * 0.75


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a + (b - a) * t[..., None]


def _colours(app: Appearance, pattern: str, n: int, base: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    named = [_jitter(c, rng) for c in app.pattern_colours.get(pattern, ())]
    while len(named) < n:
        named.append(_contrast(base) if not named else base.copy())
    return named[:n]


# --- materials: (tint (H, W, 3), shade (H, W)) ---------------------------------------------------------------------

def _material(app: Appearance, base: np.ndarray, s: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    tint = np.broadcast_to(base, (s, s, 3)).astype(np.float32).copy()
    m, word = app.material, app.material_word or ""
    if m == "wood":
        rings = N.wood_rings(s, s, rng, rings=int(rng.integers(5, 13)), warp=float(rng.uniform(0.2, 0.5)))
        grain = N.streaks(s, s, rng, length=24)
        shade = 1.1 - 0.45 * rings + 0.05 * grain + 0.04 * N.fbm(s, s, rng, base_period=3)
    elif m == "metal" and not app.painted:
        if word == "iron" or (app.finish == "matte" and not app.brushed):      # cast, mottled
            shade = 1.0 + 0.07 * N.fbm(s, s, rng, base_period=6, octaves=5)
        elif app.brushed or app.finish != "glossy":
            shade = 1.0 + 0.06 * N.streaks(s, s, rng, length=64) + 0.02 * N.fbm(s, s, rng, base_period=2)
        else:
            shade = 1.0 + 0.03 * N.fbm(s, s, rng, base_period=2, octaves=3)
    elif m == "fabric":
        if word in ("leather", "suede"):
            f1, _, _ = N.voronoi(s, s, max(8, s // 6), rng)
            shade = 0.9 + 0.14 * np.clip(f1, 0, 1) + 0.04 * N.fbm(s, s, rng, base_period=4)
        elif word in ("felt", "wool", "woollen", "woolen", "knit", "knitted", "velvet", "suede"):
            shade = 1.0 + 0.05 * N.fbm(s, s, rng, base_period=max(4, s // 8), octaves=3) \
                + 0.04 * N.fbm(s, s, rng, base_period=3)
        else:
            n = max(8, s // 8)
            u, v = N.uv_grid(s, s)
            over = (np.floor(u * n) + np.floor(v * n)) % 2
            thread = np.where(over > 0, np.sin(np.pi * (u * n % 1.0)), np.sin(np.pi * (v * n % 1.0)))
            if word == "denim":
                twill, _ = N.stripes(s, s, n, 0.5, direction=(1, 1), soft=0.25)
                thread = 0.5 * thread + 0.5 * twill
            shade = 0.84 + 0.2 * thread + 0.03 * N.fbm(s, s, rng, base_period=8)
        tint *= (1.0 + 0.04 * N.fbm(s, s, rng, base_period=3))[..., None]
    elif m == "paper":
        shade = 1.0 + 0.03 * N.fbm(s, s, rng, base_period=max(8, s // 16), octaves=3) \
            + 0.03 * N.fbm(s, s, rng, base_period=3)
    elif m == "ceramic":
        glaze = N.fbm(s, s, rng, base_period=3, octaves=5)
        shade = 1.0 + 0.015 * glaze - 0.035 * N.smoothstep(1.0, 2.2, -glaze)
    elif m == "glass":
        shade = 1.0 + 0.015 * N.fbm(s, s, rng, base_period=2, octaves=3)
    else:  # plastic, painted metal
        shade = 1.0 + 0.02 * N.fbm(s, s, rng, base_period=3, octaves=4)
        if app.finish == "matte":
            shade = shade + 0.03 * N.fbm(s, s, rng, base_period=max(8, s // 4), octaves=2)
    return tint, shade.astype(np.float32)


# --- patterns: repaint the tint (and sometimes the shade) ----------------------------------------------------------

def _stripes(app, tint, shade, base, rng):
    s = tint.shape[0]
    cols = _colours(app, "stripes", 2, base, rng)
    direction = [(0, 1), (0, 1), (1, 0), (1, 1)][int(rng.integers(4))]
    mask, idx = N.stripes(s, s, int(rng.integers(3, 10)), float(rng.uniform(0.2, 0.5)), direction)
    two = len(app.pattern_colours.get("stripes", ())) >= 2
    colour = np.where((idx % 2 == 0)[..., None], cols[0], cols[1]) if two else cols[0]
    return _mix(tint, np.broadcast_to(colour, tint.shape), mask), shade


def _dots(app, tint, shade, base, rng):
    s = tint.shape[0]
    (c,) = _colours(app, "dots", 1, base, rng)
    mask = N.dots(s, s, int(rng.integers(6, 16)), float(rng.uniform(0.15, 0.32)))
    return _mix(tint, np.broadcast_to(c, tint.shape), mask), shade


def _checks(app, tint, shade, base, rng):
    s = tint.shape[0]
    cols = _colours(app, "checks", 2, base, rng)
    a, b = cols if len(app.pattern_colours.get("checks", ())) >= 2 else (cols[0], base)
    count = int(rng.integers(2, 7)) * 2
    if rng.random() < 0.5:   # checkerboard
        mask = N.checks(s, s, count)
    else:                    # gingham: crossing bands, three tones
        h, _ = N.stripes(s, s, count, 0.5, (0, 1))
        v, _ = N.stripes(s, s, count, 0.5, (1, 0))
        mask = 0.5 * (h + v)
    return _mix(np.broadcast_to(b, tint.shape).copy(), np.broadcast_to(a, tint.shape), mask), shade


def _grain(app, tint, shade, base, rng):
    s = tint.shape[0]
    if app.material == "wood":
        return tint, shade * (1.0 + 0.05 * N.streaks(s, s, rng, length=48))
    return tint, shade * (1.0 + 0.07 * N.streaks(s, s, rng, length=16))


def _marble(app, tint, shade, base, rng):
    s = tint.shape[0]
    (c,) = _colours(app, "marble", 1, base, rng)
    veins = N.marble_veins(s, s, rng, count=int(rng.integers(1, 4)), width=float(rng.uniform(0.08, 0.16)))
    fine = N.marble_veins(s, s, rng, count=int(rng.integers(3, 7)), width=0.05)
    return _mix(tint, np.broadcast_to(c, tint.shape), np.clip(0.85 * veins + 0.35 * fine, 0, 1)), shade


def _speckle(app, tint, shade, base, rng):
    s = tint.shape[0]
    (c,) = _colours(app, "speckle", 1, base, rng)
    cells = max(8, s // 6)
    f1, _, cid = N.voronoi(s, s, cells, rng)
    radius = rng.uniform(0.08, 0.3, cells * cells).astype(np.float32)
    keep = rng.random(cells * cells) < rng.uniform(0.25, 0.6)
    mask = (1.0 - N.smoothstep(radius[cid] * 0.7, radius[cid], f1)) * keep[cid]
    return _mix(tint, np.broadcast_to(c, tint.shape), mask.astype(np.float32)), shade


def _crackle(app, tint, shade, base, rng):
    s = tint.shape[0]
    f1, f2, _ = N.voronoi(s, s, int(rng.integers(6, 14)), rng)
    edge = 1.0 - N.smoothstep(0.0, 0.06, f2 - f1)
    return tint, shade * (1.0 - 0.3 * edge)


def _words_mask(u, v, x0, x1, y0, y1, rows, rng, title=True) -> np.ndarray:
    """Rows of 'word' blocks filling the box [x0, x1] x [y0, y1] (UV units): a larger title row, then text."""
    mask = np.zeros_like(u)
    row_h = (y1 - y0) / (rows + (1 if title else 0))
    y = y1
    for r in range(rows):
        big = title and r == 0
        h = row_h * (1.6 if big else 0.9)
        top, bottom = y, y - h * 0.6
        y -= h if big else row_h
        x = x0
        while x < x1:
            wlen = float(rng.uniform(0.25, 0.6) if big else rng.uniform(0.06, 0.3)) * (x1 - x0) * 0.5
            xe = min(x + wlen, x1)
            mask = np.maximum(mask, ((u >= x) & (u < xe) & (v >= bottom) & (v < top)).astype(np.float32))
            x = xe + (x1 - x0) * (0.06 if big else 0.03)
            if big and x > x0 + 0.6 * (x1 - x0):
                break
    return mask


def _barcode_mask(u, v, x0, x1, y0, y1, rng) -> np.ndarray:
    bars = rng.random(48) < 0.55
    k = np.clip(((u - x0) / (x1 - x0) * 48).astype(np.int64), 0, 47)
    return (((u >= x0) & (u < x1) & (v >= y0) & (v < y1)) & bars[k]).astype(np.float32)


def _label_colours(app, base, rng):
    named = app.pattern_colours.get("labels", ())
    paper = _jitter(named[0], rng) if named else (np.array([0.95, 0.94, 0.9], np.float32) if _luma(base) < 0.6
                                                  else _contrast(base))
    ink = np.array([0.08, 0.08, 0.09], np.float32) if _luma(paper) > 0.45 else np.array([0.96, 0.96, 0.94], np.float32)
    others = [c for c in app.colours if c not in named and c != app.base]
    accent = _jitter(others[-1], rng) if others else _contrast(paper) * 0.6 + base * 0.4
    return paper, ink, accent


def _labels(app, tint, shade, base, rng):
    """Printed matter: a wrapped label band (default), small stickers, or logo marks (see Appearance.label_style)."""
    s = tint.shape[0]
    u, v = N.uv_grid(s, s)
    paper, ink, accent = _label_colours(app, base, rng)
    out = tint
    ink_mask = np.zeros_like(u)

    def paint(colour, mask):
        return _mix(out, np.broadcast_to(colour, tint.shape), mask.astype(np.float32))

    if app.label_style == "band":
        height, centre = float(rng.uniform(0.28, 0.45)), float(rng.uniform(0.42, 0.58))
        v0, v1 = centre - height / 2, centre + height / 2
        line = height * 0.05
        out = paint(paper, (v >= v0) & (v <= v1))
        out = paint(accent, ((v >= v0) & (v < v0 + line)) | ((v <= v1) & (v > v1 - line)))
        lu, lr = float(rng.uniform(0.06, 0.14)), height * 0.28          # round logo on the left of the band
        d = np.hypot(u - lu, v - centre)
        out = paint(accent, d < lr)
        out = paint(paper, (d < lr * 0.55) & (d > lr * 0.4))
        ink_mask = _words_mask(u, v, lu + lr + 0.04, 0.96, v0 + line * 3, v1 - line * 3, int(rng.integers(2, 5)), rng)
        if rng.random() < 0.5:
            out = paint(np.ones(3, np.float32), (u >= 0.79) & (u < 0.96) & (v > v0 + line * 2) & (v < centre))
            ink_mask = np.maximum(ink_mask, _barcode_mask(u, v, 0.8, 0.95, v0 + line * 3, centre - line, rng))
    elif app.label_style == "sticker":
        for _ in range(int(rng.integers(1, 3))):
            w, h = float(rng.uniform(0.18, 0.3)), float(rng.uniform(0.12, 0.2))
            x0, y0 = float(rng.uniform(0.05, 0.95 - w)), float(rng.uniform(0.05, 0.95 - h))
            out = paint(paper, (u >= x0) & (u < x0 + w) & (v >= y0) & (v < y0 + h))
            if rng.random() < 0.5:
                m = _barcode_mask(u, v, x0 + 0.1 * w, x0 + 0.9 * w, y0 + 0.3 * h, y0 + 0.85 * h, rng)
                m = np.maximum(m, _words_mask(u, v, x0 + 0.1 * w, x0 + 0.9 * w, y0 + 0.06 * h, y0 + 0.24 * h, 1,
                                              rng, title=False))
            else:
                m = _words_mask(u, v, x0 + 0.08 * w, x0 + 0.92 * w, y0 + 0.12 * h, y0 + 0.88 * h, 3, rng)
            ink_mask = np.maximum(ink_mask, m)
    else:  # logo: a ring-and-disc mark with a word beside it, printed straight on the surface
        mark = paper if app.pattern_colours.get("labels") else _contrast(base)
        for _ in range(int(rng.integers(1, 3))):
            r = float(rng.uniform(0.05, 0.09))
            cu, cv = float(rng.uniform(0.1, 0.6)), float(rng.uniform(0.2, 0.8))
            d = np.hypot(u - cu, v - cv)
            out = paint(mark, (d < r) & ~((d < r * 0.7) & (d > r * 0.5)))
            word = _words_mask(u, v, cu + r * 1.4, min(cu + r * 1.4 + float(rng.uniform(0.15, 0.3)), 0.97),
                               cv - r * 0.5, cv + r * 0.5, 1, rng, title=False)
            out = paint(mark, word)
        return out, shade
    return paint(ink, ink_mask), shade


PATTERNS = {"stripes": _stripes, "dots": _dots, "checks": _checks, "grain": _grain, "marble": _marble,
            "speckle": _speckle, "crackle": _crackle, "labels": _labels}


# --- wear ---------------------------------------------------------------------------------------------------------

def _scratches(s: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """A mask (H, W) of ``count`` thin straight scratches, 1-px wide, wrapping at the borders."""
    mask = np.zeros(s * s, dtype=np.float32)
    for _ in range(count):
        x0, y0 = rng.uniform(0, s, 2)
        ang = rng.uniform(0, np.pi)
        length = rng.uniform(0.02, 0.12) * s
        t = np.linspace(0, length, max(2, int(length)))
        xs = (x0 + t * np.cos(ang)).astype(np.int64) % s
        ys = (y0 + t * np.sin(ang)).astype(np.int64) % s
        np.maximum.at(mask, ys * s + xs, float(rng.uniform(0.4, 1.0)))
    return mask.reshape(s, s)


def _wear(app: Appearance, tint, shade, rng):
    s = tint.shape[0]
    w = app.wear
    if app.rust and app.material == "metal":
        patches = N.smoothstep(0.2, 1.2, N.fbm(s, s, rng, base_period=3, octaves=6))
        rust = RUST * (1.0 + 0.25 * N.fbm(s, s, rng, base_period=16, octaves=3))[..., None]
        tint = _mix(tint, rust, patches)
    if w <= 0.06:
        return tint, shade
    grime = N.smoothstep(1.5 - 1.2 * w, 2.5 - 1.2 * w, N.fbm(s, s, rng, base_period=3, octaves=6))
    grey = (tint @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    faded = tint + (grey - tint) * 0.25 * w
    faded = faded + (1.0 - faded) * 0.08 * w          # sun-bleaching lifts colours a little
    dirty = faded * np.array([0.82, 0.78, 0.72], np.float32)
    tint = _mix(faded, dirty, grime * min(1.0, 1.6 * w))      # light use: barely any grime
    scr = _scratches(s, int(w * 160 * s / 512), rng)
    bright = 0.35 if app.material == "metal" else 0.18
    shade = shade * (1.0 + bright * scr)
    return tint, shade


def pbr(app: Appearance, rng: np.random.Generator) -> tuple[float, float]:
    """(roughness, metallic) in [0, 1] from material, finish, paint and wear, with a small seeded jitter."""
    rough, metal = MATERIAL_PBR[app.material]
    if app.material == "metal" and app.painted:
        rough, metal = 0.4, 0.0
    if app.material == "metal" and app.material_word == "iron":
        rough = 0.6
    if app.finish == "glossy":
        rough *= 0.5
    elif app.finish == "satin":
        rough = 0.5 * rough + 0.5 * max(rough, 0.4)
    elif app.finish == "matte":
        rough = max(rough, 0.7 if app.material != "metal" else 0.5)
    rough += 0.15 * app.wear + rng.uniform(-0.04, 0.04)
    if app.rust:
        rough, metal = max(rough, 0.7), metal * 0.5
    return float(np.clip(round(rough, 3), 0.02, 1.0)), float(round(metal, 3))


def synthesize(description: str, seed: int, resolution: int = 512) -> Texture:
    """The procedural texture for ``description`` at ``resolution`` x ``resolution`` pixels."""
    rng = _rng(description, seed)
    app = parse_description(description)
    base = _jitter(app.base, rng)
    tint, shade = _material(app, base, int(resolution), rng)
    for name in app.patterns:
        tint, shade = PATTERNS[name](app, tint, shade, base, rng)
    tint, shade = _wear(app, tint, shade, rng)
    img = np.clip(tint * shade[..., None], 0.0, 1.0)
    image = (img * 255.0 + 0.5).astype(np.uint8)
    roughness, metallic = pbr(app, rng)
    return Texture(image=image, roughness=roughness, metallic=metallic, meta={"appearance": app.summary()})


@TEXTURE_BACKENDS.register("procedural")
class ProceduralTexture:
    """Offline and deterministic; reads the description, ignores the level-2 prompt's boilerplate."""

    name = "procedural"

    def __init__(self, resolution: int = 512) -> None:
        if resolution < 16:
            raise ValueError(f"texture.resolution must be >= 16 pixels, got {resolution}")
        self.resolution = int(resolution)

    @classmethod
    def from_config(cls, cfg: dict) -> "ProceduralTexture":
        return cls(resolution=int(cfg.get("resolution", 512)))

    def synthesize(self, prompt: str, description: str, seed: int) -> Texture:
        return synthesize(description, seed, self.resolution)
