"""Revolved objects: a profile in the (r, z) half-plane swept about +z (can, bottle, bowl, cup, plate, ball,
donut, vase, wine glass); continuous symmetry about z."""
from __future__ import annotations

import numpy as np

from assets.procedural.mesh import (_arc, _check_simple_wall, _offset_curve, _polyline, _revolve, _Shape,
                                   _u)
from assets.procedural.symmetry import _FLIP_X


def _build_can(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.026, 0.045)
    h = float(np.clip(r * _u(rng, 1.3, 4.8), 0.05, 0.2))
    dome = _u(rng, 0.003, 0.008)
    rim = _u(rng, 0.88, 0.94) * r
    dr = np.linspace(0.0, 1.0, 6)
    bottom = np.column_stack([0.78 * r * dr, dome - (dome - 0.0015) * dr ** 2])
    profile = _polyline(
        bottom, [0.82 * r, 0.0], [0.88 * r, 0.0], [0.95 * r, 0.004], [r, 0.010],
        [r, h - 0.010], [rim + 0.002, h - 0.004], [rim, h - 0.002], [rim, h],
        [rim - 0.002, h], [rim - 0.003, h - 0.004], [0.0, h - 0.0035])
    params = {"radius": r, "height": h, "dome_depth": dome, "rim_radius": rim}
    return _Shape(_revolve(profile), params, True, ())


def _build_bottle(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.025, 0.045)
    h = _u(rng, 0.15, 0.32)
    rn = _u(rng, 0.011, 0.016)
    cap_h = _u(rng, 0.012, 0.022)
    neck_len = _u(rng, 0.015, 0.04)
    shoulder_len = _u(rng, 0.25, 0.45) * (h - cap_h - neck_len)
    push = _u(rng, 0.003, 0.012)
    warp = _u(rng, 0.6, 1.6)
    f = 0.15 * r
    z_cap = h - cap_h
    z_neck = z_cap - neck_len
    z_sh = z_neck - shoulder_len
    rc = rn + 0.002
    tau = np.linspace(0.0, 1.0, 14) ** warp
    shoulder = np.column_stack([rn + (r - rn) * 0.5 * (1 + np.cos(np.pi * tau)),
                                z_sh + shoulder_len * np.linspace(0.0, 1.0, 14)])
    z_ring = z_neck + 0.35 * neck_len
    profile = _polyline(
        [[0.0, push], [0.35 * r, 0.8 * push], [0.6 * r, 0.35 * push], [0.8 * r, 0.0]],
        _arc((r - f, f), f, -np.pi / 2, 0.0, 4), shoulder,
        [rn, z_ring], [rn + 0.0015, z_ring], [rn + 0.0015, z_ring + 0.002], [rn, z_ring + 0.002],
        [rn, z_cap], [rc, z_cap], _arc((rc - 0.0015, h - 0.0015), 0.0015, 0.0, np.pi / 2, 3),
        [0.0, h])
    params = {"radius": r, "height": h, "neck_radius": rn, "cap_height": cap_h,
              "neck_length": neck_len, "shoulder_length": shoulder_len, "push_up": push,
              "shoulder_warp": warp}
    return _Shape(_revolve(profile), params, True, ())


def _rim_cap(outer_end: np.ndarray, inner_end: np.ndarray, n: int = 6) -> np.ndarray:
    """Semicircular lip from the outer wall's top to the inner wall's top, bulging upward."""
    c = 0.5 * (outer_end + inner_end)
    d = outer_end - c
    a0 = np.arctan2(d[1], d[0])
    # Counter-clockwise from the outer point sweeps over the top when outer lies to the right.
    return _arc((c[0], c[1]), float(np.linalg.norm(d)), a0, a0 + np.pi, n)[1:-1]


