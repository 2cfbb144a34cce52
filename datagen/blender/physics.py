"""Rigid-body settling with Blender's Bullet world, then the final poses frozen onto the objects.

Rest is judged from absolute finite-difference velocities of every object between checks; the simulation
stops when all are under the thresholds (after ``min_seconds``) or at ``max_seconds``.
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


def _poses(objs) -> np.ndarray:
    return np.array([np.array(o.matrix_world) for o in objs], dtype=np.float64)


def _rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) between batches of rotations."""
    tr = np.einsum("nij,nij->n", Ra, Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def simulate(objs, spec: PhysicsSpec) -> PhysicsResult:
    """Step the rigid-body world until every object rests, then freeze poses and remove the world."""
    scene = bpy.context.scene
    world = scene.rigidbody_world
    fps = spec.fps
    scene.render.fps = fps
    world.substeps_per_frame = spec.substeps
    world.solver_iterations = spec.solver_iterations
    world.use_split_impulse = True
    for o in objs:  # Bullet's sleeping: a body slower than these for 2 s stops costing solver time
        o.rigid_body.use_deactivation = spec.deactivation
        o.rigid_body.deactivate_linear_velocity = spec.deactivate_lin_vel
        o.rigid_body.deactivate_angular_velocity = spec.deactivate_ang_vel
    max_frames = int(np.ceil(spec.max_seconds * fps)) + 1
    world.point_cache.frame_start = 1
    world.point_cache.frame_end = max_frames
    scene.frame_start, scene.frame_end = 1, max_frames
    scene.frame_set(1)
    prev = _poses(objs)
    dt = spec.check_every / fps
    settled, lin, ang, frame = False, np.inf, np.inf, 1
    for frame in range(1 + spec.check_every, max_frames + 1, spec.check_every):
        for f in range(frame - spec.check_every + 1, frame + 1):
            scene.frame_set(f)
        cur = _poses(objs)
        lin = float(np.max(np.linalg.norm(cur[:, :3, 3] - prev[:, :3, 3], axis=1)) / dt) if len(objs) else 0.0
        ang = float(np.max(_rot_angle(cur[:, :3, :3], prev[:, :3, :3])) / dt) if len(objs) else 0.0
        prev = cur
        if frame / fps >= spec.min_seconds and lin < spec.lin_vel_threshold and ang < spec.ang_vel_threshold:
            settled = True
            break
    final = prev.copy()
    final[:, :3, :3] = orthonormalize(prev[:, :3, :3])  # drop float32 scale noise
    # freeze: the simulated transforms live in the cache; write them onto the objects and drop the world
    scene.rigidbody_world.enabled = False
    for o, T in zip(objs, final):
        o.matrix_world = _to_matrix(T)
    bpy.context.view_layer.update()
    return PhysicsResult(poses=final, seconds_simulated=frame / fps, settled=settled, max_lin_vel=lin, max_ang_vel=ang)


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
