"""Execute one scene spec in Blender: build, settle with physics, render every camera. Returns plain data."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from assets.library import Library
from datagen.blender import require_bpy
from datagen.blender.build import AssetMeshes, build_dome, build_light, build_object, build_platform, reset_scene
from datagen.blender.mesh_store import MeshStore
from datagen.blender.physics import SceneFailed, check_containment, simulate
from datagen.blender.render import add_camera, exr_to_arrays, render_view, setup_cycles
from datagen.scene_spec import SceneSpec, object_motion, resolve_camera
from datagen.tonemap import ToneMap

bpy = require_bpy()
from mathutils import Matrix  # noqa: E402


def _moving_object(spec: SceneSpec, kept: list) -> tuple | None:
    """(built object, settled pose) of the sequence's moving object, when there is one still in the scene."""
    if spec.sequence is None or spec.sequence.moving_object < 0:
        return None
    return next(((b, T) for b, T in kept if b.index == spec.sequence.moving_object), None)


def _moved(T_settled: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Apply a world-frame motion about the object's own centre (rotation about world axes, then lift)."""
    T = T_settled.copy()
    T[:3, :3] = M[:3, :3] @ T_settled[:3, :3]
    T[:3, 3] = T_settled[:3, 3] + M[:3, 3]
    return T


def _asset_files(lib: Library, key: str) -> tuple[Path, Path | None]:
    entry = lib.assets.get(key)
    if entry is None:
        raise KeyError(f"asset {key} is not in the library {lib.root}")
    visual = lib.root / entry["files"]["visual"]
    parts = entry["files"].get("convex_parts")
    if entry.get("variant_of") and not parts:  # texture variants share their original's geometry
        parts = lib.assets.get(entry["variant_of"], {}).get("files", {}).get("convex_parts")
    convex = bool(entry.get("convex")) or not parts
    return visual, None if convex else lib.root / parts


def run_scene(spec: SceneSpec, lib: Library, work_dir: Path, store: MeshStore | None = None) -> dict[str, Any]:
    """Build, simulate and render ``spec``. Raises SceneFailed when the scene is unusable.

    ``store``: a serving worker's meshes of earlier scenes (:mod:`datagen.blender.mesh_store`), appended where
    this scene uses them; the meshes this scene builds are added to it.

    Returns ``{"objects": [...], "views": [...], "skipped": {...}, "escaped": [...], "physics": {...}, "timing": {...},
    "render_device": "CPU" | "OPTIX: <GPU names>" | ...}``
    where each view has ``view_id, K, T_world_cam, width, height, rgb, depth, index`` and each object
    ``index, obj_id, asset_key, diameter, T_world_obj, labelled`` (objects that left the platform are not
    included).
    """
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    reset_scene()
    margin = spec.physics.collision_margin
    build_platform(spec.platform, margin)
    meshes = AssetMeshes(store)
    files, skipped = {}, {}
    for i, ospec in enumerate(spec.objects):
        try:
            files[i] = _asset_files(lib, ospec.asset_key)
        except Exception as exc:  # an asset missing from the library must not stop the scene
            skipped[i] = f"{ospec.asset_key}: {type(exc).__name__}: {exc}"
    meshes.preload([visual for visual, _ in files.values()])
    built = []
    for i, ospec in enumerate(spec.objects):
        if i not in files:
            continue
        try:
            built.append(build_object(i, ospec, *files[i], margin, meshes))
        except Exception as exc:  # a corrupt asset must not stop the scene
            skipped[i] = f"{ospec.asset_key}: {type(exc).__name__}: {exc}"
            for o in [o for o in bpy.data.objects if o.name.startswith(f"obj_{i:03d}")]:
                bpy.data.objects.remove(o, do_unlink=True)
    meshes.keep()
    skipped = dict(sorted(skipped.items()))  # in object order, whichever pass skipped them
    if not built:
        raise SceneFailed(f"no object of the scene could be built: {skipped}")
    for j, light in enumerate(spec.lights):
        build_light(j, light)
    build_dome(spec.dome)
    timing["build"] = time.perf_counter() - t0

    t0, cpu0 = time.perf_counter(), time.process_time()
    objs = [b.obj for b in built]
    phys = simulate(objs, spec.physics)
    timing["physics_cpu"] = time.process_time() - cpu0  # Bullet runs on one core: CPU-s, not wall
    below, outside = check_containment(phys.poses, spec.platform.size)
    if below.any():
        names = [built[k].spec.asset_key for k in np.flatnonzero(below)]
        raise SceneFailed(f"{int(below.sum())} objects fell through the platform (assets {names}); "
                          f"check collision shapes and margins")
    if outside.mean() > spec.physics.max_escaped_fraction:
        raise SceneFailed(f"{int(outside.sum())} of {len(objs)} objects left the platform "
                          f"(more than max_escaped_fraction={spec.physics.max_escaped_fraction})")
    escaped = [built[k].index for k in np.flatnonzero(outside)]
    kept = [(b, T) for b, T, out in zip(built, phys.poses, outside) if not out]
    # collision hulls are no longer needed and must not render, nor must the objects that left the platform:
    # removed in one call (one at a time, Blender updated its relations after each of the ~350)
    bpy.data.batch_remove([c for b in built for c in b.colliders] + [built[k].obj for k in np.flatnonzero(outside)])
    timing["physics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    all_positions = np.array([p for p in (np.asarray(o.position) for o in spec.objects)])
    kept_mask = np.zeros(len(spec.objects), bool)
    for b, T in kept:
        all_positions[b.index] = T[:3, 3]
        kept_mask[b.index] = True
    width, height = spec.cameras[0].width, spec.cameras[0].height
    device = setup_cycles(spec.render, width, height)
    tone = ToneMap(spec.render.tone_mapping, spec.render.exposure, spec.render.auto_exposure, spec.render.exposure_key)
    views = []
    render_s = render_cpu = 0.0
    moving = _moving_object(spec, kept)
    # every camera before the first render: the scene then stays as it is between views, so Cycles
    # (persistent data) keeps its geometry and BVH and only moves the camera (and a sequence's moving object)
    cameras = []
    for v, cam_spec in enumerate(spec.cameras):
        T_world_cam = resolve_camera(cam_spec, all_positions, kept_mask)
        K = np.asarray(cam_spec.K, float)
        cameras.append((K, T_world_cam, add_camera(f"camera_{v}", K, cam_spec.width, cam_spec.height, T_world_cam)))
    for v, (cam_spec, (K, T_world_cam, cam)) in enumerate(zip(spec.cameras, cameras)):
        object_poses = {}
        if moving is not None:
            b, T_settled = moving
            T_v = _moved(T_settled, object_motion(spec.sequence, v))
            b.obj.matrix_world = Matrix([list(r) for r in T_v])
            bpy.context.view_layer.update()
            object_poses[b.index] = T_v
        exr = work_dir / f"view_{v:06d}.exr"
        tr, cr = time.perf_counter(), time.process_time()
        render_view(cam, exr)
        render_s += time.perf_counter() - tr
        render_cpu += time.process_time() - cr  # Cycles' threads included
        arrays = exr_to_arrays(exr, tone)
        views.append({"view_id": v, "K": K, "T_world_cam": T_world_cam, "width": cam_spec.width,
                      "height": cam_spec.height, "object_poses": object_poses, **arrays})
    timing["render"] = render_s
    timing["render_cpu"] = render_cpu
    timing["render_other"] = time.perf_counter() - t0 - render_s
    objects = [{"index": b.index, "obj_id": b.spec.obj_id, "asset_key": b.spec.asset_key, "diameter": b.spec.diameter,
                "T_world_obj": T, "labelled": b.spec.labelled} for b, T in kept]
    return {"objects": objects, "views": views, "skipped": skipped, "escaped": escaped, "timing": timing,
            "render_device": device.describe(),
            "physics": {"seconds": phys.seconds_simulated, "settled": phys.settled,
                        "max_lin_vel": phys.max_lin_vel, "max_ang_vel": phys.max_ang_vel,
                        "stages": phys.stages, "frozen_max": phys.frozen_max,
                        "hulls": sum(max(1, len(b.colliders)) for b in built)}}
