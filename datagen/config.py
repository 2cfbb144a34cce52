"""Generation config: ``configs/generate/paper.yaml`` is the base, a preset overlays it, ``key=value`` overrides last.

Every composed config is validated before anything uses it (:func:`validate_generate_config`), so a typo or a
bad value is one line naming the key, the value and what is expected, raised as :class:`ConfigError` before a
run writes a single file. What is checked, leaf by leaf:

- the name: every key must exist in ``paper.yaml`` (a preset or an override cannot add keys);
- the type, taken from ``paper.yaml``: an integer where the base has one, a number (integers accepted) where
  it has a float, ``true``/``false`` where a bool, a string where a string; ``null`` only where the base is
  ``null`` (``dome.hdr_dir``: null or a folder; ``objects.max_assets``: null or an integer; ``cameras.K``: null
  or four numbers ``[fx, fy, cx, cy]`` with fx and fy within 1 %);
- a two-number list in the base is a range ``[min, max]`` with ``min <= max``, of integers where the base's
  are (``objects.count``, ``lights.count``), a one-element or scalar value is refused;
- the bounds in :data:`_BOUNDS` (counts >= 1 or >= 0, sizes > 0, probabilities in [0, 1], image sides >= 16,
  samples >= 1, ...) on a scalar or on both ends of a range, and the allowed words in :data:`_CHOICES`;
- numbers are finite, and ``physics.min_seconds <= physics.max_seconds``.
"""
from __future__ import annotations

import difflib
import functools
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from datagen.render_device import DEVICE_CHOICES
from datagen.tonemap import TONE_CURVES
from geometry.errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
PRESETS = ("paper", "fast", "bop")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def available_presets() -> list[str]:
    """The preset names: one per ``configs/generate/*.yaml``."""
    return sorted(p.stem for p in (CONFIG_DIR / "generate").glob("*.yaml"))


def load_generate_config(preset: str = "paper", overrides: list[str] | None = None) -> DictConfig:
    """Compose and validate the generation config; a :class:`ConfigError` names what is wrong.

    ``overrides``: ``key=value`` strings with values in YAML syntax (``render.samples=32``,
    ``objects.count=[20,30]``, ``dome.hdr_dir=null``). Unknown keys are an error (typos must not pass silently).
    """
    base_dir = CONFIG_DIR / "generate"
    names = available_presets()
    if not isinstance(preset, str) or preset not in names:
        raise ConfigError(f"--preset: unknown preset {preset!r}; expected one of {', '.join(names)}")
    cfg = OmegaConf.load(base_dir / "paper.yaml")
    if preset != "paper":
        cfg = OmegaConf.merge(cfg, OmegaConf.load(base_dir / f"{preset}.yaml"))
    data = OmegaConf.to_container(cfg, resolve=False)
    for item in overrides or []:
        key, value = _parse_override(item)
        _set(data, key, value)
    cfg = OmegaConf.create(data)
    validate_generate_config(cfg)
    return cfg


def config_to_dict(cfg: DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)


# ------------------------------------------------------------------------------------------- overrides
def _parse_override(item: str) -> tuple[str, Any]:
    """``key=value`` -> (key, value parsed as YAML); the key must name a leaf of ``paper.yaml``."""
    if not isinstance(item, str) or "=" not in item:
        raise ConfigError(f"bad override {item!r}: expected key=value, e.g. render.samples=32")
    key, text = item.split("=", 1)
    key = key.strip()
    if not _KEY.fullmatch(key):
        raise ConfigError(f"bad override {item!r}: {key!r} is not a config key (expected dotted names such as "
                          f"render.samples)")
    leaves = _base_leaves()
    if key not in leaves:
        sections = sorted({k.rsplit(".", i)[0] for k in leaves for i in range(1, k.count(".") + 1)})
        if key in sections:
            inside = [k for k in leaves if k.startswith(key + ".")]
            raise ConfigError(f"bad override {item}: {key} is a section, not a value; set its keys, e.g. "
                              f"{inside[0]}=...")
        close = difflib.get_close_matches(key, list(leaves), n=1)
        raise ConfigError(f"bad override {item}: unknown key {key}" + (f" (did you mean {close[0]}?)" if close else
                                                                        " (see configs/generate/paper.yaml)"))
    try:
        value = OmegaConf.to_container(OmegaConf.from_dotlist([f"v={text}"]), resolve=False)["v"]
    except Exception as exc:
        raise ConfigError(f"bad override {item}: {key}: cannot read {text!r} ({exc})") from None
    return key, value


