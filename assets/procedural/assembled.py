"""Revolved bodies with parts joined by a boolean union: mug (handle), jar (lid), bucket (bail and lugs),
spray can (actuator and nozzle)."""
from __future__ import annotations

import numpy as np

from assets.procedural.boolean import _union
from assets.procedural.mesh import (_arc, _boolean_revolve, _cylinder, _planar_tube, _polyline, _Shape,
                                   _u)
from assets.procedural.revolved import _rim_cap
from assets.procedural.symmetry import _half_turn


def _mug_body(r_top: float, r_bot: float, h: float, w: float, tb: float,
              rim_n: int = 6) -> np.ndarray:
    """Profile of a straight-walled open container (mug) with a chamfered foot and round lip."""
    fillet = 0.004
    outer = np.array([[r_bot, 0.003], [r_top, h - w / 2]])
    inner_top = np.array([r_top - w, h - w / 2])
    r_in_bot = r_bot - w + (r_top - r_bot) * (tb + fillet) / h
    return _polyline(
        [[0.0, 0.002], [r_bot - 0.006, 0.002], [r_bot - 0.004, 0.0], [r_bot - 0.001, 0.0]], outer,
        _rim_cap(outer[-1], inner_top, rim_n), inner_top,
        _arc((r_in_bot - fillet, tb + fillet), fillet, 0.0, -np.pi / 2, 3), [0.0, tb])


def _build_mug(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.036, 0.048)
    r_bot = r_top * _u(rng, 0.88, 1.0)
    h = _u(rng, 0.08, 0.115)
    w = _u(rng, 0.0035, 0.006)
    tb = _u(rng, 0.006, 0.01)
    reach = _u(rng, 0.022, 0.034)
    ra = _u(rng, 0.004, 0.006)
    rb = _u(rng, 0.005, 0.008)
    z1 = h - w - ra - _u(rng, 0.004, 0.012)
    z2 = _u(rng, 0.012, 0.025) + ra
    squareness = _u(rng, 0.8, 1.0)
    body = _boolean_revolve(_mug_body(r_top, r_bot, h, w, tb))

    def r_out(z: float) -> float:
        return r_bot + (r_top - r_bot) * (z - 0.003) / (h - w / 2 - 0.003)

    r1, r2 = r_out(z1), r_out(z2)
    phi = np.linspace(np.pi / 2, -np.pi / 2, 41)
    c, s = np.cos(phi), np.sin(phi)
    x = r2 + (r1 - r2) * (1 + s) / 2 + reach * np.sign(c) * np.abs(c) ** squareness
    z = (z1 + z2) / 2 + (z1 - z2) / 2 * np.sign(s) * np.abs(s) ** squareness
    path = np.vstack([[r1 - 0.5 * w, z1], np.column_stack([x, z])[1:-1], [r2 - 0.5 * w, z2]])
    handle = _planar_tube(path, ra, rb)
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "base_thickness": tb, "handle_reach": reach, "handle_thickness": ra,
              "handle_width": rb, "handle_top": z1, "handle_bottom": z2,
              "handle_squareness": squareness}
    return _Shape(_union([body, handle]), params, False, ())


def _build_jar(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.03, 0.05)
    hb = _u(rng, 0.06, 0.13)
    rn = r * _u(rng, 0.75, 0.9)
    neck_h = _u(rng, 0.008, 0.014)
    shoulder = _u(rng, 0.01, 0.02)
    lid_h = _u(rng, 0.011, 0.02)
    rl = rn + _u(rng, 0.0015, 0.003)
    z_sh = hb - neck_h - shoulder
    a = np.linspace(0.0, np.pi / 2, 8)
    shoulder_pts = np.column_stack([rn + (r - rn) * np.cos(a), z_sh + shoulder * np.sin(a)])
    body_profile = _polyline(
        [[0.0, 0.002], [r - 0.008, 0.002], [r - 0.006, 0.0]],
        _arc((r - 0.004, 0.004), 0.004, -np.pi / 2, 0.0, 3), shoulder_pts, [rn, hb], [0.0, hb])
    z_l0 = hb - 0.7 * neck_h
    z_l1 = z_l0 + lid_h
    lid_profile = _polyline([[0.0, z_l0], [rl - 0.001, z_l0], [rl, z_l0 + 0.001]],
                            _arc((rl - 0.002, z_l1 - 0.002), 0.002, 0.0, np.pi / 2, 3), [0.0, z_l1])
    body = _boolean_revolve(body_profile, phase=0.5)
    lid = _boolean_revolve(lid_profile, phase=0.0)
    params = {"radius": r, "body_height": hb, "neck_radius": rn, "neck_height": neck_h,
              "shoulder_height": shoulder, "lid_height": lid_h, "lid_radius": rl}
    return _Shape(_union([body, lid]), params, True, ())


