"""Scene assembly: the evaluated depsgraph's meshes, materials, lights and world read into a
:class:`Scene`, and which objects are baked."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ...core.materials.textures import Textures, triangle_mean
from ...core.model.errors import InputError
from ...core.model.scene import TERMINATOR_OFFSET, ObjectInfo, Scene
from ...core.pipeline.validate import clamped_colors, require_light
from .lights import lights_from_rows, read_light
from .materials import MaterialInfo, TextureRef, image_pixels, is_srgb_bytes, material_info
from .mesh import (
    corner_normals,
    finite_rows,
    loop_uvs,
    mesh_geometry,
    surface_area,
    to_world,
    uv_area,
    world_normals,
)
from .uvs import UV_LAYER, grown_resolution, object_resolution
from .world import world_color

NON_MESH_SURFACES = {"CURVE", "SURFACE", "FONT", "META"}
# read_scene's progress share for its objects; the texture means take the rest (truck_town:
# 0.6 s of objects, 3.4 s of texture means)
READ_OBJECTS_SHARE = 0.2


@dataclass
class ReadObject:
    """One entry of :attr:`Scene.objects`, with the Blender object it came from.

    Attributes
    ----------
    name : str
        Same as ``ObjectInfo.name``.
    object : bpy.types.Object
        The original (not evaluated) object.
    bake : bool
    triangles : int
        Number of triangles this entry contributed to the scene.
    instance : bool
        True for a depsgraph instance (collection, particle or geometry-nodes instance).
    """

    name: str
    object: object
    bake: bool
    triangles: int
    instance: bool = False


@dataclass
class ReadInfo:
    """What :func:`read_scene` learnt besides the :class:`Scene` itself."""

    objects: list[ReadObject] = field(default_factory=list)
    lights: int = 0
    """Number of Blender light instances read into :attr:`Scene.lights`."""
    warnings: list[str] = field(default_factory=list)

    def baked(self) -> dict[int, ReadObject]:
        """Scene object index -> entry, for the objects that get a lightmap."""
        return {i: o for i, o in enumerate(self.objects) if o.bake}


def _object_materials(obj_eval) -> list:
    mats = [slot.material for slot in obj_eval.material_slots]
    if not mats:
        mats = list(obj_eval.data.materials)
    return mats


def _instance_name(inst) -> str:
    """Name of a depsgraph instance: ``<instancer>/<object>#<random id>``."""
    parent = inst.parent.name if inst.parent is not None else "?"
    return f"{parent}/{inst.object.original.name}#{inst.random_id & 0xFFFFFFFF:08x}"


def default_bake_objects(view_layer) -> list:
    """Visible local mesh objects of ``view_layer`` with ``object.radiosity.include`` set.

    Objects linked from a library (see :func:`linked_mesh_objects`) are left out: they occlude
    and reflect but cannot get a Lightmap UV layer.
    """
    out = []
    for obj in view_layer.objects:
        settings = getattr(obj, "radiosity", None)
        include = True if settings is None else bool(settings.include)
        if (obj.type == "MESH" and include and obj.visible_get(view_layer=view_layer)
                and not is_linked(obj)):
            out.append(obj)
    return out


def linked_mesh_objects(view_layer) -> list:
    """Visible mesh objects of ``view_layer`` that come from a library (not baked by default)."""
    return [o for o in view_layer.objects
            if o.type == "MESH" and o.visible_get(view_layer=view_layer) and is_linked(o)]


def is_linked(obj) -> bool:
    """True if ``obj`` or its mesh comes from a library (its Lightmap UVs cannot be written)."""
    data = getattr(obj, "data", None)
    return obj.library is not None or (
        data is not None
        and (data.library is not None or getattr(data, "override_library", None) is not None)
    )