def _build_bowl(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.06, 0.12)
    h = r * _u(rng, 0.4, 0.75)
    w = _u(rng, 0.003, 0.006)
    r_foot = r * _u(rng, 0.35, 0.5)
    foot_h = _u(rng, 0.004, 0.008)
    q = _u(rng, 1.8, 2.8)
    top = h - w / 2
    phi = np.linspace(0.0, np.pi / 2, 24)
    outer = np.column_stack([r_foot + (r - r_foot) * np.sin(phi) ** (2 / q),
                             top - (top - foot_h) * np.cos(phi) ** (2 / q)])
    inner = _offset_curve(outer, w)
    _check_simple_wall(inner)
    fw = 0.004
    profile = _polyline(
        [[0.0, 0.4 * foot_h], [r_foot - fw, 0.4 * foot_h], [r_foot - fw + 0.001, 0.0],
         [r_foot - 0.001, 0.0]], outer, _rim_cap(outer[-1], inner[-1]), inner[::-1],
        [0.0, inner[0, 1]])
    params = {"radius": r, "height": h, "wall": w, "foot_radius": r_foot, "foot_height": foot_h,
              "squareness": q}
    return _Shape(_revolve(profile), params, True, ())


def _build_cup(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.035, 0.05)
    r_bot = r_top * _u(rng, 0.6, 0.78)
    h = _u(rng, 0.08, 0.14)
    w = _u(rng, 0.0012, 0.002)
    bead = _u(rng, 1.3, 2.0) * w
    recess = _u(rng, 0.003, 0.007)
    cr = r_top - w + bead
    cz = h - bead
    a_join = 2 * np.pi - np.arccos((w - bead) / bead)   # lower-left point where r == r_top
    z_join = cz + bead * np.sin(a_join)
    bead_pts = _arc((cr, cz), bead, a_join, 3 * np.pi, 14)
    slope = (r_top - r_bot) / z_join
    r_in_floor = r_bot - w + slope * (recess + w)
    profile = _polyline(
        [[0.0, recess], [r_bot - w, recess], [r_bot - w, 0.0], [r_bot, 0.0]], bead_pts,
        [r_in_floor, recess + w], [0.0, recess + w])
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "rim_bead": bead, "bottom_recess": recess}
    return _Shape(_revolve(profile), params, True, ())


def _build_plate(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.09, 0.14)
    h = _u(rng, 0.015, 0.03)
    t = _u(rng, 0.003, 0.005)
    foot_h = _u(rng, 0.002, 0.004)
    r_well = r * _u(rng, 0.55, 0.7)
    r_foot = r_well * _u(rng, 0.7, 0.85)
    rim_rise = _u(rng, 0.1, 0.3)
    z0 = foot_h + t
    rr = np.concatenate([np.linspace(0.0, r_well, 4)[:-1], np.linspace(r_well, r - t / 2, 16)])
    rise = np.clip((rr - r_well) / (0.25 * (r - r_well)), 0.0, 1.0)
    smooth = rise * rise * (3 - 2 * rise)
    lin = np.clip((rr - r_well) / (r - t / 2 - r_well), 0.0, 1.0)
    z_top = z0 + (h - z0) * ((1 - rim_rise) * smooth + rim_rise * lin)
    top = np.column_stack([rr, z_top])
    bottom = _offset_curve(top, -t)
    bottom = bottom[bottom[:, 0] > r_foot + 0.0015]
    fw = 0.003
    profile = _polyline(
        [[0.0, foot_h], [r_foot - fw, foot_h], [r_foot - fw + 0.001, 0.0], [r_foot - 0.0005, 0.0],
         [r_foot + 0.0015, foot_h]], bottom, _rim_cap(bottom[-1], top[-1]), top[::-1])
    params = {"radius": r, "height": h, "thickness": t, "foot_height": foot_h,
              "well_radius": r_well, "foot_radius": r_foot, "rim_rise": rim_rise}
    return _Shape(_revolve(profile), params, True, ())


def _build_ball(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.02, 0.12)
    a = np.linspace(-np.pi / 2, np.pi / 2, 33)
    profile = np.column_stack([r * np.cos(a), r * np.sin(a)])
    profile[[0, -1], 0] = 0.0
    return _Shape(_revolve(profile), {"radius": r}, True, _FLIP_X)


