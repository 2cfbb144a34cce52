"""A loader process's prepared full-image inputs of the views it has read: its RGB and its filtered depth, kept
so that a view read again is neither decoded nor depth-filtered again.

Training reads each view many times (a small dataset every few hundred steps: the demo's 48 views about 170 times
in 1300 steps), and per view the loader otherwise decodes the RGB, depth and instance images and runs the depth
filters (erosion, bilateral) over the whole image: on 2 CPU cores about four fifths of the loader's time outside
the hypothesis renders (docs/learning_result.md, "Speed"). What is kept depends on the view alone (the random
draws, hypotheses, crops and augmentation, come after it), so examples are the same with and without the cache.

The cache is per process, least recently used out first beyond ``max_bytes``; a pickled copy (a DataLoader worker's)
starts empty.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Hashable

import numpy as np
import torch


class ViewCache:
    """(RGB (H, W, 3) uint8, filtered depth (H, W) float32 tensor) by view key, at most ``max_bytes`` in all."""

    def __init__(self, max_bytes: int):
        if max_bytes < 0:
            raise ValueError(f"ViewCache: max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[Hashable, tuple[np.ndarray, torch.Tensor]] = OrderedDict()
        self.bytes = 0

    def __getstate__(self) -> dict:
        return {"max_bytes": self.max_bytes}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["max_bytes"])

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: Hashable) -> tuple[np.ndarray, torch.Tensor] | None:
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
        return item

    def put(self, key: Hashable, rgb: np.ndarray, depth: torch.Tensor) -> None:
        size = _nbytes(rgb, depth)
        if size > self.max_bytes or key in self._items:
            return
        while self.bytes + size > self.max_bytes:
            self.bytes -= _nbytes(*self._items.popitem(last=False)[1])
        self._items[key] = (rgb, depth)
        self.bytes += size


def _nbytes(rgb: np.ndarray, depth: torch.Tensor) -> int:
    return int(rgb.nbytes) + depth.element_size() * depth.nelement()
