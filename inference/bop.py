"""Reading BOP-format datasets for evaluation, and the BOP results / detections files.

Datasets: ours (``DIR/scenes/{scene:06d}/``, written by ``pipelines/generate.py``) or a real BOP
dataset on disk (``DIR/test/{scene:06d}/`` or any other split folder). A scene folder holds
``scene_camera.json`` (``cam_K``, ``depth_scale``), ``scene_gt.json`` (``cam_R_m2c`` row-major,
``cam_t_m2c`` mm), optionally ``scene_gt_info.json`` (``bbox_visib``, ``visib_fract``),
``rgb/`` (or ``gray/``) images, ``depth/`` uint16 PNGs (mm = value * depth_scale) and optionally
``mask_visib/{im:06d}_{inst:06d}.png``. Models: ``DIR/models/obj_{obj_id:06d}.ply`` in mm with
``models_info.json``. Everything returned here is in metres.

Results CSV (the BOP challenge format, one row per estimate)::

    scene_id,im_id,obj_id,score,R,t,time
    1,3,5,0.87,r11 r12 r13 r21 r22 r23 r31 r32 r33,t1 t2 t3,0.92

``R`` row-major (9 numbers), ``t`` in millimetres, ``time`` the seconds spent on the whole image
(the same for every estimate of an image, as BOP asks; -1 when unknown).

Detections file: BOP's default-detections JSON, a list of
``{"scene_id", "image_id", "category_id" (= obj_id), "score", "bbox": [x, y, w, h], "segmentation"?}``;
a segmentation in uncompressed COCO RLE (``counts`` a list) is decoded here, a compressed one
(``counts`` a string) needs ``pycocotools`` and falls back to the box without it.
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dataset.bop import depth_path, read_image, rgb_path, uint16_to_depth
from dataset.models import model_file_name, read_models_info, read_ply
from inference.inputs import MeshModel, check_mesh_read, mesh_model, reading_mesh_file
from geometry.errors import UserError

SCENE_DIR_CANDIDATES = ("scenes", "test", "val", "test_primesense", "train_pbr")
"""Folders searched (in this order) for scene folders when none is named."""

CSV_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


class DatasetError(UserError, ValueError):
    """A dataset folder that cannot be evaluated; the message names the file and the problem."""


@dataclass(frozen=True)
class Target:
    """One ground-truth instance to estimate: ``instances[inst]`` of image ``im_id`` of ``scene_id``."""

    scene_id: int
    im_id: int
    inst: int
    obj_id: int


class BopDataset:
    """Read-only access to a BOP-format dataset.

    Args:
        root: the dataset folder (holds ``models/`` and a folder of scenes).
        scenes_dir: the folder of scene folders, relative to ``root`` or absolute; None: the first of
            :data:`SCENE_DIR_CANDIDATES` that exists.
    """

    def __init__(self, root: str | os.PathLike, scenes_dir: str | os.PathLike | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"dataset folder not found: {self.root}")
        if scenes_dir is None:
            found = [self.root / c for c in SCENE_DIR_CANDIDATES if (self.root / c).is_dir()]
            if not found:
                raise DatasetError(f"{self.root}: no scene folder; expected one of {list(SCENE_DIR_CANDIDATES)}")
            self.scenes_dir = found[0]
        else:
            p = Path(scenes_dir)
            self.scenes_dir = p if p.is_absolute() else self.root / p
        if not self.scenes_dir.is_dir():
            raise DatasetError(f"scene folder not found: {self.scenes_dir}")
        self.models_dir = self.root / "models"
        if not (self.models_dir / "models_info.json").is_file():
            raise DatasetError(f"{self.models_dir}/models_info.json not found: a BOP dataset needs models/ "
                               "with models_info.json")
        self.models_info = read_models_info(self.models_dir)
        self._models: dict[int, MeshModel] = {}

    @property
    def name(self) -> str:
        """``{dataset}-{split}``, e.g. ``ycbv-test`` (BOP's results-file naming)."""
        return f"{self.root.name}-{self.scenes_dir.name}"

    def scene_ids(self) -> list[int]:
        """Scene ids (numeric folder names), ascending."""
        return sorted(int(p.name) for p in self.scenes_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_dir(self, scene_id: int) -> Path:
        return self.scenes_dir / f"{int(scene_id):06d}"

    def image_ids(self, scene_id: int) -> list[int]:
        """Image (view) ids of a scene, ascending."""
        return sorted(int(k) for k in self._scene_json(scene_id)[0])

    def split_objects(self, split: str) -> set[int]:
        """obj ids whose ``objects.json`` entry has ``split == split`` (our datasets only)."""
        path = self.root / "objects.json"
        if not path.is_file():
            raise DatasetError(f"{path} not found: --split needs our objects.json (a real BOP dataset has no object split)")
        objects = json.loads(path.read_text()).get("objects", {})
        ids = {int(k) for k, v in objects.items() if v.get("split") == split}
        if not ids:
            splits = sorted({str(v.get("split")) for v in objects.values()})
            raise DatasetError(f"{path}: no object has split {split!r} (splits present: {splits})")
        return ids

    def targets(self, obj_ids: Iterable[int] | None = None, min_visib_fract: float = 0.1) -> list[Target]:
        """Instances to evaluate: ``test_targets_bop19.json`` entries when the dataset has that file,
        else every instance with ``visib_fract >= min_visib_fract``; restricted to ``obj_ids``."""
        keep = None if obj_ids is None else {int(i) for i in obj_ids}
        listed = None
        tt = self.root / "test_targets_bop19.json"
        if tt.is_file():
            listed = {(int(e["scene_id"]), int(e["im_id"]), int(e["obj_id"])) for e in json.loads(tt.read_text())}
        out = []
        for sid in self.scene_ids():
            _, gts, infos = self._scene_json(sid)
            for im in self.image_ids(sid):
                for i, g in enumerate(gts.get(str(im), [])):
                    oid = int(g["obj_id"])
                    if keep is not None and oid not in keep:
                        continue
                    if listed is not None:
                        if (sid, im, oid) not in listed:
                            continue
                    elif infos is not None and float(infos[str(im)][i]["visib_fract"]) < min_visib_fract:
                        continue
                    out.append(Target(sid, im, i, oid))
        return out

    def image(self, scene_id: int, im_id: int) -> dict[str, Any]:
        """``{rgb (H, W, 3) uint8, depth (H, W) float32 m, K (3, 3), instances: [...]}`` of one image.

        An instance: ``{obj_id, T_cam_obj (4, 4) m, bbox_visib [x, y, w, h] | None, visib_fract | None,
        mask_visib: path or None}`` (read masks with :meth:`mask_visib`).
        """
        d = self.scene_dir(scene_id)
        cams, gts, infos = self._scene_json(scene_id)
        key = str(int(im_id))
        cam = cams[key]
        K = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)
        rgb = _read_rgb(d, int(im_id))
        depth_file = depth_path(d, int(im_id))
        if not depth_file.is_file():
            raise DatasetError(f"{depth_file}: depth image not found (evaluation needs RGB-D)")
        depth = uint16_to_depth(read_image(depth_file), float(cam.get("depth_scale", 1.0)))
        if depth.shape != rgb.shape[:2]:
            raise DatasetError(f"{depth_file}: {depth.shape} differs from the RGB image {rgb.shape[:2]}")
        instances = []
        for i, g in enumerate(gts.get(key, [])):
            T = np.eye(4)
            T[:3, :3] = np.asarray(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
            T[:3, 3] = np.asarray(g["cam_t_m2c"], dtype=np.float64) / 1000.0
            info = infos[key][i] if infos is not None else {}
            mask = d / "mask_visib" / f"{int(im_id):06d}_{i:06d}.png"
            instances.append({"obj_id": int(g["obj_id"]), "T_cam_obj": T, "bbox_visib": info.get("bbox_visib"),
                              "visib_fract": info.get("visib_fract"), "mask_visib": mask if mask.is_file() else None})
        return {"rgb": rgb, "depth": depth, "K": K, "instances": instances}

    @staticmethod
    def mask_visib(instance: dict[str, Any], shape: tuple[int, int]) -> np.ndarray | None:
        """(H, W) bool visible mask of an instance from :meth:`image`, or None when the file is absent."""
        if instance.get("mask_visib") is None:
            return None
        m = read_image(instance["mask_visib"])
        if m.shape[:2] != tuple(shape):
            raise DatasetError(f"{instance['mask_visib']}: mask is {m.shape[:2]}, image is {tuple(shape)}")
        return (m[..., 0] if m.ndim == 3 else m) > 127

    def model(self, obj_id: int) -> MeshModel:
        """The object's model in metres (cached)."""
        if obj_id not in self._models:
            if obj_id not in self.models_info:
                raise DatasetError(f"obj_id {obj_id} is not in {self.models_dir}/models_info.json")
            self._models[obj_id] = load_bop_model(self.models_dir, obj_id)
        return self._models[obj_id]

    def diameter(self, obj_id: int) -> float:
        """``models_info`` diameter in metres."""
        return float(self.models_info[int(obj_id)]["diameter"]) / 1000.0

    def _scene_json(self, scene_id: int) -> tuple[dict, dict, dict | None]:
        return _scene_json(self.scene_dir(scene_id))


@lru_cache(maxsize=8)
def _scene_json(d: Path) -> tuple[dict, dict, dict | None]:
    out = []
    for name, required in (("scene_camera.json", True), ("scene_gt.json", True), ("scene_gt_info.json", False)):
        p = d / name
        if not p.is_file():
            if required:
                raise DatasetError(f"{p} not found (a BOP scene folder needs scene_camera.json and scene_gt.json)")
            out.append(None)
            continue
        try:
            out.append(json.loads(p.read_text()))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{p}: not valid JSON ({exc})") from exc
    return out[0], out[1], out[2]


def _read_rgb(scene_dir: Path, im_id: int) -> np.ndarray:
    p = rgb_path(scene_dir, im_id)
    if not p.is_file():
        gray = next((q for q in (scene_dir / "gray" / f"{im_id:06d}.{e}" for e in ("tif", "png", "jpg")) if q.is_file()), None)
        if gray is None:
            raise DatasetError(f"{p}: RGB image not found (nor a gray/ image)")
        p = gray
    img = read_image(p)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8:
        img = (img.astype(np.float64) / max(1.0, float(img.max())) * 255.0).round().astype(np.uint8)
    return np.ascontiguousarray(img[..., :3])


def load_bop_model(models_dir: str | os.PathLike, obj_id: int) -> MeshModel:
    """A BOP model (PLY in mm, binary or ASCII) as a :class:`MeshModel` in metres, with its texture
    (``comment TextureFile``) or vertex colours when present.

    A file that neither the binary PLY reader nor trimesh can parse (random bytes, truncated, empty,
    no faces) raises :class:`inference.InputError` naming it, both readers' errors in the message.
    """
    path = Path(models_dir) / model_file_name(obj_id)
    if not path.is_file():
        raise DatasetError(f"model file not found: {path}")
    try:
        vert, faces, comments = read_ply(path)
        names = vert.dtype.names
        if not names or not {"x", "y", "z"} <= set(names):
            raise ValueError(f"{path}: the PLY's vertices lack x, y, z")
    except Exception as ply_exc:  # ASCII or polygon PLY (or a corrupt one): let trimesh read it
        import trimesh

        with reading_mesh_file(path, note=f"; the binary PLY reader said: {type(ply_exc).__name__}: {ply_exc}"):
            m = trimesh.load(path, force="mesh", process=False)
            if not isinstance(m, trimesh.Trimesh):
                raise ValueError(f"trimesh read a {type(m).__name__}, not a triangle mesh")
            check_mesh_read(path, m.vertices, m.faces)
            colors = np.asarray(m.visual.vertex_colors) if getattr(m.visual, "kind", None) == "vertex" else None
            vertices, faces = np.asarray(m.vertices), np.asarray(m.faces)
        return mesh_model(vertices / 1000.0, faces, vertex_colors=colors, where=str(path))
    check_mesh_read(path, vert, faces)
    v = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64) / 1000.0
    uv = texture = colors = None
    tex_name = next((c.split(None, 1)[1].strip() for c in comments
                     if c.startswith("TextureFile") and len(c.split(None, 1)) > 1), None)
    if tex_name and "texture_u" in names and "texture_v" in names:
        from PIL import Image

        tex_path = path.parent / tex_name
        if not tex_path.is_file():
            raise DatasetError(f"{path} names texture {tex_name!r}, but {tex_path} does not exist")
        with Image.open(tex_path) as im:
            texture = np.asarray(im.convert("RGB"), dtype=np.uint8)
        uv = np.stack([vert["texture_u"], vert["texture_v"]], axis=1).astype(np.float64)
    elif all(c in names for c in ("red", "green", "blue")):
        colors = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.uint8)
    return mesh_model(v, faces, uv, texture, colors, where=str(path))