def _build_donut(rng: np.random.Generator) -> _Shape:
    big = _u(rng, 0.03, 0.055)
    small = big * _u(rng, 0.45, 0.7)
    flat = _u(rng, 0.7, 0.95)
    a = np.linspace(np.pi, 3 * np.pi, 33)   # starts on the inner equator; last point == first
    profile = np.column_stack([big + small * np.cos(a), flat * small * np.sin(a)])
    profile[-1] = profile[0]
    params = {"major_radius": big, "minor_radius": small, "flatness": flat}
    return _Shape(_revolve(profile), params, True, _FLIP_X)


def _build_vase(rng: np.random.Generator) -> _Shape:
    from scipy.interpolate import PchipInterpolator

    h = _u(rng, 0.14, 0.36)
    r_base = _u(rng, 0.03, 0.065)
    r_belly = r_base * _u(rng, 1.05, 1.8)
    r_neck = r_belly * _u(rng, 0.45, 0.85)
    r_lip = r_neck * _u(rng, 1.0, 1.35)
    t_belly = _u(rng, 0.25, 0.5)
    t_neck = _u(rng, 0.7, 0.85)
    w = _u(rng, 0.003, 0.006)
    tb = _u(rng, 0.006, 0.012)
    spline = PchipInterpolator([0.0, t_belly, t_neck, 1.0], [r_base, r_belly, r_neck, r_lip])
    z = np.linspace(0.002, h - w / 2, 48)
    outer = np.column_stack([spline((z - 0.002) / (h - w / 2 - 0.002)), z])
    inner = _offset_curve(outer, w)
    inner = inner[inner[:, 1] > tb + 0.002]
    _check_simple_wall(inner)
    profile = _polyline(
        [[0.0, 0.0015], [r_base - 0.004, 0.0015], [r_base - 0.002, 0.0]], outer,
        _rim_cap(outer[-1], inner[-1]), inner[::-1], [inner[0, 0], tb], [0.0, tb])
    params = {"height": h, "base_radius": r_base, "belly_radius": r_belly, "neck_radius": r_neck,
              "lip_radius": r_lip, "belly_at": t_belly, "neck_at": t_neck, "wall": w,
              "floor_thickness": tb}
    return _Shape(_revolve(profile), params, True, ())


def _build_wine_glass(rng: np.random.Generator) -> _Shape:
    r_foot = _u(rng, 0.03, 0.042)
    t_foot = _u(rng, 0.003, 0.005)
    r_stem = _u(rng, 0.003, 0.0045)
    stem = _u(rng, 0.05, 0.09)
    r_bowl = _u(rng, 0.035, 0.05)
    b = _u(rng, 0.045, 0.07)
    phi1 = _u(rng, 0.52, 0.66) * np.pi
    w = _u(rng, 0.0015, 0.0025)
    z_stem0 = t_foot + 0.006
    z_stem1 = z_stem0 + stem
    phi0 = np.arcsin(r_stem / r_bowl)
    zc = z_stem1 + b * np.cos(phi0)
    phi = np.linspace(phi0, phi1, 32)
    outer = np.column_stack([r_bowl * np.sin(phi), zc - b * np.cos(phi)])
    phi_in = np.linspace(0.0, phi1, 32)
    inner = _offset_curve(np.column_stack([r_bowl * np.sin(phi_in), zc - b * np.cos(phi_in)]), w)
    inner = inner[inner[:, 0] > 1e-4]
    _check_simple_wall(inner)
    profile = _polyline(
        [[0.0, 0.0015], [r_foot - t_foot, 0.0]],
        _arc((r_foot - t_foot / 2, t_foot / 2), t_foot / 2, -np.pi / 2, np.pi / 2, 5)[1:],
        [r_stem + 0.006, t_foot + 0.0015], [r_stem + 0.0015, z_stem0 - 0.001], [r_stem, z_stem0],
        outer, _rim_cap(outer[-1], inner[-1], 5), inner[::-1], [0.0, inner[0, 1]])
    params = {"foot_radius": r_foot, "foot_thickness": t_foot, "stem_radius": r_stem,
              "stem_length": stem, "bowl_radius": r_bowl, "bowl_depth": b, "rim_angle": phi1,
              "wall": w}
    return _Shape(_revolve(profile), params, True, ())
