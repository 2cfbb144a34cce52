"""Depth as a depth camera measures it, for evaluation domains that should look like real test splits.

Rendered depth is exact. A real RGB-D sensor (structured light, active stereo) is not: its axial noise grows with
distance, it loses pixels along depth edges (the projector and the camera see different sides of an edge), on dark
surfaces (too little returned light) and on metallic or glossy ones (the pattern reflects away), and it reports
depth in steps of its disparity resolution. :func:`sensor_depth` applies that model to one rendered view:

1. axial noise: ``z + N(0, sigma(z))`` with ``sigma(z) = noise_base + noise_quad * (z - noise_z0)^2`` (the form
   Nguyen et al., 3DIMPVT 2012, fit to a Kinect; defaults are their values in metres);
2. holes, each pixel lost with a probability: ``edge_drop`` within ``edge_px`` pixels of a depth edge (neighbours
   more than ``edge_jump`` apart, or next to a pixel with no depth), ``dark_drop`` where the image's luminance is
   under ``dark_threshold``, ``specular_drop`` on objects that are metallic or glossy (roughness under
   ``specular_roughness``); where several apply, the largest;
3. quantisation: disparity ``d = fx * baseline / z`` rounded to ``disparity_step`` pixels, ``z = fx * baseline / d``.

The labels of a scene are computed from the exact depth before this runs (visibility is a property of the scene,
not of the sensor); only the depth files and shards carry the sensor's depth. Randomness comes from the view's
own generator (:func:`view_rng`), so a view's sensor depth is the same however the run is scheduled.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

SENSOR_STREAM = 1_000_000
"""Offset of the sensor's random streams in :func:`datagen.scene_sampling.scene_rng` (stream = offset + view id)."""


@dataclass(frozen=True)
class DepthSensorSpec:
    """The sensor model of :func:`sensor_depth` (module docstring). Metres, pixels, probabilities in [0, 1]."""

    noise_base: float = 0.0012
    noise_quad: float = 0.0019
    noise_z0: float = 0.4
    edge_jump: float = 0.01
    edge_px: int = 1
    edge_drop: float = 0.6
    dark_threshold: float = 0.06
    dark_drop: float = 0.7
    specular_drop: float = 0.5
    specular_roughness: float = 0.15
    disparity_step: float = 0.125
    baseline: float = 0.075

    @classmethod
    def from_config(cls, cfg: Any) -> "DepthSensorSpec | None":
        """From the generation config's ``depth_sensor`` section; None when it is not ``enabled``."""
        if cfg is None or not bool(cfg.enabled):
            return None
        return cls(**{k: (int(cfg[k]) if k == "edge_px" else float(cfg[k])) for k in cls.__dataclass_fields__})


def view_rng(run_seed: int, scene_id: int, view_id: int) -> np.random.Generator:
    """The sensor's generator for one view: independent of every other view and of scheduling."""
    from datagen.scene_sampling import scene_rng

    return scene_rng(run_seed, scene_id, SENSOR_STREAM + int(view_id))


def glossy_drop_map(inst: np.ndarray, instances: Sequence[dict], objects: Sequence[Any],
                    spec: DepthSensorSpec) -> np.ndarray:
    """(H, W) float32: ``specular_drop`` on pixels of metallic or glossy objects, else 0.

    ``inst`` is the view's instance image (i + 1 for ``instances[i]``), each instance names its ``scene_index``
    into ``objects`` (the scene spec's :class:`~datagen.scene_spec.ObjectSpec`, with ``metallic`` and
    ``roughness``)."""
    lookup = np.zeros(len(instances) + 1, np.float32)
    for i, ins in enumerate(instances):
        o = objects[int(ins["scene_index"])]
        if float(o.metallic) > 0.5 or float(o.roughness) < spec.specular_roughness:
            lookup[i + 1] = spec.specular_drop
    return lookup[inst.astype(np.int64)]


def sensor_depth(depth: np.ndarray, rgb: np.ndarray, fx: float, spec: DepthSensorSpec, rng: np.random.Generator,
                 glossy: np.ndarray | None = None) -> np.ndarray:
    """Sensor depth (H, W) float32 metres, 0 = no measurement, from exact planar ``depth`` (H, W) metres (0 = none).

    ``rgb`` (H, W, 3) uint8 (or float in [0, 1]) is the view's image (dark surfaces), ``fx`` its focal length in
    pixels (disparity), ``glossy`` an optional (H, W) drop probability of metallic or glossy surfaces
    (:func:`glossy_drop_map`). Module docstring for the model.
    """
    z = np.asarray(depth, np.float64)
    if z.ndim != 2:
        raise ValueError(f"sensor_depth: depth must be (H, W) metres, got shape {z.shape}")
    valid = z > 0
    sigma = spec.noise_base + spec.noise_quad * (z - spec.noise_z0) ** 2
    noisy = np.where(valid, z + rng.standard_normal(z.shape) * sigma, 0.0)

    drop = np.zeros(z.shape, np.float64)
    if spec.edge_drop > 0:
        drop = np.maximum(drop, spec.edge_drop * _near_edges(z, valid, spec.edge_jump, spec.edge_px))
    if spec.dark_drop > 0:
        drop = np.maximum(drop, spec.dark_drop * (_luminance(rgb) < spec.dark_threshold))
    if glossy is not None:
        drop = np.maximum(drop, np.asarray(glossy, np.float64))
    lost = rng.uniform(size=z.shape) < drop
    keep = valid & ~lost & (noisy > 0)

    if spec.disparity_step > 0:
        fb = float(fx) * spec.baseline
        disparity = np.round(fb / np.where(keep, noisy, 1.0) / spec.disparity_step) * spec.disparity_step
        keep &= disparity > 0
        noisy = np.where(keep, fb / np.where(keep, disparity, 1.0), 0.0)
    return np.where(keep, noisy, 0.0).astype(np.float32)


def _luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luma of the displayed image, [0, 1]."""
    x = np.asarray(rgb)
    x = x.astype(np.float64) / 255.0 if x.dtype == np.uint8 else x.astype(np.float64)
    return x[..., 0] * 0.2126 + x[..., 1] * 0.7152 + x[..., 2] * 0.0722


def _near_edges(z: np.ndarray, valid: np.ndarray, jump: float, px: int) -> np.ndarray:
    """(H, W) bool: pixels within ``px`` of a depth edge (a 4-neighbour more than ``jump`` away, or missing)."""
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = np.swapaxes(z, 0, axis)
        va = np.swapaxes(valid, 0, axis)
        step = (np.abs(a[1:] - a[:-1]) > jump) | (va[1:] != va[:-1])
        e = np.swapaxes(edge, 0, axis)
        e[1:] |= step
        e[:-1] |= step
    for _ in range(max(int(px) - 1, 0)):  # grow the band to px pixels on each side
        grown = edge.copy()
        grown[1:] |= edge[:-1]
        grown[:-1] |= edge[1:]
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        edge = grown
    return edge & valid
