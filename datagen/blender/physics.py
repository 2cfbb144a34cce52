"""Rigid-body settling with Blender's Bullet world, then the final poses frozen onto the objects.

Rest is judged from absolute finite-difference velocities of every object between checks; the simulation
stops when all are under the thresholds (after ``min_seconds``) or at ``max_seconds``. Objects that have come
to rest are frozen, so that the few still moving do not keep the whole pile in the solver (:func:`simulate`):
at the check where each has rested through two checks (``freeze_at_rest``), or at the end of stages.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.blender import require_bpy
from datagen.scene_spec import PhysicsSpec
from geometry.se3 import orthonormalize

bpy = require_bpy()


class SceneFailed(RuntimeError):
    """The scene cannot be used (recorded with its reason; the run goes on)."""


@dataclass
class PhysicsResult:
    poses: np.ndarray          # (N, 4, 4) T_world_obj after settling
    seconds_simulated: float
    settled: bool
    max_lin_vel: float
    max_ang_vel: float
    stages: int = 1            # bakes run (see simulate)
    frozen_max: int = 0        # most objects frozen at once


def _poses(objs) -> np.ndarray:
    return np.array([np.array(o.matrix_world) for o in objs], dtype=np.float64)


def _rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) between batches of rotations."""
    tr = np.einsum("nij,nij->n", Ra, Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def simulate(objs, spec: PhysicsSpec, platform_size: float = np.inf) -> PhysicsResult:
    """Step the rigid-body world until every object rests, then freeze poses and remove the world.

    With ``spec.stage_seconds > 0`` the settling runs in stages of that length: after each one, the objects
    that rested through its last two checks become passive (frozen where they are: Bullet stops solving
    them), and the others go on from their poses. Why: a pile is one simulation island, so one rolling can
    kept all 80 objects awake (Bullet puts islands to sleep, not bodies), and every active object costs solver
    time (docs/performance.md, "Staged settling"). A frozen object
    still holds up and stops the moving ones, like a sleeping body in Bullet, except that it does not wake.
    Without stages it is one bake over all objects (``stage_seconds: 0``, specs written before stages).

    With ``spec.freeze_at_rest`` (it takes precedence over stages) each object is frozen at the check where it
    has rested through two checks, in the one bake (:func:`_bake_freezing`), and so are objects beyond the walls
    of a platform of side ``platform_size`` (they leave the scene, wherever they would have fallen).
    """
    configure_world(objs, spec)
    if spec.freeze_at_rest:
        return _bake_freezing(objs, spec, platform_size)
    if spec.stage_seconds <= 0:
        final, rested, seconds, (lin, ang) = _bake(objs, spec, spec.max_seconds, None, spec.min_seconds)
        return PhysicsResult(final, seconds, bool(rested.all()), lin, ang)
    active = np.ones(len(objs), bool)
    elapsed, stages, frozen_max = 0.0, 0, 0
    while True:
        length = min(spec.stage_seconds, spec.max_seconds - elapsed)
        final, rested, seconds, (lin, ang) = _bake(objs, spec, length, active, max(0.0, spec.min_seconds - elapsed))
        elapsed += seconds
        stages += 1
        moving = active & ~rested
        if not moving.any() or elapsed >= spec.max_seconds - 1e-9:
            break
        active = moving
        frozen_max = max(frozen_max, int((~active).sum()))
    return PhysicsResult(final, elapsed, not moving.any(), lin, ang, stages=stages, frozen_max=frozen_max)


def configure_world(objs, spec: PhysicsSpec) -> None:
    """The rigid-body world's step rate and solver, and the objects' sleeping thresholds, from ``spec``."""
    scene = bpy.context.scene
    world = scene.rigidbody_world
    scene.render.fps = spec.fps
    world.substeps_per_frame = spec.substeps
    world.solver_iterations = spec.solver_iterations
    world.use_split_impulse = True
    for o in objs:  # Bullet's sleeping: a body slower than these for 2 s stops costing solver time
        o.rigid_body.use_deactivation = spec.deactivation
        o.rigid_body.deactivate_linear_velocity = spec.deactivate_lin_vel
        o.rigid_body.deactivate_angular_velocity = spec.deactivate_ang_vel


def _bake(objs, spec: PhysicsSpec, seconds: float, active: np.ndarray | None, min_seconds: float):
    """Simulate from the objects' current poses for at most ``seconds`` (only ``active`` ones move; all when
    None), stopping once every active object rested through two consecutive checks (one, without stages) and
    ``min_seconds`` have passed. Writes the final poses onto the objects and disables the world.

    Returns (poses (N, 4, 4), rested (N,) bool: rested through the last checks (frozen ones count as rested),
    seconds simulated, (max linear, max angular) velocity of the active objects at the last check).
    """
    if active is not None:
        for o, a in zip(objs, active):
            o.rigid_body.type = "ACTIVE" if a else "PASSIVE"
    active = np.ones(len(objs), bool) if active is None else active
    need = 1 if spec.stage_seconds <= 0 else 2
    frames = _start_bake(spec, seconds)
    prev = _poses(objs)
    streak = np.zeros(len(objs), int)
    lin = ang = 0.0
    frame = 1
    for frame in _check_frames(spec, frames):
        cur = _poses(objs)
        streak, lin, ang = _rest_streak(spec, cur, prev, streak, active)
        prev = cur
        if (frame - 1) / spec.fps >= min_seconds and (streak[active] >= need).all():
            break
    final = _end_bake(objs, prev, unfreeze=False)
    return final, (streak >= need) | ~active, (frame - 1) / spec.fps, (lin, ang)


def _start_bake(spec: PhysicsSpec, seconds: float) -> int:
    """Point the rigid-body cache and the scene at ``seconds`` of frames from frame 1 and rebuild the world there
    from the objects' poses; returns the last frame (at least one check: every bake moves time on)."""
    scene = bpy.context.scene
    world = scene.rigidbody_world
    frames = max(int(np.ceil(seconds * spec.fps)), spec.check_every) + 1
    world.point_cache.frame_start = 1
    world.point_cache.frame_end = frames
    scene.frame_start, scene.frame_end = 1, frames
    world.enabled = True
    scene.frame_set(1)
    return frames


def _check_frames(spec: PhysicsSpec, frames: int):
    """Step the simulation frame by frame and yield each ``check_every``-th frame once the scene is there."""
    scene = bpy.context.scene
    every = spec.check_every
    for frame in range(1 + every, frames + 1, every):
        for f in range(frame - every + 1, frame + 1):
            scene.frame_set(f)
        yield frame


def _rest_streak(spec: PhysicsSpec, cur: np.ndarray, prev: np.ndarray, streak: np.ndarray,
                 active: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Checks in a row each object has rested through (below both velocity thresholds between ``prev`` and
    ``cur``), and the largest linear and angular velocity of the active objects."""
    dt = spec.check_every / spec.fps
    v = np.linalg.norm(cur[:, :3, 3] - prev[:, :3, 3], axis=1) / dt
    w = _rot_angle(cur[:, :3, :3], prev[:, :3, :3]) / dt
    lin = float(v[active].max()) if active.any() else 0.0
    ang = float(w[active].max()) if active.any() else 0.0
    return np.where((v < spec.lin_vel_threshold) & (w < spec.ang_vel_threshold), streak + 1, 0), lin, ang


def _end_bake(objs, poses: np.ndarray, unfreeze: bool) -> np.ndarray:
    """The simulated transforms live in the cache: write ``poses`` (rotations orthonormalized: float32 scale noise
    dropped) onto the objects, kinematic ones made dynamic again with ``unfreeze``, and disable the world."""
    final = poses.copy()
    final[:, :3, :3] = orthonormalize(poses[:, :3, :3])
    bpy.context.scene.rigidbody_world.enabled = False
    for o, T in zip(objs, final):
        if unfreeze:
            o.rigid_body.kinematic = False
        o.matrix_world = _to_matrix(T)
    bpy.context.view_layer.update()
    return final


def _bake_freezing(objs, spec: PhysicsSpec, platform_size: float) -> PhysicsResult:
    """One bake of at most ``spec.max_seconds`` from the objects' poses, freezing each object where it is at the
    check where it has rested through two checks (or is beyond the walls), until every object is frozen and
    ``min_seconds`` have passed. Writes the final poses onto the objects and disables the world.

    Frozen means kinematic ("animated") at its pose of that check: Bullet stops solving it, and it still holds up
    and stops the moving ones, as a passive body does. Unlike passive (the stages of :func:`simulate`), switching
    to kinematic needs no rebuild of the world, so the moving objects keep their velocities and the collision
    shapes are built once; and the pile stops costing solver time object by object, not stage by stage.
    """
    frames = _start_bake(spec, spec.max_seconds)
    prev = _poses(objs)
    streak = np.zeros(len(objs), int)
    active = np.ones(len(objs), bool)
    lin = ang = 0.0
    frame = 1
    for frame in _check_frames(spec, frames):
        cur = _poses(objs)
        cur[~active] = prev[~active]  # a frozen object's pose is the one it was frozen at
        streak, lin, ang = _rest_streak(spec, cur, prev, streak, active)
        prev = cur
        _, outside = check_containment(cur, platform_size)
        done = active & ((streak >= 2) | outside)
        for k in np.flatnonzero(done):
            objs[k].matrix_world = _to_matrix(cur[k])  # where the kinematic body stays
            objs[k].rigid_body.kinematic = True
        active &= ~done
        if (frame - 1) / spec.fps >= spec.min_seconds and not active.any():
            break
    final = _end_bake(objs, prev, unfreeze=True)
    return PhysicsResult(final, (frame - 1) / spec.fps, not active.any(), lin, ang, frozen_max=int((~active).sum()))


def _to_matrix(T: np.ndarray):
    from mathutils import Matrix

    return Matrix([list(row) for row in T])


def check_containment(poses: np.ndarray, platform_size: float, tolerance: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(below, outside) masks of ``poses`` (N, 4, 4) T_world_obj: centres under the platform top inside its
    footprint (fell through it), and centres beyond the walls (left the platform, wherever they ended up:
    an object thrown over a wall falls past the platform's edge, which is not a fall through it)."""
    half = platform_size / 2 + tolerance
    outside = (np.abs(poses[:, 0, 3]) > half) | (np.abs(poses[:, 1, 3]) > half)
    below = (poses[:, 2, 3] < -tolerance) & ~outside
    return below, outside