# ----------------------------------------------------------------------------- results CSV


def write_bop_csv(path: str | os.PathLike, rows: Iterable[dict[str, Any]]) -> Path:
    """Write estimates ``{scene_id, im_id, obj_id, score, T_cam_obj (4, 4) m, time}`` as a BOP results CSV."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for r in rows:
            T = np.asarray(r["T_cam_obj"], dtype=np.float64)
            w.writerow([int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]), f"{float(r['score']):.6g}",
                        " ".join(f"{x:.8f}" for x in T[:3, :3].reshape(-1)),
                        " ".join(f"{x:.4f}" for x in T[:3, 3] * 1000.0), f"{float(r.get('time', -1.0)):.4f}"])
    return path


def read_bop_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Rows of a BOP results CSV: ``{scene_id, im_id, obj_id, score, T_cam_obj (4, 4) metres, time}``."""
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != CSV_HEADER:
            raise DatasetError(f"{path}: header must be {','.join(CSV_HEADER)}, got {reader.fieldnames}")
        out = []
        for n, r in enumerate(reader, start=2):
            R = np.array(r["R"].split(), dtype=np.float64)
            t = np.array(r["t"].split(), dtype=np.float64)
            if R.shape != (9,) or t.shape != (3,):
                raise DatasetError(f"{path} line {n}: R needs 9 numbers and t 3, got {R.size} and {t.size}")
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R.reshape(3, 3), t / 1000.0
            out.append({"scene_id": int(r["scene_id"]), "im_id": int(r["im_id"]), "obj_id": int(r["obj_id"]),
                        "score": float(r["score"]), "T_cam_obj": T, "time": float(r["time"])})
    return out