def read_scene(
    depsgraph, bake_objects=None, props=None, sizing=None, threads: int = 1, check=None
) -> tuple[Scene, ReadInfo]:
    """Read the evaluated depsgraph into a :class:`Scene`.

    Modifiers are applied, instances expanded (``depsgraph.object_instances``) and world
    matrices applied; a negative-determinant matrix swaps two corners so front faces stay
    front. Every visible mesh occludes and reflects; only the (original, non-instanced)
    objects of ``bake_objects`` get ``ObjectInfo.bake = True``, with their "Lightmap" UVs.
    Every visible light instance becomes a row of ``Scene.lights`` (:func:`read_light`) and a
    constant Background the ``Scene.world_color`` (:func:`world_color`). Materials are read by
    :func:`material_info`; image textures on the diffuse colour become ``Scene.textures`` (one
    pixel array per distinct image, corner UVs from the UV layer the node names or the active
    render layer of each evaluated mesh), and ``Scene.albedo`` then holds each triangle's mean.

    Parameters
    ----------
    depsgraph : bpy.types.Depsgraph
        Evaluated after :func:`ensure_lightmap_uvs` (call ``depsgraph.update()`` in between).
    bake_objects : iterable of bpy.types.Object, optional
        Default: :func:`default_bake_objects` of the depsgraph's view layer.
    props : scene.radiosity, optional
        Resolution settings; default the depsgraph scene's ``radiosity``.
    threads : int
        Blocks of texture lookups evaluated at once (the triangles' mean albedo).
    sizing : LightmapSizing, optional
        Texel density and cap of the objects sized by area (:func:`lightmap_sizing`);
        default ``props.texels_per_meter`` and no cap.
    check : callable, optional
        ``check(fraction)`` as the read goes: the objects, instance by instance, up to
        :data:`READ_OBJECTS_SHARE`, then the triangles' texture means (most of a textured
        scene's read: 3.4 s of 4.2 s on truck_town).

    Returns
    -------
    scene : Scene
    info : ReadInfo
    """
    if props is None:
        props = depsgraph.scene.radiosity
    if bake_objects is None:
        bake_objects = default_bake_objects(depsgraph.view_layer)
    wanted = {o.original.as_pointer(): o.original for o in bake_objects}
    if not wanted:
        raise InputError("nothing to bake: no visible mesh object has 'Bake Lightmap' enabled")
    reader = _SceneReader(wanted, props, sizing)
    n_instances = sum(1 for _ in depsgraph.object_instances) if check is not None else 0
    for count, inst in enumerate(depsgraph.object_instances):
        if check is not None:
            check(READ_OBJECTS_SHARE * count / max(n_instances, 1))
        reader.instance(inst)
    return reader.finish(depsgraph, threads, check)


class _Parts:
    """Per-triangle arrays of the objects read so far, one list of parts per name."""

    def __init__(self):
        self.parts: dict[str, list] = {}

    def add(self, **arrays) -> None:
        for name, a in arrays.items():
            self.parts.setdefault(name, []).append(a)

    def cat(self, name: str) -> np.ndarray:
        return np.concatenate(self.parts[name])


@dataclass
class _MaterialTables:
    """Per material slot of an object: what :func:`material_info` read, as rows to index by
    each triangle's slot."""

    albedo: np.ndarray  # (slots, 3) the colour (the offset a texture's lookup adds to)
    emission: np.ndarray  # (slots, 3)
    scale: np.ndarray  # (slots, 3) the texture's scale (0: none)
    passed: np.ndarray  # (slots, 3) the albedo light is passed on with, and its scale
    passed_scale: np.ndarray
    texture: np.ndarray  # (slots,) index into the reader's texture refs, -1: none


