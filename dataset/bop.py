"""BOP per-scene folders: write rendered views and read them back, in memory in metres.

A scene folder (BOP layout plus our ``inst/``)::

    scene_dir/
      rgb/{view:06d}.jpg|png           uint8 RGB
      depth/{view:06d}.png             uint16, depth in mm = value * depth_scale (0 = no hit)
      mask/{view:06d}_{inst:06d}.png   uint8 0/255, amodal mask of instances[inst]
      mask_visib/{view:06d}_{inst:06d}.png   uint8 0/255, visible part
      inst/{view:06d}.png              uint16 instance image (0 = background, i + 1 = instances[i]); ours, not BOP
      (one folder per stored layer of ``dataset.layers.LAYERS``: the writer and the reader loop over the table)
      scene_camera.json   {"view": {cam_K: 9, depth_scale, cam_R_w2c: 9 (row-major), cam_t_w2c: 3 (mm)}}
      scene_gt.json       {"view": [{obj_id, cam_R_m2c: 9 (row-major), cam_t_m2c: 3 (mm)}, ...]}
      scene_gt_info.json  {"view": [{bbox_obj, bbox_visib, px_count_all, px_count_valid, px_count_visib, visib_fract}]}
      scene_gt_coco.json  COCO annotations of the visible instances, BOP'23 layout (``dataset.coco``)

``scene_gt.json`` lists every object in the camera's frustum, hidden ones too (``visib_fract`` 0), and the
statistics follow the BOP toolkit's ``calc_gt_info.py`` (``dataset.gt_info``); this module writes what it is
given and checks it (``px_count_visib <= px_count_all``, ``visib_fract`` in [0, 1]).

The in-memory view (one dict per rendered view, metres, OpenCV camera)::

    view_id: int, width: int, height: int,
    K: (3, 3) float, T_world_cam: (4, 4) float (camera-frame points -> world),
    rgb: (H, W, 3) uint8, depth: (H, W) float32 planar depth in metres (0 = no hit),
    inst: (H, W) uint16 (0 = background, i + 1 = instances[i]),
    instances: [{obj_id: int, T_cam_obj: (4, 4), bbox_obj: [x, y, w, h] (amodal), bbox_visib: [x, y, w, h],
                 px_count_all, px_count_valid, px_count_visib: int, visib_fract: float,
                 mask: (H, W) bool (amodal), mask_visib: (H, W) bool}, ...]

Millimetres exist only in the files; the conversion lives here (and in ``dataset.models`` for the models). The
image codecs are those of ``dataset.layers``, shared with ``dataset.shards``, so a shard built from a scene
folder carries the very same bytes.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dataset.coco import scene_coco
from dataset.io import make_temp_dir, replace_dir
from dataset.layers import (Encoding, Layer, RgbFormat, bop_layers, check_array, codec,
                            decode_image, depth_to_uint16, encode_png, encode_rgb, file_name, layer,
                            uint16_to_depth)
from dataset.layout import SCENE_CAMERA, SCENE_FILES, SCENE_GT, SCENE_GT_COCO, SCENE_GT_INFO
from geometry.errors import DataError, UserError
from geometry.se3 import invert_T, rigid_problem

__all__ = ["BopFormatError", "DatasetError", "RgbFormat", "SCENE_CAMERA", "SCENE_GT", "SCENE_GT_INFO", "camera_json",
           "camera_record", "read_camera_json", "decode_image", "depth_to_uint16", "encode_png", "encode_rgb", "gt_records",
           "layer_file", "m_to_mm", "mm_to_m", "parse_camera", "parse_instances", "pose_from_mm", "read_bop_scene",
           "read_image", "read_scene_json", "uint16_to_depth", "view_ids", "write_bop_scene"]

ROT_TOL = 1e-5


class BopFormatError(UserError, ValueError):
    """A scene folder or a view dict is missing a field or holds a wrong value; the message names both."""


class DatasetError(DataError):
    """A dataset folder that cannot be read (no scenes, no models, a missing model or image file); the message
    names the file and the problem."""


# ---------------------------------------------------------------- units

def mm_to_m(value: Any) -> np.ndarray:
    """BOP millimetres to metres (float64)."""
    return np.asarray(value, dtype=np.float64) / 1000.0


def m_to_mm(value: Any) -> np.ndarray:
    """Metres to BOP millimetres (float64)."""
    return np.asarray(value, dtype=np.float64) * 1000.0


# ---------------------------------------------------------------- files

def read_image(path: Path) -> np.ndarray:
    """Decode the image file at ``path`` (see :func:`dataset.layers.decode_image`); the error names the file."""
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    return decode_image(path.read_bytes(), what=str(path))


def layer_file(scene_dir: str | os.PathLike, lay: Layer | str, view_id: int, inst: int | None = None) -> Path:
    """The file of layer ``lay`` of view ``view_id`` (instance ``inst`` for per-instance layers) in a scene
    folder: the first of the codec's extensions that exists (``rgb/000000.jpg`` or ``.png``), else the first."""
    lay = layer(lay) if isinstance(lay, str) else lay
    folder = Path(scene_dir) / lay.bop_folder
    names = [file_name(lay, view_id, Encoding(rgb_format=ext) if lay.codec == "rgb" else Encoding(), inst)
             for ext in codec(lay).exts]
    return next((folder / n for n in names if (folder / n).is_file()), folder / names[0])


