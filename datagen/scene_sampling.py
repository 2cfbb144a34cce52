"""Drawing a :class:`~datagen.scene_spec.SceneSpec` from a generation config, without Blender.

Every draw comes from :func:`scene_rng` (run seed, scene index), so scene 17 of a run is the same wherever and
whenever it is generated: objects from the catalogue, their start poses (a collision-free low pile), materials,
platform, lights, dome, cameras and an optional tracking sequence. Units as in :mod:`datagen.scene_spec`.
"""
from __future__ import annotations

import numpy as np

from datagen.scene_spec import (CameraSpec, CatalogueEntry, DomeSpec, LightSpec, ObjectSpec, PhysicsSpec, PlatformSpec,
                                RenderSpec, SceneSpec, SequenceSpec)
from datagen.sensor_depth import DepthSensorSpec
from geometry.se3 import quat_wxyz_to_matrix


def scene_rng(run_seed: int, scene_index: int, stream: int = 0) -> np.random.Generator:
    """The generator of one scene: independent of every other scene and of scheduling."""
    return np.random.default_rng(np.random.SeedSequence([int(run_seed), int(scene_index), int(stream)]))


def _u(rng: np.random.Generator, lo_hi) -> float:
    lo, hi = (float(v) for v in lo_hi)
    return float(rng.uniform(lo, hi)) if hi > lo else lo


def _ui(rng: np.random.Generator, lo_hi) -> int:
    lo, hi = (int(v) for v in lo_hi)
    return int(rng.integers(lo, hi + 1))


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Uniform random rotation as a unit quaternion (w, x, y, z), w >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return tuple(float(v) for v in q)


