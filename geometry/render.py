"""Batched mesh renderer: depth, mask, camera-frame xyz and shaded RGB by warp ray casting.

One renderer serves two users: scene generation (amodal masks / ``px_count_all`` of every
object instance at its label pose, full 640x480 images) and training (hundreds of pose
hypotheses per call, rendered straight into 160x160 crop windows).

Conventions (DESIGN.md)
-----------------------
* OpenCV camera: x right, y down, z forward; the centre of pixel (u, v) is at (u, v), so pixel
  (u, v) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]. ``K`` is 3x3 with third row (0, 0, 1).
* ``T_cam_obj`` (4x4, metres) maps object-frame points into the camera frame; its rotation must
  be orthonormal (scale is never folded into R).
* Depth is planar z in metres, 0 where the ray missed.

Rendering into a crop window
----------------------------
A crop render is an ordinary render with the crop's intrinsics ``K_crop``; nothing is rendered
outside the window. The crop box (x0, y0, x1, y1) is a continuous region of the full image in the
pixel-area convention above, and output pixel j of a crop ``w`` pixels wide has its centre at
``x0 + (j + 0.5) * (x1 - x0) / w`` (likewise for rows), i.e.::

    K_crop = A @ K,  A = [[w/(x1-x0), 0,         -x0*w/(x1-x0) - 0.5],
                          [0,         h/(y1-y0), -y0*h/(y1-y0) - 0.5],
                          [0,         0,          1                 ]]

which :func:`crop_window_K` computes (``geometry.camera.crop_intrinsics`` implements the same
formula). Note that full-image pixels c0 .. c1-1 span the box edge values c0 - 0.5 .. c1 - 0.5, so
the crop that reproduces the slice ``full[r0:r1, c0:c1]`` at scale 1 is the box
(c0 - 0.5, r0 - 0.5, c1 - 0.5, r1 - 0.5).

Implementation
--------------
One warp kernel launch per :meth:`MeshRenderer.render` call, over (N, H, W), whatever the mix of
meshes, textures and intrinsics in the batch. Per item the kernel reads a small parameter struct
(object-frame ray origin ``-R^T t``, the matrix ``R^T K^-1`` that turns a pixel into an
object-frame ray direction, ``R`` for normals, the table slot of its mesh). Directions are left
unnormalised with camera-frame z = 1, so the hit parameter of ``wp.mesh_query_ray`` *is* the
planar depth and ``xyz = depth * K^-1 [u, v, 1]``. Pixels are offset by the principal point before
the multiply, so a scale-1 crop computes bit-for-bit the same rays as the full image when the
principal point shift is exactly representable (e.g. integer box offsets).

Mesh and texture table: each :meth:`MeshRenderer.add_mesh` builds, once, on the renderer's device:
the ``wp.Mesh`` (BVH), per-face-corner UVs ``(F, 3)`` vec2 and/or per-face-corner colours ``(F, 3)``
vec3, and the texture as its own ``(H, W)`` vec3ub array at its native size. The render kernel
(``geometry/_render_kernel.py``) receives one ``wp.array`` of ``MeshEntry`` structs (mesh id, shading mode,
and the array handles above); an item names its entry by slot. So textures of different sizes need no atlas (no
packing, no bleeding between neighbours, no size limit beyond one array per texture), adding a mesh
never copies any other mesh's data, and only the small struct table is rebuilt (lazily, at the
next render) when the set of meshes changes.

Shading: ``rgb = albedo * (ambient + (1 - ambient) * max(0, n . l))`` with ``n`` the flat face
normal turned to face the camera (surfaces are two-sided) and ``l`` the unit direction from the
surface towards the light; by default a headlight at the camera centre, ``l = -ray / |ray|`` per
pixel. Albedo: the texture (bilinear, UVs clamped to [0, 1], OBJ convention v up:
column = u * (W - 1), row = (1 - v) * (H - 1)), else interpolated vertex colours, else
:data:`DEFAULT_GREY`. Texture values are used as stored (no sRGB decoding). Background is 0 in
every output.

Normals (output ``normal``, for shading models of their own, e.g. ``posenet.render.shading``): the smooth
vertex normals (area-weighted means of the adjacent face normals, computed once per mesh) interpolated with
the hit's barycentric coordinates and rotated into the camera frame; not re-normalised (so a value computed
linearly from them, like ``-n_z``, is the interpolation of its vertex values) and not turned towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Hashable, Sequence

import numpy as np
import warp as wp
from numpy.typing import ArrayLike

from geometry._checks import check_size
from geometry._render_kernel import SHADE_GREY, SHADE_TEXTURE, SHADE_VERTEX, Item, MeshEntry, render_kernel
from geometry.normals import vertex_normals
from geometry.pixel_rays import _check_intrinsics, _check_poses, ray_frames

OUTPUTS: tuple[str, ...] = ("depth", "mask", "xyz", "rgb", "normal")
"""Names :meth:`MeshRenderer.render` can produce."""

DEFAULT_OUTPUTS: tuple[str, ...] = ("depth", "mask", "xyz", "rgb")
"""What :meth:`MeshRenderer.render` produces when ``outputs`` is not given."""

DEFAULT_GREY: float = 0.8
"""Albedo (all three channels) of a mesh with neither texture nor vertex colours."""

@dataclass
class _MeshRecord:
    """Host-side owner of one mesh's device arrays (keeps them alive while the table points at them)."""

    mesh: wp.Mesh
    points: wp.array
    indices: wp.array
    face_uv: wp.array | None
    face_rgb: wp.array | None
    texture: wp.array | None
    shading: int
    face_normal: wp.array


