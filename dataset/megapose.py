"""A dataset's views as MegaPose / happypose webdataset shards (``dataset_tools.py export-megapose``).

The layout and key names of MegaPose's training shards (``megapose.datasets.web_scene_dataset``, kept in
happypose's ``happypose/toolbox/datasets/web_scene_dataset.py``)::

    OUT/
      shard-{n:06d}.tar     one per shard of the source dataset, the same views in the same order
      infos.json            {"depth_scale": 1000}: depth in metres = depth.png value / depth_scale
      frame_index.feather   scene_id, view_id, key, shard_fname (written when pandas and pyarrow are installed)
      export.json           ours: the source dataset and the shards written (for resuming)

    A sample, ``__key__`` = ``{scene_id:06d}_{view_id:06d}``:
      rgb.png               uint8 RGB (the source's JPEG decoded once, stored losslessly)
      segmentation.png      uint16 unique ids: 0 = background, unique_id = i + 1 for the source's meta
                            ``instances[i]`` (the source's ``inst.png``, byte for byte)
      depth.png             uint16 planar depth in millimetres (rounded; 0 = no hit)
      object_datas.json     [{"label": "obj_{obj_id:06d}", "unique_id": i + 1, "TWO": [[qx, qy, qz, qw], [x, y, z]],
                              "visib_fract": float, "bbox_amodal": [xmin, ymin, xmax, ymax],
                              "bbox_modal": [xmin, ymin, xmax, ymax]}, ...]
      camera_data.json      {"K": 3x3, "resolution": [H, W], "TWC": [[qx, qy, qz, qw], [x, y, z]]}
      infos.json            {"scene_id": int, "view_id": int}

``TWO`` is the object's pose in the world (``T_world_cam @ T_cam_obj``), ``TWC`` the camera's (OpenCV axes),
both as happypose's ``Transform.to_json`` writes them: an ``xyzw`` quaternion and a translation in metres, so
``TCO = TWC^-1 TWO`` is the source's ``T_cam_obj``. Boxes are the source's BOP boxes ``[x, y, w, h]`` (w = max -
min) as ``[x, y, x + w, y + h]``: inclusive pixel coordinates. ``object_datas`` lists the instances with at
least one visible pixel (those a segmentation can show); their ``unique_id`` keeps the source's instance
number, so the ids of hidden instances are simply absent. Labels name the BOP models of the source
(``models/obj_{obj_id:06d}.ply``, mm).

What reads it today (happypose at ef4deb6 with its locked webdataset 0.2.86): ``IterableWebSceneDataset``
streams every ``*.tar`` of the folder and gives back the poses, ``K``, boxes, labels and segmentation exactly,
once the caller sets ``depth_scale`` (happypose no longer reads ``infos.json``; without it the constructor fails
with ``AttributeError: ... no attribute 'depth_scale'``)::

    ds = WebSceneDataset(Path(OUT)); ds.depth_scale = json.loads((Path(OUT) / "infos.json").read_text())["depth_scale"]
    samples = IterableWebSceneDataset(ds)

Depth comes back in whole millimetres (at most 0.5 mm off; our own shards keep 0.1 mm). Its
``group_by_keys`` fails with webdataset 0.2.111 and 1.0.2 (``KeyError: 'fname'``): pin ``webdataset==0.2.86``.
``WebSceneDataset(load_frame_index=True)`` reads a BOP-webdataset ``key_to_shard.json`` since happypose's
"new format" (3b4036c, May 2023) and fails on this export; ``frame_index.feather`` is the frame index of
MegaPose's released datasets, which only happypose before 3b4036c reads.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from dataset.io import read_json, write_bytes, write_json
from dataset.layers import decode_image, encode_png
from dataset.layout import DatasetLayout
from dataset.shards import ShardIndex, decode_sample, read_shard, write_shard
from geometry.errors import DataError, UserError

DEPTH_SCALE = 1000.0
"""MegaPose's depth units: ``depth.png`` holds metres * DEPTH_SCALE (millimetres)."""
INFOS = "infos.json"
FRAME_INDEX = "frame_index.feather"
EXPORT_RECORD = "export.json"
LABEL = "obj_{obj_id:06d}"
"""The ``label`` of an object: the name of its BOP model file, without ``.ply``."""

__all__ = ["DEPTH_SCALE", "LABEL", "ExportSummary", "export_megapose", "megapose_sample", "transform_json",
           "transform_from_json"]


def transform_json(T: np.ndarray) -> list[list[float]]:
    """happypose's JSON of a rigid transform: ``[[qx, qy, qz, qw], [tx, ty, tz]]`` (metres)."""
    T = np.asarray(T, dtype=np.float64)
    return [Rotation.from_matrix(T[:3, :3]).as_quat().tolist(), T[:3, 3].tolist()]


