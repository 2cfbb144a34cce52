"""USD export of generated scenes: ``scenes/{id}/scene.usda`` and ``models/obj_{id:06d}.usda`` (usd-core).

Stage conventions: z up, metres (``metersPerUnit = 1``), the platform's top at z = 0, as the world frame of the
dataset. Layout of a scene file::

    /World                          Xform, the default prim
      Platform                      Cube scaled to the platform (visible) + Walls (guide purpose: the invisible
                                    colliders of the simulation, not rendered)
      Objects/object_{index:04d}    Xform with one ``xformOp:transform`` = T_world_obj (in a tracking sequence
                                    the moving object's transform has a time sample per frame, time
                                    code = view id); references
                                    ``../../models/obj_{obj_id:06d}.usda`` (the BOP model as a USD mesh, metres)
                                    and binds a per-instance UsdPreviewSurface (the spec's colour, roughness,
                                    metallic); a textured model's own material, bound on its mesh, wins
      Cameras/view_{view:06d}       UsdGeom.Camera per rendered view (pose from scene_camera.json)
      Lights/light_{i}              SphereLight (point), SphereLight + ShapingAPI (spot) or DiskLight (area)
      Dome                          DomeLight (the HDR file when the scene used one)
      Looks/                        materials

Custom attributes in the ``fpsynth:`` namespace keep the exact label data (obj_id, scene index, asset key, the
camera's K and image size, light power in watts), so the file is a faithful record of the scene, not only a
picture of it.

Camera: USD cameras look down -z with +y up; ``T_world_usdcam = T_world_cam @ diag(1, -1, -1, 1)`` with the
OpenCV ``T_world_cam``. Intrinsics: ``horizontalAperture`` is fixed at 36 (mm, a full-frame sensor width),
``focalLength = fx * 36 / W``, ``verticalAperture = H * focalLength / fy``, and the aperture offsets move the
principal point away from the image centre ``(W/2 - 0.5, H/2 - 0.5)`` (OpenCV pixel centres, see DESIGN).
``fx != fy`` is represented exactly by the aperture aspect.

Approximations (not label data): USD lights take radiance-like ``intensity``; it is set to the radiance of the
Blender light (``P / (4 pi^2 r^2)`` for point and spot lights of power P watts and radius r,
``P / (pi A)`` for a disk of area A), in W/(sr m^2). The platform's procedural texture is reduced to its base
colour, the procedural sky to a constant dome colour at the dome strength (sun parameters are kept as
``fpsynth:`` attributes), and an HDR dome's azimuth follows USD's lat-long convention, which need not match Blender's to the degree.
"""
from __future__ import annotations

import math
import threading
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dataset.bop import parse_camera
from dataset.io import atomic_path, read_json
from dataset.layout import SCENE_CAMERA, SCENE_USD
from dataset.ply import read_ply_model
from geometry.normals import vertex_normals
from geometry.camera import look_at

APERTURE_MM = 36.0
CV_TO_USD_CAM = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes (x right, y down, z forward) -> USD camera
_CLIP = (0.01, 100.0)  # metres
USD_MISSING = "usd-core is not installed: scene.usda files are skipped (pip install -e '.[datagen]')"


def usd_available() -> bool:
    """Whether usd-core (``pxr``) imports; without it scenes are written without ``scene.usda`` (the run says so
    once, with :data:`USD_MISSING`)."""
    try:
        import pxr  # noqa: F401
    except ImportError:
        return False
    return True


_USD_READY = threading.Lock()
_usd_ready = False


def _require_usd() -> None:
    """usd-core is imported inside the writers (the dataset layer imports without it); this names the extra.

    The first call also creates one layer, under a lock: USD sets up its asset resolver and file formats on first
    use, and two threads doing that at once (the generation driver writes ``scene.usda`` from one thread per
    worker) deadlock inside usd-core.
    """
    global _usd_ready
    if _usd_ready:
        return
    with _USD_READY:
        if _usd_ready:
            return
        if not usd_available():
            raise ImportError("USD export needs usd-core (the `pxr` module): pip install -e '.[datagen]'")
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt  # noqa: F401  (every module the writers use)

        Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usda"))
        _usd_ready = True


def model_usd_name(obj_id: int) -> str:
    """``obj_{obj_id:06d}.usda``: the USD twin of the BOP model ``obj_{obj_id:06d}.ply``."""
    return f"obj_{int(obj_id):06d}.usda"