class MeshRenderer:
    """Renders batches of (mesh, pose, intrinsics) items with one warp kernel launch per call.

    Meshes are registered once with :meth:`add_mesh` (BVH and shading arrays built on
    ``device``) and referred to by key afterwards. Works unchanged on ``"cpu"`` and CUDA devices
    (``"cuda"``, ``"cuda:0"``, ...).
    """

    def __init__(self, device: str = "cpu") -> None:
        try:
            self._device = wp.get_device(device)
        except Exception as exc:  # warp raises several types for unknown or unavailable devices
            raise ValueError(f"MeshRenderer: device {device!r} is not available to warp: {exc}") from exc
        self._records: dict[Hashable, _MeshRecord] = {}
        self._slots: dict[Hashable, int] = {}
        self._table: wp.array | None = None
        self._empty: dict[str, wp.array] = {}

    @property
    def device(self) -> str:
        """The warp device name the renderer's arrays live on, e.g. ``"cpu"`` or ``"cuda:0"``."""
        return str(self._device)

    # ------------------------------------------------------------------ meshes

    def add_mesh(
        self,
        key: Hashable,
        vertices: ArrayLike,
        faces: ArrayLike,
        uv: ArrayLike | None = None,
        texture: ArrayLike | None = None,
        vertex_colors: ArrayLike | None = None,
    ) -> None:
        """Register a triangle mesh under ``key`` (replacing any mesh already stored there).

        Args:
            key: any hashable name, used in :meth:`render`.
            vertices: (V, 3) object-frame positions, metres.
            faces: (F, 3) vertex indices (any winding; surfaces render two-sided).
            uv: texture coordinates, (V, 2) per vertex or (F, 3, 2) per face corner, OBJ
                convention (v = 1 is the top row of ``texture``). Required with ``texture``.
            texture: (H, W, 3) or (H, W, 4) uint8 image, row 0 at the top; alpha is ignored.
            vertex_colors: (V, 3) or (V, 4) per-vertex albedo, float in [0, 1] or uint8 in
                [0, 255]; alpha is ignored. Not allowed together with ``texture``.

        Without ``texture`` and ``vertex_colors`` the mesh renders in :data:`DEFAULT_GREY`.
        """
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise ValueError(f"add_mesh({key!r}): vertices must be (V>=3, 3), got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"add_mesh({key!r}): vertices contain NaN or inf")
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"add_mesh({key!r}): faces must be an integer (F>=1, 3) array, got {f.dtype} {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(
                f"add_mesh({key!r}): face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]"
            )
        if texture is not None and vertex_colors is not None:
            raise ValueError(f"add_mesh({key!r}): give either texture or vertex_colors, not both")

        dev = self._device
        face_uv = face_rgb = tex = None
        shading = SHADE_GREY
        if texture is not None:
            if uv is None:
                raise ValueError(f"add_mesh({key!r}): texture given without uv")
            corner_uv = _corner_values(uv, f, len(v), 2, "uv", key)
            img = np.asarray(texture)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4) or min(img.shape[:2]) < 1:
                raise ValueError(
                    f"add_mesh({key!r}): texture must be a uint8 (H, W, 3|4) image, got {img.dtype} {img.shape}"
                )
            face_uv = wp.array(corner_uv.astype(np.float32), dtype=wp.vec2, device=dev)
            tex = wp.array(np.ascontiguousarray(img[:, :, :3]), dtype=wp.vec3ub, device=dev)
            shading = SHADE_TEXTURE
        elif vertex_colors is not None:
            col = np.asarray(vertex_colors)
            if col.ndim != 2 or col.shape[1] not in (3, 4):
                raise ValueError(f"add_mesh({key!r}): vertex_colors must be (V, 3|4), got shape {col.shape}")
            col = col[:, :3] / 255.0 if col.dtype == np.uint8 else col[:, :3].astype(np.float64)
            if not (np.all(np.isfinite(col)) and col.min() >= 0.0 and col.max() <= 1.0):
                raise ValueError(
                    f"add_mesh({key!r}): float vertex_colors must lie in [0, 1], "
                    f"got [{np.nanmin(col):.3g}, {np.nanmax(col):.3g}]"
                )
            corner_rgb = _corner_values(col, f, len(v), 3, "vertex_colors", key)
            face_rgb = wp.array(corner_rgb.astype(np.float32), dtype=wp.vec3, device=dev)
            shading = SHADE_VERTEX

        points = wp.array(v.astype(np.float32), dtype=wp.vec3, device=dev)
        indices = wp.array(f.astype(np.int32).reshape(-1), dtype=wp.int32, device=dev)
        face_normal = wp.array(vertex_normals(v, f)[f].astype(np.float32), dtype=wp.vec3, device=dev)
        record = _MeshRecord(wp.Mesh(points=points, indices=indices), points, indices, face_uv, face_rgb, tex, shading,
                             face_normal)
        if key in self._records and dev.is_cuda:
            wp.synchronize_device(dev)  # a kernel in flight may still read the mesh being replaced
        self._records[key] = record
        self._table = None

    def has_mesh(self, key: Hashable) -> bool:
        """Whether a mesh is registered under ``key``."""
        return key in self._records

    def remove_mesh(self, key: Hashable) -> None:
        """Forget the mesh under ``key`` and free its device arrays; KeyError if absent."""
        if key not in self._records:
            raise KeyError(f"remove_mesh: no mesh registered under {key!r}")
        if self._device.is_cuda:
            wp.synchronize_device(self._device)
        del self._records[key]
        self._table = None

    # ------------------------------------------------------------------ rendering

    def render(
        self,
        keys: Sequence[Hashable],
        T_cam_obj: ArrayLike,
        K: ArrayLike,
        width: int,
        height: int,
        outputs: Sequence[str] = DEFAULT_OUTPUTS,
        ambient: float = 0.3,
        light_dir_cam: ArrayLike | None = None,
        as_torch: bool = False,
    ) -> dict[str, Any]:
        """Render N items, item i being mesh ``keys[i]`` at pose ``T_cam_obj[i]`` seen through ``K[i]``.

        Args:
            keys: (N,) registered mesh keys (repeat a key to render many poses of one mesh).
            T_cam_obj: (N, 4, 4) object-to-camera poses, metres, orthonormal rotations.
            K: (3, 3) shared or (N, 3, 3) per-item intrinsics of the *output* image; for a crop
                window pass :func:`crop_window_K` of the full-image K.
            width, height: output size in pixels.
            outputs: any subset of :data:`OUTPUTS`; only these are computed and returned.
            ambient: ambient fraction of the shading, in [0, 1].
            light_dir_cam: (3,) camera-frame direction from the surface towards a directional
                light (e.g. (0, 0, -1): light from behind the camera); None: headlight, a point
                light at the camera centre.
            as_torch: return torch tensors sharing the renderer's device memory (``wp.to_torch``,
                no host copy) instead of numpy arrays.

        Returns:
            dict with the requested keys: ``depth`` (N, H, W) float32 planar z in metres;
            ``mask`` (N, H, W) bool; ``xyz`` (N, H, W, 3) float32 camera-frame points;
            ``rgb`` (N, H, W, 3) float32 in [0, 1]; ``normal`` (N, H, W, 3) float32 camera-frame smooth normals
            (module docstring). All 0 / False where the ray missed.
        """
        out = self.render_wp(keys, T_cam_obj, K, width, height, outputs, ambient, light_dir_cam)
        if as_torch:
            tensors = {name: wp.to_torch(arr) for name, arr in out.items()}
            if self._device.is_cuda:
                # The launch went to warp's stream; order torch's current stream after it (no host sync).
                import torch

                torch_device = wp.device_to_torch(self._device)
                torch.cuda.current_stream(torch_device).wait_stream(wp.stream_to_torch(self._device))
            return tensors
        return {name: arr.numpy() for name, arr in out.items()}

    def render_wp(
        self,
        keys: Sequence[Hashable],
        T_cam_obj: ArrayLike,
        K: ArrayLike,
        width: int,
        height: int,
        outputs: Sequence[str] = DEFAULT_OUTPUTS,
        ambient: float = 0.3,
        light_dir_cam: ArrayLike | None = None,
    ) -> dict[str, wp.array]:
        """As :meth:`render`, returning the warp arrays on the renderer's device (launch not synchronised)."""
        keys = list(keys)
        n = len(keys)
        width, height = check_size((width, height), "render: (width, height)")
        wanted = _check_outputs(outputs)
        if not 0.0 <= float(ambient) <= 1.0:
            raise ValueError(f"render: ambient must lie in [0, 1], got {ambient}")
        headlight, light = _light_direction(light_dir_cam)
        T = _check_poses(T_cam_obj, n)
        Ks = _check_intrinsics(K, n)
        missing = [k for k in keys if k not in self._records]
        if missing:
            raise KeyError(f"render: no mesh registered under {missing[0]!r} ({len(missing)} unknown keys)")

        dev = self._device
        arrays = {
            "depth": (wp.float32, (n, height, width)),
            "mask": (wp.bool, (n, height, width)),
            "xyz": (wp.vec3, (n, height, width)),
            "rgb": (wp.vec3, (n, height, width)),
            "normal": (wp.vec3, (n, height, width)),
        }
        result = {
            name: wp.empty(shape, dtype=dtype, device=dev) for name, (dtype, shape) in arrays.items() if name in wanted
        }
        if n == 0:
            return result
        table = self._mesh_table()
        items = wp.array(self._item_params(keys, T, Ks), dtype=Item, device=dev)
        args = [result.get(name, self._placeholder(name, dtype)) for name, (dtype, _) in arrays.items()]
        wp.launch(
            render_kernel,
            dim=(n, height, width),
            inputs=[table, items, wp.vec3(*light), int(headlight), float(ambient)]
            + [int(name in wanted) for name in arrays]
            + args,
            device=dev,
        )
        return result

    # ------------------------------------------------------------------ internals

    def _mesh_table(self) -> wp.array:
        """The device array of mesh entries, rebuilt only after meshes were added or removed."""
        if self._table is None:
            entries = []
            self._slots = {}
            for slot, (key, rec) in enumerate(self._records.items()):
                e = MeshEntry()
                e.mesh = rec.mesh.id
                e.shading = rec.shading
                e.grey = DEFAULT_GREY
                if rec.face_uv is not None:
                    e.face_uv = rec.face_uv
                    e.texture = rec.texture
                if rec.face_rgb is not None:
                    e.face_rgb = rec.face_rgb
                e.face_normal = rec.face_normal
                entries.append(e)
                self._slots[key] = slot
            self._table = wp.array(entries, dtype=MeshEntry, device=self._device)
        return self._table

    def _item_params(self, keys: list[Hashable], T: np.ndarray, Ks: np.ndarray) -> np.ndarray:
        """Structured (N,) array of :class:`Item` from float64 poses and intrinsics."""
        dir_obj, k_lin_inv, origin = ray_frames(T, Ks)
        params = np.zeros(len(keys), dtype=Item.numpy_dtype())
        params["dir_obj"] = dir_obj
        params["dir_cam"] = k_lin_inv
        params["rot"] = T[:, :3, :3]
        params["origin"] = origin
        params["pp"] = Ks[:, :2, 2]
        params["slot"] = [self._slots[k] for k in keys]
        return params

    def _placeholder(self, name: str, dtype: Any) -> wp.array:
        """A zero-size array passed for outputs that were not requested (never written)."""
        if name not in self._empty:
            self._empty[name] = wp.empty((0, 0, 0), dtype=dtype, device=self._device)
        return self._empty[name]