def transform_from_json(d: list) -> np.ndarray:
    """The 4x4 of :func:`transform_json`'s output (scalar-last quaternion)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(d[0], dtype=np.float64)).as_matrix()
    T[:3, 3] = d[1]
    return T


def _corners(box: list[int]) -> list[int]:
    x, y, w, h = (int(v) for v in box)
    return [x, y, x + w, y + h] if w >= 0 else [-1, -1, -1, -1]


def megapose_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """One sample of our shards (bytes, as read) in MegaPose's keys (module docstring)."""
    views = decode_sample(sample)
    meta, key = views["meta"], sample["__key__"]
    inst_field = next(k for k in sample if k.startswith("inst."))
    rgb_field = next(k for k in sample if k.startswith("rgb."))
    T_world_cam = np.asarray(meta["T_world_cam"], dtype=np.float64)
    present = set(np.unique(views["inst"]).tolist())
    objects = []
    for i, ins in enumerate(meta["instances"]):
        if ins["px_count_visib"] <= 0 and i + 1 not in present:
            continue
        objects.append({"label": LABEL.format(obj_id=int(ins["obj_id"])), "unique_id": i + 1,
                        "TWO": transform_json(T_world_cam @ np.asarray(ins["T_cam_obj"], dtype=np.float64)),
                        "visib_fract": float(ins["visib_fract"]), "bbox_amodal": _corners(ins["bbox_obj"]),
                        "bbox_modal": _corners(ins["bbox_visib"])})
    rgb = sample[rgb_field] if rgb_field == "rgb.png" else encode_png(decode_image(sample[rgb_field], key))
    depth_mm = np.rint(views["depth"].astype(np.float64) * DEPTH_SCALE)
    camera = {"K": np.asarray(meta["K"], dtype=np.float64).tolist(), "resolution": [int(meta["height"]),
                                                                                    int(meta["width"])],
              "TWC": transform_json(T_world_cam)}
    return {"__key__": key, "rgb.png": rgb, "segmentation.png": sample[inst_field],
            "depth.png": encode_png(np.clip(depth_mm, 0, np.iinfo(np.uint16).max).astype(np.uint16)),
            "object_datas.json": json.dumps(objects).encode(), "camera_data.json": json.dumps(camera).encode(),
            "infos.json": json.dumps({"scene_id": int(meta["scene_id"]), "view_id": int(meta["view_id"])}).encode()}


class ExportSummary:
    """What :func:`export_megapose` did: shards written now and before, samples, and where."""

    def __init__(self, out: Path):
        self.out = out
        self.written: list[str] = []
        self.kept: list[str] = []
        self.samples = 0
        self.frame_index = False

    def lines(self) -> list[str]:
        lines = [f"megapose shards: {len(self.written)} written, {len(self.kept)} already there, "
                 f"{self.samples} samples in {self.out}"]
        if not self.frame_index:
            lines.append(f"note: {FRAME_INDEX} not written (needs pandas and pyarrow); happypose's "
                         "IterableWebSceneDataset streams the shards without it")
        return lines


def export_megapose(root: str | os.PathLike, out: str | os.PathLike,
                    progress: Callable[[Iterable], Iterable] | None = None) -> ExportSummary:
    """Write the views of the dataset ``root`` (its ``shards/``) as MegaPose shards in ``out``.

    Each output shard is written atomically, so an interrupted export resumes: a re-run keeps the shards
    already there (when ``export.json`` names the same source) and writes the rest. ``progress`` wraps the
    list of shards (e.g. ``tqdm``). Raises :class:`UserError` when ``root`` has no shards or ``out`` holds an
    export of another dataset.
    """
    layout, out = DatasetLayout(root), Path(out)
    index = ShardIndex.load(layout.shards)
    if not index.shards:
        raise UserError(f"{layout.shard_index}: no shards to export (is {root} a generated dataset?)",
                        hint="python pipelines/dataset_tools.py reindex --dataset DIR recomputes the index")
    names = sorted(index.shards)
    source = str(Path(root).resolve())
    record_path = out / EXPORT_RECORD
    record = read_json(record_path, "export record") if record_path.is_file() else {"source": source, "shards": {}}
    if record.get("source") != source:
        raise UserError(f"{out} holds an export of {record.get('source')}, not of {source}",
                        hint="export into an empty folder")
    out.mkdir(parents=True, exist_ok=True)
    summary = ExportSummary(out)
    frames: list[dict[str, Any]] = []
    for n, name in enumerate(progress(names) if progress else names):
        dst_name = f"shard-{n:06d}.tar"
        dst = out / dst_name
        keys = index.shards[name]["keys"]
        if dst.is_file() and record["shards"].get(dst_name) == {"source": name, "count": len(keys)}:
            summary.kept.append(dst_name)
        else:
            src = layout.shard(name)
            if not src.is_file():
                raise DataError(f"{src}: shard listed in {layout.shard_index} is missing")
            count = write_shard(dst, (megapose_sample(s) for s in read_shard(src)))
            if count != len(keys):
                raise DataError(f"{src}: {count} samples, {layout.shard_index} lists {len(keys)}")
            record["shards"][dst_name] = {"source": name, "count": count}
            write_json(record_path, record, indent=1)
            summary.written.append(dst_name)
        summary.samples += len(keys)
        frames += [{"scene_id": int(k.split("_")[0]), "view_id": int(k.split("_")[1]), "key": k,
                    "shard_fname": dst_name} for k in keys]
    write_json(out / INFOS, {"depth_scale": DEPTH_SCALE})
    write_json(record_path, record, indent=1)
    summary.frame_index = _write_frame_index(out / FRAME_INDEX, frames)
    return summary


def _write_frame_index(path: Path, frames: list[dict[str, Any]]) -> bool:
    """MegaPose's ``frame_index.feather`` (pandas + pyarrow, optional); False when they are not installed."""
    try:
        import pandas as pd
        import pyarrow  # noqa: F401  (pandas' feather writer)
    except ImportError:
        return False
    buf = io.BytesIO()
    pd.DataFrame(frames, columns=["scene_id", "view_id", "key", "shard_fname"]).to_feather(buf)
    write_bytes(path, buf.getvalue())
    return True
