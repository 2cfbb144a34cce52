"""BOP per-scene folders: write rendered views and read them back, in memory in metres.

A scene folder (BOP layout plus our ``inst/``)::

    scene_dir/
      rgb/{view:06d}.jpg|png           uint8 RGB
      depth/{view:06d}.png             uint16, depth in mm = value * depth_scale (0 = no hit)
      mask/{view:06d}_{inst:06d}.png   uint8 0/255, amodal mask of instances[inst]
      mask_visib/{view:06d}_{inst:06d}.png   uint8 0/255, visible part
      inst/{view:06d}.png              uint16 instance image (0 = background, i + 1 = instances[i]); ours, not BOP
      scene_camera.json   {"view": {cam_K: 9, depth_scale, cam_R_w2c: 9 (row-major), cam_t_w2c: 3 (mm)}}
      scene_gt.json       {"view": [{obj_id, cam_R_m2c: 9 (row-major), cam_t_m2c: 3 (mm)}, ...]}
      scene_gt_info.json  {"view": [{bbox_obj, bbox_visib, px_count_all, px_count_valid, px_count_visib, visib_fract}]}

The in-memory view (one dict per rendered view, metres, OpenCV camera)::

    view_id: int, width: int, height: int,
    K: (3, 3) float, T_world_cam: (4, 4) float (camera-frame points -> world),
    rgb: (H, W, 3) uint8, depth: (H, W) float32 planar depth in metres (0 = no hit),
    inst: (H, W) uint16 (0 = background, i + 1 = instances[i]),
    instances: [{obj_id: int, T_cam_obj: (4, 4), bbox_obj: [x, y, w, h] (amodal), bbox_visib: [x, y, w, h],
                 px_count_all, px_count_valid, px_count_visib: int, visib_fract: float,
                 mask: (H, W) bool (amodal), mask_visib: (H, W) bool}, ...]

Millimetres exist only in the files; the conversion lives here. The image codecs below are shared with
``dataset.shards`` so a shard built from a scene folder carries the very same bytes.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np
from PIL import Image

from dataset.io import make_temp_dir
from geometry.errors import UserError

SCENE_CAMERA = "scene_camera.json"
SCENE_GT = "scene_gt.json"
SCENE_GT_INFO = "scene_gt_info.json"
UINT16_MAX = np.iinfo(np.uint16).max
ROT_TOL = 1e-5
# zlib level 3: a 640x480 mask encodes in ~0.7 ms against ~5 ms at PIL's default 6, for a few hundred bytes
# more; a scene writes one amodal and one visible mask per instance, so this is most of the write time.
PNG_COMPRESS_LEVEL = 3

RgbFormat = Literal["jpg", "png"]


class BopFormatError(UserError, ValueError):
    """A scene folder or a view dict is missing a field or holds a wrong value; the message names both."""


# ---------------------------------------------------------------- image codecs (shared with shards)

def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> tuple[np.ndarray, int]:
    """Quantise planar depth in metres to BOP uint16: ``value = round(depth_m * 1000 / depth_scale)``.

    Values above ``65535 * depth_scale`` mm are clipped to 65535 (6.5535 m at depth_scale 0.1); non-finite
    values become 0 (no hit). Returns the (H, W) uint16 image and the number of clipped pixels.
    """
    if depth_scale <= 0:
        raise ValueError(f"depth_scale must be > 0 (mm per unit), got {depth_scale}")
    d = np.asarray(depth_m, dtype=np.float64)
    d = np.where(np.isfinite(d), d, 0.0)
    if (d < 0).any():
        raise ValueError(f"depth must be >= 0 metres (0 = no hit), min is {d.min()}")
    q = np.rint(d * (1000.0 / depth_scale))
    n_clipped = int((q > UINT16_MAX).sum())
    return np.minimum(q, UINT16_MAX).astype(np.uint16), n_clipped


def uint16_to_depth(value: np.ndarray, depth_scale: float) -> np.ndarray:
    """BOP uint16 depth to float32 metres: ``value * depth_scale / 1000``."""
    return (np.asarray(value, dtype=np.float64) * (depth_scale / 1000.0)).astype(np.float32)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a (H, W) uint8 / uint16 or (H, W, 3) uint8 array; uint16 keeps all 16 bits."""
    image = np.ascontiguousarray(image)
    if image.dtype == np.uint16 and image.ndim == 2:
        pil = Image.fromarray(image)  # 2-D uint16 -> mode "I;16"
    elif image.dtype == np.uint8 and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        pil = Image.fromarray(image)
    else:
        raise ValueError(f"encode_png takes (H,W) uint8/uint16 or (H,W,3) uint8, got {image.shape} {image.dtype}")
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def encode_rgb(rgb: np.ndarray, rgb_format: RgbFormat = "jpg", jpg_quality: int = 95) -> bytes:
    """JPEG (``jpg_quality`` 1-95, no chroma subsampling) or lossless PNG bytes of an (H, W, 3) uint8 image.

    4:4:4 JPEG keeps colour edges of small objects that the default 4:2:0 would blur, for about 1.3x the bytes.
    """
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if rgb_format == "png":
        return encode_png(rgb)
    if rgb_format != "jpg":
        raise ValueError(f"rgb_format must be 'jpg' or 'png', got {rgb_format!r}")
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=int(jpg_quality), subsampling=0)
    return buf.getvalue()


