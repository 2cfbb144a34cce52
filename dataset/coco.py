"""COCO instance annotations of a BOP scene (``scene_gt_coco.json``), in the layout of BOP'23 PBR training data.

What the BOP toolkit's ``scripts/calc_gt_coco.py`` writes (``bbox_type="amodal"``, every ground-truth instance)
and BlenderProc's BOP writer puts beside the PBR images, one file per scene folder::

    {"info": {...}, "licenses": [],
     "categories": [{"id": obj_id, "name": "<obj_id>", "supercategory": "fpsynth"}, ...],   # the scene's objects
     "images": [{"id": view_id, "file_name": "rgb/000000.jpg", "width": W, "height": H,
                 "license": 1, "coco_url": "", "flickr_url": ""}, ...],
     "annotations": [{"id": 1.., "image_id": view_id, "category_id": obj_id, "iscrowd": 0,
                      "area": visible pixels, "bbox": [x, y, w, h], "segmentation": RLE of the visible mask,
                      "width": W, "height": H, "ignore": visib_fract < 0.1,
                      "segmentation_amodal": RLE of the amodal mask (ours), "inst": index in scene_gt.json (ours)},
                     ...]}

As there: one annotation per instance with at least one visible pixel (hidden instances have none), ids counted
from 1 over the scene; ``bbox`` is the box of the amodal mask inside the image in COCO's pixel-extent convention
(``pycoco_utils.bbox_from_binary_mask``: w = max - min + 1), not ``scene_gt_info``'s ``bbox_obj``; ``ignore``
flags instances under 10 % visible. Masks are COCO's *uncompressed* RLE (``{"size": [H, W], "counts": [...]}``,
column-major runs starting with a run of zeros), which ``pycocotools.mask.frPyObjects`` and the toolkit's
``rle_to_binary_mask`` read. The dates the toolkit stamps are left out, so a scene's file depends on its
content only.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from geometry.errors import DataError

IGNORE_BELOW = 0.1
"""Instances with ``visib_fract`` under this get ``"ignore": true`` (the toolkit's rule)."""
SUPERCATEGORY = "fpsynth"

__all__ = ["IGNORE_BELOW", "binary_mask_to_rle", "coco_bbox", "rle_to_binary_mask", "scene_coco"]


def binary_mask_to_rle(mask: np.ndarray) -> dict[str, Any]:
    """COCO uncompressed RLE of an (H, W) boolean mask: column-major run lengths, the first run of zeros
    (0 when the first pixel is set)."""
    mask = np.asarray(mask, dtype=bool)
    size = [int(s) for s in np.shape(mask)]
    if mask.size == 0:
        return {"size": size, "counts": []}
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(cols):
        return {"size": size, "counts": [int(mask.size)]}
    # only the columns the mask reaches are flattened (an instance mask is mostly empty); the columns left and
    # right of them lengthen the first and the last run of zeros
    h = mask.shape[0]
    flat = mask[:, cols[0]:cols[-1] + 1].ravel(order="F")
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    counts = np.diff(np.concatenate(([0], change, [flat.size])))
    if flat[0]:
        counts = np.concatenate(([0], counts))
    counts[0] += cols[0] * h
    trailing = (mask.shape[1] - 1 - cols[-1]) * h
    if not flat[-1]:
        counts[-1] += trailing
    elif trailing:
        counts = np.concatenate((counts, [trailing]))
    return {"size": size, "counts": [int(c) for c in counts]}


def rle_to_binary_mask(rle: dict[str, Any]) -> np.ndarray:
    """The (H, W) boolean mask of an uncompressed RLE (the inverse of :func:`binary_mask_to_rle`)."""
    h, w = (int(s) for s in rle["size"])
    counts = np.asarray(rle["counts"], dtype=np.int64)
    if counts.sum() != h * w:
        raise DataError(f"RLE counts sum to {int(counts.sum())}, expected {h * w} pixels ({h}x{w})")
    values = np.arange(len(counts)) % 2 == 1
    return np.repeat(values, counts).reshape((h, w), order="F")


def coco_bbox(mask: np.ndarray) -> list[int]:
    """COCO box ``[x, y, w, h]`` of a non-empty mask, w = max - min + 1 (``pycoco_utils.bbox_from_binary_mask``)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


def scene_coco(views: Sequence[dict[str, Any]], rgb_files: Sequence[str], scene: str = "") -> dict[str, Any]:
    """The ``scene_gt_coco.json`` dict of a scene (module docstring).

    ``views``: in-memory view dicts (``dataset.bop``: ``view_id, width, height, instances`` with ``obj_id,
    visib_fract, mask, mask_visib``); ``rgb_files``: each view's RGB file relative to the scene folder;
    ``scene``: the scene folder's name, for ``info.description``.
    """
    obj_ids = sorted({int(ins["obj_id"]) for v in views for ins in v["instances"]})
    images, annotations = [], []
    for view, rgb in zip(views, rgb_files):
        vid, w, h = int(view["view_id"]), int(view["width"]), int(view["height"])
        images.append({"id": vid, "file_name": rgb, "width": w, "height": h, "license": 1, "coco_url": "",
                       "flickr_url": ""})
        for i, ins in enumerate(view["instances"]):
            visible = np.asarray(ins["mask_visib"], dtype=bool)
            amodal = np.asarray(ins["mask"], dtype=bool)
            if not visible.any():
                continue
            annotations.append({
                "id": len(annotations) + 1, "image_id": vid, "category_id": int(ins["obj_id"]), "iscrowd": 0,
                "area": int(visible.sum()), "bbox": coco_bbox(amodal if amodal.any() else visible),
                "segmentation": binary_mask_to_rle(visible), "width": w, "height": h,
                "ignore": bool(float(ins["visib_fract"]) < IGNORE_BELOW),
                "segmentation_amodal": binary_mask_to_rle(amodal), "inst": i})
    return {"info": {"description": f"fpsynth scene {scene}".rstrip(),
                     "url": "https://github.com/thodan/bop_toolkit", "version": "0.1.0", "contributor": ""},
            "licenses": [],
            "categories": [{"id": o, "name": str(o), "supercategory": SUPERCATEGORY} for o in obj_ids],
            "images": images, "annotations": annotations}
