"""Build a Blender scene from a :class:`~datagen.scene_spec.SceneSpec`: platform, walls, objects, lights, dome.

Every function takes plain spec data and returns Blender objects; nothing here decides anything random.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assets.decompose import read_convex_parts
from datagen.blender import require_bpy
from datagen.blender.mesh_store import MeshStore, file_stamp
from datagen.collision_hulls import convex_volume, mesh_volume, support_hull
from datagen.scene_spec import DomeSpec, LightSpec, ObjectSpec, PlatformSpec

bpy = require_bpy()
from mathutils import Matrix, Quaternion, Vector  # noqa: E402  (part of bpy)


@dataclass
class BuiltObject:
    """A scene object in Blender: the rendered mesh and its (hidden) collision children."""

    index: int
    spec: ObjectSpec
    obj: "bpy.types.Object"
    colliders: list = field(default_factory=list)
    textured: bool = False


def reset_scene() -> None:
    """An empty scene (factory settings, no startup file), metres."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 1.0


def _principled(mat):
    mat.use_nodes = True
    return next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")


def _new_material(name: str):
    return bpy.data.materials.new(name)


def _set_principled(bsdf, color=None, roughness=None, metallic=None, specular=None) -> None:
    if color is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    if roughness is not None:
        bsdf.inputs["Roughness"].default_value = roughness
    if metallic is not None:
        bsdf.inputs["Metallic"].default_value = metallic
    if specular is not None:
        bsdf.inputs["Specular IOR Level"].default_value = specular


def _box(name: str, size: tuple[float, float, float], location: tuple[float, float, float]):
    mesh = bpy.data.meshes.new(name)
    bm_verts = [(sx, sy, sz) for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)]
    verts = [(x * size[0], y * size[1], z * size[2]) for x, y, z in bm_verts]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    return obj


def _add_rigid_body(obj, kind: str, shape: str, friction: float = 0.6, restitution: float = 0.0,
                    mass: float = 1.0, margin: float = 0.0005) -> None:
    scene = bpy.context.scene
    if scene.rigidbody_world is None:
        with bpy.context.temp_override(scene=scene):
            bpy.ops.rigidbody.world_add()
    world = scene.rigidbody_world
    if world.collection is None:
        world.collection = bpy.data.collections.new("RigidBodyWorld")
    world.collection.objects.link(obj)
    rb = obj.rigid_body
    rb.type = kind
    rb.collision_shape = shape
    rb.friction = friction
    rb.restitution = restitution
    rb.use_margin = True
    rb.collision_margin = margin
    if kind == "ACTIVE":
        rb.mass = mass
        # Blender exposes no rolling friction: damping stops balls and cans rolling for ever
        rb.linear_damping = 0.2
        rb.angular_damping = 0.6


def build_platform(spec: PlatformSpec, margin: float) -> list:
    """The visible platform (top at z = 0) and four invisible passive walls. Returns the wall objects."""
    plat = _box("platform", (spec.size, spec.size, spec.thickness), (0.0, 0.0, -spec.thickness / 2))
    plat.data.materials.append(_platform_material(spec))
    _add_rigid_body(plat, "PASSIVE", "BOX", friction=0.8, margin=margin)
    walls = []
    t = max(0.1, spec.thickness)
    h = spec.wall_height
    half = spec.size / 2
    for i, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        size = (t, spec.size + 2 * t, h + spec.thickness) if dx else (spec.size + 2 * t, t, h + spec.thickness)
        loc = (dx * (half + t / 2), dy * (half + t / 2), (h - spec.thickness) / 2)
        wall = _box(f"wall_{i}", size, loc)
        wall.hide_render = True
        _add_rigid_body(wall, "PASSIVE", "BOX", friction=0.5, margin=margin)
        walls.append(wall)
    return walls


