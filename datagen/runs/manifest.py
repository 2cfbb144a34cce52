"""The dataset manifest (``dataset.json``), the object catalogue file (``objects.json``) and ``failures.json``.

:func:`open_existing` reads what a dataset folder already holds and refuses (``ConfigError``) one made with
another seed, split or config; :func:`create` writes both files of a new dataset (and BOP's root ``camera.json``
when every view will share one K: ``cameras.fx`` fixed; with the paper's focal-length range each camera has its
own, so there is none and ``scene_camera.json`` holds each view's); :func:`finish` records the failed scenes and
the counts at the end of a run. Schemas: docs/dataset_format.md and ``dataset.layout``.
"""
from __future__ import annotations

import json
import platform
import time
import warnings
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from assets.library import Library
from datagen.catalogue import build_catalogue, catalogue_from_json, catalogue_to_json, entries_by_obj_id
from datagen.config import config_to_dict, format_value, load_generate_config
from datagen.scene_sampling import shared_intrinsics
from datagen.scene_spec import CatalogueEntry
from dataset.bop import camera_json
from dataset.io import read_json, write_json
from dataset.layout import DatasetLayout
from dataset.shards import ShardIndex
from geometry.errors import ConfigError

DATASET_VERSION = 1
PACKAGES = ("fpsynth", "bpy", "numpy", "trimesh", "warp-lang", "webdataset", "OpenEXR")
"""Packages whose versions the manifest records."""