def _build_bucket(rng: np.random.Generator) -> _Shape:
    r_top = _u(rng, 0.09, 0.13)
    r_bot = r_top * _u(rng, 0.72, 0.85)
    h = _u(rng, 0.14, 0.22)
    w = _u(rng, 0.0025, 0.004)
    bead = _u(rng, 0.004, 0.006)
    wire = _u(rng, 0.0025, 0.0035)
    lug_r = _u(rng, 0.005, 0.007)
    z_lug = h - _u(rng, 0.02, 0.035)
    cr, cz = r_top - w + bead, h - bead
    a_join = 2 * np.pi - np.arccos((w - bead) / bead)   # lower-left point where r == r_top
    z_join = cz + bead * np.sin(a_join)
    slope = (r_top - r_bot) / (z_join - 0.003)
    tb = 0.004
    r_in_floor = r_bot - w + slope * tb
    profile = _polyline(
        [[0.0, 0.003], [r_bot - 0.006, 0.003], [r_bot - 0.004, 0.0], [r_bot - 0.001, 0.0]],
        [r_bot, 0.003], _arc((cr, cz), bead, a_join, 3 * np.pi, 14), [r_in_floor, tb + 0.003],
        [0.0, tb + 0.003])
    body = _boolean_revolve(profile)
    r_lug_wall = r_bot + slope * (z_lug - 0.003)
    bail_r = max(r_lug_wall + _u(rng, 0.008, 0.014), cr + bead + wire + 0.003)
    phi = np.linspace(0.0, np.pi, 49)
    arc = np.column_stack([bail_r * np.cos(phi), z_lug + bail_r * np.sin(phi)])
    path = np.vstack([[bail_r, z_lug - 0.002], arc, [-bail_r, z_lug - 0.002]])
    bail = _planar_tube(path, wire, wire, 16)
    x0, x1 = r_lug_wall - 0.4 * w, bail_r + wire + 0.002
    lugs = [_cylinder("x", [sx * (x0 + x1) / 2, 0.0, z_lug], x1 - x0, lug_r, n=24)
            for sx in (1.0, -1.0)]
    params = {"radius_top": r_top, "radius_bottom": r_bot, "height": h, "wall": w,
              "rim_bead": bead, "bail_radius": bail_r, "wire_radius": wire, "lug_radius": lug_r,
              "lug_height": z_lug}
    return _Shape(_union([body, bail] + lugs), params, False, (_half_turn("z"),))


def _build_spray_can(rng: np.random.Generator) -> _Shape:
    r = _u(rng, 0.022, 0.033)
    h_body = _u(rng, 0.1, 0.2)
    dome = r * _u(rng, 0.3, 0.5)
    r_cup = 0.0127
    r_act = _u(rng, 0.008, 0.010)
    h_act = _u(rng, 0.012, 0.02)
    r_noz = _u(rng, 0.0012, 0.0018)
    d = _u(rng, 0.003, 0.006)
    z_sh = h_body - dome
    a = np.linspace(0.0, np.pi / 2, 10)
    shoulder = np.column_stack([r_cup + 0.002 + (r - r_cup - 0.002) * np.cos(a),
                                z_sh + (dome - 0.003) * np.sin(a)])
    dr = np.linspace(0.0, 1.0, 5)
    body_profile = _polyline(
        np.column_stack([0.8 * r * dr, d - (d - 0.001) * dr ** 2]), [0.86 * r, 0.0],
        [0.93 * r, 0.0], [r, 0.006], shoulder, [r_cup + 0.001, h_body], [r_cup - 0.0015, h_body],
        [r_cup - 0.002, h_body - 0.003], [0.0, h_body - 0.003])
    z_a0 = h_body - 0.004
    z_a1 = h_body + h_act
    act_profile = _polyline([[0.0, z_a0], [r_act, z_a0]],
                            _arc((r_act - 0.002, z_a1 - 0.002), 0.002, 0.0, np.pi / 2, 3),
                            [0.0, z_a1])
    body = _boolean_revolve(body_profile, phase=0.5)
    actuator = _boolean_revolve(act_profile, phase=0.0)
    z_noz = z_a1 - 0.004 - r_noz
    x0, x1 = 0.3 * r_act, r_act + 0.0015
    nozzle = _cylinder("x", [(x0 + x1) / 2, 0.0, z_noz], x1 - x0, r_noz, n=16)
    params = {"radius": r, "body_height": h_body, "shoulder_height": dome, "dome_depth": d,
              "actuator_radius": r_act, "actuator_height": h_act, "nozzle_radius": r_noz}
    return _Shape(_union([body, actuator, nozzle]), params, False, ())
