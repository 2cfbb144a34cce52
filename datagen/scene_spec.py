"""Scene description as plain data, sampled without Blender.

A :class:`SceneSpec` holds every random choice of one scene; it is drawn by
:func:`datagen.scene_sampling.sample_scene` from a generator seeded by (run seed, scene index), so scene 17 of a
run is the same wherever and whenever it is generated. Blender only executes a spec (``datagen/blender``).
Cameras aim at a settled object, so their final pose is resolved after physics by :func:`resolve_camera`, a pure
function of the spec and the settled positions.

Units: metres, radians (``*_deg`` fields in degrees where named), watts, kelvin. World frame: z up, platform top
at z = 0, centred at the origin.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from datagen.sensor_depth import DepthSensorSpec
from geometry.camera import look_at

SPEC_VERSION = 2
LightKind = Literal["point", "area", "spot"]


@dataclass(frozen=True)
class CatalogueEntry:
    """One obj_id: an asset (or texture variant) at one size: the unit-diameter mesh scaled by ``diameter``."""

    obj_id: int
    asset_key: str
    original_key: str
    size_index: int
    diameter: float       # metres (= metres per unit of the normalized, unit-diameter mesh)
    largest_extent: float  # metres
    category: str
    split: str
    extents: tuple[float, float, float] | None = None  # metres: bounding box sides in the object frame
                                                       # (None, catalogues before it: a cube of largest_extent)
    role: Literal["object", "target", "distractor"] = "object"  # target: a BOP dataset's object at its true
                                                                 # size under its obj_id (datagen.targets)
    labelled: bool = True                                        # False: rendered, left out of the labels
    box_center: tuple[float, float, float] | None = None  # metres, object frame: the bounding box's centre
                                                          # (None: the origin, as normalized assets have it)

    def __post_init__(self):
        for name in ("extents", "box_center"):  # read back from JSON as lists
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))


@dataclass(frozen=True)
class ObjectSpec:
    obj_id: int
    asset_key: str
    diameter: float                    # metres (= metres per unit of the normalized, unit-diameter mesh)
    position: tuple[float, float, float]  # drop position, world
    quaternion: tuple[float, float, float, float]  # drop orientation (w, x, y, z)
    base_color: tuple[float, float, float]  # linear RGB, used when the asset has no texture (asset_color)
    roughness: float
    metallic: float
    specular: float
    friction: float
    restitution: float
    density: float                     # kg/m^3
    labelled: bool = True              # False: an unlabelled distractor (rendered, in no label, model or USD)


@dataclass(frozen=True)
class LightSpec:
    kind: LightKind
    position: tuple[float, float, float]
    power: float                       # watts
    size: float                        # metres (radius for point/spot, side for area)
    color_temperature: float           # kelvin
    spot_angle: float = 0.0            # radians, spot lights only


@dataclass(frozen=True)
class DomeSpec:
    hdr_path: str | None               # environment map; None = procedural sky
    rotation_z: float                  # radians
    strength: float
    sun_elevation: float               # radians (procedural sky)
    sun_rotation: float                # radians (procedural sky)
    air_density: float
    dust_density: float


@dataclass(frozen=True)
class CameraSpec:
    """A camera on a hemisphere around a settled object; see :func:`resolve_camera`."""

    target_object: int                 # index into SceneSpec.objects
    target_jitter: tuple[float, float, float]
    radius: float
    azimuth: float
    elevation: float
    roll: float
    K: tuple[tuple[float, float, float], ...]
    width: int
    height: int


@dataclass(frozen=True)
class PlatformSpec:
    size: float
    thickness: float
    wall_height: float
    base_color: tuple[float, float, float]
    color_2: tuple[float, float, float]
    roughness: float
    texture_kind: Literal["noise", "checker", "wave", "voronoi"]
    texture_scale: float


@dataclass(frozen=True)
class PhysicsSpec:
    fps: int
    substeps: int
    solver_iterations: int
    max_seconds: float
    min_seconds: float
    check_every: int
    lin_vel_threshold: float
    ang_vel_threshold: float
    collision_margin: float
    max_escaped_fraction: float
    deactivation: bool = False         # Bullet's sleeping (specs written before it: off)
    deactivate_lin_vel: float = 0.05   # m/s
    deactivate_ang_vel: float = 0.3    # rad/s
    stage_seconds: float = 0.0         # settle in stages of this length, freezing what rests (0: one bake)
    freeze_at_rest: bool = False       # freeze each object once it rests, in one bake (specs before it: stages)
    hull_subdivisions: int = 0         # > 0: convex objects collide as a few-vertex hull (specs before it: own hull)


@dataclass(frozen=True)
class RenderSpec:
    samples: int
    adaptive_threshold: float
    denoise: bool
    max_bounces: int
    exposure: float                    # stops (this scene's draw of render.exposure)
    threads: int
    rgb_format: str
    depth_scale: float
    tone_mapping: str = "standard"     # datagen.tonemap: standard | filmic (specs written before it: standard)
    auto_exposure: bool = False
    exposure_key: float = 0.18         # linear log-average luminance the auto exposure aims at
    device: str = "cpu"                # auto | cpu | cuda | optix (datagen.render_device; specs before it: cpu)


@dataclass(frozen=True)
class SequenceSpec:
    """A tracking sequence: cameras follow a smooth path; optionally one object moves along a smooth path."""

    frames: int
    moving_object: int                 # index into SceneSpec.objects, -1 = none
    lift: float                        # metres, peak height above the settled pose
    spin: float                        # radians about world z over the sequence


def object_motion(seq: "SequenceSpec", frame: int) -> np.ndarray:
    """World-frame motion (4x4) applied to the moving object's settled pose at ``frame``: lift and spin about
    its own centre, smooth (sin^2 bump for the lift, linear spin)."""
    s = frame / max(seq.frames - 1, 1)
    M = np.eye(4)
    a = seq.spin * s
    M[:3, :3] = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    M[2, 3] = seq.lift * np.sin(np.pi * s) ** 2
    return M


@dataclass(frozen=True)
class SceneSpec:
    scene_id: int
    run_seed: int
    objects: tuple[ObjectSpec, ...]
    lights: tuple[LightSpec, ...]
    dome: DomeSpec
    cameras: tuple[CameraSpec, ...]
    platform: PlatformSpec
    physics: PhysicsSpec
    render: RenderSpec
    sequence: SequenceSpec | None = None
    depth_sensor: DepthSensorSpec | None = None  # None: the depth files hold the exact rendered depth
    version: int = SPEC_VERSION

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> "SceneSpec":
        return spec_from_dict(json.loads(text))


def spec_from_dict(d: dict[str, Any]) -> SceneSpec:
    """Inverse of ``asdict``: rebuild nested frozen dataclasses (lists become tuples)."""
    if d.get("version") != SPEC_VERSION:
        raise ValueError(f"scene spec version {d.get('version')!r}, expected {SPEC_VERSION}")

    def tup(x):
        return tuple(tup(v) for v in x) if isinstance(x, list) else x

    def build(klass, data):
        return klass(**{k: tup(v) for k, v in data.items()})

    return SceneSpec(
        scene_id=d["scene_id"], run_seed=d["run_seed"], version=d["version"],
        objects=tuple(build(ObjectSpec, o) for o in d["objects"]),
        lights=tuple(build(LightSpec, o) for o in d["lights"]),
        dome=build(DomeSpec, d["dome"]),
        cameras=tuple(build(CameraSpec, o) for o in d["cameras"]),
        platform=build(PlatformSpec, d["platform"]),
        physics=build(PhysicsSpec, d["physics"]),
        render=build(RenderSpec, d["render"]),
        sequence=build(SequenceSpec, d["sequence"]) if d.get("sequence") else None,
        depth_sensor=build(DepthSensorSpec, d["depth_sensor"]) if d.get("depth_sensor") else None,
    )


def resolve_camera(cam: CameraSpec, settled_positions: np.ndarray, kept: np.ndarray | None = None) -> np.ndarray:
    """``T_world_cam`` (4x4, OpenCV) of a camera aiming at its target object's settled centre.

    ``kept`` marks objects still in the scene; if the target was dropped, the nearest kept object (by index
    order, deterministic) is used instead. The eye is kept above the platform.
    """
    n = len(settled_positions)
    idx = cam.target_object
    if kept is not None and not kept[idx]:
        candidates = np.flatnonzero(kept)
        if len(candidates) == 0:
            raise ValueError("no object left in the scene to aim the camera at")
        idx = int(candidates[np.argmin(np.abs(candidates - idx))])
    if not 0 <= idx < n:
        raise ValueError(f"camera target_object {idx} out of range for {n} objects")
    target = np.asarray(settled_positions[idx], float) + np.asarray(cam.target_jitter)
    d = np.array([np.cos(cam.elevation) * np.cos(cam.azimuth), np.cos(cam.elevation) * np.sin(cam.azimuth),
                  np.sin(cam.elevation)])
    eye = target + cam.radius * d
    eye[2] = max(eye[2], 0.02)
    return look_at(eye, target, up=(0.0, 0.0, 1.0), roll=cam.roll)
