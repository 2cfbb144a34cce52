"""The render layers: one row per per-pixel layer, and the codecs that store them.

Every place that handles a per-pixel layer loops over :data:`LAYERS` instead of naming it:

* ``datagen/blender/render.py`` turns on each row's Blender pass (``blender_pass``) and reads its channels
  (``exr_channels``) out of the multilayer EXR into an array named after the row;
* ``datagen/labels.py`` passes every rendered row that is stored (``bop_folder``) into the view dict and
  computes the derived rows (``source="labels"``: ``inst``, ``mask``, ``mask_visib``);
* ``dataset/bop.py`` writes and reads every row with a ``bop_folder`` (per view, or per instance);
* ``dataset/shards.py`` encodes, copies and decodes every row with a ``shard_key``.

In memory a view holds per-view rows as ``view[name]`` and per-instance rows as ``view["instances"][i][name]``
(arrays (H, W) or (H, W, C) of ``dtype``); on disk a row is ``{bop_folder}/{view:06d}.{ext}`` (per instance
``{view:06d}_{inst:06d}.{ext}``) in a BOP scene folder and ``{shard_key}.{ext}`` in a shard sample, encoded by
its codec (:data:`CODECS`). The image bytes of a scene folder and of a shard are the same bytes.

Adding a layer, say surface normals, touches this table and the layer's consumer only: a row

    Layer("normal", "render", blender_pass="use_pass_normal", exr_channels=("Normal.X", "Normal.Y", "Normal.Z"),
          dtype="float32", channels=3, bop_folder="normal", shard_key="normal", codec="unit_vector")

plus, when no codec fits, a codec in :data:`CODECS` (e.g. ``unit_vector``: (n + 1) / 2 as an RGB PNG), and
the code that uses ``view["normal"]`` (a training stage reading it from the decoded shard sample). Blender then
renders the pass (:func:`rendered`), the EXR reader stacks its channels (no post-processing needed), the labels
carry it, the BOP writer and reader store it in ``normal/``, and the shard writer, ``read_scene_samples`` and
``decode_sample`` carry ``normal.png``, without a change in any of them (``tests/dataset/test_layers.py`` adds
such a row and follows it through). The sample schema in ``dataset/shards.py``'s docstring and DESIGN.md's
dataset contract would list the new field. (Blender's Normal pass is in world coordinates; a consumer that wants
camera-frame normals rotates them with ``T_world_cam``.)
"""
from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Literal

import numpy as np
from PIL import Image

RgbFormat = Literal["jpg", "png"]
UINT16_MAX = np.iinfo(np.uint16).max
# zlib level 3, not PIL's default 6: several times faster for a few hundred bytes more per mask
# (docs/performance.md); a scene writes one amodal and one visible mask per instance, so this is most of the
# write time.
PNG_COMPRESS_LEVEL = 3


# ---------------------------------------------------------------- the table

@dataclass(frozen=True)
class Layer:
    """One per-pixel layer.

    Attributes:
        name: key in the in-memory view (or instance) dict.
        source: ``"render"`` (a Blender pass) or ``"labels"`` (computed by ``datagen.labels``).
        blender_pass: the ``bpy.types.ViewLayer`` switch that enables the pass (``use_pass_z``); None for
            the combined pass (always on) and for derived layers.
        exr_channels: suffixes of its channels in Blender's multilayer EXR, in array order.
        dtype: numpy dtype of the in-memory array.
        channels: 1 for (H, W) arrays, C for (H, W, C).
        per_instance: one image per labelled instance (stored in the instance dicts).
        bop_folder: sub-folder of a BOP scene folder; None: not stored (an input of the labels only).
        shard_key: field stem in a shard sample; None: not in shards.
        codec: name in :data:`CODECS`.
    """

    name: str
    source: Literal["render", "labels"]
    blender_pass: str | None = None
    exr_channels: tuple[str, ...] = ()
    dtype: str = "uint8"
    channels: int = 1
    per_instance: bool = False
    bop_folder: str | None = None
    shard_key: str | None = None
    codec: str | None = None

    @property
    def shape_text(self) -> str:
        return "(H, W)" if self.channels == 1 else f"(H, W, {self.channels})"


LAYERS: tuple[Layer, ...] = (
    Layer("rgb", "render", blender_pass=None, exr_channels=("Combined.R", "Combined.G", "Combined.B"),
          dtype="uint8", channels=3, bop_folder="rgb", shard_key="rgb", codec="rgb"),
    Layer("depth", "render", blender_pass="use_pass_z", exr_channels=("Depth.Z",), dtype="float32",
          bop_folder="depth", shard_key="depth", codec="depth"),
    Layer("index", "render", blender_pass="use_pass_object_index", exr_channels=("Object Index.X",),
          dtype="int32"),
    Layer("inst", "labels", dtype="uint16", bop_folder="inst", shard_key="inst", codec="png16"),
    Layer("mask", "labels", dtype="bool", per_instance=True, bop_folder="mask", codec="mask"),
    Layer("mask_visib", "labels", dtype="bool", per_instance=True, bop_folder="mask_visib", codec="mask"),
)
"""The layers, in the order they are written (and appear in a shard sample). The selections below read it
when called, so a row added here (or by a test) reaches every consumer."""