def usd_matrix(T: Any):
    """``Gf.Matrix4d`` of a 4x4 column-vector transform (USD stores the transpose: row vectors)."""
    _require_usd()
    from pxr import Gf

    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform must be (4, 4), got shape {T.shape}")
    return Gf.Matrix4d(T.T.tolist())


def matrix_from_usd(m) -> np.ndarray:
    """The 4x4 column-vector transform of a ``Gf.Matrix4d``."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


def _new_stage():
    """An in-memory stage (z up, metres) and its root layer, which outlives the stage if kept."""
    _require_usd()
    from pxr import Sdf, Usd, UsdGeom

    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage, layer


def _export(layer, path: Path) -> Path:
    """Export a layer atomically: a reader never sees a half-written file."""
    with atomic_path(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OSError(f"USD could not write {path}")
    return path


def _preview_material(stage, path: str, color, roughness: float, metallic: float, texture: str | None = None):
    """A UsdPreviewSurface material at ``path``; ``texture`` (a file path relative to the layer) feeds diffuse."""
    from pxr import Gf, Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(metallic))
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse.Set(Gf.Vec3f(*(float(c) for c in color)))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


# ---------------------------------------------------------------- models

def write_model_usd(ply_path: str | os.PathLike, usd_path: str | os.PathLike | None = None) -> Path:
    """Write the BOP model ``ply_path`` (mm) as a USD mesh in metres; returns the ``.usda`` path.

    Default prim ``/Model`` (Xform) holding ``Mesh`` with per-vertex normals and, when the PLY has texture
    coordinates and a ``TextureFile`` beside it, the ``st`` primvar and a textured UsdPreviewSurface bound on
    the mesh. The default ``usd_path`` is the PLY's path with the suffix ``.usda``.
    """
    _require_usd()
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    ply_path = Path(ply_path)
    usd_path = Path(usd_path) if usd_path is not None else ply_path.with_suffix(".usda")
    v, f, uv, texture = read_ply_model(ply_path)
    stage, layer = _new_stage()
    root = UsdGeom.Xform.Define(stage, "/Model")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Model/Mesh")
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.astype(np.int32).ravel()))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(v, f).astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    lo, hi = v.min(axis=0), v.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    has_texture = uv is not None and texture is not None and (ply_path.parent / texture).is_file()
    if uv is not None:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                      UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    if has_texture:
        mat = _preview_material(stage, "/Model/Looks/Textured", (1, 1, 1), 0.5, 0.0, texture=f"./{texture}")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    return _export(layer, usd_path)


# ---------------------------------------------------------------- scenes

def write_scene_usd(scene_dir: str | os.PathLike, spec: Mapping[str, Any], result: Mapping[str, Any],
                    models_dir: str | os.PathLike, motion: Sequence[Any] | None = None) -> Path:
    """Write ``scene_dir/scene.usda`` for one finished scene; returns its path.

    ``spec``: the scene spec as a dict (``SceneSpec`` asdict / ``.work/specs/{id}.json``): objects' materials,
    lights, dome, platform, cameras' image size. ``result``: the worker's result (``.work/results/{id}.json``)
    whose ``objects`` give ``index``, ``obj_id``, ``asset_key``, ``diameter`` (``scale`` in results of spec
    version 1) and the final ``T_world_obj`` (4x4,
    metres) of every object left in the scene (but unlabelled distractors, ``labelled: false``, whose models are not
    written). Camera poses and K come from ``scene_dir/scene_camera.json``.
    ``models_dir`` is the dataset's ``models/`` folder; references to it are written relative to the scene
    folder, so a dataset can be moved as a whole. ``motion``: for a tracking sequence (``spec["sequence"]``), its
    moving object's motion per frame, 4x4 each (rotation about world axes and lift, about the object's own centre,
    as ``datagen.scene_spec.object_motion`` gives it); required exactly when the spec is a sequence.
    """
    _require_usd()
    from pxr import Sdf, UsdGeom, UsdShade

    if bool(spec.get("sequence")) != (motion is not None):
        raise ValueError("write_scene_usd: pass the motion exactly when the spec is a tracking sequence")
    scene_dir, models_dir = Path(scene_dir), Path(models_dir)
    rel_models = Path(os.path.relpath(models_dir, scene_dir)).as_posix()
    stage, layer = _new_stage()
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    world.GetPrim().SetCustomDataByKey("fpsynth:scene_id", int(result.get("scene_id", spec.get("scene_id", -1))))
    UsdGeom.Scope.Define(stage, "/World/Looks")
    _add_platform(stage, spec["platform"])

    UsdGeom.Scope.Define(stage, "/World/Objects")
    spec_objects = spec["objects"]
    references: list[tuple[str, str]] = []
    for o in result["objects"]:
        if not o.get("labelled", True):
            continue  # an unlabelled distractor has no model in models/ to reference
        idx, obj_id = int(o["index"]), int(o["obj_id"])
        if not 0 <= idx < len(spec_objects):
            raise ValueError(f"result object index {idx} out of range for the spec's {len(spec_objects)} objects")
        prim_path = f"/World/Objects/object_{idx:04d}"
        xf = UsdGeom.Xform.Define(stage, prim_path)
        op = xf.AddTransformOp()
        op.Set(usd_matrix(o["T_world_obj"]))
        for frame, T in _motion_samples(spec, idx, o["T_world_obj"], motion):
            op.Set(usd_matrix(T), float(frame))
        prim = xf.GetPrim()
        references.append((prim_path, f"{rel_models}/{model_usd_name(obj_id)}"))
        for name, value, vtype in (("obj_id", obj_id, Sdf.ValueTypeNames.Int),
                                   ("scene_index", idx, Sdf.ValueTypeNames.Int),
                                   ("asset_key", str(o["asset_key"]), Sdf.ValueTypeNames.String),
                                   ("scale", float(o.get("diameter", o.get("scale"))), Sdf.ValueTypeNames.Double)):
            prim.CreateAttribute(f"fpsynth:{name}", vtype, custom=True).Set(value)
        so = spec_objects[idx]
        mat = _preview_material(stage, f"/World/Looks/object_{idx:04d}", so["base_color"], so["roughness"],
                                so["metallic"])
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)

    if spec.get("sequence"):
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(float(max(int(spec["sequence"]["frames"]) - 1, 0)))
    UsdGeom.Scope.Define(stage, "/World/Cameras")
    cams = read_json(scene_dir / SCENE_CAMERA, SCENE_CAMERA)
    sizes = [(int(c["width"]), int(c["height"])) for c in spec["cameras"]]
    for key in sorted(cams, key=int):
        vid = int(key)
        K, T_world_cam, _ = parse_camera(scene_dir, cams[key], vid)
        w, h = sizes[vid] if vid < len(sizes) else sizes[-1]
        _add_camera(stage, f"/World/Cameras/view_{vid:06d}", K, w, h, T_world_cam)

    UsdGeom.Scope.Define(stage, "/World/Lights")
    for i, light in enumerate(spec["lights"]):
        _add_light(stage, f"/World/Lights/light_{i}", light)
    _add_dome(stage, "/World/Dome", spec["dome"])
    # references are authored on the layer after the stage is gone, so writing never opens the models
    del stage
    for prim_path, asset in references:
        layer.GetPrimAtPath(Sdf.Path(prim_path)).referenceList.prependedItems.append(Sdf.Reference(asset))
    return _export(layer, scene_dir / SCENE_USD)


def _motion_samples(spec: Mapping[str, Any], index: int, T_settled: Any,
                    motion: Sequence[Any] | None) -> list[tuple[int, np.ndarray]]:
    """(frame, T_world_obj) per frame when object ``index`` is a sequence's moving object, else [].

    ``motion`` applied about the object's own centre, as the Blender executor applies it: rotation about world
    axes, then the lift.
    """
    seq = spec.get("sequence")
    if not seq or motion is None or int(seq.get("moving_object", -1)) != index:
        return []
    T0 = np.asarray(T_settled, dtype=np.float64)
    out = []
    for frame, M in enumerate(motion):
        M = np.asarray(M, dtype=np.float64)
        T = T0.copy()
        T[:3, :3] = M[:3, :3] @ T0[:3, :3]
        T[:3, 3] = T0[:3, 3] + M[:3, 3]
        out.append((frame, T))
    return out


def _add_platform(stage, p: Mapping[str, Any]) -> None:
    from pxr import Gf, Sdf, UsdGeom, UsdShade

    UsdGeom.Xform.Define(stage, "/World/Platform")
    top = UsdGeom.Cube.Define(stage, "/World/Platform/Top")
    top.CreateSizeAttr(1.0)
    top.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -p["thickness"] / 2))
    top.AddScaleOp().Set(Gf.Vec3f(p["size"], p["size"], p["thickness"]))
    mat = _preview_material(stage, "/World/Looks/platform", p["base_color"], p["roughness"], 0.0)
    UsdShade.MaterialBindingAPI.Apply(top.GetPrim()).Bind(mat)
    prim = top.GetPrim()
    prim.CreateAttribute("fpsynth:texture_kind", Sdf.ValueTypeNames.String, custom=True).Set(p["texture_kind"])
    prim.CreateAttribute("fpsynth:color_2", Sdf.ValueTypeNames.Color3f, custom=True).Set(Gf.Vec3f(*p["color_2"]))
    # the invisible walls of the simulation, same boxes as datagen.blender.build.build_platform
    UsdGeom.Scope.Define(stage, "/World/Platform/Walls")
    t, h, half, s = max(0.1, p["thickness"]), p["wall_height"], p["size"] / 2, p["size"]
    for i, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        size = (t, s + 2 * t, h + p["thickness"]) if dx else (s + 2 * t, t, h + p["thickness"])
        wall = UsdGeom.Cube.Define(stage, f"/World/Platform/Walls/wall_{i}")
        wall.CreateSizeAttr(1.0)
        wall.CreatePurposeAttr(UsdGeom.Tokens.guide)
        wall.AddTranslateOp().Set(Gf.Vec3d(dx * (half + t / 2), dy * (half + t / 2), (h - p["thickness"]) / 2))
        wall.AddScaleOp().Set(Gf.Vec3f(*size))


def camera_aperture(K: Any, width: int, height: int) -> dict[str, float]:
    """USD camera attributes (mm) that reproduce OpenCV intrinsics ``K`` on a ``width`` x ``height`` image."""
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pixel = APERTURE_MM / width  # mm per pixel along x
    focal = fx * pixel
    return {"focalLength": focal, "horizontalAperture": APERTURE_MM, "verticalAperture": height * focal / fy,
            "horizontalApertureOffset": (cx - (width / 2 - 0.5)) * pixel,
            "verticalApertureOffset": (height / 2 - 0.5 - cy) * focal / fy + 0.0}


def intrinsics_from_aperture(attrs: Mapping[str, float], width: int, height: int) -> np.ndarray:
    """Inverse of :func:`camera_aperture`: the OpenCV ``K`` (3, 3) of USD camera attributes."""
    focal = attrs["focalLength"]
    fx = focal * width / attrs["horizontalAperture"]
    fy = focal * height / attrs["verticalAperture"]
    cx = width / 2 - 0.5 + attrs["horizontalApertureOffset"] * width / attrs["horizontalAperture"]
    cy = height / 2 - 0.5 - attrs["verticalApertureOffset"] * height / attrs["verticalAperture"]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _add_camera(stage, path: str, K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray) -> None:
    from pxr import Gf, Sdf, UsdGeom

    cam = UsdGeom.Camera.Define(stage, path)
    cam.AddTransformOp().Set(usd_matrix(np.asarray(T_world_cam) @ CV_TO_USD_CAM))
    for name, value in camera_aperture(K, width, height).items():
        cam.GetPrim().GetAttribute(name).Set(float(value))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*_CLIP))
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    prim = cam.GetPrim()
    prim.CreateAttribute("fpsynth:K", Sdf.ValueTypeNames.Matrix3d, custom=True).Set(Gf.Matrix3d(K.tolist()))
    prim.CreateAttribute("fpsynth:resolution", Sdf.ValueTypeNames.Int2, custom=True).Set(Gf.Vec2i(width, height))


def _aim_at_origin(position) -> np.ndarray:
    """Transform of a USD light at ``position`` whose -z axis (its emission direction) points at the origin."""
    return look_at(np.asarray(position, float), np.zeros(3)) @ CV_TO_USD_CAM


def _add_light(stage, path: str, light: Mapping[str, Any]) -> None:
    from pxr import Sdf, UsdLux

    kind, power, size = light["kind"], float(light["power"]), float(light["size"])
    if kind == "area":
        lux = UsdLux.DiskLight.Define(stage, path)
        lux.CreateRadiusAttr(size / 2)
        intensity = power / (math.pi * math.pi * (size / 2) ** 2)
    elif kind in ("point", "spot"):
        lux = UsdLux.SphereLight.Define(stage, path)
        lux.CreateRadiusAttr(size)
        intensity = power / (4 * math.pi ** 2 * size ** 2)
        if kind == "spot":
            shaping = UsdLux.ShapingAPI.Apply(lux.GetPrim())
            shaping.CreateShapingConeAngleAttr(math.degrees(float(light["spot_angle"])) / 2)
            shaping.CreateShapingConeSoftnessAttr(0.3)
    else:
        raise ValueError(f"light kind must be point, area or spot, got {kind!r}")
    lux.CreateIntensityAttr(float(intensity))
    lux.CreateEnableColorTemperatureAttr(True)
    lux.CreateColorTemperatureAttr(float(light["color_temperature"]))
    lux.AddTransformOp().Set(usd_matrix(_aim_at_origin(light["position"])))
    lux.GetPrim().CreateAttribute("fpsynth:power_w", Sdf.ValueTypeNames.Double, custom=True).Set(power)
    lux.GetPrim().CreateAttribute("fpsynth:kind", Sdf.ValueTypeNames.String, custom=True).Set(kind)


def _add_dome(stage, path: str, dome: Mapping[str, Any]) -> None:
    from pxr import Gf, Sdf, UsdLux

    lux = UsdLux.DomeLight.Define(stage, path)
    # a dome's texture has its pole on +y: rotate it onto +z, then about z by the scene's dome rotation
    lux.AddRotateZOp().Set(math.degrees(float(dome["rotation_z"])))
    lux.AddRotateXOp().Set(90.0)
    prim = lux.GetPrim()
    if dome.get("hdr_path"):
        lux.CreateTextureFileAttr(str(dome["hdr_path"]))
        lux.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
        lux.CreateIntensityAttr(float(dome["strength"]))
    else:
        lux.CreateColorAttr(Gf.Vec3f(0.45, 0.6, 0.9))  # the procedural sky, as a constant
        lux.CreateIntensityAttr(float(dome["strength"]))
        for k in ("sun_elevation", "sun_rotation", "air_density", "dust_density"):
            prim.CreateAttribute(f"fpsynth:{k}", Sdf.ValueTypeNames.Double, custom=True).Set(float(dome[k]))
    prim.CreateAttribute("fpsynth:strength", Sdf.ValueTypeNames.Double, custom=True).Set(float(dome["strength"]))


def retarget_model_references(usd_path: str | os.PathLike, obj_id_map: Mapping[int, int],
                               scene_id: int | None = None) -> Path:
    """Rewrite a ``scene.usda`` after obj_ids (and the scene id) were renumbered, as a dataset merge does:
    every object prim's model reference and ``fpsynth:obj_id`` follow ``obj_id_map`` (old -> new), and
    ``scene_id`` (when given) replaces the recorded scene id. Edits the layer only (the referenced models
    are not opened); the file is replaced atomically. Returns the path."""
    _require_usd()
    from pxr import Sdf

    usd_path = Path(usd_path)
    layer = Sdf.Layer.OpenAsAnonymous(str(usd_path))
    if layer is None:
        raise ValueError(f"{usd_path}: cannot open as a USD layer")
    objects = layer.GetPrimAtPath(Sdf.Path("/World/Objects"))
    if objects is None:
        raise ValueError(f"{usd_path}: no /World/Objects prim (not a scene written by dataset.usd)")
    for prim in objects.nameChildren:
        attr = prim.attributes.get("fpsynth:obj_id")
        if attr is None:
            raise ValueError(f"{usd_path}: {prim.path} lacks fpsynth:obj_id")
        old = int(attr.default)
        if old not in obj_id_map:
            raise KeyError(f"{usd_path}: obj_id {old} of {prim.path} is not in the obj_id map")
        new = int(obj_id_map[old])
        attr.default = new
        refs = [Sdf.Reference(r.assetPath.replace(model_usd_name(old), model_usd_name(new)), r.primPath,
                              r.layerOffset) for r in prim.referenceList.prependedItems]
        prim.referenceList.prependedItems.clear()
        for r in refs:
            prim.referenceList.prependedItems.append(r)
    if scene_id is not None:
        world = layer.GetPrimAtPath(Sdf.Path("/World"))
        data = dict(world.customData)
        data["fpsynth"] = dict(data.get("fpsynth", {}), scene_id=int(scene_id))
        world.customData = data
    return _export(layer, usd_path)
