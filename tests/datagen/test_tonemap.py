"""Tone mapping of Cycles' linear RGB (datagen.tonemap): the standard clip, the filmic shoulder, auto exposure."""
from __future__ import annotations

import numpy as np
import pytest

from datagen.tonemap import ToneMap, filmic, srgb_encode


def _hdr(rng: np.random.Generator, brightness: float) -> np.ndarray:
    """A 48x64 linear image: diffuse surfaces (log-normal around 0.1) lit ``brightness`` times, a lamp (0.5 % of
    the pixels) at 40x."""
    img = np.exp(rng.normal(np.log(0.1), 0.8, size=(48, 64, 3))).astype(np.float32) * brightness
    img[:4, :4] = 40.0 * brightness
    return img


def test_standard_is_the_former_clip_and_srgb():
    x = np.linspace(0, 2, 3 * 50, dtype=np.float32).reshape(1, 50, 3)
    want = np.round(srgb_encode(np.clip(x * 2.0 ** 0.5, 0, 1)) * 255).astype(np.uint8)
    np.testing.assert_array_equal(ToneMap("standard", exposure=0.5)(x), want)


def test_filmic_rolls_off_and_reaches_white_only_far_above_middle_grey():
    x = np.array([0.0, 0.18, 1.0, 4.0, 7.0, 7.3, 100.0], np.float32)
    y = filmic(x)
    assert y[0] == 0 and np.all(np.diff(y) >= 0)
    assert y[4] < 1.0 and y[5] == y[6] == 1.0  # white at x = 7.24
    assert 0.15 < y[1] < 0.3  # mid-tones stay mid-tones


def test_auto_exposure_makes_the_image_independent_of_the_light_level():
    rng = np.random.default_rng(0)
    base = _hdr(rng, 1.0)
    tone = ToneMap("filmic", auto_exposure=True)
    a, b = tone(base), tone(base * 25.0)
    assert np.abs(a.astype(int) - b).max() <= 1
    assert tone.scale(base * 25.0) == pytest.approx(tone.scale(base) / 25.0, rel=2e-3)  # up to the log epsilon
    y = (a / 255.0) @ np.array([0.2126, 0.7152, 0.0722])
    assert 0.2 < np.median(y) < 0.7  # exposed for the mid-tones


def test_bright_light_blows_out_with_standard_but_not_with_filmic():
    img = _hdr(np.random.default_rng(1), 6.0)
    clipped = {name: float((tone(img) == 255).any(axis=-1).mean())
               for name, tone in (("standard", ToneMap("standard")),
                                  ("filmic", ToneMap("filmic", auto_exposure=True)))}
    assert clipped["standard"] > 0.3 and clipped["filmic"] < 0.02, clipped


def test_a_black_image_and_bad_values():
    tone = ToneMap("filmic", auto_exposure=True)
    assert not tone(np.zeros((4, 4, 3), np.float32)).any()
    img = np.full((2, 2, 3), 0.2, np.float32)
    img[0, 0] = [np.nan, np.inf, -1.0]
    assert tone(img)[0, 0].tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="curve"):
        ToneMap("agx")


def test_a_dark_sky_does_not_push_a_bright_platform_into_white():
    img = np.full((40, 40, 3), 0.005, np.float32)  # night sky
    img[20:] = np.random.default_rng(2).uniform(0.5, 2.0, size=(20, 40, 3))  # a lit, pale platform
    out = ToneMap("filmic", auto_exposure=True)(img)
    assert (out[20:] == 255).any(axis=-1).mean() < 0.02
    assert out[20:].mean() > 120  # still exposed as the bright part it is
