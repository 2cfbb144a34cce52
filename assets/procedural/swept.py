"""Swept objects: stacks of closed 2D outlines (box, toy block, tray, toothpaste tube, book); their symmetries
are the rotations of the bounding box that keep the shape."""
from __future__ import annotations

import numpy as np
import trimesh

from assets.procedural.boolean import _union
from assets.procedural.mesh import (_cylinder, _rounded_box_rows, _rounded_rect, _Shape, _solid, _sweep,
                                   _textured, _u)
from assets.procedural.symmetry import _box_group, _FLIP_X, _half_turn


def _distinct_extents(rng: np.random.Generator, ranges: list[tuple[float, float]],
                      min_ratio: float = 1.08) -> np.ndarray:
    """Three extents from uniform ranges, redrawn until each pair differs by >= min_ratio."""
    for _ in range(100):
        e = np.array([rng.uniform(lo, hi) for lo, hi in ranges])
        s = np.sort(e)
        if s[1] / s[0] >= min_ratio and s[2] / s[1] >= min_ratio:
            return e
    raise RuntimeError("procedural: could not draw distinct extents")


def _build_box(rng: np.random.Generator) -> _Shape:
    ext = _distinct_extents(rng, [(0.05, 0.3), (0.03, 0.2), (0.03, 0.3)])
    rc = _u(rng, 0.002, 0.006)
    bevel = _u(rng, 0.4, 0.8) * rc
    hx, hy, h = ext[0] / 2, ext[1] / 2, ext[2]
    mesh = _textured(*_sweep(_rounded_box_rows(hx, hy, h, rc, bevel)))
    params = {"size_x": float(ext[0]), "size_y": float(ext[1]), "size_z": float(ext[2]),
              "corner_radius": rc, "bevel": bevel}
    return _Shape(mesh, params, False, _box_group(ext, flip_z=True))


def _build_block(rng: np.random.Generator) -> _Shape:
    studded = bool(rng.uniform() < 0.7)
    rc = _u(rng, 0.0015, 0.003)
    bevel = _u(rng, 0.3, 0.7) * rc
    if studded:
        layouts = [(2, 2), (2, 3), (2, 4), (3, 3), (1, 3), (1, 4), (2, 6), (4, 4)]
        nx, ny = layouts[int(rng.integers(len(layouts)))]
        pitch = _u(rng, 0.016, 0.032)
        h = pitch * _u(rng, 0.6, 1.2)
        if nx == ny:   # keep the height clearly off the base so only z rotations remain
            h = min(h, 0.85 * nx * pitch)
        ext = np.array([nx * pitch, ny * pitch, h])
        body = _solid(*_sweep(_rounded_box_rows(ext[0] / 2, ext[1] / 2, h, rc, bevel))[:2])
        stud_r, stud_h = 0.3 * pitch, 0.18 * pitch
        studs = [_cylinder("z", [(i - (nx - 1) / 2) * pitch, (j - (ny - 1) / 2) * pitch,
                                 h + (stud_h - 0.001) / 2], stud_h + 0.001, stud_r, n=24)
                 for i in range(nx) for j in range(ny)]
        mesh = _union([body] + studs)
        discrete = _box_group(ext, flip_z=False)
        params = {"studs_x": nx, "studs_y": ny, "pitch": pitch, "height": h, "stud_radius": stud_r,
                  "stud_height": stud_h}
    else:
        if rng.uniform() < 0.5:
            side = _u(rng, 0.03, 0.06)
            ext = np.array([side, side, side * rng.choice([_u(rng, 0.4, 0.8), _u(rng, 1.25, 2.5)])])
        else:
            ext = _distinct_extents(rng, [(0.03, 0.1), (0.02, 0.06), (0.015, 0.06)])
        mesh = _textured(*_sweep(_rounded_box_rows(ext[0] / 2, ext[1] / 2, ext[2], rc, bevel)))
        discrete = _box_group(ext, flip_z=True)
        params = {"size_x": float(ext[0]), "size_y": float(ext[1]), "size_z": float(ext[2])}
    params.update({"studded": studded, "corner_radius": rc, "bevel": bevel})
    return _Shape(mesh, params, False, discrete)