def rendered() -> tuple[Layer, ...]:
    """What Blender renders (one EXR per view holds them all)."""
    return tuple(lay for lay in LAYERS if lay.source == "render")


def bop_layers(per_instance: bool) -> tuple[Layer, ...]:
    """The layers stored in a BOP scene folder: per view, or per instance."""
    return tuple(lay for lay in LAYERS if lay.bop_folder and lay.per_instance == per_instance)


def shard_layers() -> tuple[Layer, ...]:
    """The per-view layers of a shard sample (besides ``meta.json``)."""
    return tuple(lay for lay in LAYERS if lay.shard_key)


def layer(name: str) -> Layer:
    """The row called ``name``."""
    for lay in LAYERS:
        if lay.name == name:
            return lay
    raise KeyError(f"no render layer {name!r}; the layers are {[lay.name for lay in LAYERS]}")


# ---------------------------------------------------------------- codecs

@dataclass(frozen=True)
class Encoding:
    """How a dataset stores its images: ``depth_scale`` (mm per depth unit, BOP's), ``rgb_format`` "jpg" or
    "png", ``jpg_quality`` 1-95. Writers take it from the config; readers from ``scene_camera.json`` (the
    depth scale of each view) and the file names (the RGB format)."""

    depth_scale: float = 0.1
    rgb_format: RgbFormat = "jpg"
    jpg_quality: int = 95


@dataclass(frozen=True)
class Codec:
    """Array <-> bytes. ``exts``: file extensions it reads, the first one unless ``ext`` picks one per
    :class:`Encoding`; ``encode(array, enc, what) -> bytes``; ``decode(bytes, enc, what) -> array``
    (``what`` names the view or file in errors and warnings)."""

    exts: tuple[str, ...]
    encode: Callable[[np.ndarray, Encoding, str], bytes]
    decode: Callable[[bytes, Encoding, str], np.ndarray]
    ext: Callable[[Encoding], str] | None = None

    def extension(self, enc: Encoding) -> str:
        return self.ext(enc) if self.ext is not None else self.exts[0]


def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> tuple[np.ndarray, int]:
    """Quantise planar depth in metres to BOP uint16: ``value = round(depth_m * 1000 / depth_scale)``.

    Values above ``65535 * depth_scale`` mm are clipped to 65535 (6.5535 m at depth_scale 0.1); non-finite
    values become 0 (no hit). Returns the (H, W) uint16 image and the number of clipped pixels.
    """
    if depth_scale <= 0:
        raise ValueError(f"depth_scale must be > 0 (mm per unit), got {depth_scale}")
    d = np.asarray(depth_m, dtype=np.float64)
    d = np.where(np.isfinite(d), d, 0.0)
    if (d < 0).any():
        raise ValueError(f"depth must be >= 0 metres (0 = no hit), min is {d.min()}")
    q = np.rint(d * (1000.0 / depth_scale))
    n_clipped = int((q > UINT16_MAX).sum())
    return np.minimum(q, UINT16_MAX).astype(np.uint16), n_clipped


def uint16_to_depth(value: np.ndarray, depth_scale: float) -> np.ndarray:
    """BOP uint16 depth to float32 metres: ``value * depth_scale / 1000``."""
    return (np.asarray(value, dtype=np.float64) * (depth_scale / 1000.0)).astype(np.float32)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a (H, W) uint8 / uint16 or (H, W, 3) uint8 array; uint16 keeps all 16 bits."""
    image = np.ascontiguousarray(image)
    if image.dtype == np.uint16 and image.ndim == 2:
        pil = Image.fromarray(image)  # 2-D uint16 -> mode "I;16"
    elif image.dtype == np.uint8 and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        pil = Image.fromarray(image)
    else:
        raise ValueError(f"encode_png takes (H,W) uint8/uint16 or (H,W,3) uint8, got {image.shape} {image.dtype}")
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def encode_rgb(rgb: np.ndarray, rgb_format: RgbFormat = "jpg", jpg_quality: int = 95) -> bytes:
    """JPEG (``jpg_quality`` 1-95, no chroma subsampling) or lossless PNG bytes of an (H, W, 3) uint8 image.

    4:4:4 JPEG keeps colour edges of small objects that the default 4:2:0 would blur, for somewhat more bytes
    (docs/performance.md, "RGB JPEGs").
    """
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if rgb_format == "png":
        return encode_png(rgb)
    if rgb_format != "jpg":
        raise ValueError(f"rgb_format must be 'jpg' or 'png', got {rgb_format!r}")
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=int(jpg_quality), subsampling=0)
    return buf.getvalue()


def decode_image(data: bytes, what: str = "image") -> np.ndarray:
    """Decode PNG/JPEG bytes to a numpy array: RGB -> (H, W, 3) uint8, 16-bit grey -> (H, W) uint16, grey -> uint8."""
    try:
        pil = Image.open(io.BytesIO(data))
        pil.load()
    except Exception as exc:  # PIL raises several types for corrupt data
        raise ValueError(f"{what}: cannot decode image ({exc})") from exc
    if pil.mode in ("I;16", "I;16B", "I;16L", "I"):
        return np.asarray(pil).astype(np.uint16)
    if pil.mode in ("L", "RGB"):
        return np.asarray(pil)
    return np.asarray(pil.convert("RGB"))


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) of encoded image bytes, from the header only."""
    with Image.open(io.BytesIO(data)) as im:
        return im.size