def _set(data: dict, key: str, value: Any) -> None:
    *parents, leaf = key.split(".")
    for p in parents:
        data = data[p]
    data[leaf] = value


# ------------------------------------------------------------------------------------------- validation
@dataclass(frozen=True)
class _Bound:
    """``lo <= v <= hi`` (``<`` where open); None = unbounded on that side."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def ok(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def text(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f" in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f" {'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.hi is not None:
            return f" {'<' if self.hi_open else '<='} {_num(self.hi)}"
        return ""


ANY = _Bound()
POSITIVE = _Bound(0, lo_open=True)
NONNEG = _Bound(0)
UNIT = _Bound(0, 1)
AT_LEAST_1 = _Bound(1)
ELEVATION = _Bound(-90, 90)

_BOUNDS: dict[str, _Bound] = {
    "image.width": _Bound(16), "image.height": _Bound(16),
    "objects.count": AT_LEAST_1, "objects.size": POSITIVE, "objects.sizes_per_asset": AT_LEAST_1,
    "objects.variant_ratio": UNIT, "objects.max_assets": AT_LEAST_1,
    "platform.size": POSITIVE, "platform.thickness": POSITIVE, "platform.wall_height": POSITIVE,
    "drop.area_fraction": _Bound(0, 1, lo_open=True), "drop.base_height": NONNEG, "drop.clearance": NONNEG,
    "drop.candidates": AT_LEAST_1,
    "physics.fps": AT_LEAST_1, "physics.substeps": AT_LEAST_1, "physics.solver_iterations": AT_LEAST_1,
    "physics.max_seconds": POSITIVE, "physics.min_seconds": NONNEG, "physics.check_every": AT_LEAST_1,
    "physics.lin_vel_threshold": POSITIVE, "physics.ang_vel_threshold": POSITIVE, "physics.friction": NONNEG,
    "physics.restitution": UNIT, "physics.density": POSITIVE, "physics.collision_margin": NONNEG,
    "physics.max_escaped_fraction": UNIT, "physics.deactivate_lin_vel": POSITIVE, "physics.deactivate_ang_vel": POSITIVE,
    "physics.stage_seconds": NONNEG, "physics.hull_subdivisions": NONNEG,
    "lights.count": NONNEG, "lights.power": NONNEG, "lights.size": POSITIVE, "lights.distance": POSITIVE,
    "lights.elevation_deg": ELEVATION, "lights.color_temperature": POSITIVE,
    "lights.spot_angle_deg": _Bound(0, 180, lo_open=True),
    "dome.strength": NONNEG, "dome.sun_elevation_deg": ELEVATION, "dome.air_density": NONNEG,
    "dome.dust_density": NONNEG,
    "cameras.count": AT_LEAST_1, "cameras.radius": POSITIVE, "cameras.elevation_deg": _Bound(0, 90),
    "cameras.roll_deg": ANY, "cameras.fx": POSITIVE, "cameras.K": POSITIVE, "cameras.target_jitter": NONNEG,
    "targets.count": AT_LEAST_1, "targets.variant_ratio": UNIT, "targets.distractor_obj_ids_from": AT_LEAST_1,
    "materials.roughness": UNIT, "materials.metallic_probability": UNIT, "materials.specular": UNIT,
    "materials.platform_texture_scale": POSITIVE,
    "render.samples": AT_LEAST_1, "render.adaptive_threshold": NONNEG, "render.max_bounces": NONNEG,
    "render.exposure": ANY, "render.threads": NONNEG, "render.exposure_key": _Bound(0, 1, lo_open=True),
    "depth_sensor.noise_base": NONNEG, "depth_sensor.noise_quad": NONNEG, "depth_sensor.noise_z0": NONNEG,
    "depth_sensor.edge_jump": POSITIVE, "depth_sensor.edge_px": NONNEG, "depth_sensor.edge_drop": UNIT,
    "depth_sensor.dark_threshold": UNIT, "depth_sensor.dark_drop": UNIT, "depth_sensor.specular_drop": UNIT,
    "depth_sensor.specular_roughness": UNIT, "depth_sensor.disparity_step": NONNEG,
    "depth_sensor.baseline": POSITIVE,
    "writer.depth_scale": POSITIVE, "writer.scenes_per_shard": AT_LEAST_1, "writer.scene_timeout_s": POSITIVE,
    "sequence.frames": NONNEG, "sequence.arc_deg": NONNEG, "sequence.elevation_wobble_deg": NONNEG,
    "sequence.radius_wobble": _Bound(0, 1, hi_open=True), "sequence.lift": NONNEG, "sequence.spin_deg": ANY,
}
"""Bounds of every numeric leaf (of a scalar, or of both ends of a range)."""

_CHOICES: dict[str, tuple[str, ...]] = {
    "render.rgb_format": ("jpg", "png"),
    "render.device": DEVICE_CHOICES,
    "render.tone_mapping": TONE_CURVES,
    "lights.types": ("point", "area", "spot"),
}
"""Allowed words of string leaves (for a list such as ``lights.types``: of each element)."""

_NULLABLE: dict[str, type | int] = {"dome.hdr_dir": str, "objects.max_assets": int, "cameras.K": 4}
"""Leaves whose base value is ``null``: what they may be instead (a number n: a list of n numbers)."""

_NUMBERS = frozenset({"writer.scene_timeout_s"})
"""Leaves written as integers in ``paper.yaml`` that take any number (seconds)."""


def validate_generate_config(cfg: DictConfig | Mapping) -> None:
    """Check a composed generation config against ``paper.yaml`` (module docstring); raise ConfigError."""
    try:
        data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    except Exception as exc:  # a bad ${...} interpolation
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"generate config: cannot resolve an interpolation: {first}") from None
    base = _base_leaves()
    have = dict(_leaves(data, stop=frozenset(base)))
    for key in have:
        if key not in base:
            close = difflib.get_close_matches(key, list(base), n=1)
            raise ConfigError(f"{key}: unknown config key" + (f" (did you mean {close[0]}?)" if close else
                                                               " (see configs/generate/paper.yaml)"))
    for key, base_value in base.items():
        if key not in have:
            raise ConfigError(f"{key}: missing from the config (expected {_describe(key, base_value)})")
        _check_leaf(key, have[key], base_value)
    K = data["cameras"]["K"]
    if K is not None and abs(K[0] - K[1]) > 0.01 * min(K[0], K[1]):
        raise ConfigError(f"cameras.K: fx {format_value(K[0])} and fy {format_value(K[1])} differ by more than 1 %; "
                          "Blender renders square pixels (every view's K then has fx = fy = sqrt(fx fy))")
    physics = data["physics"]
    if physics["min_seconds"] > physics["max_seconds"]:
        raise ConfigError(f"physics.min_seconds: expected at most physics.max_seconds "
                          f"({format_value(physics['max_seconds'])}), got {format_value(physics['min_seconds'])}")


def _check_leaf(key: str, value: Any, base_value: Any) -> None:
    if base_value is None:
        kind = _NULLABLE[key]
        if value is None:
            return
        if isinstance(kind, int):
            ok = (isinstance(value, list) and len(value) == kind
                  and all(_is_number(v) and math.isfinite(v) and _BOUNDS[key].ok(v) for v in value))
        else:
            ok = isinstance(value, str) and value != "" if kind is str else _is_int(value) and _BOUNDS[key].ok(value)
        if not ok:
            raise ConfigError(f"{key}: expected {_describe(key, base_value)}, got {format_value(value)}")
        return
    if not _fits(key, value, base_value):
        raise ConfigError(f"{key}: expected {_describe(key, base_value)}, got {format_value(value)}"
                          f"{_tip(key, value, base_value)}")


def _fits(key: str, value: Any, base_value: Any) -> bool:
    if isinstance(base_value, bool):
        return isinstance(value, bool)
    if isinstance(base_value, (int, float)):
        return _number_fits(key, value, isinstance(base_value, int) and key not in _NUMBERS)
    if isinstance(base_value, str):
        return isinstance(value, str) and (key not in _CHOICES or value in _CHOICES[key])
    if _is_range(base_value):
        return (isinstance(value, list) and len(value) == 2
                and all(_number_fits(key, v, _is_int(base_value[0])) for v in value) and value[0] <= value[1])
    if isinstance(base_value, list):  # a list of words
        return (isinstance(value, list) and len(value) > 0
                and all(isinstance(v, str) and v in _CHOICES.get(key, (v,)) for v in value))
    raise AssertionError(f"paper.yaml leaf {key} of an unexpected type {type(base_value).__name__}")


def _number_fits(key: str, v: Any, integer: bool) -> bool:
    if not (_is_int(v) if integer else _is_number(v)):
        return False
    return math.isfinite(v) and _BOUNDS[key].ok(v)


def _describe(key: str, base_value: Any) -> str:
    bound = _BOUNDS[key].text() if key in _BOUNDS else ""
    if base_value is None:
        kind = _NULLABLE[key]
        if isinstance(kind, int):
            return f"null or a list of {kind} numbers{bound}" + (" ([fx, fy, cx, cy] pixels)" if key == "cameras.K"
                                                                 else "")
        return "null or a folder path" if kind is str else f"null or an integer{bound}"
    if isinstance(base_value, bool):
        return "true or false"
    if isinstance(base_value, int) and key not in _NUMBERS:
        return f"an integer{bound}"
    if isinstance(base_value, (int, float)):
        return f"a number{bound}"
    if isinstance(base_value, str):
        return f"one of {', '.join(_CHOICES[key])}" if key in _CHOICES else "a string"
    if _is_range(base_value):
        what = "integers" if _is_int(base_value[0]) else "numbers"
        return f"a range [min, max] of {what}{bound} with min <= max"
    if key in _CHOICES:
        return f"a non-empty list drawn from {', '.join(_CHOICES[key])}"
    return "a non-empty list of strings"


def _tip(key: str, value: Any, base_value: Any) -> str:
    """For a range given as one number: how to write a fixed value."""
    if not _is_range(base_value) or not _is_number(value):
        return ""
    fixed = f"{key}=[{format_value(value)},{format_value(value)}]"
    if key.endswith(".count"):
        return f" (for exactly {format_value(value)} {key.split('.')[0]} use {fixed})"
    return f" (for a fixed value use {fixed})"


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_range(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else str(v)


def format_value(v: Any) -> str:
    """A config value as the user would write it in an override (``null``, ``true``, ``'abc'``, ``[1, 2]``)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(format_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {format_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def _leaves(data: Mapping, prefix: str = "", stop: frozenset[str] = frozenset()) -> Iterator[tuple[str, Any]]:
    """(dotted key, value) of every leaf; a key in ``stop`` is a leaf even when its value is a mapping."""
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and key not in stop:
            yield from _leaves(v, key + ".", stop)
        else:
            yield key, v


@functools.lru_cache(maxsize=1)
def _base_leaves_cached() -> tuple[tuple[str, Any], ...]:
    base = OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "generate" / "paper.yaml"), resolve=True)
    return tuple(_leaves(base))


def _base_leaves() -> dict[str, Any]:
    """``paper.yaml`` as {dotted key: value} (a fresh dict; the cache keeps a tuple)."""
    import copy

    return {k: copy.deepcopy(v) for k, v in _base_leaves_cached()}
