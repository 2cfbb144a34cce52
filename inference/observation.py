"""One camera frame on the inference device: filtered depth, the xyz map, and observed crops.

Pre-processing is training's, step for step (training's ``ExampleMaker`` uses the same posenet
functions): the depth is eroded and bilateral-filtered (:class:`posenet.depth.DepthFilterSpec`, the
networks' training settings from their export), back-projected to a camera-frame xyz map (as :func:`posenet.crops.depth_to_xyz_map`); crops are taken with
:func:`posenet.crops.warp_crops` (RGB bilinear, xyz nearest) in the pose-conditioned windows of
:func:`posenet.crops.crop_boxes`, and the xyz crop is normalised by the hypothesis translation
and the object radius (:func:`posenet.crops.normalize_xyz`). Only augmentation is left out.

The depth filters run lazily, only on the image regions that crops (and translation guesses) read:
each region is filtered with a margin of ``DepthFilterSpec.margin`` pixels, which makes
its values identical to filtering the whole image (both filters are local), while a tracked
object costs a 100x100 patch instead of the whole frame. Filtered regions are cached per frame.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from numpy.typing import ArrayLike

from inference.inputs import InputError, check_frame
from posenet.crops import XYZ_CLIP, XyzRule, depth_to_xyz_map, warp_crops
from posenet.depth import DepthFilterSpec


class Observation:
    """A frame ready for cropping (build it with :func:`observe`).

    Attributes:
        rgb: (3, H, W) float32 in [0, 1] on the device.
        raw_depth: (H, W) float32 unfiltered depth, metres, numpy (for VSD and checks).
        K: (3, 3) float64 intrinsics.
        spec: the depth filters.
    """

    def __init__(self, rgb: torch.Tensor, depth: torch.Tensor, raw_depth: np.ndarray, K: np.ndarray,
                 spec: DepthFilterSpec):
        self.rgb, self.raw_depth, self.K, self.spec = rgb, raw_depth, K, spec
        self._raw = depth
        self._filtered = torch.zeros_like(depth)
        self._xyz = torch.zeros((3,) + tuple(depth.shape), dtype=torch.float32, device=depth.device)
        self._done = np.zeros(depth.shape, dtype=bool)
        self.margin = spec.margin

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return tuple(self.raw_depth.shape)

    @property
    def depth(self) -> torch.Tensor:
        """(H, W) filtered depth of the whole frame, metres, 0 = invalid (filters every region not done yet)."""
        self._ensure_rect(0, 0, self.shape[1], self.shape[0])
        return self._filtered

    @property
    def xyz(self) -> torch.Tensor:
        """(3, H, W) camera-frame points of :attr:`depth` (0 where invalid), whole frame."""
        _ = self.depth
        return self._xyz

    def ensure(self, boxes: np.ndarray) -> None:
        """Filter the regions under continuous windows ``boxes`` (N, 4) (x0, y0, x1, y1) if not done yet."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if len(b) == 0:
            return
        union = (b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())
        area = lambda r: max(0.0, r[2] - r[0]) * max(0.0, r[3] - r[1])  # noqa: E731
        rects = [union] if area(union) <= 4.0 * max(area(r) for r in b) else list(b)
        for x0, y0, x1, y1 in rects:
            # pixels whose centres the window (or its bilinear/nearest taps) can reach
            self._ensure_rect(math.floor(x0) - 1, math.floor(y0) - 1, math.ceil(x1) + 2, math.ceil(y1) + 2)

    def crops(self, boxes: np.ndarray, size: int, t_hyp: torch.Tensor, radius: torch.Tensor,
              clip: float = XYZ_CLIP, rule: XyzRule | None = None) -> torch.Tensor:
        """Observed network input (N, 6, size, size): RGB [0, 1], normalised xyz.

        ``boxes`` (N, 4) windows (x0, y0, x1, y1), ``t_hyp`` (N, 3) metres and ``radius`` (N,) metres
        as float32 tensors on the device; the xyz follows ``rule`` (:class:`posenet.crops.XyzRule`; None: whole-pixel
        zeroing at ``clip``).
        """
        self.ensure(boxes)
        rgb = warp_crops(self.rgb, boxes, size, "bilinear")
        xyz = warp_crops(self._xyz, boxes, size, "nearest")
        return torch.cat([rgb, (rule or XyzRule(clip)).apply(xyz, t_hyp, radius)], dim=1)

    def median_depth(self, mask: np.ndarray) -> float:
        """Median filtered depth (metres) over the valid pixels of ``mask`` (H, W) bool.

        Falls back to the unfiltered depth when filtering removed every pixel of the mask (tiny
        detections); raises :class:`InputError` when the mask holds no valid depth at all.
        """
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        self._ensure_rect(cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
        m = torch.as_tensor(mask, device=self._filtered.device)
        vals = self._filtered[m & (self._filtered > 0)]
        if vals.numel() == 0:
            raw = self.raw_depth[mask & (self.raw_depth > 0)]
            if raw.size == 0:
                raise InputError(f"depth is 0 (unknown) at every one of the {int(mask.sum())} pixels of the detection: "
                                 "no translation can be estimated (is the mask or box on the right image?)")
            return float(np.median(raw))
        return float(vals.median())

    def _ensure_rect(self, c0: int, r0: int, c1: int, r1: int) -> None:
        """Filter pixel rows r0:r1, columns c0:c1 (clipped to the image) exactly as a whole-image pass would."""
        h, w = self.shape
        c0, r0, c1, r1 = max(0, int(c0)), max(0, int(r0)), min(w, int(c1)), min(h, int(r1))
        if c1 <= c0 or r1 <= r0 or self._done[r0:r1, c0:c1].all():
            return
        m = self.margin
        pc0, pr0, pc1, pr1 = max(0, c0 - m), max(0, r0 - m), min(w, c1 + m), min(h, r1 + m)
        patch = self.spec.apply(self._raw[pr0:pr1, pc0:pc1])
        inner = patch[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]
        self._filtered[r0:r1, c0:c1] = inner
        K_patch = self.K.copy()  # the same rays with the principal point moved to the patch's origin
        K_patch[0, 2] -= c0
        K_patch[1, 2] -= r0
        self._xyz[:, r0:r1, c0:c1] = depth_to_xyz_map(inner, K_patch)
        self._done[r0:r1, c0:c1] = True


def observe(rgb: ArrayLike, depth: ArrayLike, K: ArrayLike, device: torch.device | str = "cpu",
            depth_filter: DepthFilterSpec | None = None) -> Observation:
    """Validate a frame (``rgb`` (H, W, 3) uint8, ``depth`` (H, W) metres, ``K`` (3, 3)) and prepare it on ``device``."""
    rgb, depth, K = check_frame(rgb, depth, K)
    dev = torch.device(device)
    d = torch.as_tensor(depth, dtype=torch.float32, device=dev)
    rgb_t = torch.tensor(rgb, device=dev).permute(2, 0, 1).float() / 255.0  # a copy: inputs may be read-only
    return Observation(rgb_t, d, depth, K, depth_filter or DepthFilterSpec())
