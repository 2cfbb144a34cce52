"""The sensor-depth model of the held-out domain (datagen/sensor_depth.py): noise that grows with distance and
stays bounded, holes where a sensor loses depth, disparity steps, determinism."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from datagen.sensor_depth import DepthSensorSpec, glossy_drop_map, sensor_depth, view_rng

FX = 572.0
NO_HOLES = DepthSensorSpec(edge_drop=0.0, dark_drop=0.0, specular_drop=0.0, disparity_step=0.0)


def _plane(z: float, shape=(120, 160)) -> np.ndarray:
    return np.full(shape, z, np.float32)


def _grey(shape=(120, 160), value=128) -> np.ndarray:
    return np.full(shape + (3,), value, np.uint8)


def test_noise_grows_with_distance_and_is_bounded():
    spec = NO_HOLES
    stds = []
    for z in (0.5, 1.0, 1.5):
        d = sensor_depth(_plane(z), _grey(), FX, spec, np.random.default_rng(0))
        err = d.astype(np.float64) - z
        sigma = spec.noise_base + spec.noise_quad * (z - spec.noise_z0) ** 2
        assert (d > 0).all()
        assert np.abs(err).max() < 6 * sigma  # 19200 Gaussian draws stay within 6 sigma
        assert abs(err.std() / sigma - 1) < 0.05
        stds.append(err.std())
    assert stds[0] < stds[1] < stds[2]


def test_disparity_quantisation_gives_steps_that_grow_with_distance():
    spec = DepthSensorSpec(noise_base=0.0, noise_quad=0.0, edge_drop=0.0, dark_drop=0.0, specular_drop=0.0)
    z = np.linspace(0.7, 1.3, 160, dtype=np.float32)[None].repeat(4, 0)
    d = sensor_depth(z, _grey((4, 160)), FX, spec, np.random.default_rng(0))
    fb = FX * spec.baseline
    disparity = fb / d.astype(np.float64)
    assert np.allclose(disparity / spec.disparity_step, np.round(disparity / spec.disparity_step), atol=1e-4)
    step_near = 0.7 ** 2 / fb * spec.disparity_step
    step_far = 1.3 ** 2 / fb * spec.disparity_step
    assert np.abs(d - z).max() <= 0.5 * step_far * 1.01
    levels = np.unique(np.round(d[0], 6))
    gaps = np.diff(levels)
    assert gaps.min() > 0.9 * step_near  # no level finer than the disparity resolution allows


def test_holes_at_depth_edges_dark_and_glossy_pixels():
    z = _plane(1.0)
    z[:, 80:] = 1.2  # a depth edge between columns 79 and 80
    rgb = _grey()
    rgb[:20] = 3  # a dark band
    glossy = np.zeros(z.shape, np.float32)
    glossy[100:, :40] = 1.0  # a mirror-like patch: always lost
    spec = DepthSensorSpec(edge_drop=1.0, dark_drop=1.0, noise_base=0.0, noise_quad=0.0, disparity_step=0.0)
    d = sensor_depth(z, rgb, FX, spec, np.random.default_rng(1), glossy)
    assert (d[20:100, 79:81] == 0).all()          # the edge
    assert (d[:20] == 0).all()                     # dark
    assert (d[100:, :40] == 0).all()               # glossy
    assert (d[20:100, :78] > 0).all() and (d[20:100, 82:] > 0).all()  # the rest is measured


def test_nothing_measured_where_nothing_was_hit_and_edges_of_holes_are_lost():
    z = _plane(1.0)
    z[40:60, 40:60] = 0.0  # no surface (sky)
    spec = DepthSensorSpec(edge_drop=1.0, dark_drop=0.0, specular_drop=0.0)
    d = sensor_depth(z, _grey(), FX, spec, np.random.default_rng(2))
    assert (d[40:60, 40:60] == 0).all()
    assert (d[39, 40:60] == 0).all() and (d[60, 40:60] == 0).all()


def test_drop_probability_is_honoured():
    spec = DepthSensorSpec(dark_drop=0.7, dark_threshold=0.5, edge_drop=0.0, specular_drop=0.0)
    d = sensor_depth(_plane(1.0, (200, 200)), _grey((200, 200), 10), FX, spec, np.random.default_rng(3))
    lost = (d == 0).mean()
    assert abs(lost - 0.7) < 0.02  # 40000 pixels: the standard error is 0.0023


def test_same_view_same_depth_other_view_other_noise():
    z, rgb = _plane(1.0), _grey()
    spec = DepthSensorSpec()
    a = sensor_depth(z, rgb, FX, spec, view_rng(7, 3, 0))
    b = sensor_depth(z, rgb, FX, spec, view_rng(7, 3, 0))
    c = sensor_depth(z, rgb, FX, spec, view_rng(7, 3, 1))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_glossy_map_follows_the_instances_materials():
    inst = np.array([[0, 1, 2, 3]], np.uint16)
    instances = [{"scene_index": 2}, {"scene_index": 0}, {"scene_index": 1}]
    objects = [SimpleNamespace(metallic=1.0, roughness=0.5), SimpleNamespace(metallic=0.0, roughness=0.05),
               SimpleNamespace(metallic=0.0, roughness=0.6)]
    spec = DepthSensorSpec(specular_drop=0.4, specular_roughness=0.15)
    m = glossy_drop_map(inst, instances, objects, spec)
    assert m[0].tolist() == pytest.approx([0.0, 0.0, 0.4, 0.4])


def test_rejects_a_depth_that_is_not_an_image():
    with pytest.raises(ValueError, match="depth must be"):
        sensor_depth(np.zeros(5), _grey(), FX, DepthSensorSpec(), np.random.default_rng(0))
