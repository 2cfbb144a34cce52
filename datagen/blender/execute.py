"""Execute one scene spec in Blender: build, settle with physics, render every camera (:func:`run_scene`, one call
per phase). Returns plain data."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from assets.library import Library
from datagen.blender import require_bpy
from datagen.blender.build import (AssetMeshes, BuiltObject, build_dome, build_light, build_object, build_platform,
                                   reset_scene)
from datagen.blender.mesh_store import MeshStore
from datagen.blender.physics import PhysicsResult, SceneFailed, check_containment, simulate
from datagen.blender.render import add_camera, exr_to_arrays, render_view, setup_cycles
from datagen.render_device import RenderDevice
from datagen.scene_spec import SceneSpec, object_motion, resolve_camera
from datagen.timing import Timing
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
    included). ``timing``: wall seconds of ``build``, ``physics`` and the rendering phase, split into Cycles' own
    (``render``) and the rest (``render_other``), and CPU seconds of the physics (``physics_cpu``: Bullet runs on
    one core) and of Cycles (``render_cpu``, its threads included).
    """
    timing = Timing()
    with timing.phase("build"):
        built, skipped = build_scene(spec, lib, store)
    with timing.phase("physics", cpu="physics_cpu"):
        kept, escaped, phys = settle(spec, built)
    with timing.phase("rendering"):
        views, device, cycles = render_scene(spec, kept, work_dir)
    timing.update(render=cycles["wall"], render_cpu=cycles["cpu"],
                  render_other=timing.pop("rendering") - cycles["wall"])
    objects = [{"index": b.index, "obj_id": b.spec.obj_id, "asset_key": b.spec.asset_key, "diameter": b.spec.diameter,
                "T_world_obj": T, "labelled": b.spec.labelled} for b, T in kept]
    return {"objects": objects, "views": views, "skipped": skipped, "escaped": escaped, "timing": dict(timing),
            "render_device": device.describe(),
            "physics": {"seconds": phys.seconds_simulated, "settled": phys.settled,
                        "max_lin_vel": phys.max_lin_vel, "max_ang_vel": phys.max_ang_vel,
                        "stages": phys.stages, "frozen_max": phys.frozen_max,
                        "hulls": sum(max(1, len(b.colliders)) for b in built)}}


def build_scene(spec: SceneSpec, lib: Library, store: MeshStore | None = None) -> tuple[list[BuiltObject], dict]:
    """A fresh Blender scene of ``spec``: platform and walls, objects at their drop poses, lights and dome.

    Returns (the objects built, in object order; ``{object index: reason}`` of those that could not be: an
    asset missing from the library or corrupt must not stop the scene). Raises SceneFailed when none could.
    """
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
            built.append(build_object(i, ospec, *files[i], margin, meshes, spec.physics.hull_subdivisions))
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
    return built, skipped


def settle(spec: SceneSpec, built: list[BuiltObject]) -> tuple[list[tuple[BuiltObject, np.ndarray]], list[int],
                                                                 PhysicsResult]:
    """Let the built objects settle (:func:`~datagen.blender.physics.simulate`) and check the pile: raises
    SceneFailed when an object fell through the platform or too many left it. Removes the collision hulls and
    the objects that left the platform from the scene.

    Returns ((object, settled T_world_obj) of those on the platform, indices of those that left it, the
    simulation's result).
    """
    phys = simulate([b.obj for b in built], spec.physics, spec.platform.size)
    below, outside = check_containment(phys.poses, spec.platform.size)
    if below.any():
        names = [built[k].spec.asset_key for k in np.flatnonzero(below)]
        raise SceneFailed(f"{int(below.sum())} objects fell through the platform (assets {names}); "
                          f"check collision shapes and margins")
    if outside.mean() > spec.physics.max_escaped_fraction:
        raise SceneFailed(f"{int(outside.sum())} of {len(built)} objects left the platform "
                          f"(more than max_escaped_fraction={spec.physics.max_escaped_fraction})")
    escaped = [built[k].index for k in np.flatnonzero(outside)]
    kept = [(b, T) for b, T, out in zip(built, phys.poses, outside) if not out]
    # collision hulls are no longer needed and must not render, nor must the objects that left the platform:
    # removed in one call (one at a time, Blender updated its relations after each of the ~350)
    bpy.data.batch_remove([c for b in built for c in b.colliders] + [built[k].obj for k in np.flatnonzero(outside)])
    return kept, escaped, phys


def render_scene(spec: SceneSpec, kept: list[tuple[BuiltObject, np.ndarray]],
                 work_dir: Path) -> tuple[list[dict], RenderDevice, dict[str, float]]:
    """Render every camera of ``spec`` over the settled objects ``kept`` into ``work_dir`` and read the layers back.

    Returns (the views, the device Cycles rendered on, ``{"wall": s, "cpu": s}`` of Cycles' own rendering).
    """
    all_positions = np.array([p for p in (np.asarray(o.position) for o in spec.objects)])
    kept_mask = np.zeros(len(spec.objects), bool)
    for b, T in kept:
        all_positions[b.index] = T[:3, 3]
        kept_mask[b.index] = True
    width, height = spec.cameras[0].width, spec.cameras[0].height
    device = setup_cycles(spec.render, width, height)
    tone = ToneMap(spec.render.tone_mapping, spec.render.exposure, spec.render.auto_exposure, spec.render.exposure_key)
    views = []
    cycles = {"wall": 0.0, "cpu": 0.0}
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
        cycles["wall"] += time.perf_counter() - tr
        cycles["cpu"] += time.process_time() - cr  # Cycles' threads included
        arrays = exr_to_arrays(exr, tone)
        views.append({"view_id": v, "K": K, "T_world_cam": T_world_cam, "width": cam_spec.width,
                      "height": cam_spec.height, "object_poses": object_poses, **arrays})
    return views, device, cycles