def _decoded(data: bytes, what: str, ndim: int, dtype: Any) -> np.ndarray:
    img = decode_image(data, what)
    if img.ndim != ndim or img.dtype != dtype:
        want = "(H, W)" if ndim == 2 else "(H, W, 3)"
        raise ValueError(f"{what}: expected a {want} {np.dtype(dtype).name} image, got {img.shape} {img.dtype}")
    return img


def _encode_depth(depth: np.ndarray, enc: Encoding, what: str) -> bytes:
    value, n_clipped = depth_to_uint16(depth, enc.depth_scale)
    if n_clipped:
        warnings.warn(f"{what}: {n_clipped} depth pixels beyond {UINT16_MAX * enc.depth_scale / 1000:.4f} m "
                      f"were clipped to uint16 max (depth_scale {enc.depth_scale})", stacklevel=4)
    return encode_png(value)


def _decode_depth(data: bytes, enc: Encoding, what: str) -> np.ndarray:
    return uint16_to_depth(_decoded(data, what, 2, np.uint16), enc.depth_scale)


def _encode_mask(mask: np.ndarray, enc: Encoding, what: str) -> bytes:
    return encode_png(np.where(np.asarray(mask).astype(bool), 255, 0).astype(np.uint8))


CODECS: dict[str, Codec] = {
    # uint8 RGB: JPEG or PNG, as the dataset's render.rgb_format says
    "rgb": Codec(("jpg", "png"), lambda a, e, w: encode_rgb(a, e.rgb_format, e.jpg_quality),
                 lambda b, e, w: _decoded(b, w, 3, np.uint8), ext=lambda e: e.rgb_format),
    # planar depth in metres: uint16 PNG, mm = value * depth_scale (BOP)
    "depth": Codec(("png",), _encode_depth, _decode_depth),
    # uint16 ids: 16-bit grey PNG
    "png16": Codec(("png",), lambda a, e, w: encode_png(a), lambda b, e, w: _decoded(b, w, 2, np.uint16)),
    # bool masks: 8-bit grey PNG, 0 / 255 (BOP)
    "mask": Codec(("png",), _encode_mask, lambda b, e, w: _decoded(b, w, 2, np.uint8) > 127),
}


def codec(lay: Layer) -> Codec:
    """The codec of a stored layer."""
    if lay.codec is None:
        raise ValueError(f"layer {lay.name!r} is not stored (no codec)")
    return CODECS[lay.codec]


def file_name(lay: Layer, view_id: int, enc: Encoding, inst: int | None = None) -> str:
    """``{view:06d}.{ext}`` (per instance ``{view:06d}_{inst:06d}.{ext}``): the layer's file in its BOP folder."""
    stem = f"{int(view_id):06d}" if inst is None else f"{int(view_id):06d}_{int(inst):06d}"
    return f"{stem}.{codec(lay).extension(enc)}"


def shard_field(lay: Layer, enc: Encoding) -> str:
    """``{shard_key}.{ext}``: the layer's field in a shard sample (``rgb.jpg``, ``depth.png``)."""
    return f"{lay.shard_key}.{codec(lay).extension(enc)}"


def check_array(lay: Layer, array: Any, height: int, width: int, where: str) -> np.ndarray:
    """``array`` as the layer's in-memory array, checked against the image size; ValueError naming ``where``.

    Integer layers must have their dtype exactly (a wrong dtype is a bug upstream); float and bool layers are
    left to their codec (which converts them).
    """
    a = np.asarray(array)
    shape = (height, width) if lay.channels == 1 else (height, width, lay.channels)
    dtype = np.dtype(lay.dtype)
    exact = np.issubdtype(dtype, np.integer)
    if a.shape != shape or (exact and a.dtype != dtype):
        want = f"{shape} {dtype.name}" if exact else f"{shape}"
        raise ValueError(f"{where} {lay.name} must be {want}, got {a.shape} {a.dtype}")
    return a
