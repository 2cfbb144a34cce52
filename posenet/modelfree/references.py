"""Reference views of one object for the model-free setup: read, checked and selected, in metres.

A reference folder is BOP-like (what ``pipelines/make_references.py`` writes, and a scene folder of our tracking
sequences)::

    DIR/
      scene_camera.json   {"view": {cam_K: 9, cam_R_w2c: 9 (row-major), cam_t_w2c: 3 (mm), depth_scale}}
      rgb/{view:06d}.png|jpg
      depth/{view:06d}.png              uint16, mm = value * depth_scale
      mask/{view:06d}_000000.png        the object's mask (0/255); also read: mask_visib/{view:06d}_000000.png
                                        (preferred when present) and mask/{view:06d}.png (one object per view)
      scene_gt.json                     optional: with ``obj_id``, the object's pose per view and its instance
                                        index pick its masks (a scene of several objects, or a moving object)

The reference frame (``ref``) is the frame the poses are given in: the world frame of ``cam_R_w2c`` /
``cam_t_w2c`` or, when an ``obj_id`` is named, the object's own frame (``cam_R_m2c`` / ``cam_t_m2c`` of
``scene_gt.json``, so a moving object works too). A reconstruction lives in that frame.

Files are read with the dataset layer's BOP functions (``dataset.bop``: cameras, layer files, depth codec); every
error is a :class:`ReferenceError` naming the folder, the view and the file.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dataset.bop import layer_file, parse_camera, pose_from_mm, read_image, uint16_to_depth, view_ids
from dataset.layout import SCENE_CAMERA, SCENE_GT, SCENES, scene_dir_name
from geometry.camera import depth_to_xyz
from geometry.errors import DataError
from geometry.rotations import farthest_rotation_selection
from geometry.se3 import invert_T, transform_points

__all__ = ["MIN_VIEWS", "ReferenceError", "References", "check_references", "read_references", "select_views"]

MIN_VIEWS = 4
"""Fewest reference views a reconstruction accepts (FoundationPose uses 16; quality saturates near 12)."""
MIN_MASK_DEPTH_PX = 20
"""Fewest mask pixels with valid depth a view must have."""
CONSISTENT_FRACTION = 0.5
"""A view agrees with the others when at least this fraction of its masked depth points, seen from the other views
(median over them), falls inside their masks and not in front of their observed surfaces."""


class ReferenceError(DataError):
    """A reference folder or set of views that cannot be reconstructed from; the message names the folder, view
    and file."""


@dataclass(frozen=True)
class References:
    """Posed RGB-D views of one object (OpenCV cameras, metres).

    Attributes:
        rgb: (N, H, W, 3) uint8.
        depth: (N, H, W) float32 planar depth in metres, 0 where unknown.
        mask: (N, H, W) bool, the object's pixels.
        K: (N, 3, 3) float64 intrinsics.
        T_cam_ref: (N, 4, 4) float64, maps reference-frame points (metres) into camera n.
        view_ids: (N,) the views' ids in the source folder.
        source: where the views came from (for messages and records).
        occluder: (N, H, W) bool or None: pixels of other objects (a scene's other instances' visible masks),
            where the object may be hidden behind them; such pixels are not taken as free space in front of or
            around the object. None: no other object (a reference folder of one object).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    T_cam_ref: np.ndarray
    view_ids: tuple[int, ...]
    source: str = "references"
    occluder: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.view_ids)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of every view."""
        return int(self.depth.shape[1]), int(self.depth.shape[2])

    def subset(self, index: np.ndarray | list[int]) -> "References":
        """The views at positions ``index``, in that order."""
        idx = np.asarray(index, dtype=np.int64)
        return replace(self, rgb=self.rgb[idx], depth=self.depth[idx], mask=self.mask[idx], K=self.K[idx],
                       T_cam_ref=self.T_cam_ref[idx], view_ids=tuple(self.view_ids[i] for i in idx),
                       occluder=None if self.occluder is None else self.occluder[idx])

    def occluders(self) -> np.ndarray:
        """(N, H, W) bool: :attr:`occluder`, all False when None."""
        return np.zeros(self.mask.shape, bool) if self.occluder is None else self.occluder

    def points(self, view: int, max_points: int | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
        """(P, 3) reference-frame points (metres) of view ``view``'s masked valid depth (at most ``max_points``,
        drawn with ``rng``)."""
        xyz = depth_to_xyz(self.depth[view], self.K[view])
        sel = self.mask[view] & (self.depth[view] > 0)
        pts = xyz[sel]
        if max_points is not None and len(pts) > max_points:
            rng = rng or np.random.default_rng(0)
            pts = pts[rng.choice(len(pts), max_points, replace=False)]
        return transform_points(invert_T(self.T_cam_ref[view]), pts)


# ------------------------------------------------------------------------------------------------ reading

def read_references(folder: str | Path, obj_id: int | None = None, scene_id: int | None = None) -> References:
    """The reference views of ``folder`` (module docstring), checked by :func:`check_references`.

    ``folder`` is a reference folder or a scene folder; a dataset folder (with ``scenes/``) reads its scene
    ``scene_id`` (default: its only scene, else an error listing them). ``obj_id``: the object to read in a scene
    of several (its poses from ``scene_gt.json`` define the reference frame; views where it has fewer than
    :data:`MIN_MASK_DEPTH_PX` visible pixels with depth are left out; the other instances' visible masks become
    :attr:`References.occluder`); None: the folder holds one object and the poses are the cameras'
    (``cam_R_w2c``, ``cam_t_w2c``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReferenceError(f"reference folder not found: {folder}")
    folder = _scene_folder(folder, scene_id)
    cams = _read_json(folder / SCENE_CAMERA, required=True)
    gts = _read_json(folder / SCENE_GT, required=obj_id is not None)
    ids = view_ids(cams)
    if not ids:
        raise ReferenceError(f"{folder / SCENE_CAMERA} lists no views")
    rgbs, depths, masks, occluders, Ks, poses, kept = [], [], [], [], [], [], []
    for vid in ids:
        try:
            K, T_world_cam, depth_scale = parse_camera(folder, cams[str(vid)], vid)
        except (KeyError, ValueError) as exc:
            raise ReferenceError(f"{folder / SCENE_CAMERA} view {vid}: {exc}") from None
        inst, T_cam_ref = 0, invert_T(T_world_cam)
        if obj_id is not None:
            found = _instance_of(gts, vid, obj_id, folder)
            if found is None:  # the object is not in this view: not a reference view of it
                continue
            inst, T_cam_ref = found
        elif gts is not None and len(gts.get(str(vid), [])) > 1:
            objs = sorted({int(g["obj_id"]) for g in gts[str(vid)]})
            raise ReferenceError(f"{folder}: view {vid} holds {len(objs)} objects {objs}; name the one to "
                                 "reconstruct (obj_id, --obj-id)")
        rgb, depth, mask = _read_rgb(folder, vid), _read_depth(folder, vid, depth_scale), _read_mask(folder, vid, inst)
        for name, a in (("depth", depth), ("mask", mask)):
            if a.shape != rgb.shape[:2]:
                raise ReferenceError(f"{folder}: view {vid} {name} is {a.shape[1]}x{a.shape[0]} (WxH) but its RGB "
                                     f"image is {rgb.shape[1]}x{rgb.shape[0]}")
        if obj_id is not None and int((mask & (depth > 0)).sum()) < MIN_MASK_DEPTH_PX:
            continue  # a scene's frame where the named object is hidden (or nearly): not a reference view of it
        others = [i for i in range(len(gts.get(str(vid), []))) if i != inst] if obj_id is not None else []
        rgbs.append(rgb)
        depths.append(depth)
        masks.append(mask)
        occluders.append(_read_occluder(folder, vid, others, mask.shape))
        Ks.append(K)
        poses.append(T_cam_ref)
        kept.append(vid)
    if obj_id is not None and not kept:
        raise ReferenceError(f"{folder / SCENE_GT}: obj_id {obj_id} is visible in no view (at least "
                             f"{MIN_MASK_DEPTH_PX} mask pixels with depth)")
    if len({r.shape for r in rgbs}) > 1:
        raise ReferenceError(f"{folder}: the views have different image sizes {sorted({r.shape[:2] for r in rgbs})}; "
                             "references must share one size")
    refs = References(np.stack(rgbs), np.stack(depths), np.stack(masks), np.stack(Ks), np.stack(poses),
                      tuple(kept), str(folder) + (f" obj_id {obj_id}" if obj_id is not None else ""),
                      np.stack(occluders) if obj_id is not None else None)
    check_references(refs)
    return refs


def _scene_folder(folder: Path, scene_id: int | None) -> Path:
    if (folder / SCENE_CAMERA).is_file():
        return folder
    scenes = folder / SCENES
    if scenes.is_dir():
        ids = sorted(int(p.name) for p in scenes.iterdir() if p.is_dir() and p.name.isdigit())
        if scene_id is None:
            if len(ids) != 1:
                raise ReferenceError(f"{folder} is a dataset of {len(ids)} scenes {ids[:10]}; name one (scene_id, "
                                     "--scene)")
            scene_id = ids[0]
        path = scenes / scene_dir_name(scene_id)
        if not (path / SCENE_CAMERA).is_file():
            raise ReferenceError(f"{folder}: scene {scene_id} not found ({path / SCENE_CAMERA} missing; scenes: "
                                 f"{ids[:10]})")
        return path
    raise ReferenceError(f"{folder} is not a reference folder: {folder / SCENE_CAMERA} not found (expected rgb/, "
                         f"depth/, mask/ and {SCENE_CAMERA} with cam_K, cam_R_w2c, cam_t_w2c, depth_scale)")


def _read_json(path: Path, required: bool) -> dict | None:
    if not path.is_file():
        if required:
            raise ReferenceError(f"{path} not found")
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReferenceError(f"{path} is not valid JSON: {exc}") from None


def _instance_of(gts: dict, vid: int, obj_id: int, folder: Path) -> tuple[int, np.ndarray] | None:
    """(instance index, T_cam_obj) of ``obj_id`` in view ``vid`` of ``scene_gt.json``, or None."""
    for i, g in enumerate(gts.get(str(vid), [])):
        if int(g.get("obj_id", -1)) == int(obj_id):
            try:
                return i, pose_from_mm(g["cam_R_m2c"], g["cam_t_m2c"])
            except KeyError as exc:
                raise ReferenceError(f"{folder / SCENE_GT} view {vid} instance {i} lacks field {exc}") from None
    return None


def _read_rgb(folder: Path, vid: int) -> np.ndarray:
    path = layer_file(folder, "rgb", vid)
    if not path.is_file():
        raise ReferenceError(f"{folder}: view {vid} has no RGB image ({path} not found)")
    img = _decode(path)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3].astype(np.uint8))


