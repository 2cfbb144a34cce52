"""Reference views for the model-free setup, made with the Blender generator (``pipelines/make_references.py``).

One object alone on a plain table, N cameras around and above it (azimuths a golden-angle spiral, elevations
spread over ``ELEVATION_DEG``, distance so that the object spans about ``FILL`` of the shorter image side), the
lights, dome, materials and render settings of a generation preset. The scene is a :class:`~datagen.scene_spec.SceneSpec`
built here (:func:`reference_spec`) and run by the same worker process as every generated scene
(``datagen.runs.processes.run_worker``: Blender, physics, labels, BOP writer). The output folder::

    OUT/
      rgb/ depth/ mask/ mask_visib/ inst/   one image per view (PNG; the object is instance 0)
      scene_camera.json                    cam_K, cam_R_w2c, cam_t_w2c (mm), depth_scale per view
      scene_gt.json, scene_gt_info.json    the object's pose and statistics per view
      true_model.ply                       the object's mesh, metres, in the frame of the poses
      references.json                      asset, size, seed, preset, views

The poses' "world" frame is the object's own frame (the library's normalised asset at its size): ``cam_R_w2c`` /
``cam_t_w2c`` equal the object's ``cam_R_m2c`` / ``cam_t_m2c``, so ``true_model.ply`` scores a reconstruction
directly, and a pose estimated with the reconstruction compares with the ground truth.
"""
from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from assets.library import Library
from datagen.config import load_generate_config
from datagen.scene_sampling import sample_scene, scene_rng
from datagen.scene_spec import CatalogueEntry, SceneSpec
from dataset.bop import read_bop_scene, write_bop_scene
from dataset.io import make_temp_dir, write_json
from dataset.layout import DatasetLayout
from geometry.errors import ConfigError, DataError
from geometry.se3 import invert_T

__all__ = ["ELEVATION_DEG", "FILL", "TRUE_MODEL", "make_references", "reference_spec"]

ELEVATION_DEG = (15.0, 70.0)
FILL = 0.55
TRUE_MODEL = "true_model.ply"
REFERENCES_FILE = "references.json"
_STREAM = 11  # the references' random stream (scene_rng), apart from generated scenes'


def reference_spec(cfg, entry: CatalogueEntry, n_views: int, seed: int = 0) -> SceneSpec:
    """The spec of one reference scene: ``entry`` dropped alone onto a plain platform, ``n_views`` cameras around
    it (module docstring). Everything else (lights, dome, materials, physics, render settings) is a scene that
    :func:`~datagen.scene_sampling.sample_scene` draws from the generation config ``cfg`` for this one object, so the
    references look like generated scenes."""
    if n_views < 1:
        raise ConfigError(f"--views: expected at least 1 view, got {n_views}")
    base = sample_scene(cfg, seed, 0, [entry])
    rng = scene_rng(seed, 0, _STREAM)
    grey = float(rng.uniform(0.15, 0.5))
    tint = tuple(float(grey * c) for c in rng.uniform(0.9, 1.1, size=3))
    obj = replace(base.objects[0], position=(0.0, 0.0, 0.6 * entry.diameter + 0.01))
    platform = replace(base.platform, size=max(base.platform.size, 6.0 * entry.diameter), base_color=tint,
                       color_2=tint, texture_kind="noise", texture_scale=1.0)
    cam = base.cameras[0]
    f = float(cam.K[0][0])
    radius = f * entry.diameter / (FILL * min(cam.width, cam.height))
    phase = float(rng.uniform(0, 2 * np.pi))
    lo, hi = np.deg2rad(ELEVATION_DEG)
    cams = tuple(replace(cam, target_object=0, target_jitter=(0.0, 0.0, 0.0), radius=float(radius),
                         azimuth=float(phase + i * np.pi * (3 - np.sqrt(5))),
                         elevation=float(lo + (hi - lo) * (i + 0.5) / n_views), roll=0.0) for i in range(n_views))
    return replace(base, objects=(obj,), platform=platform, cameras=cams, sequence=None,
                   render=replace(base.render, rgb_format="png"),
                   physics=replace(base.physics, max_escaped_fraction=0.0))