def _platform_material(spec: PlatformSpec):
    mat = _new_material("platform")
    bsdf = _principled(mat)
    _set_principled(bsdf, roughness=spec.roughness, specular=0.5)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    coord = nodes.new("ShaderNodeTexCoord")
    tex = nodes.new({"noise": "ShaderNodeTexNoise", "checker": "ShaderNodeTexChecker", "wave": "ShaderNodeTexWave",
                     "voronoi": "ShaderNodeTexVoronoi"}[spec.texture_kind])
    tex.inputs["Scale"].default_value = spec.texture_scale
    links.new(coord.outputs["Object"], tex.inputs["Vector"])
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (*spec.base_color, 1.0)
    ramp.color_ramp.elements[1].color = (*spec.color_2, 1.0)
    fac = tex.outputs["Fac"] if "Fac" in tex.outputs else tex.outputs[0]
    if spec.texture_kind == "voronoi":
        fac = tex.outputs["Distance"]
    links.new(fac, ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


class AssetMeshes:
    """Blender mesh data of a scene's assets, made once and shared by every object that uses it.

    One mesh per (file, diameter): the unit-diameter OBJ scaled to metres, so objects of the same obj_id (an
    asset at one size) share their rendered mesh and their collision hulls; materials are per object (slot
    link ``OBJECT``), so sharing changes no object's look. Files are imported into a scratch scene that holds
    nothing else: an operator re-evaluates the whole view layer it runs in, which made importing into the
    filling scene quadratic in the number of objects (docs/performance.md, "Importing into a scratch scene").

    With a :class:`~datagen.blender.mesh_store.MeshStore` (a serving worker's), :meth:`preload` appends the
    unit meshes earlier scenes imported and :meth:`keep` stores the ones this scene imported (the scaled copies
    are made per scene: an asset recurs from scene to scene far more often than one of its sizes does).
    """

    def __init__(self, store: MeshStore | None = None):
        self._scratch = bpy.data.scenes.new("fpsynth_import")
        self._store = store
        self._unit: dict[Path, object] = {}
        self._visual: dict[tuple[Path, float], object] = {}
        self._hulls: dict[tuple[Path, float], list] = {}
        self._support: dict[tuple[Path, float, int], tuple[object, float]] = {}
        self._imported: dict[tuple, list] = {}  # store key -> [unit mesh] imported in this scene

    def preload(self, files: list[Path]) -> None:
        """Append from the store the unit meshes of the visual ``files`` that earlier scenes imported (nothing
        without a store; a file that is missing is left to fail where the scene builds its object)."""
        if self._store is None:
            return
        keys = {}
        for path in files:
            try:
                keys[("unit", *file_stamp(path))] = Path(path)
            except OSError:
                continue
        for key, found in self._store.load(keys).items():
            self._unit[keys[key]] = found[0]

    def keep(self) -> None:
        """Store the unit meshes this scene imported (with a store), for the scenes after it."""
        if self._store is None or not self._imported:
            return
        made, self._imported = self._imported, {}
        try:
            self._store.save(made)
        except (OSError, RuntimeError) as exc:  # only later scenes' speed depends on it
            print(f"fpsynth: meshes not stored for later scenes ({type(exc).__name__}: {exc})", flush=True)

    def visual(self, path: Path, diameter: float):
        """The rendered mesh of ``path`` at ``diameter`` metres (a Blender mesh with at least one material slot)."""
        key = (Path(path), float(diameter))
        if key not in self._visual:
            mesh = self._unit_mesh(key[0]).copy()
            mesh.transform(Matrix.Diagonal((diameter, diameter, diameter, 1.0)))
            mesh.update()
            self._visual[key] = mesh
        return self._visual[key]

    def hulls(self, path: Path, diameter: float) -> list[tuple[object, float]]:
        """(mesh, volume m^3) of each convex part of ``path`` (an OBJ with one ``o`` object per hull) at
        ``diameter`` metres."""
        key = (Path(path), float(diameter))
        if key not in self._hulls:
            out = []
            for i, (v, f) in enumerate(_convex_parts(key[0])):
                v = v * diameter
                out.append((_triangle_mesh(f"hull_{i:03d}", v, f), convex_volume(v, f)))
            if not out:
                raise RuntimeError(f"{path} holds no convex part")
            self._hulls[key] = out
        return self._hulls[key]

    def support_hull(self, path: Path, diameter: float, subdivisions: int) -> tuple[object, float] | None:
        """(mesh, margin m) of the collider that stands in for the convex hull of the rendered mesh of ``path`` at
        ``diameter`` metres (:func:`support_hull`); None for a flat mesh."""
        key = (Path(path), float(diameter), int(subdivisions))
        if key not in self._support:
            unit = self._unit_mesh(key[0])
            stamp = (*file_stamp(key[0]), key[2])
            if stamp not in _SUPPORT_HULLS:
                v = np.empty(len(unit.vertices) * 3, dtype=np.float32)
                unit.vertices.foreach_get("co", v)
                _SUPPORT_HULLS[stamp] = support_hull(v.reshape(-1, 3).astype(np.float64), key[2])
            if _SUPPORT_HULLS[stamp] is None:
                self._support[key] = None
                return None
            points, faces, reach = _SUPPORT_HULLS[stamp]
            self._support[key] = (_triangle_mesh("support_hull", points * diameter, faces), reach * diameter)
        return self._support[key]

    def volume(self, path: Path, diameter: float) -> float:
        """Volume (m^3) of the rendered mesh of ``path`` at ``diameter`` metres: enclosed when it is closed, its
        convex hull's otherwise; found once per worker, file version and diameter (from the scaled mesh itself,
        so that an object's mass is the same to the last bit whether it is found or remembered)."""
        key = (*file_stamp(path), float(diameter))
        if key not in _VOLUMES:
            _VOLUMES[key] = mesh_volume(*_mesh_arrays(self.visual(path, diameter)))
        return _VOLUMES[key]

    def _unit_mesh(self, path: Path):
        if path not in self._unit:
            objs = _import_obj(path, self._scratch)
            if len(objs) > 1:  # several objects in one OBJ: join into one mesh
                with bpy.context.temp_override(scene=self._scratch, active_object=objs[0],
                                               selected_editable_objects=objs):
                    bpy.ops.object.join()
            mesh = objs[0].data
            if not mesh.materials:
                mesh.materials.append(None)  # one slot, filled per object
            bpy.data.objects.remove(objs[0], do_unlink=True)
            self._unit[path] = mesh
            if self._store is not None:
                self._imported[("unit", *file_stamp(path))] = [mesh]
        return self._unit[path]


_SUPPORT_HULLS: dict[tuple, tuple[np.ndarray, np.ndarray, float] | None] = {}
"""A serving worker's :func:`support_hull` of each unit-diameter mesh (by file version and subdivisions)."""
_VOLUMES: dict[tuple, float] = {}
"""A serving worker's :meth:`AssetMeshes.volume` of each mesh (by file version and diameter)."""


def _convex_parts(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`read_convex_parts` of ``path``, parsed once per process and file version (a serving worker reads the
    same assets in scene after scene)."""
    st = Path(path).stat()
    return _parsed_convex_parts(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=2048)
def _parsed_convex_parts(path: str, mtime_ns: int, size: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return read_convex_parts(Path(path))


def _triangle_mesh(name: str, vertices: np.ndarray, faces: np.ndarray):
    """A Blender mesh of the triangles ``faces`` (F, 3) over ``vertices`` (V, 3), set in bulk: the mesh
    ``from_pydata`` makes of them (float32 coordinates, the same polygons and edges), without its Python tuples
    and its face-by-face flat shading (collision hulls are never rendered)."""
    mesh = bpy.data.meshes.new(name)
    n = len(faces)
    mesh.vertices.add(len(vertices))
    mesh.loops.add(3 * n)
    mesh.polygons.add(n)
    mesh.vertices.foreach_set("co", np.ascontiguousarray(vertices, dtype=np.float32).ravel())
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n, 3, dtype=np.int32))
    mesh.polygons.foreach_set("vertices", np.ascontiguousarray(faces, dtype=np.int32).ravel())
    mesh.update(calc_edges=True)
    return mesh


def _import_obj(path: Path, scene) -> list:
    """Import an OBJ with its own axes (z up, no conversion) into ``scene``; returns the new objects."""
    before = set(bpy.data.objects)
    with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0],
                                   collection=scene.collection):
        bpy.ops.wm.obj_import(filepath=str(path), forward_axis="Y", up_axis="Z", use_split_objects=True,
                              use_split_groups=False, validate_meshes=True)
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not new:
        raise RuntimeError(f"Blender imported no mesh from {path}")
    return new


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (T, 3)) of a Blender mesh, read in bulk."""
    mesh.calc_loop_triangles()
    v = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", v)
    t = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", t)
    return v.reshape(-1, 3), t.reshape(-1, 3)


def build_object(index: int, spec: ObjectSpec, visual: Path, convex_parts: Path | None, margin: float,
                 meshes: AssetMeshes, hull_subdivisions: int = 0) -> BuiltObject:
    """One object at its size (``spec.diameter`` times the unit-diameter mesh) and drop pose, with its material
    and rigid body; mesh data comes from ``meshes`` (shared with every object of the same file and size).

    A convex object (no ``convex_parts``) collides as the convex hull of its mesh, or with ``hull_subdivisions``
    > 0 as the :func:`support_hull` of those subdivisions, grown by its reach (one collider child)."""
    mesh = meshes.visual(visual, spec.diameter)
    obj = bpy.data.objects.new(f"obj_{index:03d}", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    obj.pass_index = index + 1
    textured = _style_object(obj, spec)
    built = BuiltObject(index=index, spec=spec, obj=obj, textured=textured)
    if convex_parts is not None:
        hulls = meshes.hulls(convex_parts, spec.diameter)
        total_volume = sum(v for _, v in hulls)
        mass = max(1e-3, spec.density * total_volume)
        for i, (hull_mesh, volume) in enumerate(hulls):
            _add_collider(obj, f"obj_{index:03d}_hull_{i:03d}", hull_mesh, spec,
                          mass * volume / max(total_volume, 1e-12), margin, built)
        _add_rigid_body(obj, "ACTIVE", "COMPOUND", spec.friction, spec.restitution, mass=mass, margin=margin)
    else:
        mass = max(1e-3, spec.density * meshes.volume(visual, spec.diameter))
        support = meshes.support_hull(visual, spec.diameter, hull_subdivisions) if hull_subdivisions > 0 else None
        if support is not None:
            _add_collider(obj, f"obj_{index:03d}_hull_000", support[0], spec, mass, margin + support[1], built)
        _add_rigid_body(obj, "ACTIVE", "COMPOUND" if support is not None else "CONVEX_HULL", spec.friction,
                        spec.restitution, mass=mass, margin=margin)
    obj.location = spec.position
    obj.rotation_quaternion = Quaternion(spec.quaternion)
    return built


def _add_collider(obj, name: str, hull_mesh, spec: ObjectSpec, mass: float, margin: float, built: BuiltObject) -> None:
    """A hidden convex-hull child of ``obj`` (a part of its compound collision shape)."""
    h = bpy.data.objects.new(name, hull_mesh)
    bpy.context.scene.collection.objects.link(h)
    h.hide_render = True
    h.parent = obj
    _add_rigid_body(h, "ACTIVE", "CONVEX_HULL", spec.friction, spec.restitution, mass=mass, margin=margin)
    built.colliders.append(h)


def _style_object(obj, spec: ObjectSpec) -> bool:
    """Randomised PBR parameters; keep the asset's image texture or vertex colours when it has them. Returns whether
    it has either."""
    shared = obj.data.materials[0]  # the mesh's own (imported) material, shared by every object of the mesh
    textured = False
    if shared is not None and shared.use_nodes:
        textured = any(n.type == "TEX_IMAGE" and n.image is not None for n in shared.node_tree.nodes)
    if textured:  # the textured material, copied per object (other slots keep the mesh's)
        mat = shared.copy()
        mat.name = f"mat_{obj.name}"
        slots = obj.material_slots[:1]
    else:
        mat = _new_material(f"mat_{obj.name}")
        _set_principled(_principled(mat), color=spec.base_color)
        colors = obj.data.color_attributes
        if len(colors):  # a vertex-coloured model (a BOP dataset's, e.g. LINEMOD's): its own colours
            attr = mat.node_tree.nodes.new("ShaderNodeVertexColor")
            attr.layer_name = colors[0].name
            mat.node_tree.links.new(attr.outputs["Color"], _principled(mat).inputs["Base Color"])
            textured = True
        slots = obj.material_slots
    for slot in slots:  # linked to the object, so objects sharing a mesh keep their own look
        slot.link = "OBJECT"
        slot.material = mat
    bsdf = _principled(mat)
    _set_principled(bsdf, roughness=spec.roughness, metallic=spec.metallic, specular=spec.specular)
    bsdf.inputs["Alpha"].default_value = 1.0
    return textured


def _kelvin(light, temperature: float) -> None:
    light.use_temperature = True
    light.temperature = temperature
    light.color = (1.0, 1.0, 1.0)


def build_light(i: int, spec: LightSpec):
    """A point, area or spot light aimed at the platform centre."""
    light = bpy.data.lights.new(f"light_{i}", spec.kind.upper())
    light.energy = spec.power
    _kelvin(light, spec.color_temperature)
    if spec.kind == "area":
        light.shape = "DISK"
        light.size = spec.size
    else:
        light.shadow_soft_size = spec.size
    if spec.kind == "spot":
        light.spot_size = spec.spot_angle
        light.spot_blend = 0.3
    obj = bpy.data.objects.new(f"light_{i}", light)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = spec.position
    direction = -Vector(spec.position).normalized()
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = direction.to_track_quat("-Z", "Y")
    return obj


def build_dome(spec: DomeSpec) -> None:
    """World background: an HDR environment map rotated about z, or Blender's procedural sky."""
    world = bpy.data.worlds.new("dome")
    bpy.context.scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    bg = next(n for n in nodes if n.type == "BACKGROUND")
    bg.inputs["Strength"].default_value = spec.strength
    if spec.hdr_path:
        tex = nodes.new("ShaderNodeTexEnvironment")
        tex.image = bpy.data.images.load(spec.hdr_path, check_existing=True)
        coord = nodes.new("ShaderNodeTexCoord")
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, spec.rotation_z)
        links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    else:
        tex = nodes.new("ShaderNodeTexSky")
        tex.sky_type = "MULTIPLE_SCATTERING"
        tex.sun_elevation = spec.sun_elevation
        tex.sun_rotation = spec.sun_rotation + spec.rotation_z
        tex.air_density = spec.air_density
        tex.aerosol_density = spec.dust_density
        # the physical sky is very bright: scale it to a range comparable with the lights
        bg.inputs["Strength"].default_value = spec.strength * 0.15
    links.new(tex.outputs["Color"], bg.inputs["Color"])