def _read_depth(folder: Path, vid: int, depth_scale: float) -> np.ndarray:
    path = layer_file(folder, "depth", vid)
    if not path.is_file():
        raise ReferenceError(f"{folder}: view {vid} has no depth image ({path} not found); references must be "
                             "RGB-D (depth/ uint16 PNGs, mm = value * depth_scale)")
    return uint16_to_depth(_decode(path), depth_scale)


def _read_mask(folder: Path, vid: int, inst: int) -> np.ndarray:
    candidates = [layer_file(folder, "mask_visib", vid, inst), layer_file(folder, "mask", vid, inst),
                  folder / "mask" / f"{vid:06d}.png"]
    path = next((p for p in candidates if p.is_file()), None)
    if path is None:
        raise ReferenceError(f"{folder}: view {vid} has no mask (looked for {', '.join(str(p) for p in candidates)})")
    m = _decode(path)
    return (m[..., 0] if m.ndim == 3 else m) > 127


def _read_occluder(folder: Path, vid: int, others: list[int], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the union of the visible masks (``mask_visib/``) of view ``vid``'s other instances
    ``others`` (those without a mask file are skipped)."""
    out = np.zeros(shape, bool)
    for i in others:
        path = layer_file(folder, "mask_visib", vid, i)
        if path.is_file():
            m = _decode(path)
            m = (m[..., 0] if m.ndim == 3 else m) > 127
            if m.shape != shape:
                raise ReferenceError(f"{path} is {m.shape[1]}x{m.shape[0]} (WxH) but the view's images are "
                                     f"{shape[1]}x{shape[0]}")
            out |= m
    return out


def _decode(path: Path) -> np.ndarray:
    try:
        return read_image(path)
    except Exception as exc:  # corrupt or truncated file
        raise ReferenceError(f"{path} could not be read as an image: {exc}") from None


# ------------------------------------------------------------------------------------------------- checks

def check_references(refs: References) -> None:
    """Raise :class:`ReferenceError` unless ``refs`` can be reconstructed from: at least :data:`MIN_VIEWS` views,
    every mask non-empty with valid depth on it, and every pose agreeing with the others' depth and masks (each
    view's masked depth points, moved into the other views by the poses, fall inside their masks and not in
    front of their observed surfaces: at least :data:`CONSISTENT_FRACTION` of them, median over the views)."""
    where = refs.source
    if len(refs) < MIN_VIEWS:
        raise ReferenceError(f"{where}: {len(refs)} reference view(s); a reconstruction needs at least {MIN_VIEWS} "
                             "(16 recommended)")
    for n, vid in enumerate(refs.view_ids):
        if not refs.mask[n].any():
            raise ReferenceError(f"{where}: view {vid}: the mask is empty (no object pixel)")
        valid = int((refs.mask[n] & (refs.depth[n] > 0)).sum())
        if valid < MIN_MASK_DEPTH_PX:
            raise ReferenceError(f"{where}: view {vid}: {valid} mask pixels have valid depth (need at least "
                                 f"{MIN_MASK_DEPTH_PX}); is the depth missing or the mask misplaced?")
        R = refs.T_cam_ref[n, :3, :3]
        if not np.all(np.isfinite(refs.T_cam_ref[n])) or np.abs(R.T @ R - np.eye(3)).max() > 1e-4:
            raise ReferenceError(f"{where}: view {vid}: the camera rotation is not orthonormal")
    agree = pose_agreement(refs)
    bad = [(vid, a) for vid, a in zip(refs.view_ids, agree) if a < CONSISTENT_FRACTION]
    if bad:
        listed = ", ".join(f"view {vid} ({100 * a:.0f} %)" for vid, a in bad[:8])
        hint = (" (every view disagrees: are cam_t_w2c in millimetres and cam_R_w2c world-to-camera, row-major?)"
                if len(bad) == len(refs) else "")
        raise ReferenceError(f"{where}: the poses do not agree with the depth: {listed} of {len(refs)} views; only "
                             f"that share of each view's masked depth lands inside the other views' masks and behind "
                             f"their surfaces (need {100 * CONSISTENT_FRACTION:.0f} %){hint}")


def pose_agreement(refs: References, max_points: int = 1500, tolerance: float | None = None) -> np.ndarray:
    """(N,) per view: the median over the other views of the fraction of its masked depth points (at most
    ``max_points``) that, projected into the other view, land inside its mask (dilated by 2 pixels), or on an
    occluder pixel (:attr:`References.occluder`) whose observed depth is in front of them, and no more than
    ``tolerance`` metres in front of its observed depth; points that leave the other image are not counted.
    ``tolerance`` None: 2 % of the fused points' extent, at least 5 mm."""
    from scipy.ndimage import binary_dilation

    rng = np.random.default_rng(0)
    pts = [refs.points(n, max_points, rng) for n in range(len(refs))]
    if tolerance is None:
        allp = np.concatenate(pts)
        tolerance = max(0.005, 0.02 * float(np.linalg.norm(np.percentile(allp, 99, 0) - np.percentile(allp, 1, 0))))
    masks = [binary_dilation(m, iterations=2) for m in refs.mask]
    occ = refs.occluders()
    h, w = refs.shape
    frac = np.full((len(refs), len(refs)), np.nan)
    for i in range(len(refs)):
        for j in range(len(refs)):
            if i == j:
                continue
            p = transform_points(refs.T_cam_ref[j], pts[i])
            z = p[:, 2]
            front = z > 1e-6
            uv = (refs.K[j] @ p[front].T).T
            u = np.rint(uv[:, 0] / uv[:, 2]).astype(np.int64)
            v = np.rint(uv[:, 1] / uv[:, 2]).astype(np.int64)
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            if inside.sum() < 10:
                continue
            u, v, zz = u[inside], v[inside], z[front][inside]
            d = refs.depth[j][v, u]
            hidden = occ[j][v, u] & (d > 0) & (zz > d + tolerance)  # behind another object
            ok = (masks[j][v, u] | hidden) & ~((d > 0) & (zz < d - tolerance))
            frac[i, j] = ok.mean()
    seen = np.isfinite(frac).any(axis=1)  # a view whose points no other view sees agrees with nothing
    med = np.zeros(len(refs))
    med[seen] = np.nanmedian(frac[seen], axis=1)
    return med


# ---------------------------------------------------------------------------------------------- selection

def select_views(refs: References, n: int = 16) -> References:
    """At most ``n`` views chosen by farthest rotation (greedy farthest-point sampling of the camera rotations,
    starting at the first view), as FoundationPose selects its reference views; all views when there are few."""
    if len(refs) <= n:
        return refs
    R = refs.T_cam_ref[:, :3, :3]
    picks = farthest_rotation_selection(R, n)
    return refs.subset(np.sort(picks))