def make_references(out: str | Path, assets: str | Path, asset_key: str, n_views: int, *, size: float = 0.15,
                    preset: str = "fast", overrides: list[str] | None = None, seed: int = 0, timeout: float = 1800,
                    log=None) -> Path:
    """Render ``n_views`` reference views of library asset ``asset_key`` at ``size`` metres (largest extent) into
    ``out`` (module docstring), replacing it atomically. ``preset`` and ``overrides`` as ``generate.py``'s (image
    size, samples, lights ...). Returns ``out``."""
    from datagen.runs.processes import WorkerSet, run_worker

    say = log or (lambda _m: None)
    out = Path(out)
    if not 0.005 <= float(size) <= 3.0:
        raise ConfigError(f"--size: the object's largest extent in metres, 0.005 .. 3; got {size!r}")
    cfg = load_generate_config(preset, list(overrides or []) + ["objects.count=[1,1]", "sequence.frames=0"])
    lib = Library.open(assets)
    if asset_key not in lib.assets:
        keys = lib.keys()
        raise ConfigError(f"--asset: {asset_key!r} is not in the library {lib.root} ({len(keys)} assets, e.g. "
                          f"{', '.join(keys[:5])})")
    a = lib.assets[asset_key]
    largest = float(max(a["extents"]))
    entry = CatalogueEntry(obj_id=1, asset_key=asset_key, original_key=a.get("variant_of") or asset_key,
                           size_index=0, diameter=float(size) / largest, largest_extent=float(size),
                           category=a["category"], split=a["split"])
    spec = reference_spec(cfg, entry, int(n_views), seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = make_temp_dir(out.parent, prefix=f".{out.name}.", suffix=".render")
    try:
        layout = DatasetLayout(work)
        for d in layout.work_dirs():
            d.mkdir(parents=True, exist_ok=True)
        say(f"rendering {n_views} views of {asset_key} ({a['category']}, {size:.3f} m) at "
            f"{spec.cameras[0].width}x{spec.cameras[0].height}, {spec.render.samples} samples")
        with WorkerSet() as workers:  # an exception stops the worker, Blender included
            result = run_worker(work, lib.root, spec.to_json(), 0, timeout, 0, workers)
        if result.get("status") != "ok":
            raise DataError(f"the reference scene failed: {result.get('reason', 'no reason recorded')}")
        T_world_obj = np.asarray(result["objects"][0]["T_world_obj"], dtype=np.float64)
        views = []
        for view in read_bop_scene(layout.scene(0)):
            if len(view["instances"]) != 1:  # the object left the image: not a reference view
                continue
            view["T_world_cam"] = invert_T(T_world_obj) @ view["T_world_cam"]  # world := the object's frame
            views.append(view)
        if len(views) < n_views:
            say(f"warning: the object is visible in {len(views)} of {n_views} views")
        write_bop_scene(out, views, depth_scale=spec.render.depth_scale, rgb_format="png")
        _write_true_model(out / TRUE_MODEL, lib, asset_key, entry.diameter)
        write_json(out / REFERENCES_FILE, {
            "asset_key": asset_key, "category": a["category"], "largest_extent_m": float(size),
            "diameter_m": entry.diameter, "seed": int(seed), "preset": preset, "overrides": list(overrides or []),
            "views": [int(v["view_id"]) for v in views], "frame": "the object's frame (true_model.ply)",
            "T_world_obj": T_world_obj.tolist()})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def _write_true_model(path: Path, lib: Library, key: str, diameter: float) -> None:
    """The asset's visual mesh scaled to ``diameter`` metres, as a PLY in metres (geometry only)."""
    import trimesh

    from dataset.io import atomic_path

    m = trimesh.load(lib.path(key, "visual"), force="mesh", process=False)
    with atomic_path(path) as tmp:
        trimesh.Trimesh(np.asarray(m.vertices) * diameter, np.asarray(m.faces), process=False).export(tmp)