def _build_tray(rng: np.random.Generator) -> _Shape:
    length = _u(rng, 0.2, 0.38)
    width = length * _u(rng, 0.55, 0.8)
    h = _u(rng, 0.018, 0.05)
    w = _u(rng, 0.003, 0.006)
    flare = _u(rng, 0.004, 0.015)
    rc = _u(rng, w + flare + 0.006, 0.05)
    tf = _u(rng, 0.003, 0.006)
    hx, hy = length / 2, width / 2

    def ring(o: float) -> np.ndarray:
        return _rounded_rect(hx + o, hy + o, rc + o, 4, 6)

    b = 0.002
    a = np.linspace(0.0, np.pi / 2, 4)
    rows = [(0.0 * ring(-flare - b), 0.0), (0.5 * ring(-flare - b), 0.0)]
    rows += [(ring(-flare - b + b * np.sin(t)), b - b * np.cos(t)) for t in a]
    for t in np.linspace(0.0, np.pi, 7):
        rows.append((ring(-w / 2 + w / 2 * np.cos(t)), h - w / 2 + w / 2 * np.sin(t)))
    inner_floor = -w - flare * (h - w / 2 - tf) / (h - w / 2)
    rows += [(ring(inner_floor), tf + 0.002), (ring(inner_floor - 0.002), tf),
             (0.5 * ring(inner_floor - 0.002), tf), (0.0 * ring(inner_floor - 0.002), tf)]
    mesh = _textured(*_sweep(rows))
    ext = np.array([length, width, h])
    params = {"length": length, "width": width, "height": h, "wall": w, "flare": flare,
              "corner_radius": rc, "floor_thickness": tf}
    return _Shape(mesh, params, False, _box_group(ext, flip_z=False))


def _build_tube(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.012, 0.02)
    length = _u(rng, 0.11, 0.2)
    cap_r = r * _u(rng, 0.55, 0.85)
    cap_h = _u(rng, 0.01, 0.02)
    seal = _u(rng, 0.008, 0.013)
    dent = _u(rng, 0.15, 0.5)
    dent_at = _u(rng, 0.3, 0.7)
    gamma = _u(rng, 0.8, 1.5)
    b_end = 0.0008
    n = 48
    psi = 2.0 * np.pi * np.arange(n) / n
    circle = np.column_stack([np.cos(psi), np.sin(psi)])
    shoulder = 0.008
    z_body = cap_h + shoulder
    rows = [(0.0 * circle, 0.0), (circle * (cap_r - 0.001), 0.0), (circle * cap_r, 0.001),
            (circle * cap_r, cap_h), (circle * 0.45 * r, cap_h), (circle * 0.5 * r, cap_h + 0.002)]
    t = np.linspace(0.0, 1.0, 28)
    s = t ** gamma
    squeeze = 1 - dent * np.exp(-((t - dent_at) / 0.15) ** 2) * np.sin(np.pi * t)
    b = (r * (1 - s) + b_end * s) * squeeze
    a = r * (1 - s) + 0.5 * np.pi * r * s
    a = a * (1 + 0.3 * (1 - squeeze))
    z = z_body + (length - seal - z_body) * t
    rows += [(np.column_stack([ai * circle[:, 0], bi * circle[:, 1]]), zi) for ai, bi, zi in zip(a, b, z)]
    flat = np.column_stack([a[-1] * circle[:, 0], b_end * circle[:, 1]])
    rows += [(flat, length - 0.0005), (0.0 * flat, length)]
    mesh = _textured(*_sweep(rows))
    params = {"radius": r, "length": length, "cap_radius": cap_r, "cap_height": cap_h,
              "seal_length": seal, "dent": dent, "dent_at": dent_at, "flatten_exponent": gamma}
    return _Shape(mesh, params, False, (_half_turn("z"),))


def _build_book(rng: np.random.Generator) -> _Shape:
    width = _u(rng, 0.1, 0.2)
    height = width * _u(rng, 1.25, 1.6)
    thick = _u(rng, 0.008, 0.05)
    board = _u(rng, 0.0015, 0.003)
    over = _u(rng, 0.002, 0.004)
    spine_depth = _u(rng, 0.005, 0.01)     # half-width of the elliptical spine
    bulge = _u(rng, 0.001, 0.003)          # how far the spine stands proud of the boards
    hx, hy = width / 2, height / 2
    covers = [_solid(*_sweep(_rounded_box_rows(hx, hy, board, 0.0015, 0.0004, z0, 2))[:2])
              for z0 in (0.0, thick - board)]
    x_spine = -hx + spine_depth - bulge
    pages = trimesh.creation.box(extents=[hx - over - x_spine, height - 2 * over,
                                          thick - 2 * board + 0.0004])
    pages.apply_translation([(x_spine + hx - over) / 2, 0.0, thick / 2])
    az = thick / 2 + 0.0006
    spine = _cylinder("y", [x_spine, 0.0, thick / 2], height - 0.001, spine_depth, az)
    mesh = _union(covers + [pages, spine])
    params = {"width": width, "height": height, "thickness": thick, "board": board,
              "overhang": over, "spine_depth": spine_depth, "spine_bulge": bulge}
    return _Shape(mesh, params, False, _FLIP_X)
