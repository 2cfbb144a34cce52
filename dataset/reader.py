"""The one reader of BOP-format datasets: ours and real BOP datasets on disk, in metres.

Datasets: ours (``DIR/scenes/{scene:06d}/``, written by ``pipelines/generate.py``) or a real BOP
dataset (``DIR/test/{scene:06d}/`` or any other split folder). A scene folder holds
``scene_camera.json`` (``cam_K``, ``depth_scale``), ``scene_gt.json`` (``cam_R_m2c`` row-major,
``cam_t_m2c`` mm), optionally ``scene_gt_info.json`` (``bbox_obj``, ``bbox_visib``, ``px_count_*``,
``visib_fract``), ``rgb/`` (or ``gray/``) images, ``depth/`` uint16 PNGs (mm = value * depth_scale) and
optionally ``mask_visib/{im:06d}_{inst:06d}.png``. Models: ``DIR/models/obj_{obj_id:06d}.ply`` in mm with
``models_info.json``. Everything returned here is in metres (the conversions are ``dataset.bop``'s and
``dataset.models``').

:class:`BopDataset` serves evaluation (``inference.evaluate``: :meth:`~BopDataset.targets`,
:meth:`~BopDataset.image`, :meth:`~BopDataset.model`), the inspector and training's readers
(:meth:`~BopDataset.view_labels`: every view's instance labels without reading images). Scene JSONs are
read once per scene and kept for the last :data:`SCENE_CACHE` scenes of each reader (no global cache: a
new reader reads the files again).

Real data is read as it is: ground-truth rotations that are not orthonormal (LM-O's ``scene_gt.json`` comes
from the original LINEMOD annotations, orthonormal only to about 1e-2) are projected onto SO(3) (the nearest
rotation, :func:`geometry.se3.orthonormalize`) as the scene is read, since renderers and metrics need rigid
poses; the reader warns once, naming how many rotations of its split deviate by more than
:data:`GT_ROTATION_TOL` and the largest deviation (:attr:`BopDataset.projected_rotations`).
"""
from __future__ import annotations

import json
import os
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
from PIL import Image

from dataset.bop import DatasetError, layer_file, pose_from_mm, read_image, uint16_to_depth
from dataset.io import read_json
from dataset.layout import MODELS, MODELS_INFO, OBJECTS, SCENE_CAMERA, SCENE_GT, SCENE_GT_INFO, SCENES, scene_dir_name
from dataset.mesh import MeshModel, load_bop_model
from dataset.models import ModelInfo, model_info, read_models_info
from geometry.se3 import invert_T, orthonormalize

__all__ = ["BopDataset", "DatasetError", "InstanceLabel", "SCENE_DIR_CANDIDATES", "Target", "ViewLabels",
           "split_object_ids"]

SCENE_DIR_CANDIDATES = (SCENES, "test", "val", "test_primesense", "train_pbr")
"""Folders searched (in this order) for scene folders when none is named."""
SCENE_CACHE = 8
"""Scenes whose JSON files a reader keeps in memory."""
TEST_TARGETS = "test_targets_bop19.json"
GT_ROTATION_TOL = 1e-6
"""Largest ``max |R^T R - I|`` of a ground-truth rotation read as it is; above it, the rotation is projected."""


@dataclass(frozen=True)
class Target:
    """One ground-truth instance to estimate: ``instances[inst]`` of image ``im_id`` of ``scene_id``."""

    scene_id: int
    im_id: int
    inst: int
    obj_id: int


@dataclass(frozen=True)
class InstanceLabel:
    """One labelled instance of a view, metres. The statistics are None when the scene has no
    ``scene_gt_info.json`` (some real BOP splits)."""

    obj_id: int
    T_cam_obj: np.ndarray               # (4, 4), metres
    visib_fract: float | None = None
    px_count_visib: int | None = None
    px_count_all: int | None = None
    bbox_obj: tuple[int, int, int, int] | None = None
    bbox_visib: tuple[int, int, int, int] | None = None


@dataclass(frozen=True)
class ViewLabels:
    """What a view's label files say: intrinsics ``K`` (3, 3), the image size in pixels (from the RGB file's
    header), the instances, in ``scene_gt.json`` order, and the camera's pose in the scene's world frame
    (``T_world_cam`` (4, 4), metres) when ``scene_camera.json`` has ``cam_R_w2c`` / ``cam_t_w2c``, else None."""

    scene_id: int
    view_id: int
    K: np.ndarray
    width: int
    height: int
    instances: tuple[InstanceLabel, ...]
    T_world_cam: np.ndarray | None = None


