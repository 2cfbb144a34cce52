"""The device side of :class:`geometry.render.MeshRenderer` (private to ``geometry``): the warp structs of its
mesh table and batch items, texture sampling, and the one render kernel.

The conventions, the per-item parameters and the shading formula are written down in :mod:`geometry.render`'s
docstring; the host side there builds the table and the items and launches :func:`render_kernel` once per
call over (N, H, W).
"""
from __future__ import annotations

import warp as wp

MAX_T = wp.constant(1.0e6)  # metres; farther hits are reported as misses

SHADE_GREY = wp.constant(0)
SHADE_VERTEX = wp.constant(1)
SHADE_TEXTURE = wp.constant(2)


@wp.struct
class MeshEntry:
    """One mesh in the renderer's table (device-side handles; unused arrays stay empty)."""

    mesh: wp.uint64
    shading: wp.int32  # SHADE_GREY, SHADE_VERTEX or SHADE_TEXTURE
    grey: wp.float32
    face_uv: wp.array(dtype=wp.vec2, ndim=2)  # (F, 3) per face corner
    face_rgb: wp.array(dtype=wp.vec3, ndim=2)  # (F, 3) per face corner, [0, 1]
    texture: wp.array(dtype=wp.vec3ub, ndim=2)  # (H, W) row 0 = top of the image (v = 1)
    face_normal: wp.array(dtype=wp.vec3, ndim=2)  # (F, 3) smooth vertex normals per face corner, object frame


@wp.struct
class Item:
    """Per batch item: camera and pose, precomputed on the host in float64."""

    dir_obj: wp.mat33  # R^T K_lin^-1: (u - cx, v - cy, 1) -> object-frame ray direction
    dir_cam: wp.mat33  # K_lin^-1: (u - cx, v - cy, 1) -> camera-frame ray direction, z = 1
    rot: wp.mat33  # R of T_cam_obj, for normals
    origin: wp.vec3  # -R^T t: the camera centre in the object frame
    pp: wp.vec2  # principal point (cx, cy), pixels
    slot: wp.int32  # index into the mesh table


@wp.func
def _texel(tex: wp.array(dtype=wp.vec3ub, ndim=2), row: int, col: int) -> wp.vec3:
    c = tex[row, col]
    return wp.vec3(float(c[0]), float(c[1]), float(c[2])) * (1.0 / 255.0)


@wp.func
def _sample_bilinear(tex: wp.array(dtype=wp.vec3ub, ndim=2), uv: wp.vec2) -> wp.vec3:
    h = tex.shape[0]
    w = tex.shape[1]
    x = wp.clamp(uv[0], 0.0, 1.0) * float(w - 1)
    y = (1.0 - wp.clamp(uv[1], 0.0, 1.0)) * float(h - 1)
    c0 = wp.min(int(wp.floor(x)), w - 1)
    r0 = wp.min(int(wp.floor(y)), h - 1)
    c1 = wp.min(c0 + 1, w - 1)
    r1 = wp.min(r0 + 1, h - 1)
    fx = x - float(c0)
    fy = y - float(r0)
    top = _texel(tex, r0, c0) * (1.0 - fx) + _texel(tex, r0, c1) * fx
    bottom = _texel(tex, r1, c0) * (1.0 - fx) + _texel(tex, r1, c1) * fx
    return top * (1.0 - fy) + bottom * fy


@wp.kernel
def render_kernel(
    table: wp.array(dtype=MeshEntry),
    items: wp.array(dtype=Item),
    light_dir: wp.vec3,
    headlight: int,
    ambient: float,
    write_depth: int,
    write_mask: int,
    write_xyz: int,
    write_rgb: int,
    write_normal: int,
    depth: wp.array(dtype=wp.float32, ndim=3),
    mask: wp.array(dtype=wp.bool, ndim=3),
    xyz: wp.array(dtype=wp.vec3, ndim=3),
    rgb: wp.array(dtype=wp.vec3, ndim=3),
    normal: wp.array(dtype=wp.vec3, ndim=3),
):
    i, y, x = wp.tid()
    item = items[i]
    p = wp.vec3(float(x) - item.pp[0], float(y) - item.pp[1], 1.0)
    entry = table[item.slot]
    q = wp.mesh_query_ray(entry.mesh, item.origin, item.dir_obj * p, MAX_T)

    if not q.result:
        if write_depth != 0:
            depth[i, y, x] = 0.0
        if write_mask != 0:
            mask[i, y, x] = False
        if write_xyz != 0:
            xyz[i, y, x] = wp.vec3(0.0)
        if write_rgb != 0:
            rgb[i, y, x] = wp.vec3(0.0)
        if write_normal != 0:
            normal[i, y, x] = wp.vec3(0.0)
        return

    d_cam = item.dir_cam * p
    if write_depth != 0:
        depth[i, y, x] = q.t
    if write_mask != 0:
        mask[i, y, x] = True
    if write_xyz != 0:
        xyz[i, y, x] = d_cam * q.t
    if write_normal != 0:
        fn = q.face
        nw = 1.0 - q.u - q.v
        ns = entry.face_normal[fn, 0] * q.u + entry.face_normal[fn, 1] * q.v + entry.face_normal[fn, 2] * nw
        normal[i, y, x] = item.rot * ns
    if write_rgb != 0:
        n = item.rot * q.normal
        if wp.dot(n, d_cam) > 0.0:
            n = -n
        l = light_dir
        if headlight != 0:
            l = -wp.normalize(d_cam)
        shade = ambient + (1.0 - ambient) * wp.max(0.0, wp.dot(n, l))

        f = q.face
        bw = 1.0 - q.u - q.v
        albedo = wp.vec3(entry.grey)
        if entry.shading == SHADE_TEXTURE:
            uv = entry.face_uv[f, 0] * q.u + entry.face_uv[f, 1] * q.v + entry.face_uv[f, 2] * bw
            albedo = _sample_bilinear(entry.texture, uv)
        elif entry.shading == SHADE_VERTEX:
            albedo = entry.face_rgb[f, 0] * q.u + entry.face_rgb[f, 1] * q.v + entry.face_rgb[f, 2] * bw
        rgb[i, y, x] = albedo * shade
