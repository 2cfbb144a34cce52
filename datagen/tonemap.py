"""Linear (scene-referred) RGB from Cycles -> the 8-bit sRGB image a camera would record.

Cycles' combined pass is linear radiance with no upper bound: a lamp, a specular highlight or a bright sky
reads far above 1. Two ways to turn it into an image (``render.tone_mapping``):

* ``standard``: ``sRGB(clip(x * 2^exposure, 0, 1))``, Blender's "Standard" view transform. Everything above 1
  is blown-out white; under strong lights that is a fifth of the image and more.
* ``filmic`` (the presets' choice): an automatic exposure, as a camera's, then a film-like shoulder that rolls
  highlights off instead of cutting them:

  1. auto exposure (``render.auto_exposure``): scale the image so its log-average luminance
     ``exp(mean(log(1e-4 + Y)))`` (Y = Rec. 709 luminance) becomes ``render.exposure_key`` (0.18 = middle
     grey: Reinhard et al. 2002, "Photographic tone reproduction"), but by no more than puts the 99th
     percentile of Y at :data:`HIGHLIGHT` (4.0 for filmic: well inside the shoulder, 248 of 255; 0.9 for
     standard), so a dark sky around a bright platform does not push the platform into white (metering that
     protects highlights, as cameras do); a black image is left as it is;
  2. the scene's random ``render.exposure`` in stops on top (the augmentation the paper's randomised lights
     give);
  3. per channel the curve ``f(x) = x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)`` (Narkowicz's fit of the
     ACES filmic tone curve), clipped to [0, 1]: slope ~0.2 at black, about linear through the mid-tones,
     and white reached only at x = 7.24, about 5.3 stops above middle grey;
  4. the sRGB transfer function, then rounding to uint8.

Pure numpy, no Blender: ``datagen.blender.render`` applies it to the EXR it reads, tests to synthetic images.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ToneCurve = Literal["standard", "filmic"]
TONE_CURVES: tuple[str, ...] = ("standard", "filmic")
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 / sRGB primaries: Y = LUMINANCE . rgb (linear)."""
HIGHLIGHT = {"standard": 0.9, "filmic": 4.0}
"""Per curve: where the auto exposure puts the :data:`HIGHLIGHT_PERCENTILE` of luminance at most (linear)."""
HIGHLIGHT_PERCENTILE = 99.0
_LOG_EPS = 1e-4


@dataclass(frozen=True)
class ToneMap:
    """How linear RGB becomes sRGB uint8 (module docstring).

    Attributes:
        curve: ``standard`` (clip at 1) or ``filmic`` (shoulder).
        exposure: stops, multiplies by ``2^exposure`` (after the auto exposure).
        auto_exposure: scale the log-average luminance to ``key`` first (highlights protected).
        key: the auto exposure's target for the log-average luminance, linear, in (0, 1].
    """

    curve: ToneCurve = "standard"
    exposure: float = 0.0
    auto_exposure: bool = False
    key: float = 0.18

    def __post_init__(self) -> None:
        if self.curve not in TONE_CURVES:
            raise ValueError(f"ToneMap.curve must be one of {TONE_CURVES}, got {self.curve!r}")
        if not 0 < self.key <= 1:
            raise ValueError(f"ToneMap.key must lie in (0, 1], got {self.key}")

    def scale(self, linear: np.ndarray) -> float:
        """The factor linear values are multiplied by before the curve."""
        s = 2.0 ** float(self.exposure)
        if self.auto_exposure:
            y = np.asarray(linear, np.float32)[..., :3] @ LUMINANCE
            y = np.where(np.isfinite(y), np.maximum(y, 0.0), 0.0)
            if y.size and y.max() > 0:
                mid = float(self.key) / float(np.exp(np.mean(np.log(_LOG_EPS + y))))
                high = float(np.percentile(y, HIGHLIGHT_PERCENTILE))
                s *= min(mid, HIGHLIGHT[self.curve] / high) if high > 0 else mid
        return s

    def __call__(self, linear: np.ndarray) -> np.ndarray:
        """(H, W, 3) linear float RGB -> (H, W, 3) uint8 sRGB."""
        x = np.asarray(linear, np.float32)
        x = np.where(np.isfinite(x), np.maximum(x, 0.0), 0.0) * np.float32(self.scale(x))
        y = np.clip(x, 0.0, 1.0) if self.curve == "standard" else filmic(x)
        return np.round(srgb_encode(y) * 255.0).astype(np.uint8)


def filmic(x: np.ndarray) -> np.ndarray:
    """Narkowicz's ACES filmic fit, clipped to [0, 1] (reaches 1 at x = 7.24)."""
    x = np.asarray(x, np.float32)
    return np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of values in [0, 1]."""
    a = np.clip(linear, 0.0, 1.0)
    return np.where(a <= 0.0031308, 12.92 * a, 1.055 * np.power(a, 1 / 2.4) - 0.055)