def crop_window_K(K: ArrayLike, boxes: ArrayLike, out_w: int, out_h: int) -> np.ndarray:
    """Intrinsics of crop windows resampled to ``out_w`` x ``out_h`` pixels.

    Args:
        K: (3, 3) or (N, 3, 3) full-image intrinsics.
        boxes: (N, 4) or (4,) continuous boxes (x0, y0, x1, y1) in full-image pixel coordinates,
            pixel (u, v) covering [u - 0.5, u + 0.5]^2 (see the module docstring).
        out_w, out_h: crop size in pixels.

    Returns:
        (N, 3, 3) float64 ``A @ K``, with output pixel j's centre at ``x0 + (j + 0.5) * (x1 - x0) / out_w``.
    """
    from geometry.camera import crop_intrinsics

    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"crop_window_K: boxes must be (N, 4) x0, y0, x1, y1, got shape {b.shape}")
    out_w, out_h = check_size((out_w, out_h), "crop_window_K: (out_w, out_h)")
    if np.any(b[:, 2] <= b[:, 0]) or np.any(b[:, 3] <= b[:, 1]):
        raise ValueError("crop_window_K: every box needs x1 > x0 and y1 > y0")
    Ks = np.asarray(K, dtype=np.float64)
    if Ks.shape == (3, 3):
        Ks = np.broadcast_to(Ks, (len(b), 3, 3))
    elif Ks.shape != (len(b), 3, 3):
        raise ValueError(f"crop_window_K: K must be (3, 3) or ({len(b)}, 3, 3), got shape {Ks.shape}")
    return crop_intrinsics(Ks, b, (out_w, out_h))