# ------------------------------------------------------------------------------- detections


def read_detections(path: str | os.PathLike) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """BOP default detections grouped by ``(scene_id, im_id)``: ``[{obj_id, score, bbox [x, y, w, h], segmentation?}]``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read detections JSON ({exc})") from exc
    if not isinstance(data, list):
        raise DatasetError(f"{path}: detections must be a JSON list of {{scene_id, image_id, category_id, bbox, ...}}")
    out: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for i, d in enumerate(data):
        try:
            key = (int(d["scene_id"]), int(d.get("image_id", d.get("im_id"))))
            det = {"obj_id": int(d.get("category_id", d.get("obj_id"))), "score": float(d.get("score", 1.0)),
                   "bbox": [float(x) for x in d["bbox"]], "segmentation": d.get("segmentation")}
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: detection {i} lacks scene_id / image_id / category_id / bbox ({exc})") from exc
        out.setdefault(key, []).append(det)
    return out


def detection_to_mask_or_box(det: dict[str, Any], shape: tuple[int, int]) -> Any:
    """A detection's mask (H, W) bool when its segmentation can be decoded, else its box ``[x, y, w, h]``."""
    seg = det.get("segmentation")
    if isinstance(seg, dict) and "counts" in seg:
        mask = decode_rle(seg)
        if mask is not None and mask.shape == tuple(shape) and mask.any():
            return mask
    return det["bbox"]


def decode_rle(rle: dict[str, Any]) -> np.ndarray | None:
    """(H, W) bool from COCO RLE (column-major runs, starting with background); None if undecodable here."""
    h, w = (int(x) for x in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, list):
        flat = np.zeros(h * w, dtype=bool)
        pos, val = 0, False
        for c in counts:
            flat[pos:pos + int(c)] = val
            pos, val = pos + int(c), not val
        return flat.reshape(w, h).T
    try:
        from pycocotools import mask as mask_utils
    except ImportError:
        return None
    rle = {"size": [h, w], "counts": counts.encode() if isinstance(counts, str) else counts}
    return mask_utils.decode(rle).astype(bool)


def box_iou(a: Any, b: Any) -> float:
    """IoU of two ``[x, y, w, h]`` boxes."""
    ax0, ay0, aw, ah = (float(x) for x in a)
    bx0, by0, bw, bh = (float(x) for x in b)
    iw = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    ih = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0
