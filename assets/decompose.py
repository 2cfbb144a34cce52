"""Convex decomposition for physics: bounded in hulls, vertices and time, cached by content.

A non-convex asset collides as a compound of convex hulls. Bullet's cost grows with the hulls of a scene (about
linearly in their number, and with their vertices), so every asset gets a budget: :class:`HullBudget`'s
``max_hulls`` hulls and ``vertex_budget`` vertices in all, shared among its hulls (at most ``max_vertices``
each: a can that is one hull gets 128, an 8-hull vase 64 per hull). The scene's total is then at most
objects x ``max_hulls`` hulls and objects x ``vertex_budget`` vertices, and simple shapes use fewer: hulls are
merged while a merge adds little volume.

The steps (:func:`decompose`):

1. V-HACD (the 2.x version shipped inside pybullet) on the decimated copy (``NormalizeOptions
   .decomposition_faces``) at a bounded voxel resolution and clipping depth, in a child process with a limit
   on its CPU time (V-HACD cannot be interrupted otherwise; CPU seconds, not wall clock, so a loaded machine
   makes the same library as an idle one) and a generous wall-clock backstop;
2. when it runs past a limit or fails: the same at a coarser resolution and depth (``fallback: coarse``);
   when that fails too: the mesh's convex hull (``fallback: convex_hull``);
3. each hull grown to hold the mesh's vertices nearest to it (:func:`fit_to_surface`: V-HACD's hulls follow
   its voxels and lie up to a voxel inside the surface; with the cut of step 4 a can's visible mesh reached
   4 % of its diameter beyond its hulls, so it rested that deep in the platform);
4. hulls merged, smallest added volume first, down to ``max_hulls`` and while a merge adds less than
   ``merge_volume`` (a fraction of the unit-diameter mesh's bounding box); each hull reduced to its share of
   ``vertex_budget`` (:func:`reduce_vertices`: the vertex farthest outside the hull so far next, so the part
   of the surface cut off stays thin: at most 0.7 % of the diameter for a fat can of 128 vertices, 3.4 % at 32).

The result is cached under ``cache_dir`` by the SHA-256 of the input mesh and every parameter, so a second
library with the same meshes (or a rebuilt one) takes no decomposition time. What was done is returned as a
plain record, stored in the library entry's ``decomposition``: method, fallback and why, hulls, vertices,
seconds, cached.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from dataset.io import write_bytes
from dataset.obj import read_obj_objects

DECOMPOSITION_VERSION = 2
"""Part of every cache key: bump when the steps above change what they produce."""


@dataclass(frozen=True)
class HullBudget:
    """What a decomposition may cost and how long it may take. Lengths are of the unit-diameter mesh."""

    max_hulls: int = 8               # hulls per asset (the scene's total is at most objects x this); 16 cost
                                     # more physics time and settled no better (docs/performance.md)
    max_vertices: int = 128          # vertices per hull at most (Bullet's cost grows with them)
    vertex_budget: int = 512         # vertices per asset, shared among its hulls (8 hulls: 64 each)
    merge_volume: float = 0.0005     # merge hulls while the merged hull adds less than this x bbox volume
    resolution: int = 20_000         # V-HACD voxels
    depth: int = 5                   # V-HACD clipping depth (at most 2^depth parts before merging)
    concavity: float = 0.0025        # V-HACD's target concavity
    plane_downsampling: int = 4      # V-HACD's clipping-plane search granularity (larger: coarser, faster)
    cpu_limit_s: float = 20.0        # per V-HACD attempt, CPU seconds (whole seconds; the usual: docs/performance.md)
    timeout_s: float = 300.0         # per V-HACD attempt, wall clock: a backstop for a child that stalls
    coarse_resolution: int = 5_000   # the fallback attempt
    coarse_depth: int = 3


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/fpsynth/hulls`` (``~/.cache/fpsynth/hulls``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fpsynth" / "hulls"


def cache_key(mesh: trimesh.Trimesh, budget: HullBudget) -> str:
    """SHA-256 (hex) of the mesh's vertices and faces and of every setting that changes the result."""
    h = hashlib.sha256()
    h.update(f"fpsynth-hulls-v{DECOMPOSITION_VERSION}:".encode())
    h.update(json.dumps(asdict(budget), sort_keys=True).encode())
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