def _random_color(rng: np.random.Generator) -> tuple[float, float, float]:
    """A linear-RGB colour with varied hue, saturation and value."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.0, 1.0), rng.uniform(0.05, 1.0))
    return tuple(float(c) ** 2.2 for c in (r, g, b))


def asset_color(asset_key: str) -> tuple[float, float, float]:
    """The linear-RGB colour of an untextured asset, fixed per asset (from a hash of its key): Blender paints it
    and its BOP models carry it as vertex colours (:func:`display_color`), so a hypothesis rendered from
    ``models/`` has the colour of the object it is compared with."""
    import hashlib

    seed = int.from_bytes(hashlib.sha256(f"color:{asset_key}".encode()).digest()[:8], "big")
    return _random_color(np.random.default_rng(seed))


def display_color(linear_rgb) -> np.ndarray:
    """(3,) uint8 display (gamma 2.2) colour of a linear-RGB colour in [0, 1], as :func:`_random_color` encodes it."""
    return np.round(255.0 * np.clip(np.asarray(linear_rgb, float), 0.0, 1.0) ** (1 / 2.2)).astype(np.uint8)


def choose_objects(rng: np.random.Generator, catalogue: list[CatalogueEntry], count: int,
                   variants: dict[str, list[str]], variant_ratio: float) -> list[CatalogueEntry]:
    """Pick ``count`` obj_ids: distinct original assets while there are enough, a variant with ``variant_ratio``."""
    by_original: dict[str, dict[str, list[CatalogueEntry]]] = {}
    for e in catalogue:
        by_original.setdefault(e.original_key, {}).setdefault(e.asset_key, []).append(e)
    originals = sorted(by_original)
    if not originals:
        raise ValueError("the object catalogue is empty: the library has no assets in this split")
    replace = count > len(originals)
    picks = rng.choice(len(originals), size=count, replace=replace)
    out = []
    for i in picks:
        key = originals[int(i)]
        options = by_original[key]
        asset = key
        variant_keys = [k for k in variants.get(key, []) if k in options]
        if variant_keys and rng.uniform() < variant_ratio:
            asset = variant_keys[int(rng.integers(len(variant_keys)))]
        if asset not in options:  # a catalogue of variants only (make_references --asset VARIANT)
            asset = key if key in options else sorted(options)[0]
        sizes = options[asset]
        out.append(sizes[int(rng.integers(len(sizes)))])
    return out


def _choose_targets_and_distractors(rng: np.random.Generator, cfg, catalogue: list[CatalogueEntry],
                                    variants: dict[str, list[str]]) -> list[CatalogueEntry]:
    """A scene's targets (``targets.count``, with replacement when the set is smaller, variants with
    ``targets.variant_ratio``) followed by its distractors (``objects.count``, ``objects.variant_ratio``; none when
    the catalogue has none)."""
    targets = [e for e in catalogue if e.role == "target"]
    distractors = [e for e in catalogue if e.role != "target"]
    out = choose_objects(rng, targets, _ui(rng, cfg.targets.count), variants, float(cfg.targets.variant_ratio))
    if distractors:
        out += choose_objects(rng, distractors, _ui(rng, cfg.objects.count), variants,
                              float(cfg.objects.variant_ratio))
    return out


def _metallic(rng: np.random.Generator, probability: float, entry: CatalogueEntry) -> float:
    """1.0 with ``probability``, else 0.0; always 0.0 for a target, which keeps its own look (the draw is made
    either way, so the scene's later draws do not depend on it)."""
    metal = float(rng.uniform() < probability)
    return 0.0 if entry.role == "target" else metal


def upright_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A rotation about the world z axis by a uniform angle, as a unit quaternion (w, x, y, z), w >= 0: the
    object's z axis stays up."""
    a = float(rng.uniform(-np.pi, np.pi))
    return (float(np.cos(a / 2)), 0.0, 0.0, float(np.sin(a / 2)))


def _drop_positions(rng: np.random.Generator, half_extents: np.ndarray, platform: float, area_fraction: float,
                    base_height: float, clearance: float, candidates: int) -> np.ndarray:
    """Collision-free start positions (N, 3), metres: the objects' world boxes stacked greedily, low.

    ``half_extents`` (N, 3): half sides of each object's axis-aligned world box at its start orientation
    (:func:`world_half_extents`), centred on its position. Object by object, ``candidates`` spots are drawn
    over the central ``area_fraction`` of the platform; at each spot the box rests ``clearance`` above every box
    placed before it that it overlaps in x and y (and above the plane ``base_height`` over the platform), and
    the lowest spot wins. No two boxes overlap (nor, inside them, the objects, whatever their shapes), and the
    pile starts as low as it can, so objects fall a few centimetres onto each other instead of metres: drops
    from high, overlapping or stacked grids threw objects about and over the walls.
    """
    n = len(half_extents)
    half = platform * area_fraction / 2
    pos = np.zeros((n, 3))
    for i, h in enumerate(half_extents):
        lim = np.maximum(half - h[:2], 0.0)
        xy = rng.uniform(-lim, lim, size=(int(candidates), 2))
        z = np.full(len(xy), base_height + h[2])
        if i:
            reach = h[None, None, :2] + half_extents[None, :i, :2] + clearance  # (1, i, 2)
            overlap = np.all(np.abs(xy[:, None, :] - pos[None, :i, :2]) < reach, axis=-1)  # (candidates, i)
            tops = pos[:i, 2] + half_extents[:i, 2] + h[2] + clearance
            z = np.maximum(z, np.where(overlap, tops[None, :], -np.inf).max(axis=1))
        k = int(np.argmin(z))
        pos[i] = (xy[k, 0], xy[k, 1], z[k])
    return pos


def world_half_extents(entry: CatalogueEntry, quaternion: tuple[float, float, float, float]) -> np.ndarray:
    """Half sides (3,), metres, of the axis-aligned world box centred on the object's origin that holds its
    bounding box turned by ``quaternion`` (w, x, y, z): the box itself for a normalized asset (its origin is its
    box centre), a larger one around a BOP model's own origin (``entry.box_center``)."""
    ext = np.asarray(entry.extents if entry.extents is not None else (entry.largest_extent,) * 3, float)
    R = quat_wxyz_to_matrix(quaternion)
    half = np.abs(R) @ (ext / 2)
    if entry.box_center is not None:
        half = half + np.abs(R @ np.asarray(entry.box_center, float))
    return half


def _sample_lights(rng: np.random.Generator, cfg) -> tuple[LightSpec, ...]:
    lights = []
    for _ in range(_ui(rng, cfg.count)):
        kind = str(cfg.types[int(rng.integers(len(cfg.types)))])
        dist, el, az = _u(rng, cfg.distance), np.deg2rad(_u(rng, cfg.elevation_deg)), rng.uniform(0, 2 * np.pi)
        pos = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        lights.append(LightSpec(kind=kind, position=tuple(float(v) for v in pos), power=_u(rng, cfg.power),
                                size=_u(rng, cfg.size), color_temperature=_u(rng, cfg.color_temperature),
                                spot_angle=float(np.deg2rad(_u(rng, cfg.spot_angle_deg))) if kind == "spot" else 0.0))
    return tuple(lights)


def _sample_dome(rng: np.random.Generator, cfg, hdr_files: list[str]) -> DomeSpec:
    hdr = hdr_files[int(rng.integers(len(hdr_files)))] if hdr_files else None
    return DomeSpec(hdr_path=hdr, rotation_z=float(rng.uniform(0, 2 * np.pi)), strength=_u(rng, cfg.strength),
                    sun_elevation=float(np.deg2rad(_u(rng, cfg.sun_elevation_deg))),
                    sun_rotation=float(rng.uniform(0, 2 * np.pi)), air_density=_u(rng, cfg.air_density),
                    dust_density=_u(rng, cfg.dust_density))


def _intrinsics(fx_at_640: float, width: int, height: int) -> tuple[tuple[float, float, float], ...]:
    """K of a camera whose focal length is ``fx_at_640`` pixels at image width 640 (scaled with the width),
    principal point at the image centre (W/2 - 0.5, H/2 - 0.5: Blender without lens shift)."""
    f = float(fx_at_640) * width / 640.0
    return ((f, 0.0, width / 2.0 - 0.5), (0.0, f, height / 2.0 - 0.5), (0.0, 0.0, 1.0))


def given_intrinsics(K4) -> tuple[tuple[float, float, float], ...]:
    """K of ``cameras.K`` (``[fx, fy, cx, cy]``, a target dataset's camera): Blender renders square pixels, so fx and
    fy (within 1 % of each other, checked by the config) become their geometric mean; the principal point is
    rendered with a lens shift."""
    fx, fy, cx, cy = (float(v) for v in K4)
    f = float(np.sqrt(fx * fy))
    return ((f, 0.0, cx), (0.0, f, cy), (0.0, 0.0, 1.0))


def shared_intrinsics(cfg) -> np.ndarray | None:
    """The (3, 3) K every view of a dataset made with the generation config ``cfg`` has, or None when the
    focal length is drawn per camera (``cameras.fx`` a range with min < max, the paper's setting)."""
    if cfg.cameras.get("K") is not None:
        return np.asarray(given_intrinsics(cfg.cameras.K))
    lo, hi = (float(v) for v in cfg.cameras.fx)
    return np.asarray(_intrinsics(lo, int(cfg.image.width), int(cfg.image.height))) if lo == hi else None


def _sample_cameras(rng: np.random.Generator, cfg, n_objects: int, width: int, height: int) -> tuple[CameraSpec, ...]:
    cams = []
    for _ in range(int(cfg.count)):
        K = given_intrinsics(cfg.K) if cfg.get("K") is not None else _intrinsics(_u(rng, cfg.fx), width, height)
        cams.append(CameraSpec(
            target_object=int(rng.integers(n_objects)),
            target_jitter=tuple(float(v) for v in rng.uniform(-1, 1, size=3) * float(cfg.target_jitter)),
            radius=_u(rng, cfg.radius), azimuth=float(rng.uniform(0, 2 * np.pi)),
            elevation=float(np.deg2rad(_u(rng, cfg.elevation_deg))), roll=float(np.deg2rad(_u(rng, cfg.roll_deg))),
            K=K, width=int(width), height=int(height)))
    return tuple(cams)


def sample_scene(cfg, run_seed: int, scene_index: int, catalogue: list[CatalogueEntry],
                 variants: dict[str, list[str]] | None = None, hdr_files: list[str] | None = None) -> SceneSpec:
    """Draw scene ``scene_index`` of run ``run_seed`` from the generation config ``cfg`` (OmegaConf or dict-like)."""
    rng = scene_rng(run_seed, scene_index)
    oc, mc, pc = cfg.objects, cfg.materials, cfg.physics
    if any(e.role == "target" for e in catalogue):
        entries = _choose_targets_and_distractors(rng, cfg, catalogue, variants or {})
    else:
        entries = choose_objects(rng, catalogue, _ui(rng, oc.count), variants or {}, float(oc.variant_ratio))
    platform_size = _u(rng, cfg.platform.size)
    upright = bool(cfg.get("targets", {}).get("upright", False))
    quaternions = [upright_quaternion(rng) if upright and e.role == "target" else random_quaternion(rng)
                   for e in entries]
    half = np.array([world_half_extents(e, q) for e, q in zip(entries, quaternions)]).reshape(-1, 3)
    dc = cfg.drop
    positions = _drop_positions(rng, half, platform_size, float(dc.area_fraction), float(dc.base_height),
                                float(dc.clearance), int(dc.candidates))
    # the invisible walls stand above the whole starting pile, so nothing can leave over them
    top = float((positions[:, 2] + half[:, 2]).max()) if len(entries) else 0.0
    wall_height = max(float(cfg.platform.wall_height), top + float(dc.clearance))
    objects = tuple(
        ObjectSpec(obj_id=e.obj_id, asset_key=e.asset_key, diameter=e.diameter, position=tuple(float(v) for v in p),
                   quaternion=q, base_color=asset_color(e.asset_key), roughness=_u(rng, mc.roughness),
                   metallic=_metallic(rng, float(mc.metallic_probability), e),
                   specular=_u(rng, mc.specular), friction=_u(rng, pc.friction), restitution=_u(rng, pc.restitution),
                   density=_u(rng, pc.density), labelled=e.labelled)
        for e, p, q in zip(entries, positions, quaternions))
    platform = PlatformSpec(size=platform_size, thickness=float(cfg.platform.thickness),
                            wall_height=wall_height, base_color=_random_color(rng),
                            color_2=_random_color(rng), roughness=_u(rng, mc.roughness),
                            texture_kind=("noise", "checker", "wave", "voronoi")[int(rng.integers(4))],
                            texture_scale=_u(rng, mc.platform_texture_scale))
    physics = PhysicsSpec(fps=int(pc.fps), substeps=int(pc.substeps), solver_iterations=int(pc.solver_iterations),
                          max_seconds=float(pc.max_seconds), min_seconds=float(pc.min_seconds),
                          check_every=int(pc.check_every), lin_vel_threshold=float(pc.lin_vel_threshold),
                          ang_vel_threshold=float(pc.ang_vel_threshold), collision_margin=float(pc.collision_margin),
                          max_escaped_fraction=float(pc.max_escaped_fraction), deactivation=bool(pc.deactivation),
                          deactivate_lin_vel=float(pc.deactivate_lin_vel),
                          deactivate_ang_vel=float(pc.deactivate_ang_vel),
                          stage_seconds=float(pc.stage_seconds), freeze_at_rest=bool(pc.freeze_at_rest),
                          hull_subdivisions=int(pc.hull_subdivisions))
    rc = cfg.render
    render = RenderSpec(samples=int(rc.samples), adaptive_threshold=float(rc.adaptive_threshold), denoise=bool(rc.denoise),
                        max_bounces=int(rc.max_bounces), exposure=_u(rng, rc.exposure), threads=int(rc.threads),
                        rgb_format=str(rc.rgb_format), depth_scale=float(cfg.writer.depth_scale),
                        tone_mapping=str(rc.tone_mapping), auto_exposure=bool(rc.auto_exposure),
                        exposure_key=float(rc.exposure_key), device=str(rc.device))
    lights = _sample_lights(rng, cfg.lights)
    dome = _sample_dome(rng, cfg.dome, hdr_files or [])
    cameras = _sample_cameras(rng, cfg.cameras, len(objects), int(cfg.image.width), int(cfg.image.height))
    sequence = None
    sc = cfg.get("sequence")
    if sc is not None and int(sc.frames) > 0:
        cameras = _sequence_cameras(rng, sc, cameras[0])
        moving = int(cameras[0].target_object) if bool(sc.moving_object) else -1
        sequence = SequenceSpec(frames=int(sc.frames), moving_object=moving, lift=float(sc.lift),
                                spin=float(np.deg2rad(float(sc.spin_deg))))
    return SceneSpec(scene_id=int(scene_index), run_seed=int(run_seed), objects=objects, lights=lights, dome=dome,
                     cameras=cameras, platform=platform, physics=physics, render=render, sequence=sequence,
                     depth_sensor=DepthSensorSpec.from_config(cfg.get("depth_sensor")))


def _sequence_cameras(rng: np.random.Generator, sc, first: CameraSpec) -> tuple[CameraSpec, ...]:
    """A smooth orbit: azimuth sweeps an arc, elevation and radius wobble gently, all aimed at one target."""
    from dataclasses import replace

    n = int(sc.frames)
    arc = np.deg2rad(_u(rng, sc.arc_deg)) * (1 if rng.uniform() < 0.5 else -1)
    phase = rng.uniform(0, 2 * np.pi)
    s = np.linspace(0.0, 1.0, n)
    wob_el = np.deg2rad(float(sc.elevation_wobble_deg))
    cams = []
    for si in s:
        el = float(np.clip(first.elevation + wob_el * np.sin(2 * np.pi * si + phase), np.deg2rad(5), np.deg2rad(89)))
        r = first.radius * (1 + float(sc.radius_wobble) * np.sin(np.pi * si))
        cams.append(replace(first, azimuth=float(first.azimuth + arc * si), elevation=el, radius=float(r)))
    return tuple(cams)