class _SceneReader:
    """:func:`read_scene`'s state over the depsgraph's instances: the caches of meshes,
    materials and texture UVs, the objects' parts, the lights' rows; :meth:`instance`
    reads one instance, :meth:`finish` assembles the :class:`Scene`."""

    def __init__(self, wanted: dict, props, sizing):
        self.wanted, self.props, self.sizing = wanted, props, sizing
        self.info = ReadInfo()
        self.materials: dict[int, MaterialInfo] = {}
        self.meshes: dict[int, tuple] = {}
        self.uv_areas: dict[int, float] = {}
        self.texture_index: dict[tuple, int] = {}  # TextureRef.key() -> index into texture_refs
        self.texture_refs: list[TextureRef] = []
        self.tex_uvs: dict[tuple, np.ndarray | None] = {}
        self.objects: list[ObjectInfo] = []
        self.seen_bake: set[int] = set()
        self.light_rows: list[dict] = []
        self.light_names: list[str] = []
        self.parts = _Parts()
        self.ignored = 0

    def instance(self, inst) -> None:
        """Read one depsgraph instance: a light, a mesh, or nothing."""
        ob = inst.object
        if ob.type == "LIGHT":
            if inst.show_self:
                self._light(inst)
            return
        if ob.type in NON_MESH_SURFACES and inst.show_self:
            self.ignored += 1
        if ob.type == "MESH" and inst.show_self:
            self._mesh(inst)

    def _light(self, inst) -> None:
        ob = inst.object
        name = _instance_name(inst) if inst.is_instance else ob.original.name
        row, warnings = read_light(ob, inst.matrix_world.copy(), name)
        self.info.warnings.extend(warnings)
        if row is not None:
            self.light_rows.append(row)
            self.light_names.append(name)

    def _mesh(self, inst) -> None:
        ob, info = inst.object, self.info
        is_instance = bool(inst.is_instance)
        original = ob.original
        bake = (not is_instance) and original.as_pointer() in self.wanted
        mesh = ob.data
        key = mesh.as_pointer()
        if key not in self.meshes:
            self.meshes[key] = mesh_geometry(mesh) + (loop_uvs(mesh, UV_LAYER),
                                                      corner_normals(mesh))
        co, tri_v, tri_l, tri_m, loop_uv, corner_n = self.meshes[key]
        matrix = inst.matrix_world.copy()
        name = _instance_name(inst) if is_instance else original.name
        if bake:
            self.seen_bake.add(original.as_pointer())
        n = len(tri_v)
        if n == 0:
            if bake:
                info.warnings.append(f"object '{name}' has no faces after its modifiers: skipped")
            return
        world = to_world(co, matrix)[tri_v]  # (n, 3, 3)
        finite = finite_rows(world)
        if not finite.all():
            bad = int(n - finite.sum())
            info.warnings.append(
                f"object '{name}': {bad} of its {n} triangles have NaN or infinite coordinates"
                + (": skipped" if bad < n else ": the object is skipped")
            )
            world, tri_l, tri_m = world[finite], tri_l[finite], tri_m[finite]
            n = len(world)
            if n == 0:
                return
        uvs = (self._lightmap_uvs(name, original, loop_uv, tri_l) if bake
               else np.zeros((n, 3, 2)))
        if corner_n is not None:
            shading = world_normals(corner_n[tri_l], matrix)
        else:  # (flat: each corner the face's normal, filled in by the bake)
            shading = np.zeros((n, 3, 3))
        tables = self._material_tables(ob)
        slot = np.clip(tri_m, 0, len(tables.albedo) - 1)
        tri_tex = tables.texture[slot]
        tex_uv = self._texture_uvs(name, mesh, key, tri_tex, tri_l)
        if np.linalg.det(np.array(matrix, dtype=np.float64)[:3, :3]) < 0:
            # (a mirroring matrix: two corners swap so front faces stay front)
            world, uvs = world[:, (0, 2, 1)], uvs[:, (0, 2, 1)]
            shading, tex_uv = shading[:, (0, 2, 1)], tex_uv[:, (0, 2, 1)]
        self._add_object(name, original, bake, is_instance, world)
        self.parts.add(
            triangles=world, albedo=tables.albedo[slot], passed=tables.passed[slot],
            passed_scale=tables.passed_scale[slot], emission=tables.emission[slot],
            object_index=np.full(n, len(self.objects) - 1, dtype=np.int64), uvs=uvs,
            scale=tables.scale[slot], texture=tri_tex, tex_uv=tex_uv, normals=shading)

    def _lightmap_uvs(self, name, original, loop_uv, tri_l) -> np.ndarray:
        """(n, 3, 2) a baked object's Lightmap UVs; warns when its modifiers repeat faces
        onto the same texels."""
        if loop_uv is None:
            raise InputError(
                f"object '{name}' has no '{UV_LAYER}' UV layer after its modifiers "
                "(a modifier removed it?)"
            )
        uvs = loop_uv[tri_l]
        base = original.data
        if base.as_pointer() not in self.uv_areas:
            _, _, base_l, _ = mesh_geometry(base)
            base_uv = loop_uvs(base, UV_LAYER)
            self.uv_areas[base.as_pointer()] = (
                uv_area(base_uv[base_l]) if base_uv is not None else 0.0
            )
        if uv_area(uvs) > 1.05 * self.uv_areas[base.as_pointer()] + 1e-9:
            self.info.warnings.append(
                f"object '{name}': its modifiers repeat faces (Array, Mirror, ...) that "
                f"share lightmap texels; apply those modifiers for a correct lightmap"
            )
        return uvs

    def _material_tables(self, ob) -> _MaterialTables:
        mats = _object_materials(ob)
        n_slots = max(len(mats), 1)
        t = _MaterialTables(
            albedo=np.empty((n_slots, 3)), emission=np.empty((n_slots, 3)),
            scale=np.zeros((n_slots, 3)), passed=np.empty((n_slots, 3)),
            passed_scale=np.zeros((n_slots, 3)), texture=np.full(n_slots, -1, dtype=np.int64))
        for k, mat in enumerate(mats or [None]):
            mkey = mat.original.as_pointer() if mat is not None else 0
            if mkey not in self.materials:
                self.materials[mkey] = material_info(mat)
                if self.materials[mkey].warning:
                    self.info.warnings.append(self.materials[mkey].warning)
            m_info = self.materials[mkey]
            t.albedo[k], t.emission[k] = m_info.offset, m_info.emission
            t.passed[k], t.passed_scale[k] = m_info.passed_on()
            if m_info.texture is not None:
                tkey = m_info.texture.key()
                if tkey not in self.texture_index:
                    self.texture_index[tkey] = len(self.texture_refs)
                    self.texture_refs.append(m_info.texture)
                t.texture[k] = self.texture_index[tkey]
                t.scale[k] = m_info.scale
        return t

    def _texture_uvs(self, name, mesh, key, tri_tex, tri_l) -> np.ndarray:
        """(n, 3, 2) each triangle's corners in its texture (the UV map its image node
        names, or the active render one), mapped by the node's transform."""
        tex_uv = np.zeros((len(tri_tex), 3, 2))
        for t in np.unique(tri_tex[tri_tex >= 0]):
            ref = self.texture_refs[t]
            layer_name = ref.uv_map or next(
                (u.name for u in mesh.uv_layers if u.active_render), "")
            ukey = (key, layer_name)
            if ukey not in self.tex_uvs:
                self.tex_uvs[ukey] = loop_uvs(mesh, layer_name) if layer_name else None
                if self.tex_uvs[ukey] is None:
                    self.info.warnings.append(
                        f"object '{name}' has no UV map '{layer_name or '(active render)'}' for "
                        f"image '{ref.image.name}': the texture is read at UV (0, 0), as Cycles "
                        "does"
                    )
            loop_tex_uv = self.tex_uvs[ukey]
            sel = tri_tex == t
            if loop_tex_uv is not None:
                tex_uv[sel] = ref.apply(loop_tex_uv[tri_l[sel]])
            else:
                tex_uv[sel] = ref.apply(np.zeros((int(sel.sum()), 3, 2)))
        return tex_uv

    def _add_object(self, name, original, bake, is_instance, world) -> None:
        if bake:
            area = surface_area(world)
            res = max(object_resolution(original, self.props, area, self.sizing),
                      grown_resolution(getattr(original, "data", None)))
            self.objects.append(ObjectInfo(
                name=name, bake=True, resolution=(res, res),
                terminator=float(getattr(original, "shadow_terminator_geometry_offset",
                                         TERMINATOR_OFFSET))))
        else:
            self.objects.append(ObjectInfo(name=name, bake=False, resolution=(1, 1)))
        self.info.objects.append(ReadObject(name, original, bake, len(world), is_instance))

    def finish(self, depsgraph, threads: int, check) -> tuple[Scene, ReadInfo]:
        """The checks over all objects, the lights, the world and the textures' means, and
        the :class:`Scene`."""
        info, objects, parts = self.info, self.objects, self.parts
        missing = [o.name for p, o in self.wanted.items() if p not in self.seen_bake]
        if missing:
            raise InputError(
                f"object '{missing[0]}' is not visible in the view layer, so it cannot be baked"
            )
        if not any(o.bake for o in objects):
            raise InputError("nothing to bake: the objects to bake have no faces")
        if self.ignored:
            info.warnings.append(
                f"{self.ignored} curve, surface, text or metaball objects ignored (convert "
                "them to meshes to bake them or let them occlude)"
            )
        lights = lights_from_rows(self.light_rows, self.light_names)
        info.lights = len(lights)
        world, warning = world_color(depsgraph.scene, depsgraph.view_layer)
        if warning:
            info.warnings.append(warning)
        object_index = parts.cat("object_index")
        albedo, emission = clamped_colors(parts.cat("albedo"), parts.cat("emission"),
                                          object_index, [o.name for o in objects],
                                          info.warnings)
        require_light(emission, bool(len(lights) and (lights.color > 0).any()), world)
        # the albedo light is passed on with (a Principled BSDF's specular layer adds to it)
        passed = np.clip(np.nan_to_num(parts.cat("passed")), 0.0, 1.0)
        if check is not None:
            check(READ_OBJECTS_SHARE)
        textures = None
        if self.texture_refs:
            textures = self._textures(albedo)
            # code that ignores the textures still gets each triangle's mean colour, and the
            # mean of what it passes on (the same lookups under its own offset and scale)
            albedo, passed = triangle_mean(
                textures, fallback=albedo, threads=threads,
                check=None if check is None else (
                    lambda f: check(READ_OBJECTS_SHARE + (1.0 - READ_OBJECTS_SHARE) * f)),
                also=[(passed, parts.cat("passed_scale"), passed)])
            passed = np.clip(passed, 0.0, 1.0)
        scene = Scene(
            triangles=parts.cat("triangles"),
            albedo=albedo,
            emission=emission,
            object_index=object_index,
            uvs=parts.cat("uvs"),
            objects=objects,
            world_color=world,
            lights=lights,
            warnings=list(info.warnings),
            textures=textures,
            shading_normals=parts.cat("normals"),
            passed_on=passed,
        )
        return scene, info

    def _textures(self, albedo) -> Textures:
        """The image textures read (one pixel array per distinct image), each triangle's."""
        refs, parts = self.texture_refs, self.parts
        pixels: dict[int, np.ndarray] = {}
        for ref in refs:
            ptr = ref.image.as_pointer()
            if ptr not in pixels:
                pixels[ptr] = image_pixels(ref.image, decode=False)
        return Textures(
            images=[pixels[r.image.as_pointer()] for r in refs],
            tri_texture=parts.cat("texture"),
            tri_uv=parts.cat("tex_uv"),
            wrap=np.array([r.wrap for r in refs], dtype=np.int64),
            interpolation=np.array([r.interpolation for r in refs], dtype=np.int64),
            tri_scale=parts.cat("scale"),
            tri_offset=albedo,
            srgb=np.array([is_srgb_bytes(r.image) for r in refs], dtype=bool),
        )