# ---------------------------------------------------------------------- validation helpers


def _corner_values(
    values: ArrayLike, faces: np.ndarray, n_vertices: int, dim: int, name: str, key: Hashable
) -> np.ndarray:
    """Per-vertex (V, dim) or per-corner (F, 3, dim) values -> (F, 3, dim) float64."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape == (n_vertices, dim):
        a = a[faces]
    elif a.shape != (len(faces), 3, dim):
        raise ValueError(
            f"add_mesh({key!r}): {name} must be ({n_vertices}, {dim}) per vertex or "
            f"({len(faces)}, 3, {dim}) per face corner, got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"add_mesh({key!r}): {name} contain NaN or inf")
    return a


def _check_outputs(outputs: Sequence[str]) -> set[str]:
    if isinstance(outputs, str):
        outputs = (outputs,)
    wanted = set(outputs)
    unknown = wanted - set(OUTPUTS)
    if unknown or not wanted:
        raise ValueError(f"render: outputs must be a non-empty subset of {OUTPUTS}, got {tuple(outputs)}")
    return wanted


def _light_direction(light_dir_cam: ArrayLike | None) -> tuple[bool, tuple[float, float, float]]:
    if light_dir_cam is None:
        return True, (0.0, 0.0, -1.0)
    l = np.asarray(light_dir_cam, dtype=np.float64)
    norm = np.linalg.norm(l) if l.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"render: light_dir_cam must be a finite non-zero (3,) vector, got {light_dir_cam!r}")
    l = l / norm
    return False, (float(l[0]), float(l[1]), float(l[2]))