def split_object_ids(root: str | os.PathLike, split: str, option: str = "split") -> frozenset[int]:
    """obj ids whose ``objects.json`` entry in dataset ``root`` has ``split == split`` (our datasets only: a real
    BOP dataset has no object split). ``option`` names what asked for the split in the errors (a command-line
    flag or a config key); both errors are :class:`~dataset.bop.DatasetError`."""
    path = Path(root) / OBJECTS
    if not path.is_file():
        raise DatasetError(f"{path} not found: {option} needs our {OBJECTS} (a real BOP dataset has no object "
                           "split)")
    objects = read_json(path, OBJECTS).get("objects", {})
    ids = frozenset(int(k) for k, v in objects.items() if v.get("split") == split)
    if not ids:
        splits = sorted({str(v.get("split")) for v in objects.values()})
        raise DatasetError(f"{option}={split!r}: {path}: no object has split {split!r} (splits present: {splits})")
    return ids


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
        self.models_dir = self.root / MODELS
        if not (self.models_dir / MODELS_INFO).is_file():
            raise DatasetError(f"{self.models_dir}/{MODELS_INFO} not found: a BOP dataset needs models/ "
                               f"with {MODELS_INFO}")
        self.models_info: dict[int, dict] = read_models_info(self.models_dir)
        """The entries as stored (BOP, mm); :meth:`model_info` reads one as metres."""
        self._models: dict[int, MeshModel] = {}
        self._scenes: OrderedDict[int, tuple[dict, dict, dict | None]] = OrderedDict()
        self.projected_rotations: dict[str, float] | None = None
        """``{"count", "max_deviation"}`` over the split's ground truth once a scene with rotations off SO(3) by
        more than :data:`GT_ROTATION_TOL` has been read (they are projected); None until then."""

    @property
    def name(self) -> str:
        """``{dataset}-{split}``, e.g. ``ycbv-test`` (BOP's results-file naming)."""
        return f"{self.root.name}-{self.scenes_dir.name}"

    # ------------------------------------------------------------ scenes and labels
    def scene_ids(self) -> list[int]:
        """Scene ids (numeric folder names), ascending."""
        return sorted(int(p.name) for p in self.scenes_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_dir(self, scene_id: int) -> Path:
        return self.scenes_dir / scene_dir_name(scene_id)

    def image_ids(self, scene_id: int) -> list[int]:
        """Image (view) ids of a scene, ascending."""
        return sorted(int(k) for k in self._scene_json(scene_id)[0])

    def split_objects(self, split: str) -> frozenset[int]:
        """obj ids whose ``objects.json`` entry has ``split == split`` (our datasets only): :func:`split_object_ids`."""
        return split_object_ids(self.root, split, "--split")

    def view_labels(self, scene_ids: Iterable[int] | None = None, max_scenes: int | None = None
                    ) -> Iterator[ViewLabels]:
        """Every view's labels (:class:`ViewLabels`: K, image size, instances with poses in metres, obj ids and
        visibility statistics) of ``scene_ids`` (None: all, ascending; at most ``max_scenes`` of them), read
        from the label files and the RGB headers only, view by view."""
        ids = self.scene_ids() if scene_ids is None else [int(s) for s in scene_ids]
        for sid in ids[:max_scenes] if max_scenes is not None else ids:
            cams, gts, infos = self._scene_json(sid)
            for im in sorted(int(k) for k in cams):
                key = str(im)
                K = _camera_K(cams[key], self.scene_dir(sid), im)
                width, height = _image_size(self.scene_dir(sid), im)
                instances = tuple(_instance(g, infos[key][i] if infos is not None else None)
                                  for i, g in enumerate(gts.get(key, [])))
                yield ViewLabels(sid, im, K, width, height, instances, _world_cam(cams[key]))

    def targets(self, obj_ids: Iterable[int] | None = None, min_visib_fract: float = 0.1) -> list[Target]:
        """Instances to evaluate: ``test_targets_bop19.json`` entries when the dataset has that file,
        else every instance with ``visib_fract >= min_visib_fract`` (BOP's, which counts truncation at the
        border as not visible) and at least one visible pixel (``scene_gt.json`` also lists hidden objects);
        restricted to ``obj_ids``."""
        keep = None if obj_ids is None else {int(i) for i in obj_ids}
        listed = None
        tt = self.root / TEST_TARGETS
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
                    elif infos is not None and (float(infos[str(im)][i]["visib_fract"]) < min_visib_fract
                                                or int(infos[str(im)][i].get("px_count_visib", 1)) <= 0):
                        continue
                    out.append(Target(sid, im, i, oid))
        return out

    # ------------------------------------------------------------ images
    def image(self, scene_id: int, im_id: int) -> dict[str, Any]:
        """``{rgb (H, W, 3) uint8, depth (H, W) float32 m, K (3, 3), instances: [...]}`` of one image.

        An instance: ``{obj_id, T_cam_obj (4, 4) m, bbox_visib [x, y, w, h] | None, visib_fract | None,
        mask_visib: path or None}`` (read masks with :meth:`mask_visib`).
        """
        d = self.scene_dir(scene_id)
        cams, gts, infos = self._scene_json(scene_id)
        key = str(int(im_id))
        cam = cams[key]
        K = _camera_K(cam, d, int(im_id))
        rgb = _read_rgb(d, int(im_id))
        depth_file = layer_file(d, "depth", int(im_id))
        if not depth_file.is_file():
            raise DatasetError(f"{depth_file}: depth image not found (evaluation needs RGB-D)")
        depth = uint16_to_depth(read_image(depth_file), float(cam.get("depth_scale", 1.0)))
        if depth.shape != rgb.shape[:2]:
            raise DatasetError(f"{depth_file}: {depth.shape} differs from the RGB image {rgb.shape[:2]}")
        instances = []
        for i, g in enumerate(gts.get(key, [])):
            info = infos[key][i] if infos is not None else {}
            mask = layer_file(d, "mask_visib", int(im_id), i)
            instances.append({"obj_id": int(g["obj_id"]), "T_cam_obj": pose_from_mm(g["cam_R_m2c"], g["cam_t_m2c"]),
                              "bbox_visib": info.get("bbox_visib"), "visib_fract": info.get("visib_fract"),
                              "mask_visib": mask if mask.is_file() else None})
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

    # ------------------------------------------------------------ models
    def model(self, obj_id: int) -> MeshModel:
        """The object's model in metres (read once per reader)."""
        if obj_id not in self._models:
            if obj_id not in self.models_info:
                raise DatasetError(f"obj_id {obj_id} is not in {self.models_dir}/{MODELS_INFO}")
            self._models[obj_id] = load_bop_model(self.models_dir, obj_id)
        return self._models[obj_id]

    def model_info(self, obj_id: int) -> ModelInfo:
        """The object's ``models_info.json`` entry in metres."""
        if int(obj_id) not in self.models_info:
            raise DatasetError(f"obj_id {obj_id} is not in {self.models_dir}/{MODELS_INFO}")
        return model_info(self.models_info[int(obj_id)])

    def model_infos(self) -> dict[int, ModelInfo]:
        """Every object's ``models_info.json`` entry in metres, by obj_id."""
        return {obj_id: model_info(e) for obj_id, e in self.models_info.items()}

    def diameter(self, obj_id: int) -> float:
        """``models_info`` diameter in metres."""
        return self.model_info(obj_id).diameter

    # ------------------------------------------------------------ files
    def _scene_json(self, scene_id: int) -> tuple[dict, dict, dict | None]:
        sid = int(scene_id)
        if sid in self._scenes:
            self._scenes.move_to_end(sid)
            return self._scenes[sid]
        data = _read_scene_json(self.scene_dir(sid))
        if _project_rotations(data[1]) and self.projected_rotations is None:
            self._warn_projected()
        self._scenes[sid] = data
        while len(self._scenes) > SCENE_CACHE:
            self._scenes.popitem(last=False)
        return data


    def _warn_projected(self) -> None:
        """Count the split's rotations off SO(3) (every ``scene_gt.json``, read once) and warn once."""
        count, largest = 0, 0.0
        for sid in self.scene_ids():
            path = self.scene_dir(sid) / SCENE_GT
            try:
                dev = _rotation_deviations(json.loads(path.read_text()))
            except (OSError, ValueError):  # the scene's own read names the problem
                continue
            else:
                count += int((dev > GT_ROTATION_TOL).sum())
                largest = max(largest, float(dev.max(initial=0.0)))
        self.projected_rotations = {"count": count, "max_deviation": largest}
        warnings.warn(f"{self.scenes_dir}: {count} ground-truth rotation(s) of scene_gt.json are not orthonormal (max "
                      f"|R^T R - I| = {largest:.2e}); projected onto SO(3) (the nearest rotation) as they are read",
                      stacklevel=3)


def _rotation_deviations(gts: dict) -> np.ndarray:
    """``max |R^T R - I|`` of every ``cam_R_m2c`` of a ``scene_gt.json``, in file order."""
    R = [g["cam_R_m2c"] for view in gts.values() for g in view]
    if not R:
        return np.zeros(0)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    return np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))