# ---------------------------------------------------------------- poses

def _check_rigid(T: Any, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    problem = rigid_problem(T, ROT_TOL)
    if problem is not None:
        raise BopFormatError(f"{what} {problem}")
    return T


def pose_from_mm(R9: Sequence[float], t3_mm: Sequence[float]) -> np.ndarray:
    """4x4 pose in metres from BOP's row-major rotation (9 numbers) and translation in mm (3)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R9, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = mm_to_m(t3_mm)
    return T


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def _bbox(b: Any, what: str) -> list[int]:
    b = np.asarray(b)
    if b.shape != (4,):
        raise BopFormatError(f"{what} must be [x, y, w, h], got {b.tolist()}")
    return [int(x) for x in b]


# ---------------------------------------------------------------- JSON records (used by shards too)

def camera_record(view: dict, depth_scale: float) -> dict:
    """The view's ``scene_camera.json`` entry (mm, row-major rotations)."""
    vid = view.get("view_id", "?")
    T_w2c = invert_T(_check_rigid(_get(view, "T_world_cam", f"view {vid}"), f"view {vid} T_world_cam"))
    K = np.asarray(_get(view, "K", f"view {vid}"), dtype=np.float64)
    if K.shape != (3, 3):
        raise BopFormatError(f"view {vid} K must be (3, 3), got shape {K.shape}")
    return {"cam_K": _floats(K), "depth_scale": float(depth_scale),
            "cam_R_w2c": _floats(T_w2c[:3, :3]), "cam_t_w2c": _floats(m_to_mm(T_w2c[:3, 3]))}


def camera_json(K: Any, width: int, height: int, depth_scale: float) -> dict:
    """BOP's root ``camera.json`` (``inout.load_cam_params``): the intrinsics every image of a dataset shares."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if K[0, 1] != 0:
        raise BopFormatError(f"camera.json has no skew term, K has skew {K[0, 1]}")
    return {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": float(depth_scale), "fx": float(K[0, 0]),
            "fy": float(K[1, 1]), "height": int(height), "width": int(width)}


def read_camera_json(path: str | os.PathLike) -> dict:
    """BOP's root ``camera.json`` (``fx, fy, cx, cy, width, height``, optional ``depth_scale``) as ``{K (3, 3),
    width, height, depth_scale}``; a :class:`BopFormatError` names the file and the missing or bad field."""
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: camera file not found (a BOP dataset's camera.json)")
    try:
        cam = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BopFormatError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(cam, dict):
        raise BopFormatError(f"{path}: expected an object with fx, fy, cx, cy, width, height")
    values = {}
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        v = cam.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            raise BopFormatError(f"{path}: field {key!r} must be a positive number, got {v!r}")
        values[key] = float(v)
    for key in ("width", "height"):
        if not values[key].is_integer():
            raise BopFormatError(f"{path}: field {key!r} must be a whole number of pixels, got {cam[key]!r}")
    K = np.array([[values["fx"], 0.0, values["cx"]], [0.0, values["fy"], values["cy"]], [0.0, 0.0, 1.0]])
    return {"K": K, "width": int(values["width"]), "height": int(values["height"]),
            "depth_scale": float(cam.get("depth_scale", 1.0))}


def gt_records(view: dict) -> tuple[list[dict], list[dict]]:
    """The view's ``scene_gt.json`` and ``scene_gt_info.json`` lists, one entry per instance."""
    vid = view.get("view_id", "?")
    gt, info = [], []
    for i, ins in enumerate(_get(view, "instances", f"view {vid}")):
        where = f"view {vid} instance {i}"
        T = _check_rigid(_get(ins, "T_cam_obj", where), f"{where} T_cam_obj")
        gt.append({"obj_id": int(_get(ins, "obj_id", where)),
                   "cam_R_m2c": _floats(T[:3, :3]), "cam_t_m2c": _floats(m_to_mm(T[:3, 3]))})
        info.append({"bbox_obj": _bbox(_get(ins, "bbox_obj", where), f"{where} bbox_obj"),
                     "bbox_visib": _bbox(_get(ins, "bbox_visib", where), f"{where} bbox_visib"),
                     "px_count_all": int(_get(ins, "px_count_all", where)),
                     "px_count_valid": int(_get(ins, "px_count_valid", where)),
                     "px_count_visib": int(_get(ins, "px_count_visib", where)),
                     "visib_fract": float(_get(ins, "visib_fract", where))})
        _check_counts(info[-1], where)
    return gt, info