def decode_image(data: bytes, what: str = "image") -> np.ndarray:
    """Decode PNG/JPEG bytes to a numpy array: RGB -> (H, W, 3) uint8, 16-bit grey -> (H, W) uint16, grey -> uint8."""
    try:
        pil = Image.open(io.BytesIO(data))
        pil.load()
    except Exception as exc:  # PIL raises several types for corrupt data
        raise ValueError(f"{what}: cannot decode image ({exc})") from exc
    if pil.mode in ("I;16", "I;16B", "I;16L", "I"):
        return np.asarray(pil).astype(np.uint16)
    if pil.mode in ("L", "RGB"):
        return np.asarray(pil)
    return np.asarray(pil.convert("RGB"))


def read_image(path: Path) -> np.ndarray:
    """Decode the image file at ``path`` (see :func:`decode_image`); the error names the file."""
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    return decode_image(path.read_bytes(), what=str(path))


# ---------------------------------------------------------------- paths

def rgb_path(scene_dir: Path, view_id: int) -> Path:
    """The view's RGB file, ``.jpg`` or ``.png``, whichever exists (``.jpg`` when neither does)."""
    for ext in ("jpg", "png"):
        p = Path(scene_dir) / "rgb" / f"{view_id:06d}.{ext}"
        if p.is_file():
            return p
    return Path(scene_dir) / "rgb" / f"{view_id:06d}.jpg"


def depth_path(scene_dir: Path, view_id: int) -> Path:
    return Path(scene_dir) / "depth" / f"{view_id:06d}.png"


def inst_path(scene_dir: Path, view_id: int) -> Path:
    return Path(scene_dir) / "inst" / f"{view_id:06d}.png"


def mask_path(scene_dir: Path, view_id: int, inst: int, visib: bool) -> Path:
    return Path(scene_dir) / ("mask_visib" if visib else "mask") / f"{view_id:06d}_{inst:06d}.png"


# ---------------------------------------------------------------- poses