def package_versions() -> dict[str, str]:
    """Python's and :data:`PACKAGES`' versions (those installed)."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def read_catalogue(out: Path) -> list[CatalogueEntry]:
    """The catalogue saved in ``objects.json`` of the dataset ``out``."""
    return catalogue_from_json(read_json(DatasetLayout(out).objects, "objects file")["catalogue"])


def open_existing(out: Path, cfg: DictConfig, lib: Library, seed: int,
                  split: str | None) -> tuple[dict, list[CatalogueEntry]] | None:
    """The manifest and catalogue of the dataset already in ``out``, or None when there is none yet.

    Refuses (ConfigError) a dataset made with another seed, split or config: its scenes would not match the
    new ones. Reads only, so a refused command leaves the folder as it was.
    """
    layout = DatasetLayout(out)
    if not layout.manifest.exists():
        return None
    manifest = read_json(layout.manifest, "dataset manifest")
    preset = str(manifest.get("preset") or "paper")
    adopt_legacy_settings(cfg, manifest.get("config") or {}, preset)
    resolved = config_to_dict(cfg)
    stored = with_new_defaults(manifest.get("config") or {}, resolved, preset)
    differences = [f"{name} ({format_value(want)} here, {format_value(have)} in the dataset)"
                   for name, have, want in (("seed", manifest.get("seed"), seed),
                                            ("split", manifest.get("split"), split))
                   if have != want]
    if stored != resolved:
        keys = config_differences(stored, resolved)
        shown = "; ".join(keys[:3]) + ("; ..." if len(keys) > 3 else "")
        differences.append(f"config ({shown})" if keys else "config")
    if differences:
        finished = layout.scenes.is_dir() and any(layout.scenes.iterdir())
        hint = ("resume with the same --seed, --split, --preset and overrides, or write to another folder"
                if finished else f"it holds no finished scene yet: delete {out} or write to another folder")
        raise ConfigError(f"{out} already holds a dataset made with a different {', '.join(differences)}", hint=hint)
    catalogue = read_catalogue(out)
    missing = sorted({e.asset_key for e in catalogue} - set(lib.assets))
    if missing:
        raise ConfigError(f"{layout.objects} uses assets missing from library {lib.root}: {missing[:5]}",
                          hint="resume with the --assets library the dataset was made from")
    return manifest, catalogue


LEGACY_VALUES = {"physics.freeze_at_rest": False, "physics.hull_subdivisions": 0}
"""Settings added later that changed how a preset's scenes are made, each with the value that means what came
before it: a dataset recorded without the setting was made that way, and finishes that way."""


_MISSING = object()


def _lookup(d: dict, name: str) -> Any:
    """The value at dotted ``name`` in nested ``d``, or :data:`_MISSING`."""
    for part in name.split("."):
        if not isinstance(d, dict) or part not in d:
            return _MISSING
        d = d[part]
    return d


def adopt_legacy_settings(cfg: DictConfig, stored: dict, preset: str) -> dict[str, Any]:
    """Set in ``cfg`` the :data:`LEGACY_VALUES` of the settings ``stored`` (a dataset's recorded config) lacks,
    where this run leaves them at ``preset``'s default, so that a dataset begun before a setting existed is
    finished as it was begun (a run that asks for another value is refused as a different config). Returns what
    was set, after a warning naming it."""
    try:
        defaults = config_to_dict(load_generate_config(preset))
    except ConfigError:
        return {}
    adopted = {}
    for name, legacy in LEGACY_VALUES.items():
        value = OmegaConf.select(cfg, name)
        if _lookup(stored, name) is _MISSING and value != legacy and value == _lookup(defaults, name):
            OmegaConf.update(cfg, name, legacy)
            adopted[name] = legacy
    if adopted:
        warnings.warn("this dataset was begun before " + ", ".join(adopted) + " existed: its remaining scenes are "
                      "made as its first ones were (" + " ".join(f"{k}={format_value(v)}" for k, v in
                                                           adopted.items()) + ")", stacklevel=3)
    return adopted


def with_new_defaults(stored: dict, resolved: dict, preset: str) -> dict:
    """``stored`` (a dataset's recorded config) with the settings that a later version added filled in, where this
    run leaves them at their defaults (those of ``preset``): a dataset made before a setting existed was made as
    its default makes it, so it resumes; a run that changes the new setting is still refused."""
    try:
        defaults = config_to_dict(load_generate_config(preset))
    except ConfigError:  # a preset this version no longer has: compare as recorded
        return stored

    def fill(have: dict, want: dict, default: dict, prefix: str = "") -> dict:
        out = dict(have)
        for key, value in want.items():
            if key not in have:
                if f"{prefix}{key}" in LEGACY_VALUES:
                    out[key] = LEGACY_VALUES[f"{prefix}{key}"]  # how the dataset was made
                elif isinstance(default, dict) and key in default and default[key] == value:
                    out[key] = value
            elif isinstance(have[key], dict) and isinstance(value, dict) and isinstance(default, dict) \
                    and isinstance(default.get(key), dict):
                out[key] = fill(have[key], value, default[key], f"{prefix}{key}.")
        return out

    return fill(stored, resolved, defaults)


def new_catalogue(cfg: DictConfig, lib: Library, seed: int, split: str | None) -> list[CatalogueEntry]:
    """The obj_ids of a new dataset; only reads (a ``ConfigError`` when the split has no asset)."""
    return build_catalogue(lib, split, seed, int(cfg.objects.sizes_per_asset), tuple(cfg.objects.size),
                           cfg.objects.max_assets)


def create(out: Path, cfg: DictConfig, lib: Library, seed: int, split: str | None, preset: str,
           catalogue: list[CatalogueEntry], record: dict[str, Any] | None = None,
           library: str | None = None) -> tuple[dict, list[CatalogueEntry]]:
    """Write the catalogue (``objects.json``, from :func:`new_catalogue`) and the manifest (``dataset.json``) of a
    new dataset; ``record``: more fields of the manifest (where targets, the camera or its distances came from);
    ``library``: where the manifest says the library is (default: its folder; a library URL)."""
    layout = DatasetLayout(out)
    objects = {"catalogue": catalogue_to_json(catalogue),
               "objects": {str(i): object_record(lib, e) for i, e in entries_by_obj_id(catalogue).items()}}
    write_json(layout.objects, objects, indent=1)
    manifest = {"format_version": DATASET_VERSION, "preset": preset, "seed": seed, "split": split,
                "library": library or str(lib.root.resolve()), "config": config_to_dict(cfg),
                "versions": package_versions(), "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "counts": {},
                **(record or {})}
    write_json(layout.manifest, manifest)
    K = shared_intrinsics(cfg)
    if K is not None:  # BOP's root camera.json only where it is true of every view
        write_json(layout.camera, camera_json(K, int(cfg.image.width), int(cfg.image.height),
                                              float(cfg.writer.depth_scale)))
    return manifest, catalogue


def config_differences(have: dict, want: dict, prefix: str = "") -> list[str]:
    """``key: new here, old in the dataset`` for every leaf that differs."""
    out = []
    for key in sorted(set(have) | set(want)):
        a, b = have.get(key), want.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {format_value(b)} here, {format_value(a)} in the dataset")
    return out


def object_record(lib: Library, e: CatalogueEntry) -> dict[str, Any]:
    """The ``objects.json`` entry of one obj_id."""
    a = lib.assets[e.asset_key]
    rec = {"asset_key": e.asset_key, "original_key": e.original_key, "category": e.category, "split": e.split,
           "size_index": e.size_index, "diameter_m": e.diameter, "largest_extent_m": e.largest_extent,
           "source": a.get("source"), "source_id": a.get("source_id"), "variant": e.asset_key != e.original_key}
    if e.role != "object":  # a targets-and-distractors run (datagen.targets)
        rec.update(role=e.role, labelled=e.labelled)
    for k in ("prompt", "description", "llm_backend", "texture_backend", "seed"):
        if k in a:
            rec[f"texture_{k}" if k != "seed" else "texture_seed"] = a[k]
    return rec


def finish(out: Path, manifest: dict, ok: set[int], failed: dict[int, str], scenes: int | None = None) -> None:
    """Update ``failures.json`` (drop the scenes that succeeded, add ``failed``), the manifest's counts and the
    devices that rendered the scenes of ``ok`` (``render_devices``). ``scenes``: the dataset's scene count (default:
    the scene folders in ``out``)."""
    layout = DatasetLayout(out)
    failures = read_json(layout.failures) if layout.failures.exists() else {}
    for sid in ok:
        failures.pop(f"{sid:06d}", None)
    failures.update({f"{sid:06d}": reason for sid, reason in failed.items()})
    write_json(layout.failures, dict(sorted(failures.items())))
    index = ShardIndex.load(layout.shards)
    manifest["counts"] = {"scenes": len(layout.scene_ids()) if scenes is None else scenes, "images": index.count,
                          "failed_scenes": len(failures),
                          "obj_ids_used": len(read_json(layout.models_info)) if layout.models_info.exists() else 0}
    manifest["render_devices"] = render_devices(out, ok)
    if layout.manifest.is_file():  # a run that changed nothing (every scene was done) leaves the file, and so the
        before = read_json(layout.manifest)  # dataset's identity (dataset.integrity.data_manifest_hash), as it was
        if _without_updated(before) == _without_updated(manifest):
            manifest["updated"] = before.get("updated")
            return
    manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    write_json(layout.manifest, manifest)


def _without_updated(manifest: dict) -> dict:
    """JSON's view of a manifest without its ``updated`` time."""
    return json.loads(json.dumps({k: v for k, v in manifest.items() if k != "updated"}))


def render_devices(out: Path, scenes: set[int]) -> dict[str, int]:
    """{device (``CPU``, ``OPTIX: <GPU>`` ...): scenes} over ``scenes``, from their results (``render.device``
    picks it per worker; results written before it was recorded count as ``unknown``)."""
    layout = DatasetLayout(out)
    counts: dict[str, int] = {}
    for sid in sorted(scenes):
        try:
            device = read_json(layout.result(sid)).get("render_device", "unknown")
        except (OSError, ValueError):
            continue
        counts[device] = counts.get(device, 0) + 1
    return dict(sorted(counts.items()))