def _check_counts(info: dict, where: str) -> None:
    """BOP's invariants: ``0 <= px_count_visib <= px_count_all`` and ``visib_fract`` in [0, 1]."""
    if not 0 <= info["px_count_visib"] <= info["px_count_all"]:
        raise BopFormatError(f"{where} px_count_visib {info['px_count_visib']} must lie in [0, px_count_all = "
                             f"{info['px_count_all']}] (BOP counts the whole silhouette in px_count_all)")
    if not 0.0 <= info["visib_fract"] <= 1.0:
        raise BopFormatError(f"{where} visib_fract {info['visib_fract']} must lie in [0, 1]")


def _get(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise BopFormatError(f"{where} lacks field {key!r}")
    return d[key]


# ---------------------------------------------------------------- write

def write_bop_scene(scene_dir: str | os.PathLike, views: Sequence[dict], depth_scale: float = 0.1,
                    rgb_format: RgbFormat = "jpg", jpg_quality: int = 95) -> Path:
    """Write ``views`` (in-memory view dicts, see the module docstring) as one BOP scene folder, atomically.

    The folder is built under a hidden temporary name beside ``scene_dir`` and renamed onto it only when every
    file is written; an existing ``scene_dir`` is replaced (moved aside, then deleted), and on any error it is
    left untouched and the temporary folder removed. Depth is stored as uint16 with depth in mm =
    value * ``depth_scale``: values beyond 65535 * depth_scale mm are clipped to 65535 (with a warning naming
    the pixel count), non-finite depth becomes 0. ``rgb_format`` "jpg" (``jpg_quality``) or "png" (lossless).
    Returns ``scene_dir``.
    """
    scene_dir, views = Path(scene_dir), list(views)
    if rgb_format not in ("jpg", "png"):
        raise ValueError(f"rgb_format must be 'jpg' or 'png', got {rgb_format!r}")
    enc = Encoding(depth_scale=depth_scale, rgb_format=rgb_format, jpg_quality=jpg_quality)
    scene_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(scene_dir.parent, prefix=f".{scene_dir.name}.", suffix=".tmp")
    try:
        cams, gts, infos = {}, {}, {}
        seen: set[int] = set()
        for view in views:
            vid = int(_get(view, "view_id", "view"))
            if vid in seen:
                raise BopFormatError(f"view_id {vid} appears twice in the scene")
            seen.add(vid)
            cams[str(vid)] = camera_record(view, depth_scale)
            gts[str(vid)], infos[str(vid)] = gt_records(view)
            _write_view_images(tmp, view, enc)
        rgb = layer("rgb")
        coco = scene_coco(views, [f"{rgb.bop_folder}/{file_name(rgb, int(v['view_id']), enc)}" for v in views],
                          scene_dir.name)
        (tmp / SCENE_GT_COCO).write_text(json.dumps(coco, separators=(",", ":")) + "\n")
        for name, data in zip(SCENE_FILES, (cams, gts, infos)):
            (tmp / name).write_text(json.dumps(data, indent=2) + "\n")
        replace_dir(tmp, scene_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return scene_dir


def _write_view_images(root: Path, view: dict, enc: Encoding) -> None:
    """The image files of one view: every stored layer of the table, per view and per instance."""
    vid = int(view["view_id"])
    h, w = _view_size(view)
    where = f"view {vid}"
    view_layers, instance_layers = bop_layers(per_instance=False), bop_layers(per_instance=True)
    arrays = {lay.name: _checked(lay, _get(view, lay.name, where), h, w, where) for lay in view_layers}
    instances = _get(view, "instances", where)
    ids = arrays.get("inst")
    if ids is not None and ids.size and int(ids.max()) > len(instances):
        raise BopFormatError(f"view {vid} inst holds id {int(ids.max())} but the view has {len(instances)} instances")
    for lay in view_layers + instance_layers:
        (root / lay.bop_folder).mkdir(exist_ok=True)
    for lay in view_layers:
        (root / lay.bop_folder / file_name(lay, vid, enc)).write_bytes(codec(lay).encode(arrays[lay.name], enc, where))
    for i, ins in enumerate(instances):
        at = f"view {vid} instance {i}"
        for lay in instance_layers:
            m = _checked(lay, _get(ins, lay.name, at), h, w, at)
            (root / lay.bop_folder / file_name(lay, vid, enc, i)).write_bytes(codec(lay).encode(m, enc, at))


def _checked(lay: Layer, array: Any, h: int, w: int, where: str) -> np.ndarray:
    try:
        return check_array(lay, array, h, w, where)
    except ValueError as exc:
        raise BopFormatError(str(exc)) from None


def _view_size(view: dict) -> tuple[int, int]:
    vid = view.get("view_id", "?")
    return int(_get(view, "height", f"view {vid}")), int(_get(view, "width", f"view {vid}"))


# ---------------------------------------------------------------- read

def read_scene_json(scene_dir: str | os.PathLike) -> tuple[dict, dict, dict]:
    """The three scene JSONs (camera, gt, gt_info), keyed by string view id; errors name the missing file."""
    scene_dir = Path(scene_dir)
    out = []
    for name in SCENE_FILES:
        path = scene_dir / name
        if not path.is_file():
            raise FileNotFoundError(f"BOP scene file not found: {path}")
        try:
            out.append(json.loads(path.read_text()))
        except json.JSONDecodeError as exc:
            raise BopFormatError(f"{path} is not valid JSON: {exc}") from exc
    return out[0], out[1], out[2]


def view_ids(scene_camera: dict) -> list[int]:
    """The view ids of a scene, ascending (keys of ``scene_camera.json``)."""
    return sorted(int(k) for k in scene_camera)


def parse_camera(scene_dir: Path, cam: dict, vid: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(K (3, 3), T_world_cam (4, 4) metres, depth_scale) from a ``scene_camera.json`` entry."""
    where = f"{Path(scene_dir) / SCENE_CAMERA} view '{vid}'"
    K = np.asarray(_get(cam, "cam_K", where), dtype=np.float64).reshape(3, 3)
    T_w2c = pose_from_mm(_get(cam, "cam_R_w2c", where), _get(cam, "cam_t_w2c", where))
    return K, invert_T(T_w2c), float(_get(cam, "depth_scale", where))


def parse_instances(scene_dir: Path, gt: dict, info: dict, vid: int) -> list[dict]:
    """Instance label dicts (no masks) of view ``vid``: obj_id, T_cam_obj (metres), bbox_*, px_count_*, visib_fract."""
    key = str(vid)
    gt_file, info_file = Path(scene_dir) / SCENE_GT, Path(scene_dir) / SCENE_GT_INFO
    g = _get(gt, key, f"{gt_file}: view")
    f = _get(info, key, f"{info_file}: view")
    if len(g) != len(f):
        raise BopFormatError(f"view '{vid}' has {len(g)} entries in {gt_file} but {len(f)} in {info_file}")
    out = []
    for i, (gi, fi) in enumerate(zip(g, f)):
        gw, fw = f"{gt_file} view '{vid}' instance {i}", f"{info_file} view '{vid}' instance {i}"
        out.append({
            "obj_id": int(_get(gi, "obj_id", gw)),
            "T_cam_obj": pose_from_mm(_get(gi, "cam_R_m2c", gw), _get(gi, "cam_t_m2c", gw)),
            "bbox_obj": [int(x) for x in _get(fi, "bbox_obj", fw)],
            "bbox_visib": [int(x) for x in _get(fi, "bbox_visib", fw)],
            "px_count_all": int(_get(fi, "px_count_all", fw)),
            "px_count_valid": int(_get(fi, "px_count_valid", fw)),
            "px_count_visib": int(_get(fi, "px_count_visib", fw)),
            "visib_fract": float(_get(fi, "visib_fract", fw)),
        })
    return out


def read_bop_scene(scene_dir: str | os.PathLike) -> list[dict]:
    """Read a scene folder written by :func:`write_bop_scene` back into view dicts (metres, float32 depth, bool masks).

    The exact inverse up to float rounding of the mm conversion and depth quantisation (<= depth_scale / 2 mm).
    Views come in ascending ``view_id``. A missing file or field raises an error that names both.
    """
    scene_dir = Path(scene_dir)
    cams, gts, infos = read_scene_json(scene_dir)
    views = []
    for vid in view_ids(cams):
        K, T_world_cam, depth_scale = parse_camera(scene_dir, cams[str(vid)], vid)
        enc = Encoding(depth_scale=depth_scale)
        arrays: dict[str, np.ndarray] = {}
        size = None
        for lay in bop_layers(per_instance=False):  # the first (rgb) gives the image size
            arrays[lay.name] = _read_layer(scene_dir, lay, vid, enc, None, size)
            size = size or arrays[lay.name].shape[:2]
        instances = parse_instances(scene_dir, gts, infos, vid)
        for i, ins in enumerate(instances):
            for lay in bop_layers(per_instance=True):
                ins[lay.name] = _read_layer(scene_dir, lay, vid, enc, i, size)
        views.append({"view_id": vid, "width": size[1], "height": size[0], "K": K, "T_world_cam": T_world_cam,
                      **arrays, "instances": instances})
    return views


def _read_layer(scene_dir: Path, lay: Layer, vid: int, enc: Encoding, inst: int | None,
                size: tuple[int, int] | None) -> np.ndarray:
    """One layer's image of a view (of instance ``inst``), decoded; its (H, W) must be ``size`` when given."""
    path = layer_file(scene_dir, lay, vid, inst)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    try:
        a = codec(lay).decode(path.read_bytes(), enc, str(path))
    except ValueError as exc:
        raise BopFormatError(str(exc)) from None
    if size is not None and a.shape[:2] != tuple(size):
        raise BopFormatError(f"{path}: expected {tuple(size)} pixels (H, W) as the view's other images, "
                             f"got {a.shape[:2]}")
    return a