def decompose(mesh: trimesh.Trimesh, out_path: Path, budget: HullBudget | None = None,
              cache_dir: Path | None = None) -> dict[str, Any]:
    """Write the convex parts of ``mesh`` (unit diameter) to ``out_path`` (:func:`write_convex_parts`) and return
    the record (module docstring). ``cache_dir``: None = no cache."""
    budget = budget or HullBudget()
    t0 = time.perf_counter()
    key = cache_key(mesh, budget)
    cached = _cache_paths(cache_dir, key) if cache_dir is not None else None
    if cached is not None and cached[0].exists() and cached[1].exists():
        try:
            record = json.loads(cached[1].read_text())
            write_bytes(out_path, cached[0].read_bytes())
            return dict(record, version=DECOMPOSITION_VERSION, cached=True, seconds=round(time.perf_counter() - t0, 3))
        except (OSError, ValueError):
            pass  # a damaged cache entry: decompose again and overwrite it
    hulls, method, fallback = _hulls_with_fallback(mesh, budget)
    hulls = fit_to_surface(hulls, np.asarray(mesh.vertices))
    hulls = merge_hulls(hulls, budget.max_hulls, budget.merge_volume * float(np.prod(mesh.extents)))
    per_hull = max(4, min(budget.max_vertices, budget.vertex_budget // len(hulls)))
    hulls = [reduce_vertices(h, per_hull) for h in hulls]
    text = convex_parts_text(hulls)
    write_bytes(out_path, text.encode())
    record = {"version": DECOMPOSITION_VERSION, "method": method, "fallback": fallback, "hulls": len(hulls),
              "vertices": int(sum(len(h.vertices) for h in hulls)), "vertices_per_hull": per_hull,
              "max_hulls": budget.max_hulls, "max_vertices": budget.max_vertices,
              "vertex_budget": budget.vertex_budget}
    if cached is not None:
        try:
            cached[0].parent.mkdir(parents=True, exist_ok=True)
            write_bytes(cached[0], text.encode())
            write_bytes(cached[1], json.dumps(record).encode())
        except OSError:  # a read-only or full cache costs the next build time, never this one
            pass
    return dict(record, cached=False, seconds=round(time.perf_counter() - t0, 3))


def outdated(entries) -> list[str]:
    """Keys of the library ``entries`` whose convex parts an older decomposition made (before version 2 the
    hulls lay inside the surface, so those objects can rest sunk a few mm into the platform); a rebuilt
    library (a new folder, the same meshes) replaces them."""
    return [e["key"] for e in entries
            if e.get("files", {}).get("convex_parts") and (e.get("decomposition") or {}).get("version", 1)
            < DECOMPOSITION_VERSION]


def _cache_paths(cache_dir: Path, key: str) -> tuple[Path, Path]:
    folder = Path(cache_dir) / key[:2]
    return folder / f"{key}.obj", folder / f"{key}.json"


def _hulls_with_fallback(mesh: trimesh.Trimesh, budget: HullBudget
                         ) -> tuple[list[trimesh.Trimesh], str, dict[str, str] | None]:
    """V-HACD, then a coarse V-HACD, then the convex hull: (hulls, method, fallback record or None)."""
    attempts = (("vhacd", budget.resolution, budget.depth), ("vhacd-coarse", budget.coarse_resolution,
                                                             budget.coarse_depth))
    reasons = []
    for method, resolution, depth in attempts:
        try:
            hulls = run_vhacd(mesh, resolution, depth, budget.concavity, budget.max_vertices, budget.timeout_s,
                              budget.plane_downsampling, budget.cpu_limit_s)
        except DecompositionFailed as exc:
            reasons.append(f"{method}: {exc}")
            continue
        fallback = {"to": method, "because": "; ".join(reasons)} if reasons else None
        return hulls, method, fallback
    return [mesh.convex_hull], "convex_hull", {"to": "convex_hull", "because": "; ".join(reasons)}


class DecompositionFailed(RuntimeError):
    """V-HACD ran past its time limit, crashed or produced no hull."""


def run_vhacd(mesh: trimesh.Trimesh, resolution: int, depth: int, concavity: float, max_vertices: int,
              timeout_s: float, plane_downsampling: int = 4, cpu_limit_s: float | None = None
              ) -> list[trimesh.Trimesh]:
    """V-HACD's hulls of ``mesh`` (each a closed convex Trimesh), computed in a child process that is killed
    after ``timeout_s`` seconds of wall clock or ``cpu_limit_s`` seconds of CPU time (rounded up to whole
    seconds; None: no CPU limit). Raises DecompositionFailed."""
    # V-HACD 2.2 puts at least 64 voxels across the shortest side of the bounding box, so a plate 10x wider
    # than thick got 26 M voxels and minutes of work: it runs on the mesh stretched to a cube instead (an
    # axis-aligned scaling maps convex hulls to convex hulls, so mapping its hulls back is exact)
    centre = mesh.bounds.mean(axis=0)
    stretch = 1.0 / np.maximum(mesh.extents, 1e-9)
    cube = trimesh.Trimesh((np.asarray(mesh.vertices) - centre) * stretch, mesh.faces, process=False)
    with tempfile.TemporaryDirectory(prefix="vhacd_") as tmp:
        src, raw = Path(tmp) / "in.obj", Path(tmp) / "out.obj"
        cube.export(src)
        # a fresh interpreter, not a fork: a child forked after the mesh libraries ran their OpenMP threads
        # hangs in V-HACD (seen with every decimated mesh)
        args = [str(src), str(raw), str(Path(tmp) / "log.txt"), int(resolution), int(depth), float(concavity),
                int(max_vertices), int(plane_downsampling),
                None if cpu_limit_s is None else max(1, math.ceil(cpu_limit_s))]
        try:
            done = subprocess.run([sys.executable, "-c", _VHACD_CHILD, json.dumps(args)], timeout=timeout_s,
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise DecompositionFailed(f"timed out after {timeout_s:g} s (resolution {resolution}, depth {depth})") \
                from None
        if done.returncode == -signal.SIGXCPU:
            raise DecompositionFailed(f"ran past its CPU time limit of {args[-1]} s (resolution {resolution}, "
                                      f"depth {depth})")
        if done.returncode != 0 or not raw.exists():
            raise DecompositionFailed(f"V-HACD failed (exit status {done.returncode})")
        parts = trimesh.load(raw, force="scene", process=False, split_object=True, group_material=False)
        geoms = list(parts.geometry.values()) if isinstance(parts, trimesh.Scene) else [parts]
    hulls = []
    for g in geoms:
        if len(g.vertices) < 4:
            continue
        try:
            h = trimesh.convex.convex_hull(np.asarray(g.vertices) / stretch + centre)
        except Exception:  # a flat part has no 3-D hull
            continue
        if h.volume > 0:
            hulls.append(h)
    if not hulls:
        raise DecompositionFailed("V-HACD produced no hull")
    return hulls


_VHACD_CHILD = """
import json, resource, sys
src, out, log, resolution, depth, concavity, max_vertices, downsampling, cpu_s = json.loads(sys.argv[1])
if cpu_s is not None:  # the kernel stops the process with SIGXCPU past it
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
import pybullet
pybullet.vhacd(src, out, log, resolution=resolution, depth=depth, concavity=concavity,
               maxNumVerticesPerCH=max_vertices, planeDownsampling=downsampling,
               convexhullDownsampling=downsampling)
"""
"""The V-HACD child process of :func:`run_vhacd` (its arguments: one JSON list)."""


def merge_hulls(hulls: list[trimesh.Trimesh], max_hulls: int, max_added_volume: float) -> list[trimesh.Trimesh]:
    """Merge pairs of hulls into their joint hull, the pair whose merge adds the least volume first, while
    there are more than ``max_hulls`` or a merge adds less than ``max_added_volume`` (units^3)."""
    hulls = list(hulls)
    if len(hulls) < 2:
        return hulls
    cost: dict[tuple[int, int], tuple[float, trimesh.Trimesh]] = {}
    ids = list(range(len(hulls)))
    by_id = dict(enumerate(hulls))

    def pair(a: int, b: int) -> None:
        joint = trimesh.convex.convex_hull(np.vstack([by_id[a].vertices, by_id[b].vertices]))
        cost[(a, b)] = (float(joint.volume - by_id[a].volume - by_id[b].volume), joint)

    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            pair(a, b)
    next_id = len(hulls)
    while len(by_id) > 1:
        (a, b), (added, joint) = min(cost.items(), key=lambda kv: kv[1][0])
        if len(by_id) <= max_hulls and added >= max_added_volume:
            break
        del by_id[a], by_id[b]
        cost = {k: v for k, v in cost.items() if a not in k and b not in k}
        by_id[next_id] = joint
        for other in by_id:
            if other != next_id:
                pair(other, next_id)
        next_id += 1
    return list(by_id.values())


def outside_distance(points: np.ndarray, hull: trimesh.Trimesh) -> np.ndarray:
    """How far each point lies outside the convex ``hull`` along its face normals (<= 0 inside)."""
    n = hull.face_normals
    return (np.asarray(points) @ n.T - np.einsum("ij,ij->i", n, hull.triangles[:, 0])).max(axis=1)


def fit_to_surface(hulls: list[trimesh.Trimesh], points: np.ndarray) -> list[trimesh.Trimesh]:
    """Each hull grown to hold the ``points`` (the mesh's vertices) that lie outside every hull and nearest to
    it, so the compound covers the surface, not V-HACD's voxels; points inside a hull change nothing."""
    if not len(points):
        return list(hulls)
    out = np.stack([outside_distance(points, h) for h in hulls])  # (hulls, points)
    owner, gap = out.argmin(axis=0), out.min(axis=0)
    grown = []
    for i, h in enumerate(hulls):
        extra = points[(owner == i) & (gap > 0)]
        grown.append(trimesh.convex.convex_hull(np.vstack([h.vertices, extra])) if len(extra) else h)
    return grown


def reduce_vertices(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """The hull of at most ``max_vertices`` of ``hull``'s vertices: four far apart, then each time the one
    farthest outside the hull of those chosen (what is cut off stays as thin as the budget allows; picking
    only far-apart points left flat bottoms cut by up to 4 % of the diameter)."""
    v = np.asarray(hull.vertices)
    if len(v) <= max_vertices:
        return hull
    chosen = [int(np.argmax(np.linalg.norm(v - v.mean(axis=0), axis=1)))]
    spread = np.linalg.norm(v - v[chosen[0]], axis=1)
    current = None
    while len(chosen) < max_vertices:
        if current is None:  # fewer than four, or all in one plane: no 3-D hull yet, take the farthest apart
            k = int(np.argmax(spread))
        else:
            d = outside_distance(v, current)
            k = int(np.argmax(d))
            if d[k] <= 1e-12:
                break
        chosen.append(k)
        spread = np.minimum(spread, np.linalg.norm(v - v[k], axis=1))
        if len(chosen) >= 4:
            try:
                current = trimesh.convex.convex_hull(v[chosen])
                current = current if current.volume > 0 else None
            except Exception:  # coplanar so far
                current = None
    return trimesh.convex.convex_hull(v[chosen])


def convex_parts_text(parts: list[trimesh.Trimesh]) -> str:
    """One OBJ text with an ``o hull_NNN`` object per part (Blender imports each as its own object)."""
    lines = ["# convex decomposition, one object per hull"]
    offset = 1
    for i, p in enumerate(parts):
        lines.append(f"o hull_{i:03d}")
        lines.extend(f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in p.vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in p.faces)
        offset += len(p.vertices)
    return "\n".join(lines) + "\n"


def read_convex_parts(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(vertices (V, 3), faces (F, 3) zero-based) of each ``o`` object of an OBJ of convex parts
    (:func:`convex_parts_text` writes them), in file order."""
    return read_obj_objects(path)
