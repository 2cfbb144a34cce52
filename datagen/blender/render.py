"""Cycles set-up, cameras and the one multilayer EXR per view, holding every rendered layer of the layer table
(``dataset.layers.rendered()``: RGB, planar depth, object index).

The pixel filter is a box of (almost) zero width so every pixel is sampled at its centre: the index and depth
passes are then exactly what a ray through the pixel centre sees, which our own renderer reproduces for
amodal masks. :func:`setup_cycles` turns on each layer's pass; :func:`exr_to_arrays` reads each layer's
channels and applies its post-processing, registered in :data:`FROM_EXR` (the combined pass, linear, becomes
sRGB uint8 through the scene's tone map, ``datagen.tonemap``: exposure, optional auto exposure, clip or filmic
shoulder; depth without a hit becomes 0; the index is rounded to integers). A layer without an entry there is
its channels stacked as the table's dtype.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from datagen.blender import require_bpy
from datagen.render_device import AUTO_ORDER, RenderDevice, choose_device
from datagen.scene_spec import RenderSpec
from datagen.tonemap import ToneMap
from dataset.layers import rendered
from geometry.camera import intrinsics_to_blender, opencv_to_blender_world

bpy = require_bpy()
from mathutils import Matrix  # noqa: E402

BACKGROUND_DEPTH = 1e9  # Cycles writes ~1e10 where no surface is hit


def cycles_devices() -> dict[str, list[str]]:
    """{Cycles backend: [GPU names]} of every GPU Cycles finds on this machine (empty on a CPU-only one)."""
    prefs = bpy.context.preferences.addons["cycles"].preferences
    found = {}
    for backend in AUTO_ORDER:
        try:
            names = [d.name for d in prefs.get_devices_for_type(backend) if d.type == backend]
        except (TypeError, ValueError, RuntimeError):  # a backend this build of Cycles lacks
            continue
        if names:
            found[backend] = names
    return found


def use_device(requested: str) -> RenderDevice:
    """Point Cycles at the device ``render.device`` = ``requested`` picks (:func:`datagen.render_device
    .choose_device`) and return it; a GPU backend gets every device of that backend."""
    device = choose_device(requested, {} if requested == "cpu" else cycles_devices())
    scene = bpy.context.scene
    prefs = bpy.context.preferences.addons["cycles"].preferences
    if device.is_gpu:
        prefs.compute_device_type = device.backend
        for d in prefs.get_devices_for_type(device.backend):
            d.use = d.type == device.backend
        scene.cycles.device = "GPU"
    else:
        scene.cycles.device = "CPU"
    return device


def setup_cycles(spec: RenderSpec, width: int, height: int) -> RenderDevice:
    """Cycles for ``spec`` at ``width`` x ``height``; returns the device it renders on."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    device = use_device(spec.device)
    cy = scene.cycles
    cy.samples = spec.samples
    cy.use_adaptive_sampling = spec.adaptive_threshold > 0
    if spec.adaptive_threshold > 0:
        cy.adaptive_threshold = spec.adaptive_threshold
    cy.use_denoising = spec.denoise
    if spec.denoise:
        cy.denoiser = "OPENIMAGEDENOISE"
    cy.max_bounces = spec.max_bounces
    cy.diffuse_bounces = min(spec.max_bounces, 2)
    cy.glossy_bounces = min(spec.max_bounces, 2)
    cy.transmission_bounces = spec.max_bounces
    cy.transparent_max_bounces = spec.max_bounces
    cy.caustics_reflective = False
    cy.caustics_refractive = False
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 0.01
    cy.seed = 0
    if spec.threads > 0:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = spec.threads
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.film_transparent = False
    r.use_persistent_data = True
    scene.view_settings.view_transform = "Standard"
    vl = bpy.context.view_layer
    for layer in rendered():
        if layer.blender_pass:  # the combined pass (RGB) is always on
            setattr(vl, layer.blender_pass, True)
    s = r.image_settings
    s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"
    s.exr_codec = "ZIP"
    return device


def add_camera(name: str, K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray):
    """A Blender camera reproducing OpenCV ``K`` and pose ``T_world_cam``."""
    cam_data = bpy.data.cameras.new(name)
    params = intrinsics_to_blender(K, width, height)
    cam_data.lens = params["lens_mm"]
    cam_data.sensor_width = params["sensor_width_mm"]
    cam_data.sensor_fit = params["sensor_fit"]
    cam_data.shift_x = params["shift_x"]
    cam_data.shift_y = params["shift_y"]
    cam_data.clip_start = 0.005
    cam_data.clip_end = 100.0
    cam = bpy.data.objects.new(name, cam_data)
    bpy.context.scene.collection.objects.link(cam)
    cam.matrix_world = Matrix([list(r) for r in opencv_to_blender_world(T_world_cam)])
    return cam


def render_view(cam, exr_path: Path) -> None:
    scene = bpy.context.scene
    scene.camera = cam
    scene.render.filepath = str(exr_path)
    bpy.ops.render.render(write_still=True)
    if not exr_path.exists():
        raise RuntimeError(f"Cycles wrote no image to {exr_path}")


def _rgb_from_exr(channels: list[np.ndarray], tone: ToneMap) -> np.ndarray:
    return tone(np.stack(channels, axis=-1))


def _depth_from_exr(channels: list[np.ndarray], tone: ToneMap) -> np.ndarray:
    depth = channels[0].astype(np.float32)
    depth[~np.isfinite(depth) | (depth > BACKGROUND_DEPTH)] = 0.0
    return depth


def _index_from_exr(channels: list[np.ndarray], tone: ToneMap) -> np.ndarray:
    return np.rint(channels[0]).astype(np.int32)


FROM_EXR: dict[str, Callable[[list[np.ndarray], ToneMap], np.ndarray]] = {
    "rgb": _rgb_from_exr, "depth": _depth_from_exr, "index": _index_from_exr}
"""Post-processing of a rendered layer's EXR channels (list of (H, W) arrays) given the tone map."""


def exr_to_arrays(exr_path: Path, tone: ToneMap | None = None) -> dict[str, np.ndarray]:
    """Read Blender's multilayer EXR: one array per rendered layer of the table, e.g. ``rgb`` uint8 (sRGB through
    ``tone``, default: clip at 1, no exposure), ``depth`` float32 m (0 = none), ``index`` int32 object pass index
    (0 = background)."""
    tone = tone or ToneMap()
    import OpenEXR

    ch = {}
    with OpenEXR.File(str(exr_path), separate_channels=True) as f:
        for part in f.parts:  # Blender 5 writes one part per pass
            ch.update(part.channels)
    names = list(ch)

    def pick(suffix: str) -> np.ndarray:
        match = [n for n in names if n.endswith(suffix)]
        if not match:
            raise KeyError(f"{exr_path}: no channel ending in {suffix!r}; has {names}")
        return np.asarray(ch[match[0]].pixels)

    out = {}
    for layer in rendered():
        channels = [pick(c) for c in layer.exr_channels]
        convert = FROM_EXR.get(layer.name)
        if convert is not None:
            out[layer.name] = convert(channels, tone)
        else:
            a = channels[0] if len(channels) == 1 else np.stack(channels, axis=-1)
            out[layer.name] = a.astype(layer.dtype)
    return out
