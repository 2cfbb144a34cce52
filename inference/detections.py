"""The 2D detection an evaluated target is estimated from: the ground truth's, or a detections file's best match."""
from __future__ import annotations

from typing import Any, Iterable

from dataset.reader import BopDataset
from dataset.results import box_iou, detection_to_mask_or_box


def gt_detection(inst: dict[str, Any], shape: tuple[int, int]) -> Any:
    """The ground-truth visible mask, else the visible box; None when neither has any pixel."""
    mask = BopDataset.mask_visib(inst, shape)
    if mask is not None and mask.any():
        return mask
    box = inst.get("bbox_visib")
    if box is not None and box[2] > 0 and box[3] > 0:
        return list(box)
    return None


def file_detection(dets: Iterable[dict[str, Any]], inst: dict[str, Any], shape: tuple[int, int]) -> Any:
    """Of an image's ``dets`` (a BOP detections file's), the one of the instance's object whose box overlaps its
    ground-truth ``bbox_visib`` most (the highest score when the dataset has no boxes), as a mask or box; None
    when the image has no detection of that object."""
    cands = [d for d in dets if d["obj_id"] == inst["obj_id"]]
    if not cands:
        return None
    gt_box = inst.get("bbox_visib")
    if gt_box is not None:
        best = max(cands, key=lambda d: (box_iou(d["bbox"], gt_box), d["score"]))
    else:
        best = max(cands, key=lambda d: d["score"])
    return detection_to_mask_or_box(best, shape)