def _check_rigid(T: Any, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise BopFormatError(f"{what} must be a (4, 4) matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=ROT_TOL) or np.linalg.det(R) < 0:
        raise BopFormatError(f"{what} rotation is not orthonormal with det +1 (scale must not be folded into R)")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise BopFormatError(f"{what} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def _invert_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _pose_from_mm(R9: Sequence[float], t3_mm: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R9, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t3_mm, dtype=np.float64) / 1000.0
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
    T_w2c = _invert_rigid(_check_rigid(_get(view, "T_world_cam", f"view {vid}"), f"view {vid} T_world_cam"))
    K = np.asarray(_get(view, "K", f"view {vid}"), dtype=np.float64)
    if K.shape != (3, 3):
        raise BopFormatError(f"view {vid} K must be (3, 3), got shape {K.shape}")
    return {"cam_K": _floats(K), "depth_scale": float(depth_scale),
            "cam_R_w2c": _floats(T_w2c[:3, :3]), "cam_t_w2c": _floats(T_w2c[:3, 3] * 1000.0)}


def gt_records(view: dict) -> tuple[list[dict], list[dict]]:
    """The view's ``scene_gt.json`` and ``scene_gt_info.json`` lists, one entry per instance."""
    vid = view.get("view_id", "?")
    gt, info = [], []
    for i, ins in enumerate(_get(view, "instances", f"view {vid}")):
        where = f"view {vid} instance {i}"
        T = _check_rigid(_get(ins, "T_cam_obj", where), f"{where} T_cam_obj")
        gt.append({"obj_id": int(_get(ins, "obj_id", where)),
                   "cam_R_m2c": _floats(T[:3, :3]), "cam_t_m2c": _floats(T[:3, 3] * 1000.0)})
        info.append({"bbox_obj": _bbox(_get(ins, "bbox_obj", where), f"{where} bbox_obj"),
                     "bbox_visib": _bbox(_get(ins, "bbox_visib", where), f"{where} bbox_visib"),
                     "px_count_all": int(_get(ins, "px_count_all", where)),
                     "px_count_valid": int(_get(ins, "px_count_valid", where)),
                     "px_count_visib": int(_get(ins, "px_count_visib", where)),
                     "visib_fract": float(_get(ins, "visib_fract", where))})
    return gt, info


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
    scene_dir = Path(scene_dir)
    if rgb_format not in ("jpg", "png"):
        raise ValueError(f"rgb_format must be 'jpg' or 'png', got {rgb_format!r}")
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
            _write_view_images(tmp, view, depth_scale, rgb_format, jpg_quality)
        for name, data in ((SCENE_CAMERA, cams), (SCENE_GT, gts), (SCENE_GT_INFO, infos)):
            (tmp / name).write_text(json.dumps(data, indent=2) + "\n")
        _replace_dir(tmp, scene_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return scene_dir


def _write_view_images(root: Path, view: dict, depth_scale: float, rgb_format: RgbFormat, jpg_quality: int) -> None:
    vid = int(view["view_id"])
    h, w = _view_size(view)
    arrays = _view_arrays(view, h, w)
    for sub in ("rgb", "depth", "inst", "mask", "mask_visib"):
        (root / sub).mkdir(exist_ok=True)
    (root / "rgb" / f"{vid:06d}.{rgb_format}").write_bytes(encode_rgb(arrays["rgb"], rgb_format, jpg_quality))
    depth_u16, n_clipped = depth_to_uint16(arrays["depth"], depth_scale)
    if n_clipped:
        warnings.warn(f"view {vid}: {n_clipped} depth pixels beyond {UINT16_MAX * depth_scale / 1000:.4f} m "
                      f"were clipped to uint16 max (depth_scale {depth_scale})", stacklevel=3)
    depth_path(root, vid).write_bytes(encode_png(depth_u16))
    inst_path(root, vid).write_bytes(encode_png(arrays["inst"]))
    for i, ins in enumerate(view["instances"]):
        for key, visib in (("mask", False), ("mask_visib", True)):
            m = np.asarray(_get(ins, key, f"view {vid} instance {i}"))
            if m.shape != (h, w):
                raise BopFormatError(f"view {vid} instance {i} {key} must be ({h}, {w}), got {m.shape}")
            mask_path(root, vid, i, visib).write_bytes(encode_png(np.where(m.astype(bool), 255, 0).astype(np.uint8)))


def _view_size(view: dict) -> tuple[int, int]:
    vid = view.get("view_id", "?")
    return int(_get(view, "height", f"view {vid}")), int(_get(view, "width", f"view {vid}"))


def _view_arrays(view: dict, h: int, w: int) -> dict[str, np.ndarray]:
    """rgb, depth and inst of a view, checked against (h, w) and the instance count."""
    vid = view["view_id"]
    rgb = np.asarray(_get(view, "rgb", f"view {vid}"))
    if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
        raise BopFormatError(f"view {vid} rgb must be ({h}, {w}, 3) uint8, got {rgb.shape} {rgb.dtype}")
    depth = np.asarray(_get(view, "depth", f"view {vid}"))
    if depth.shape != (h, w):
        raise BopFormatError(f"view {vid} depth must be ({h}, {w}) metres, got {depth.shape}")
    inst = np.asarray(_get(view, "inst", f"view {vid}"))
    if inst.shape != (h, w) or inst.dtype != np.uint16:
        raise BopFormatError(f"view {vid} inst must be ({h}, {w}) uint16, got {inst.shape} {inst.dtype}")
    n = len(_get(view, "instances", f"view {vid}"))
    if inst.size and int(inst.max()) > n:
        raise BopFormatError(f"view {vid} inst holds id {int(inst.max())} but the view has {n} instances")
    return {"rgb": rgb, "depth": depth, "inst": inst}


def _replace_dir(src: Path, dst: Path) -> None:
    """Rename ``src`` onto ``dst``; an existing ``dst`` is moved aside first and deleted after."""
    if not dst.exists():
        os.replace(src, dst)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".old", dir=dst.parent))
    os.replace(dst, old / dst.name)
    try:
        os.replace(src, dst)
    except BaseException:
        os.replace(old / dst.name, dst)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------- read

def read_scene_json(scene_dir: str | os.PathLike) -> tuple[dict, dict, dict]:
    """The three scene JSONs (camera, gt, gt_info), keyed by string view id; errors name the missing file."""
    scene_dir = Path(scene_dir)
    out = []
    for name in (SCENE_CAMERA, SCENE_GT, SCENE_GT_INFO):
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
    T_w2c = _pose_from_mm(_get(cam, "cam_R_w2c", where), _get(cam, "cam_t_w2c", where))
    return K, _invert_rigid(T_w2c), float(_get(cam, "depth_scale", where))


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
            "T_cam_obj": _pose_from_mm(_get(gi, "cam_R_m2c", gw), _get(gi, "cam_t_m2c", gw)),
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
        rgb = read_image(rgb_path(scene_dir, vid))
        if rgb.ndim != 3:
            raise BopFormatError(f"{rgb_path(scene_dir, vid)} is not an RGB image (shape {rgb.shape})")
        h, w = rgb.shape[:2]
        depth_raw = _read_sized(depth_path(scene_dir, vid), (h, w), np.uint16)
        inst = _read_sized(inst_path(scene_dir, vid), (h, w), np.uint16)
        instances = parse_instances(scene_dir, gts, infos, vid)
        for i, ins in enumerate(instances):
            ins["mask"] = _read_sized(mask_path(scene_dir, vid, i, False), (h, w), np.uint8) > 127
            ins["mask_visib"] = _read_sized(mask_path(scene_dir, vid, i, True), (h, w), np.uint8) > 127
        views.append({"view_id": vid, "width": w, "height": h, "K": K, "T_world_cam": T_world_cam,
                      "rgb": rgb, "depth": uint16_to_depth(depth_raw, depth_scale), "inst": inst,
                      "instances": instances})
    return views


def _read_sized(path: Path, shape: tuple[int, int], dtype: type) -> np.ndarray:
    img = read_image(path)
    if img.shape != shape or img.dtype != dtype:
        raise BopFormatError(f"{path}: expected {shape} {np.dtype(dtype).name}, got {img.shape} {img.dtype}")
    return img