def _project_rotations(gts: dict) -> bool:
    """Replace, in place, every ``cam_R_m2c`` off SO(3) by more than :data:`GT_ROTATION_TOL` by its nearest rotation;
    whether any was."""
    entries = [g for view in gts.values() for g in view]
    dev = _rotation_deviations(gts)
    bad = np.flatnonzero(dev > GT_ROTATION_TOL)
    for i in bad:
        R = np.asarray(entries[i]["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
        entries[i]["cam_R_m2c"] = orthonormalize(R).ravel().tolist()
    return bool(bad.size)


def _read_scene_json(d: Path) -> tuple[dict, dict, dict | None]:
    out = []
    for name, required in ((SCENE_CAMERA, True), (SCENE_GT, True), (SCENE_GT_INFO, False)):
        p = d / name
        if not p.is_file():
            if required:
                raise DatasetError(f"{p} not found (a BOP scene folder needs {SCENE_CAMERA} and {SCENE_GT})")
            out.append(None)
            continue
        try:
            out.append(json.loads(p.read_text()))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{p}: not valid JSON ({exc})") from exc
    return out[0], out[1], out[2]


def _camera_K(cam: dict, scene_dir: Path, im_id: int) -> np.ndarray:
    if "cam_K" not in cam:
        raise DatasetError(f"{scene_dir / SCENE_CAMERA} view '{im_id}' lacks field 'cam_K'")
    return np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)


def _world_cam(cam: dict) -> np.ndarray | None:
    """``T_world_cam`` of a ``scene_camera.json`` entry with ``cam_R_w2c`` / ``cam_t_w2c`` (real BOP test splits
    mostly lack them), else None."""
    if "cam_R_w2c" not in cam or "cam_t_w2c" not in cam:
        return None
    return invert_T(pose_from_mm(cam["cam_R_w2c"], cam["cam_t_w2c"]))


def _instance(g: dict, info: dict | None) -> InstanceLabel:
    T = pose_from_mm(g["cam_R_m2c"], g["cam_t_m2c"])
    if info is None:
        return InstanceLabel(int(g["obj_id"]), T)

    def box(name: str) -> tuple[int, int, int, int] | None:
        return tuple(int(x) for x in info[name]) if name in info else None

    def count(name: str) -> int | None:
        return int(info[name]) if name in info else None

    return InstanceLabel(int(g["obj_id"]), T, float(info["visib_fract"]) if "visib_fract" in info else None,
                         count("px_count_visib"), count("px_count_all"), box("bbox_obj"), box("bbox_visib"))


def _rgb_file(scene_dir: Path, im_id: int) -> Path:
    """The view's RGB file (``rgb/``), or its ``gray/`` image for grey-scale BOP datasets."""
    p = layer_file(scene_dir, "rgb", im_id)
    if p.is_file():
        return p
    gray = next((q for q in (scene_dir / "gray" / f"{im_id:06d}.{e}" for e in ("tif", "png", "jpg")) if q.is_file()),
                None)
    if gray is None:
        raise DatasetError(f"{p}: RGB image not found (nor a gray/ image)")
    return gray


def _image_size(scene_dir: Path, im_id: int) -> tuple[int, int]:
    """(width, height) of a view from its RGB (or gray) file's header."""
    with Image.open(_rgb_file(scene_dir, im_id)) as im:
        return im.size


def _read_rgb(scene_dir: Path, im_id: int) -> np.ndarray:
    img = read_image(_rgb_file(scene_dir, im_id))
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8:
        img = (img.astype(np.float64) / max(1.0, float(img.max())) * 255.0).round().astype(np.uint8)
    return np.ascontiguousarray(img[..., :3])
