"""The only crossing between bpy and numpy: lightmap UVs in, Scene out, images back in.

Everything that is read from or written to Blender data goes through bulk ``foreach_get`` /
``foreach_set`` here; loops run over objects and materials only, never over vertices or texels.
"""

from __future__ import annotations

import math
import os
import uuid
from dataclasses import dataclass, field
from types import SimpleNamespace

import bpy
import numpy as np

from ..core.materials.principled import diffuse_weight, specular_mean
from ..core.materials.textures import (
    CLIP,
    CLOSEST,
    EXTEND,
    LINEAR,
    MIRROR,
    REPEAT,
    Textures,
    srgb_to_linear,
    triangle_mean,
)
from ..core.model.types import (
    AREA,
    DISK,
    ELLIPSE,
    MAX_OBJECT_SHARE,
    POINT,
    RECTANGLE,
    SPOT,
    SQUARE,
    SUN,
    TERMINATOR_OFFSET,
    BakeResult,
    InputError,
    Lights,
    ObjectInfo,
    RadiosityError,
    Scene,
)

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.output import atlas as _atlas
from ..core.output import encode as _encode
from . import paths

UV_LAYER = "Lightmap"
UV_MARK = "radiosity_baker_uv"
"""Mesh custom property marking a "Lightmap" UV layer that Radiosity Baker created. Its value
is 1, or the lightmap side the layer was laid out for where the unwrap had to grow the
lightmap to fit the charts (every object using the mesh then gets that side)."""
MAX_GROWN_RESOLUTION = 4096
"""Largest side an object's lightmap grows to when its charts do not fit the size asked."""
IMAGE_MARK = "radiosity_baker"
"""Image custom property marking an image that Radiosity Baker created (and may replace)."""
IMAGE_PREFIX = "Lightmap_"
LINEAR_COLORSPACE = "Linear Rec.709"
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
PADDING = 4  # texels between charts from 128 x 128 up (bilinear and two mip levels)


def chart_padding(resolution: int) -> int:
    """Empty texels between charts: 4 (bilinear filtering plus two mip levels) for maps of
    128 texels and more, 2 (bilinear filtering) for smaller maps, which could not fit 4."""
    return PADDING if resolution >= 128 else 2
NON_MESH_SURFACES = {"CURVE", "SURFACE", "FONT", "META"}
# read_scene's progress share for its objects; the texture means take the rest (truck_town:
# 0.6 s of objects, 3.4 s of texture means)
READ_OBJECTS_SHARE = 0.2
MAX_UV_LAYERS = 8
"""Blender's limit of UV layers per mesh."""


def _core_uv():
    # Imported on first use so that registering the add-on does not load xatlas.
    from ..core.uv import unwrap as uv

    return uv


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


# --------------------------------------------------------------------------------------------
# bulk reads


def _mesh_geometry(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertex positions and loop triangles of ``mesh``.

    Returns
    -------
    co : (v, 3) float64
    tri_vertices : (t, 3) int64
    tri_loops : (t, 3) int64
    tri_material : (t,) int64
    """
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = mesh.loop_triangles
    n = len(tris)
    tri_vertices = np.empty(n * 3, dtype=np.int32)
    tri_loops = np.empty(n * 3, dtype=np.int32)
    tri_material = np.empty(n, dtype=np.int32)
    if n:
        tris.foreach_get("vertices", tri_vertices)
        tris.foreach_get("loops", tri_loops)
        tris.foreach_get("material_index", tri_material)
    return (
        co.reshape(-1, 3).astype(np.float64),
        tri_vertices.reshape(-1, 3).astype(np.int64),
        tri_loops.reshape(-1, 3).astype(np.int64),
        tri_material.astype(np.int64),
    )


def _loop_uvs(mesh, name: str = UV_LAYER) -> np.ndarray | None:
    """(n_loops, 2) float64 UVs of the layer ``name``, or None if the mesh has no such layer."""
    layer = mesh.uv_layers.get(name)
    if layer is None:
        return None
    buf = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    if len(buf):
        layer.uv.foreach_get("vector", buf)
    return buf.reshape(-1, 2).astype(np.float64)


def _corner_normals(mesh) -> np.ndarray | None:
    """(n_loops, 3) float64 shading normal of each face corner (smooth shading, sharp edges
    and custom normals as Cycles shades with them), or None if the mesh has no faces."""
    normals = getattr(mesh, "corner_normals", None)
    if normals is None or len(mesh.loops) == 0:
        return None
    buf = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    normals.foreach_get("vector", buf)
    return buf.reshape(-1, 3).astype(np.float64)


def _world_normals(normals: np.ndarray, matrix) -> np.ndarray:
    """Normals (..., 3) through the inverse transpose of ``matrix``'s 3 x 3 part, unit length
    (zero where the matrix is singular or the normal vanishes)."""
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)[:3, :3]
    try:
        inv = np.linalg.inv(m)
    except np.linalg.LinAlgError:
        return np.zeros_like(normals)
    out = normals @ inv
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(length > 1e-300, out / length, 0.0)
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def _uv_area(uvs: np.ndarray) -> float:
    """Total unsigned area of (t, 3, 2) UV triangles."""
    if len(uvs) == 0:
        return 0.0
    e1 = uvs[:, 1] - uvs[:, 0]
    e2 = uvs[:, 2] - uvs[:, 0]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def _to_world(co: np.ndarray, matrix) -> np.ndarray:
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf corners are dropped later
        return co @ m[:3, :3].T + m[:3, 3]


def _finite_rows(triangles: np.ndarray) -> np.ndarray:
    """(t,) bool: the (t, 3, k) triangles whose corners are all finite (no NaN or infinity)."""
    return np.isfinite(triangles).all(axis=tuple(range(1, triangles.ndim)))


def _area(triangles: np.ndarray) -> float:
    """Total area of the finite ones of (t, 3, 3) triangles."""
    triangles = triangles[_finite_rows(triangles)]
    if len(triangles) == 0:
        return 0.0
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return float(0.5 * np.linalg.norm(cross, axis=1).sum())


def world_area(obj, depsgraph) -> float:
    """World-space surface area of ``obj`` after its modifiers."""
    obj_eval = obj.evaluated_get(depsgraph)
    co, tri_v, _, _ = _mesh_geometry(obj_eval.data)
    return _area(_to_world(co, obj_eval.matrix_world)[tri_v])


@dataclass(frozen=True)
class LightmapSizing:
    """How the objects sized by area get their lightmaps (:func:`lightmap_sizing`).

    density : float
        Texels per metre.
    cap : int or None
        Largest side of one object's lightmap (automatic sizing), None for no cap.
    """

    density: float
    cap: int | None = None


def lightmap_sizing(objects, props, depsgraph) -> LightmapSizing | None:
    """Texel density and per-object cap for the objects sized by area; None for fixed sizes.

    - ``DENSITY``: ``props.texels_per_meter``, no cap.
    - ``AUTO``: ``props.texels_per_meter``, lowered so that all lightmaps together stay
      within ``props.texel_budget`` texels (:func:`core.uv.unwrap.budget_density`), an object taking
      more than ``MAX_OBJECT_SHARE`` of the budget only what the others leave (a ground skirt
      of square kilometres does not take the texels of the town on it); objects with a
      resolution override keep it and their texels count against the budget.
    - ``FIXED``: None.
    """
    if props.resolution_mode == "FIXED":
        return None
    density = float(props.texels_per_meter)
    if props.resolution_mode != "AUTO":
        return LightmapSizing(density)
    budget = float(props.texel_budget)
    areas = []
    for obj in objects:
        own = int(getattr(getattr(obj, "radiosity", None), "resolution", 0) or 0)
        if own > 0:
            budget -= own * own
        elif obj.type == "MESH":
            areas.append(world_area(obj, depsgraph))
    density, cap = _core_uv().budget_density(
        areas, budget, density, MAX_OBJECT_SHARE * float(props.texel_budget))
    side = None if not math.isfinite(cap) else max(16, 4 * int(math.sqrt(cap) // 4))
    return LightmapSizing(density, side)


def object_resolution(obj, props, area: float, sizing: LightmapSizing | None = None) -> int:
    """Lightmap width = height for ``obj``: its own override, the fixed size or the density one
    (at most ``sizing.cap``).

    Parameters
    ----------
    obj : bpy.types.Object
    props : scene.radiosity (or anything with ``resolution_mode``, ``resolution`` and
        ``texels_per_meter``)
    area : float
        World surface area of the evaluated object (m^2).
    sizing : LightmapSizing, optional
        :func:`lightmap_sizing`; default ``props.texels_per_meter`` and no cap.
    """
    own = int(getattr(getattr(obj, "radiosity", None), "resolution", 0) or 0)
    if own > 0:
        return own
    if props.resolution_mode == "FIXED":
        return int(props.resolution)
    if sizing is None:
        sizing = LightmapSizing(float(props.texels_per_meter))
    side = int(_core_uv().resolution_for_area(area, sizing.density))
    return side if sizing.cap is None else min(side, sizing.cap)


def grown_resolution(mesh) -> int:
    """Side the unwrap grew ``mesh``'s lightmap to (:data:`UV_MARK`), 0 if it did not grow."""
    mark = mesh.get(UV_MARK) if mesh is not None else None
    return int(mark) if isinstance(mark, int) and mark > 1 else 0


# --------------------------------------------------------------------------------------------
# lightmap UVs


def _check_editable(obj) -> None:
    mesh = obj.data
    if obj.mode == "EDIT" or mesh.is_editmode:
        raise InputError(f"object '{obj.name}' is in Edit Mode: leave Edit Mode before baking")
    if mesh.library is not None or getattr(mesh, "override_library", None) is not None:
        raise InputError(
            f"mesh '{mesh.name}' of object '{obj.name}' is linked from a library: make it local "
            "before baking (its Lightmap UVs cannot be written)"
        )


def ensure_lightmap_uvs(objects, props, depsgraph, sizing=None, check=None) -> list[str]:
    """Give every mesh of ``objects`` a "Lightmap" UV layer made by xatlas.

    Each original mesh datablock is unwrapped once (linked duplicates share it), at the largest
    resolution any of its objects asks for. The layer is added without touching the topology or
    the other UV layers, and the previously active and active-render layers stay so. A
    "Lightmap" layer that Radiosity Baker did not create is an :class:`InputError` unless
    ``props.reuse_uv`` is set, in which case it is used as it is.

    Parameters
    ----------
    objects : iterable of bpy.types.Object
        Original mesh objects to bake.
    props : scene.radiosity
    depsgraph : bpy.types.Depsgraph
        Evaluated state used for the world surface areas (texel density). After this call the
        caller must update it (``depsgraph.update()``) before reading the scene.
    sizing : LightmapSizing, optional
        :func:`lightmap_sizing`; default ``props.texels_per_meter`` and no cap.
    check : callable, optional
        ``check(fraction)`` before each mesh is unwrapped and once at the end, with the share
        of the meshes done (progress).

    Charts that do not fit the size asked grow the mesh's lightmap (up to
    :data:`MAX_GROWN_RESOLUTION`, with a warning naming the mesh and the size); the side is
    kept in :data:`UV_MARK` for :func:`read_scene`.

    Returns
    -------
    list of str
        Warnings of the unwrapper.
    """
    warnings: list[str] = []
    by_mesh: dict[int, list] = {}
    # every check before the first change, so a refused bake leaves no mesh modified
    for obj in objects:
        if obj.type != "MESH":
            raise InputError(f"object '{obj.name}' is a {obj.type.lower()}, not a mesh")
        _check_editable(obj)
        by_mesh.setdefault(obj.data.as_pointer(), []).append(obj)
    todo = []
    for users in by_mesh.values():
        mesh = users[0].data
        layer = mesh.uv_layers.get(UV_LAYER)
        if layer is not None and not mesh.get(UV_MARK):
            if getattr(props, "reuse_uv", False):
                continue
            raise InputError(
                f"mesh '{mesh.name}' already has a UV layer named '{UV_LAYER}' that Radiosity "
                "Baker did not create: rename it, or enable 'Reuse Existing Lightmap UVs'"
            )
        if layer is None and len(mesh.uv_layers) >= MAX_UV_LAYERS:
            raise InputError(
                f"mesh '{mesh.name}' has the maximum number of UV layers ({MAX_UV_LAYERS}): "
                f"remove one so a '{UV_LAYER}' layer can be added"
            )
        todo.append(users)

    for k, users in enumerate(todo):
        if check is not None:
            check(k / len(todo))
        mesh = users[0].data
        layer = mesh.uv_layers.get(UV_LAYER)
        resolution = max(
            object_resolution(o, props, world_area(o, depsgraph), sizing) for o in users
        )
        co, tri_v, tri_l, tri_mat = _mesh_geometry(mesh)
        n_loops = len(mesh.loops)
        if len(tri_v) == 0:
            continue  # nothing to unwrap; read_scene skips the object with a warning
        # Unwrap at the first user's scale so charts follow world-space texel density.
        positions = _to_world(co, users[0].matrix_world)
        # NaN / infinite corners: those triangles are left out (their loops get UV (0, 0));
        # read_scene skips them with a warning naming the object
        finite = np.isfinite(positions).all(axis=1)
        if not finite.all():
            keep = finite[tri_v].all(axis=1)
            tri_v, tri_l, tri_mat = tri_v[keep], tri_l[keep], tri_mat[keep]
            fill = positions[finite].min(axis=0) if finite.any() else np.zeros(3)
            positions = np.where(finite[:, None], positions, fill)
            if len(tri_v) == 0:
                continue
        # emissive faces get charts of their own, so filtering never blends their bright
        # texels into the surfaces around them
        slots = users[0].material_slots
        emissive = np.array(
            [bool((material_info(sl.material).emission > 0).any()) for sl in slots] or [False]
        )
        group = emissive[np.clip(tri_mat, 0, len(emissive) - 1)].astype(np.int64)
        try:
            unwrap = _core_uv().unwrap(
                positions, tri_v, tri_l, n_loops, resolution,
                padding=chart_padding(resolution), tri_group=group,
                max_resolution=max(MAX_GROWN_RESOLUTION, resolution),
                check=None if check is None else (
                    lambda f, k=k: check((k + f) / len(todo))),
            )
        except InputError as e:
            raise InputError(f"mesh '{mesh.name}': {e}") from None
        warnings.extend(f"{mesh.name}: {w}" for w in getattr(unwrap, "warnings", ()))
        loop_uvs = np.ascontiguousarray(unwrap.loop_uvs, dtype=np.float32).reshape(n_loops, 2)

        if layer is None:
            active_index = mesh.uv_layers.active_index
            render_name = next((u.name for u in mesh.uv_layers if u.active_render), None)
            had_layers = len(mesh.uv_layers) > 0
            layer = mesh.uv_layers.new(name=UV_LAYER, do_init=False)
            if layer is None:
                raise InputError(
                    f"mesh '{mesh.name}' has the maximum number of UV layers: remove one so a "
                    f"'{UV_LAYER}' layer can be added"
                )
            if had_layers:
                mesh.uv_layers.active_index = active_index
                if render_name is not None:
                    mesh.uv_layers[render_name].active_render = True
        grown = int(getattr(unwrap, "resolution", resolution) or resolution)
        mesh[UV_MARK] = grown if grown > resolution else 1
        if n_loops:
            layer.uv.foreach_set("vector", loop_uvs.ravel())
        mesh.update()
    if check is not None:
        check(1.0)
    return warnings


@dataclass
class _UVState:
    mesh: object
    had_layer: bool
    data: np.ndarray | None
    mark: object
    active_index: int
    render_name: str | None


def snapshot_lightmap_uvs(objects) -> list:
    """The "Lightmap" UV state of every local mesh of ``objects``, for
    :func:`restore_lightmap_uvs` (layer present or not, its UVs, our mark, active layers)."""
    out = []
    seen: set[int] = set()
    for obj in objects:
        mesh = getattr(obj, "data", None)
        if obj.type != "MESH" or mesh is None or mesh.library is not None:
            continue
        if mesh.as_pointer() in seen:
            continue
        seen.add(mesh.as_pointer())
        layer = mesh.uv_layers.get(UV_LAYER)
        data = None
        if layer is not None:
            data = np.empty(2 * len(mesh.loops), dtype=np.float32)
            if len(data):
                layer.uv.foreach_get("vector", data)
        render = next((u.name for u in mesh.uv_layers if u.active_render), None)
        out.append(_UVState(mesh, layer is not None, data, mesh.get(UV_MARK),
                            mesh.uv_layers.active_index, render))
    return out


def restore_lightmap_uvs(snapshot: list) -> None:
    """Put the "Lightmap" UV layers back as :func:`snapshot_lightmap_uvs` found them: layers
    added since are removed, the UVs of layers that existed are written back."""
    for st in snapshot:
        mesh = st.mesh
        layers = mesh.uv_layers
        layer = layers.get(UV_LAYER)
        if not st.had_layer:
            if layer is not None:
                layers.remove(layer)
        elif layer is not None and st.data is not None and len(st.data):
            layer.uv.foreach_set("vector", st.data)
        if st.mark is None:
            if UV_MARK in mesh:
                del mesh[UV_MARK]
        else:
            mesh[UV_MARK] = st.mark
        if len(layers):
            if 0 <= st.active_index < len(layers):
                layers.active_index = st.active_index
            if st.render_name is not None and st.render_name in layers:
                layers[st.render_name].active_render = True
        mesh.update()


# --------------------------------------------------------------------------------------------
# materials


def _socket_color(node, name: str) -> tuple[np.ndarray, bool]:
    sock = node.inputs.get(name)
    if sock is None:
        return np.zeros(3), False
    return np.array(sock.default_value[:3], dtype=np.float64), sock.is_linked


def _socket_float(node, name: str, default: float = 0.0) -> tuple[float, bool]:
    sock = node.inputs.get(name)
    if sock is None:
        return default, False
    return float(sock.default_value), sock.is_linked


def _surface_node(node_tree, output_type: str):
    """The node linked to the Surface input of the active output node (reroutes skipped)."""
    out = node_tree.get_output_node("CYCLES")
    if out is None or out.bl_idname != output_type:
        return None, "has no active output node"
    sock = out.inputs.get("Surface")
    if sock is None or not sock.is_linked:
        return None, "has nothing connected to its output's Surface"
    link = sock.links[0]
    node = link.from_node
    seen = 0
    while node.bl_idname == "NodeReroute" and seen < 64:
        if not node.inputs[0].is_linked:
            return None, "ends in an unconnected reroute"
        link = node.inputs[0].links[0]
        node = link.from_node
        seen += 1
    if link.is_muted or node.mute:
        return None, f"has a muted '{node.name}' node on its Surface"
    return node, None


def material_values(mat) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Diffuse albedo, emitted radiance L_e and an optional warning for one material.

    See :func:`material_info` for what is read. A textured albedo is given as its constant
    part plus the scaled mean of the whole image (the per-triangle means come from
    :func:`read_scene`).

    Returns
    -------
    albedo : (3,) float
    emission : (3,) float
    warning : str or None
    """
    m = material_info(mat)
    albedo = m.offset.copy()
    if m.texture is not None:
        pixels = _image_pixels(m.texture.image)
        albedo = np.clip(m.offset + m.scale * pixels.reshape(-1, 3).mean(axis=0), 0.0, 1.0)
    return albedo, m.emission, m.warning


@dataclass
class TextureRef:
    """An Image Texture node that gives (part of) a material's diffuse colour.

    Attributes
    ----------
    image : bpy.types.Image
    uv_map : str
        UV layer the node reads; "" means the mesh's active render UV layer.
    wrap : int
        ``core.materials.textures`` REPEAT, EXTEND, CLIP or MIRROR.
    interpolation : int
        ``core.materials.textures`` LINEAR or CLOSEST.
    """

    image: object
    uv_map: str
    wrap: int
    interpolation: int
    transform: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    """Affine map of the UVs before the lookup, rows ``(a, b, c)``: ``u' = a u + b v + c``
    (Mapping nodes between the UV source and the image; the identity without)."""

    def key(self) -> tuple:
        return (self.image.as_pointer(), self.uv_map, self.wrap, self.interpolation,
                self.transform)

    def apply(self, uv: np.ndarray) -> np.ndarray:
        """``uv`` (..., 2) through :attr:`transform`."""
        m = np.asarray(self.transform, dtype=np.float64)
        return uv @ m[:, :2].T + m[:, 2]


@dataclass
class MaterialInfo:
    """What one material contributes: albedo ``offset + scale * texture`` and emission.

    Attributes
    ----------
    offset : (3,) float
        Constant part of the albedo (the whole albedo without a texture).
    scale : (3,) float
        Factor of the texture (0 without one).
    texture : TextureRef or None
    emission : (3,) float
        Emitted radiance L_e.
    warning : str or None
    pass_offset, pass_scale : (3,) float or None
        The albedo the surface passes light on to others with, ``pass_offset + pass_scale x
        texture`` (a Principled BSDF: ``Base Color x (1 - E_mean) + E_mean``, its specular
        layer's reflection included, :func:`core.materials.principled.specular_mean`); None: the
        albedo.
    """

    offset: np.ndarray
    scale: np.ndarray
    texture: TextureRef | None
    emission: np.ndarray
    warning: str | None = None
    pass_offset: np.ndarray | None = None
    pass_scale: np.ndarray | None = None

    def passed_on(self) -> tuple[np.ndarray, np.ndarray]:
        """``(offset, scale)`` of the albedo the surface passes light on with."""
        if self.pass_offset is None:
            return self.offset, self.scale
        return self.pass_offset, self.pass_scale


class _Unsupported(Exception):
    """A node set-up the reader does not handle (the message says which)."""


_WRAPS = {"REPEAT": REPEAT, "EXTEND": EXTEND, "CLIP": CLIP, "MIRROR": MIRROR}
_LINEAR_SPACES = ("Non-Color", "Linear Rec.709", "Linear", "Raw", "Linear CIE-XYZ E",
                  "Linear CIE-XYZ D65", "Linear Rec.2020", "Linear FilmLight E-Gamut",
                  "Linear DCI-P3 D65")


@dataclass
class _Color:
    """A colour that is ``offset + scale * texture``."""

    offset: np.ndarray
    scale: np.ndarray
    texture: TextureRef | None = None

    @classmethod
    def const(cls, c) -> _Color:
        return cls(np.asarray(c, dtype=np.float64)[:3].copy(), np.zeros(3))

    def weighted(self, w) -> _Color:
        return _Color(self.offset * w, self.scale * w, self.texture)


def _add_colors(a: _Color, b: _Color, what: str) -> _Color:
    tex = a.texture or b.texture
    if a.texture is not None and b.texture is not None and a.texture.key() != b.texture.key():
        raise _Unsupported(f"combines two different image textures in its {what}")
    return _Color(a.offset + b.offset, a.scale + b.scale, tex)


def _mul_colors(a: _Color, b: _Color, what: str) -> _Color:
    if a.texture is not None and b.texture is not None:
        raise _Unsupported(f"multiplies two image textures in its {what}")
    return _Color(a.offset * b.offset, a.offset * b.scale + a.scale * b.offset,
                  a.texture or b.texture)


def _from_node(sock, what: str):
    """The node and output socket linked into ``sock`` (reroutes followed)."""
    link = sock.links[0]
    node = link.from_node
    seen = 0
    while node.bl_idname == "NodeReroute" and seen < 64:
        if link.is_muted or not node.inputs[0].is_linked:
            return None, None
        link = node.inputs[0].links[0]
        node = link.from_node
        seen += 1
    if link.is_muted or node.mute:
        raise _Unsupported(f"has a muted link or node on its {what}")
    return node, link.from_socket


def _input(node, identifier: str):
    return next((s for s in node.inputs if s.identifier == identifier and s.enabled), None)


def _factor(node, sock, what: str) -> float:
    if sock is None:
        return 0.5
    if sock.is_linked:
        raise _Unsupported(f"has a linked Factor on the '{node.name}' node of its {what}")
    return float(np.clip(float(sock.default_value), 0.0, 1.0))


def _image_texture(node, out_sock, what: str) -> _Color:
    if out_sock.identifier != "Color":
        raise _Unsupported(f"uses the {out_sock.name} output of '{node.name}' on its {what}")
    image = node.image
    if image is None:
        raise _Unsupported(f"has an Image Texture '{node.name}' without an image on its {what}")
    if image.source not in ("FILE", "GENERATED"):
        raise _Unsupported(f"has a {image.source.lower()} image '{image.name}' on its {what} "
                           "(only single images are supported)")
    if node.projection != "FLAT":
        raise _Unsupported(f"uses {node.projection.lower()} projection on '{node.name}'")
    w, h = image.size
    if w * h == 0:
        raise _Unsupported(f"has an image '{image.name}' without pixels (missing file?) on "
                           f"its {what}")
    uv_map, affine = _uv_source(node.inputs.get("Vector"), node, what)
    interp = CLOSEST if node.interpolation == "Closest" else LINEAR
    # UVs are (u, v, 0): only the first two columns and the translation act on them
    transform = tuple(tuple(float(x) for x in row) for row in affine[:2][:, [0, 1, 3]])
    return _Color(np.zeros(3), np.ones(3),
                  TextureRef(image, uv_map, _WRAPS.get(node.extension, REPEAT), interp,
                             transform))


def _mapping_affine(node, what: str) -> np.ndarray:
    """(3, 4) affine map ``out = M @ (x, y, z, 1)`` of a Mapping node (Cycles' formulas:
    Point ``R (s v) + t``, Texture ``R^T (v - t) / s``, Vector ``R (s v)``)."""
    from mathutils import Euler  # noqa: PLC0415 - bpy's own module

    kind = node.vector_type
    if kind == "NORMAL":
        raise _Unsupported(f"uses a Normal-type Mapping node '{node.name}' on its {what}")
    values = {}
    for name in ("Location", "Rotation", "Scale"):
        sock = _input(node, name)
        if sock is None:
            values[name] = np.zeros(3) if name != "Scale" else np.ones(3)
            continue
        if sock.is_linked:
            raise _Unsupported(f"has a linked {name} on the Mapping node '{node.name}' of its "
                               f"{what}")
        values[name] = np.array(sock.default_value[:3], dtype=np.float64)
    rot = np.array(Euler(values["Rotation"], "XYZ").to_matrix(), dtype=np.float64)
    scale, loc = values["Scale"], values["Location"]
    m = np.zeros((3, 4))
    if kind == "POINT":
        m[:, :3] = rot * scale[None, :]
        m[:, 3] = loc
    elif kind == "VECTOR":
        m[:, :3] = rot * scale[None, :]
    else:  # TEXTURE: the inverse of POINT (Cycles' safe division: 0 where a scale is 0)
        inv_s = np.divide(1.0, scale, out=np.zeros(3), where=scale != 0)
        m[:, :3] = inv_s[:, None] * rot.T
        m[:, 3] = -m[:, :3] @ loc
    return m


def _uv_source(sock, node, what: str, depth: int = 0) -> tuple[str, np.ndarray]:
    """The UV layer an image's Vector input reads and the affine map applied to it on the
    way: ``(uv_map, (3, 4) M)`` with the texture looked up at ``M @ (u, v, 0, 1)`` ("" = the
    mesh's active render UV layer). Nothing linked, a UV Map node or Texture Coordinate > UV,
    through any chain of Mapping nodes (Point, Texture, Vector; constant settings)."""
    identity = np.eye(3, 4)
    if sock is None or not sock.is_linked:
        if depth == 0:  # an image's own Vector: the default UVs
            return "", identity
        # a Mapping node's unlinked Vector is the constant it holds
        m = np.zeros((3, 4))
        m[:, 3] = np.array(sock.default_value[:3], dtype=np.float64) if sock else 0.0
        return "", m
    if depth > 16:
        raise _Unsupported(f"has too long a chain of Mapping nodes on its {what}")
    src, src_sock = _from_node(sock, what)
    if src is None:
        return "", identity
    if src.bl_idname == "ShaderNodeUVMap":
        return str(src.uv_map), identity
    if src.bl_idname == "ShaderNodeTexCoord" and src_sock.identifier == "UV":
        return "", identity
    if src.bl_idname == "ShaderNodeMapping":
        uv_map, inner = _uv_source(_input(src, "Vector"), src, what, depth + 1)
        outer = _mapping_affine(src, what)
        inner4 = np.vstack([inner, [0.0, 0.0, 0.0, 1.0]])
        return uv_map, outer @ inner4
    raise _Unsupported(
        f"feeds the Vector of '{node.name}' from a '{src.name}' ({src.bl_idname}) node "
        "(only UV Map, Texture Coordinate > UV and Mapping nodes)"
    )


def _color_input(sock, what: str, depth: int = 0) -> _Color:
    """The colour fed into ``sock``: constant, an Image Texture, or a Mix / Multiply of those."""
    if sock is None:
        return _Color.const(np.zeros(3))
    if not sock.is_linked:
        return _Color.const(sock.default_value)
    if depth > 16:
        raise _Unsupported(f"has too deep a node chain on its {what}")
    node, out = _from_node(sock, what)
    if node is None:
        return _Color.const(sock.default_value)
    kind = node.bl_idname
    if kind == "ShaderNodeTexImage":
        return _image_texture(node, out, what)
    if kind == "ShaderNodeRGB":
        return _Color.const(out.default_value)
    if kind in ("ShaderNodeMix", "ShaderNodeMixRGB"):
        if kind == "ShaderNodeMix":
            if node.data_type != "RGBA":
                raise _Unsupported(f"mixes {node.data_type.lower()} values on its {what}")
            f = _factor(node, _input(node, "Factor_Float"), what)
            a = _color_input(_input(node, "A_Color"), what, depth + 1)
            b = _color_input(_input(node, "B_Color"), what, depth + 1)
        else:
            f = _factor(node, node.inputs.get("Fac"), what)
            a = _color_input(node.inputs.get("Color1"), what, depth + 1)
            b = _color_input(node.inputs.get("Color2"), what, depth + 1)
        if node.blend_type == "MIX":
            return _add_colors(a.weighted(1.0 - f), b.weighted(f), what)
        if node.blend_type == "MULTIPLY":
            return _add_colors(a.weighted(1.0 - f), _mul_colors(a, b, what).weighted(f), what)
        raise _Unsupported(f"uses a '{node.blend_type.title()}' colour mix on its {what} "
                           "(only Mix and Multiply)")
    raise _Unsupported(f"has a '{node.name}' ({kind}) node on its {what}, which is not supported")


def _const_input(node, name: str, default: float | None = None):
    sock = node.inputs.get(name)
    if sock is None:
        return np.zeros(3) if default is None else default
    if sock.is_linked:
        raise _Unsupported(f"has a node link (e.g. a texture) on {name}, not supported")
    if default is None:
        return np.array(sock.default_value[:3], dtype=np.float64)
    return float(sock.default_value)


def _closure(node, mat_name: str, notes: list,
             depth: int = 0) -> tuple[_Color, _Color, np.ndarray]:
    """Albedo, the albedo light is passed on with (:class:`MaterialInfo`) and emission of
    the shader ``node`` (Add and Mix Shaders are followed)."""
    if depth > 16:
        raise _Unsupported("has too deep a shader tree")
    kind = node.bl_idname
    if kind == "ShaderNodeBsdfPrincipled":
        base = _color_input(node.inputs.get("Base Color"), "Base Color")
        emission = _const_input(node, "Emission Color") * _const_input(
            node, "Emission Strength", 0.0)
        metallic = _const_input(node, "Metallic", 0.0)
        transmission = _const_input(node, "Transmission Weight", 0.0)
        if metallic > 0 or transmission > 0:
            notes.append("is metallic or transmissive: baked as a diffuse surface with its "
                         "Base Color")
        # the diffuse lobe keeps what the specular layer does not reflect
        # (core.materials.principled)
        layer = {}
        for name, default in (("Roughness", 0.5), ("IOR", 1.5), ("Specular IOR Level", 0.5)):
            sock = node.inputs.get(name)
            layer[name] = default if sock is None else float(sock.default_value)
            if sock is not None and sock.is_linked:
                notes.append(f"has a node link on {name}: its specular layer is taken at the "
                             f"socket's own value {layer[name]:.3g}")
        params = (layer["Roughness"], layer["IOR"], layer["Specular IOR Level"])
        weight = float(diffuse_weight(*params))
        # what it passes on: the diffuse lobe's hemispherical share and the specular layer's
        # reflection, both as diffuse light (core.materials.principled)
        e_mean = float(specular_mean(*params))
        passed = _add_colors(base.weighted(1.0 - e_mean), _Color.const(np.full(3, e_mean)),
                             "Principled BSDF")
        return base.weighted(weight), passed, emission
    if kind == "ShaderNodeBsdfDiffuse":
        color = _color_input(node.inputs.get("Color"), "Diffuse Color")
        return color, color, np.zeros(3)
    if kind == "ShaderNodeEmission":
        emission = _const_input(node, "Color") * _const_input(node, "Strength", 1.0)
        return _Color.const(np.zeros(3)), _Color.const(np.zeros(3)), emission
    if kind in ("ShaderNodeAddShader", "ShaderNodeMixShader"):
        if kind == "ShaderNodeMixShader":
            f = _factor(node, node.inputs[0], "Mix Shader")
            weights, socks = (1.0 - f, f), (node.inputs[1], node.inputs[2])
        else:
            weights, socks = (1.0, 1.0), (node.inputs[0], node.inputs[1])
        albedo, passed, emission = _Color.const(np.zeros(3)), _Color.const(np.zeros(3)), np.zeros(3)
        for w, sock in zip(weights, socks, strict=True):
            if not sock.is_linked or w == 0:
                continue  # an empty shader socket adds nothing
            child, _ = _from_node(sock, f"'{node.name}'")
            if child is None:
                continue
            a, t, e = _closure(child, mat_name, notes, depth + 1)
            albedo = _add_colors(albedo, a.weighted(w), "shaders")
            passed = _add_colors(passed, t.weighted(w), "shaders")
            emission = emission + w * e
        return albedo, passed, emission
    raise _Unsupported(f"uses a '{node.name}' ({kind}) shader, which is not supported")


def material_info(mat) -> MaterialInfo:
    """Albedo (constant + scaled image texture), emission and warnings of one material.

    Supported: Principled BSDF (Base Color times the diffuse weight its specular layer leaves,
    :func:`core.materials.principled.diffuse_weight` of its Roughness, IOR and Specular IOR Level;
    Emission Color x Emission Strength), Diffuse BSDF
    (Color), Emission (Color x Strength, albedo 0), and Add / Mix Shaders (constant factor) of
    those (Mix: ``(1 - f)`` of its first shader plus ``f`` of its second). A colour input may
    be a constant, an RGB node, an Image Texture (flat projection, its Vector from nothing,
    a UV Map node or Texture Coordinate > UV, through any Point / Texture / Vector Mapping
    nodes with constant settings), or a Mix Color / MixRGB node (Mix or Multiply,
    constant factor) of those with at most one image. Anything else falls back to the
    viewport Display Color without emission, with a warning naming the material. No material:
    0.8 grey.
    """
    zero = np.zeros(3)
    if mat is None:
        return MaterialInfo(np.array(DEFAULT_ALBEDO), zero, None, zero.copy())
    fallback = np.array(mat.diffuse_color[:3], dtype=np.float64)
    if mat.node_tree is None:
        return MaterialInfo(fallback, zero, None, zero.copy())

    def fall(reason: str) -> MaterialInfo:
        return MaterialInfo(fallback, zero, None, zero.copy(), (
            f"material '{mat.name}' {reason}: using its viewport Display Color as albedo "
            "(no emission)"
        ))

    node, reason = _surface_node(mat.node_tree, "ShaderNodeOutputMaterial")
    if node is None:
        return fall(reason)
    notes: list[str] = []
    try:
        albedo, passed, emission = _closure(node, mat.name, notes)
    except _Unsupported as e:
        return fall(str(e))
    tex = albedo.texture
    if tex is not None:
        if not tex.image.is_float:
            space = tex.image.colorspace_settings.name
            if space != "sRGB" and space not in _LINEAR_SPACES:
                notes.append(f"has image '{tex.image.name}' in colour space '{space}': read as "
                             "sRGB")
    scale = albedo.scale if tex is not None else zero.copy()
    warning = None
    if notes:
        warning = f"material '{mat.name}' " + "; ".join(dict.fromkeys(notes))
    return MaterialInfo(albedo.offset, scale, tex, np.asarray(emission, dtype=np.float64),
                        warning, passed.offset,
                        passed.scale if tex is not None else zero.copy())


def _is_srgb_bytes(image) -> bool:
    """Byte images that are not in a linear colour space: read as sRGB-encoded."""
    return not image.is_float and image.colorspace_settings.name not in _LINEAR_SPACES


def _image_pixels(image, decode: bool = True) -> np.ndarray:
    """(h, w, 3) float32 RGB of ``image`` (y = 0 the bottom row), linear unless ``decode`` is
    False and the image is an sRGB byte image (:func:`_is_srgb_bytes`: then as stored, for a
    lookup that decodes after interpolating, as Cycles does).

    Float images are linear in Blender's memory already (their file is converted on load and
    Cycles uses them as they are, whatever their colour space says); byte images are converted
    by their colour space: sRGB through the sRGB EOTF, linear ones and Non-Color as they are.
    Alpha is ignored.
    """
    w, h = (int(v) for v in image.size)
    ch = int(image.channels)
    buf = np.empty(w * h * ch, dtype=np.float32)
    if len(buf):
        image.pixels.foreach_get(buf)
    a = buf.reshape(h, w, ch)
    rgb = a[..., :3] if ch >= 3 else np.repeat(a[..., :1], 3, axis=2)
    if decode and _is_srgb_bytes(image):
        rgb = srgb_to_linear(rgb)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def world_color(scene, view_layer=None) -> tuple[np.ndarray, str | None]:
    """Uniform world radiance (Background Color x Strength) and an optional warning.

    Only a Background shader on the active World Output with constant (unlinked) Color and
    Strength is a uniform world; anything else (textures, sky, mixes, other shaders) is baked
    as black, with a warning. No world: black. A world without a node tree: its viewport
    colour (what Cycles renders then).

    Returns
    -------
    color : (3,) float
    warning : str or None
    """
    world = getattr(view_layer, "world_override", None) if view_layer is not None else None
    if world is None:
        world = scene.world if scene is not None else None
    black = np.zeros(3)
    if world is None:
        return black, None
    if world.node_tree is None:
        return np.array(world.color[:3], dtype=np.float64), None

    def fall(reason: str):
        return black, f"world '{world.name}' {reason}: the world is baked as black"

    node, reason = _surface_node(world.node_tree, "ShaderNodeOutputWorld")
    if node is None:
        return fall(reason)
    if node.bl_idname != "ShaderNodeBackground":
        return fall(f"uses a '{node.name}' ({node.bl_idname}) node, not a Background shader")
    color, color_linked = _socket_color(node, "Color")
    strength, strength_linked = _socket_float(node, "Strength", 1.0)
    if color_linked or strength_linked:
        return fall("has a node link (e.g. a texture or sky) on its Background, only a constant "
                    "colour is supported")
    value = color * strength
    visibility = getattr(world, "cycles_visibility", None)
    if value.any() and visibility is not None and not visibility.diffuse:
        return fall("is invisible to diffuse rays (Ray Visibility)")
    return value, None


# --------------------------------------------------------------------------------------------
# lights

_LIGHT_KINDS = {"POINT": POINT, "SPOT": SPOT, "SUN": SUN, "AREA": AREA}
_AREA_SHAPES = {"SQUARE": SQUARE, "RECTANGLE": RECTANGLE, "DISK": DISK, "ELLIPSE": ELLIPSE}
CYCLES_LIGHT_MAX_BOUNCES = 1024
"""Cycles' default per-light bounce limit (``light.cycles.max_bounces``)."""


def _unit(v: np.ndarray) -> tuple[np.ndarray, float]:
    n = float(np.linalg.norm(v))
    return (v / n if n > 0 else np.zeros(3)), n


def read_light(ob, matrix, name: str) -> tuple[dict | None, list[str]]:
    """One Blender light object instance in Cycles' units, or None if it gives no light.

    Power = colour [x blackbody colour] x energy x 2^exposure, as Cycles' ``sync_light``;
    ``Normalize`` off is converted exactly (Cycles then drops its 1 / area factor: the
    equivalent normalised power is multiplied by 4 pi r^2 (4 for r = 0) for point and spot
    lights, by the world area for area lights and by pi sin^2(angle / 2) for suns). Area light
    sizes scale with the object's world X / Y axes (as in Cycles); point and spot radii do not.

    Parameters
    ----------
    ob : bpy.types.Object
        Evaluated LIGHT object.
    matrix : 4 x 4 matrix
        World matrix of this instance.
    name : str

    Returns
    -------
    fields : dict or None
        One row of :class:`Lights` (``kind``, ``position``, ... ``cast_shadow``).
    warnings : list of str
    """
    light = ob.data
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(f"light '{name}' {text}")

    kind = _LIGHT_KINDS.get(light.type)
    if kind is None:
        warn(f"is a {light.type.lower()} light, which Cycles does not have: skipped")
        return None, warnings
    lcycles = getattr(light, "cycles", None)
    if kind == AREA and lcycles is not None and getattr(lcycles, "is_portal", False):
        return None, warnings  # portals guide world sampling, they do not emit
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)
    axis_u, len_u = _unit(m[:3, 0])
    axis_v, len_v = _unit(m[:3, 1])
    direction, len_w = _unit(-m[:3, 2])

    color = np.array(light.color[:3], dtype=np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color[:3], dtype=np.float64)
    power = float(light.energy) * 2.0 ** float(getattr(light, "exposure", 0.0))

    radius = 0.0
    spot_size = spot_blend = 0.0
    shape = SQUARE
    size = np.zeros(2)
    if kind in (POINT, SPOT):
        radius = float(light.shadow_soft_size)
        area = 4.0 * np.pi * radius**2 if radius > 0 else 4.0
        if kind == SPOT:
            spot_size = float(light.spot_size)
            spot_blend = float(light.spot_blend)
            lengths = np.array([len_u, len_v, len_w])
            if np.ptp(lengths) > 1e-4 * lengths.max():
                warn("is scaled non-uniformly, which makes Cycles' spot cone elliptical: baked "
                     "with a round cone")
    elif kind == SUN:
        radius = float(light.angle)
        half = 0.5 * radius
        area = np.pi * np.sin(half) ** 2 if half > 0 else 1.0
    else:
        shape = _AREA_SHAPES.get(light.shape, SQUARE)
        su = float(light.size)
        sv = su if shape in (SQUARE, DISK) else float(light.size_y)
        size = np.array([su * len_u, sv * len_v])
        area = float(size[0] * size[1]) * (np.pi / 4.0 if shape in (DISK, ELLIPSE) else 1.0)
        if area <= 0:
            return None, warnings  # Cycles: an area light of size zero gives no light
        if float(light.spread) < np.pi - 1e-6:
            warn(f"has a Spread of {np.degrees(light.spread):.0f} degrees: baked with 180 "
                 "degrees (a Lambertian emitter)")
    if not getattr(light, "normalize", True):
        power *= area
    color = color * power
    if not (np.isfinite(color).all() and (color != 0).any()):
        return None, warnings
    if not ob.visible_diffuse:
        warn("is invisible to diffuse rays (Object > Visibility > Ray Visibility > Diffuse), so "
             "Cycles does not let it light diffuse surfaces: skipped")
        return None, warnings

    if getattr(light, "use_nodes", False) and light.node_tree is not None:
        warn("uses shader nodes (Emission strength, textures, IES): they are ignored, the light "
             "is baked with its colour and power only")
    linking = getattr(ob, "light_linking", None)
    if linking is not None and (linking.receiver_collection is not None
                                or linking.blocker_collection is not None):
        warn("uses light or shadow linking, which is not supported: it lights and is blocked "
             "by everything")
    bounces = getattr(lcycles, "max_bounces", CYCLES_LIGHT_MAX_BOUNCES)
    if bounces < CYCLES_LIGHT_MAX_BOUNCES:
        warn(f"limits its light to {bounces} bounces in Cycles; it is baked with all bounces")
    row = dict(
        kind=kind,
        position=m[:3, 3].copy(),
        direction=direction,
        axis_u=axis_u,
        axis_v=axis_v,
        color=color,
        radius=radius,
        spot_size=spot_size,
        spot_blend=spot_blend,
        shape=shape,
        size=size,
        cast_shadow=bool(light.use_shadow),
        soft_falloff=bool(getattr(light, "use_soft_falloff", True)),
    )
    return row, warnings


def _lights_from_rows(rows: list[dict], names: list[str]) -> Lights:
    if not rows:
        return Lights.empty()
    arrays = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    for k in ("kind", "shape"):
        arrays[k] = arrays[k].astype(np.int64)
    arrays["cast_shadow"] = arrays["cast_shadow"].astype(bool)
    return Lights(name=list(names), **arrays)


# --------------------------------------------------------------------------------------------
# scene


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


def _clamp_colors(albedo, emission, object_index, objects, warnings):
    """Albedo into [0, 1] and emission to finite values >= 0, with one warning per object
    that names it and counts its triangles.

    Parameters
    ----------
    albedo : (n, 3) float
    emission : (n, 3) float
    object_index : (n,) int
    objects : list of ObjectInfo
    warnings : list of str
        Appended to.

    Returns
    -------
    albedo : (n, 3) float
    emission : (n, 3) float
    """
    bad_albedo = ~(np.isfinite(albedo) & (albedo >= 0.0) & (albedo <= 1.0)).all(axis=1)
    bad_emission = ~(np.isfinite(emission) & (emission >= 0.0)).all(axis=1)
    k = len(objects)
    for what, bad, fix in (
        ("a diffuse colour outside [0, 1]", bad_albedo, "clamped to [0, 1]"),
        ("a negative or non-finite emission", bad_emission, "clamped to 0"),
    ):
        if bad.any():
            counts = np.bincount(object_index[bad], minlength=k)
            for oi in np.flatnonzero(counts):
                warnings.append(
                    f"object '{objects[oi].name}': {int(counts[oi])} triangles have {what}: "
                    f"{fix}"
                )
    albedo = np.clip(np.nan_to_num(albedo, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    emission = np.where(np.isfinite(emission), np.maximum(emission, 0.0), 0.0)
    return albedo, emission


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

    info = ReadInfo()
    material_cache: dict[int, MaterialInfo] = {}
    mesh_cache: dict[int, tuple] = {}
    uv_area_cache: dict[int, float] = {}
    ignored = 0
    tri_parts, alb_parts, emi_parts, idx_parts, uv_parts = [], [], [], [], []
    pass_parts, pass_scale_parts = [], []
    scale_parts, tex_parts, tex_uv_parts, normal_parts = [], [], [], []
    texture_index: dict[tuple, int] = {}  # TextureRef.key() -> index into texture_refs
    texture_refs: list[TextureRef] = []
    tex_uv_cache: dict[tuple, np.ndarray | None] = {}
    objects: list[ObjectInfo] = []
    seen_bake: set[int] = set()
    light_rows: list[dict] = []
    light_names: list[str] = []

    n_instances = sum(1 for _ in depsgraph.object_instances) if check is not None else 0
    for count, inst in enumerate(depsgraph.object_instances):
        if check is not None:
            check(READ_OBJECTS_SHARE * count / max(n_instances, 1))
        ob = inst.object
        if ob.type == "LIGHT":
            if inst.show_self:
                name = _instance_name(inst) if inst.is_instance else ob.original.name
                row, warnings = read_light(ob, inst.matrix_world.copy(), name)
                info.warnings.extend(warnings)
                if row is not None:
                    light_rows.append(row)
                    light_names.append(name)
            continue
        if ob.type in NON_MESH_SURFACES and inst.show_self:
            ignored += 1
        if ob.type != "MESH" or not inst.show_self:
            continue
        is_instance = bool(inst.is_instance)
        original = ob.original
        bake = (not is_instance) and original.as_pointer() in wanted
        mesh = ob.data
        key = mesh.as_pointer()
        if key not in mesh_cache:
            mesh_cache[key] = _mesh_geometry(mesh) + (_loop_uvs(mesh), _corner_normals(mesh))
        co, tri_v, tri_l, tri_m, loop_uv, corner_n = mesh_cache[key]
        matrix = inst.matrix_world.copy()
        if is_instance:
            name = _instance_name(inst)
        else:
            name = original.name
        if bake:
            seen_bake.add(original.as_pointer())
        n = len(tri_v)
        if n == 0:
            if bake:
                info.warnings.append(f"object '{name}' has no faces after its modifiers: skipped")
            continue

        world = _to_world(co, matrix)[tri_v]  # (n, 3, 3)
        finite = _finite_rows(world)
        if not finite.all():
            bad = int(n - finite.sum())
            info.warnings.append(
                f"object '{name}': {bad} of its {n} triangles have NaN or infinite coordinates"
                + (": skipped" if bad < n else ": the object is skipped")
            )
            world, tri_l, tri_m = world[finite], tri_l[finite], tri_m[finite]
            n = len(world)
            if n == 0:
                continue
        if bake:
            if loop_uv is None:
                raise InputError(
                    f"object '{name}' has no '{UV_LAYER}' UV layer after its modifiers "
                    "(a modifier removed it?)"
                )
            uvs = loop_uv[tri_l]
            base = original.data
            if base.as_pointer() not in uv_area_cache:
                _, _, base_l, _ = _mesh_geometry(base)
                base_uv = _loop_uvs(base)
                uv_area_cache[base.as_pointer()] = (
                    _uv_area(base_uv[base_l]) if base_uv is not None else 0.0
                )
            if _uv_area(uvs) > 1.05 * uv_area_cache[base.as_pointer()] + 1e-9:
                info.warnings.append(
                    f"object '{name}': its modifiers repeat faces (Array, Mirror, ...) that "
                    f"share lightmap texels; apply those modifiers for a correct lightmap"
                )
        else:
            uvs = np.zeros((n, 3, 2))
        if corner_n is not None:
            shading = _world_normals(corner_n[tri_l], matrix)
        else:  # (flat: each corner the face's normal, filled in by the bake)
            shading = np.zeros((n, 3, 3))
        flipped = np.linalg.det(np.array(matrix, dtype=np.float64)[:3, :3]) < 0
        if flipped:
            world = world[:, (0, 2, 1)]
            uvs = uvs[:, (0, 2, 1)]
            shading = shading[:, (0, 2, 1)]

        mats = _object_materials(ob)
        n_slots = max(len(mats), 1)
        albedo_table = np.empty((n_slots, 3))
        emission_table = np.empty((n_slots, 3))
        scale_table = np.zeros((n_slots, 3))
        pass_table = np.empty((n_slots, 3))
        pass_scale_table = np.zeros((n_slots, 3))
        tex_table = np.full(n_slots, -1, dtype=np.int64)
        for k, mat in enumerate(mats or [None]):
            mkey = mat.original.as_pointer() if mat is not None else 0
            if mkey not in material_cache:
                material_cache[mkey] = material_info(mat)
                if material_cache[mkey].warning:
                    info.warnings.append(material_cache[mkey].warning)
            m_info = material_cache[mkey]
            albedo_table[k], emission_table[k] = m_info.offset, m_info.emission
            pass_table[k], pass_scale_table[k] = m_info.passed_on()
            if m_info.texture is not None:
                tkey = m_info.texture.key()
                if tkey not in texture_index:
                    texture_index[tkey] = len(texture_refs)
                    texture_refs.append(m_info.texture)
                tex_table[k] = texture_index[tkey]
                scale_table[k] = m_info.scale
        slot = np.clip(tri_m, 0, n_slots - 1)
        tri_tex = tex_table[slot]
        tex_uv = np.zeros((n, 3, 2))
        for t in np.unique(tri_tex[tri_tex >= 0]):
            ref = texture_refs[t]
            layer_name = ref.uv_map or next(
                (u.name for u in mesh.uv_layers if u.active_render), "")
            ukey = (key, layer_name)
            if ukey not in tex_uv_cache:
                tex_uv_cache[ukey] = _loop_uvs(mesh, layer_name) if layer_name else None
                if tex_uv_cache[ukey] is None:
                    info.warnings.append(
                        f"object '{name}' has no UV map '{layer_name or '(active render)'}' for "
                        f"image '{ref.image.name}': the texture is read at UV (0, 0), as Cycles "
                        "does"
                    )
            loop_tex_uv = tex_uv_cache[ukey]
            sel = tri_tex == t
            if loop_tex_uv is not None:
                tex_uv[sel] = ref.apply(loop_tex_uv[tri_l[sel]])
            else:
                tex_uv[sel] = ref.apply(np.zeros((int(sel.sum()), 3, 2)))
        if flipped:
            tex_uv = tex_uv[:, (0, 2, 1)]

        oi = len(objects)
        if bake:
            area = _area(world)
            res = max(object_resolution(original, props, area, sizing),
                      grown_resolution(getattr(original, "data", None)))
            objects.append(ObjectInfo(
                name=name, bake=True, resolution=(res, res),
                terminator=float(getattr(original, "shadow_terminator_geometry_offset",
                                         TERMINATOR_OFFSET))))
        else:
            objects.append(ObjectInfo(name=name, bake=False, resolution=(1, 1)))
        info.objects.append(ReadObject(name, original, bake, n, is_instance))
        tri_parts.append(world)
        alb_parts.append(albedo_table[slot])
        pass_parts.append(pass_table[slot])
        pass_scale_parts.append(pass_scale_table[slot])
        emi_parts.append(emission_table[slot])
        idx_parts.append(np.full(n, oi, dtype=np.int64))
        uv_parts.append(uvs)
        scale_parts.append(scale_table[slot])
        tex_parts.append(tri_tex)
        tex_uv_parts.append(tex_uv)
        normal_parts.append(shading)

    missing = [o.name for p, o in wanted.items() if p not in seen_bake]
    if missing:
        raise InputError(
            f"object '{missing[0]}' is not visible in the view layer, so it cannot be baked"
        )
    if not any(o.bake for o in objects):
        raise InputError("nothing to bake: the objects to bake have no faces")
    if ignored:
        info.warnings.append(
            f"{ignored} curve, surface, text or metaball objects ignored (convert them to "
            "meshes to bake them or let them occlude)"
        )
    lights = _lights_from_rows(light_rows, light_names)
    info.lights = len(lights)
    world, warning = world_color(depsgraph.scene, depsgraph.view_layer)
    if warning:
        info.warnings.append(warning)
    emission = np.concatenate(emi_parts)
    object_index = np.concatenate(idx_parts)
    albedo = np.concatenate(alb_parts)
    albedo, emission = _clamp_colors(albedo, emission, object_index, objects, info.warnings)
    if not ((emission > 0).any() or len(lights) or (world > 0).any()):
        raise InputError(
            "the scene has no emitters: add a light, give a material an Emission Strength "
            "above 0 or give the world a colour"
        )
    # the albedo light is passed on with (a Principled BSDF's specular layer adds to it)
    passed = np.clip(np.nan_to_num(np.concatenate(pass_parts)), 0.0, 1.0)
    if check is not None:
        check(READ_OBJECTS_SHARE)
    textures = None
    if texture_refs:
        pixels: dict[int, np.ndarray] = {}
        for ref in texture_refs:
            ptr = ref.image.as_pointer()
            if ptr not in pixels:
                pixels[ptr] = _image_pixels(ref.image, decode=False)
        textures = Textures(
            images=[pixels[r.image.as_pointer()] for r in texture_refs],
            tri_texture=np.concatenate(tex_parts),
            tri_uv=np.concatenate(tex_uv_parts),
            wrap=np.array([r.wrap for r in texture_refs], dtype=np.int64),
            interpolation=np.array([r.interpolation for r in texture_refs], dtype=np.int64),
            tri_scale=np.concatenate(scale_parts),
            tri_offset=albedo,
            srgb=np.array([_is_srgb_bytes(r.image) for r in texture_refs], dtype=bool),
        )
        # code that ignores the textures still gets each triangle's mean colour, and the
        # mean of what it passes on (the same lookups under its own offset and scale)
        albedo, passed = triangle_mean(
            textures, fallback=albedo, threads=threads,
            check=None if check is None else (
                lambda f: check(READ_OBJECTS_SHARE + (1.0 - READ_OBJECTS_SHARE) * f)),
            also=[(passed, np.concatenate(pass_scale_parts), passed)])
        passed = np.clip(passed, 0.0, 1.0)
    scene = Scene(
        triangles=np.concatenate(tri_parts),
        albedo=albedo,
        emission=emission,
        object_index=object_index,
        uvs=np.concatenate(uv_parts),
        objects=objects,
        world_color=world,
        lights=lights,
        warnings=list(info.warnings),
        textures=textures,
        shading_normals=np.concatenate(normal_parts),
        passed_on=passed,
    )
    return scene, info


# --------------------------------------------------------------------------------------------
# images


def _target_image(obj, name: str, width: int, height: int, claimed: set):
    """Our existing image for ``obj`` (re-sized in place) or a new float image.

    ``claimed`` holds the pointers of images already given to other objects in this write.
    """
    candidates = [getattr(obj.radiosity, "image", None), bpy.data.images.get(name)]
    for img in candidates:
        if (
            img is not None
            and img.get(IMAGE_MARK)
            and img.library is None
            and img.as_pointer() not in claimed
        ):
            if (
                img.source != "GENERATED"
                or tuple(img.size) != (width, height)
                or not img.is_float
            ):
                img.source = "GENERATED"
                img.filepath_raw = ""
                img.generated_width = width
                img.generated_height = height
                img.use_generated_float = True
            if img.name != name and bpy.data.images.get(name) is None:
                img.name = name
            return img
    img = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    img[IMAGE_MARK] = 1
    return img


def save_exr(image, path: str, color_depth: str = "32") -> None:
    """Save ``image`` as a float RGBA OpenEXR at ``path`` (temporary file, then rename).

    Uses ``Image.save_render`` with a temporary scene: in bpy 5.0 ``Image.save`` of a generated
    float image writes display-transformed (sRGB) values, while ``save_render`` to EXR writes
    the linear values exactly (colorInteropID ``lin_rec709_scene``), unpremultiplied.
    ``color_depth`` "32" writes FLOAT channels, "16" HALF channels.
    """
    folder = os.path.dirname(path)
    tmp = os.path.join(folder, f".radiosity_baker-{uuid.uuid4().hex}.tmp.exr")
    scene = bpy.data.scenes.new("radiosity_baker_exr")
    try:
        settings = scene.render.image_settings
        settings.file_format = "OPEN_EXR"
        settings.color_depth = color_depth
        settings.color_mode = "RGBA"
        settings.exr_codec = "ZIP"
        image.save_render(filepath=tmp, scene=scene)
        os.replace(tmp, path)
    finally:
        bpy.data.scenes.remove(scene)
        if os.path.exists(tmp):
            os.remove(tmp)


def _stage_exr(arr: np.ndarray, path: str, color_depth: str = "32") -> None:
    """Save the (h, w, 4) float32 ``arr`` as a float EXR at ``path`` through a temporary image."""
    height, width = arr.shape[:2]
    tmp = bpy.data.images.new("radiosity_baker_staging", width, height, alpha=True,
                              float_buffer=True)
    try:
        tmp.colorspace_settings.name = LINEAR_COLORSPACE
        tmp.alpha_mode = "CHANNEL_PACKED"
        tmp.pixels.foreach_set(arr.ravel())
        tmp.update()
        save_exr(tmp, path, color_depth)
    finally:
        bpy.data.images.remove(tmp)


def _save_all(arrays: list, paths_out: list, stage=_stage_exr, suffix: str = ".exr") -> None:
    """Write every file (``stage(arr, path)``) to a temporary name, then rename them all: an
    error or an interrupt on the way leaves no half-written file and replaces no earlier file."""
    staged = []
    try:
        for arr, path in zip(arrays, paths_out, strict=True):
            tmp = os.path.join(os.path.dirname(path),
                               f".radiosity_baker-{uuid.uuid4().hex}.staged{suffix}")
            staged.append(tmp)
            stage(arr, tmp)
        for tmp, path in zip(staged, paths_out, strict=True):
            os.replace(tmp, path)
    except (OSError, RuntimeError) as e:
        where = getattr(e, "filename", None) or os.path.dirname(paths_out[0])
        reason = getattr(e, "strerror", None) or str(e)
        raise RadiosityError(f"cannot write the lightmaps to {where}: {reason}") from None
    finally:
        for tmp in staged:
            if os.path.exists(tmp):
                os.remove(tmp)


ATLAS_IMAGE = IMAGE_PREFIX + "Atlas"
"""Name of the one image of an atlas bake."""
ATLAS_FILE = "atlas"
"""File stem of an atlas bake's image (``atlas.<ext>`` in the output folder)."""
ATLAS_RECTS = "radiosity_atlas"
"""Custom property of the atlas image: object name -> ``[x0, y0, w, h]`` in texels."""
ENCODING_KEY = "radiosity_encoding"
"""Custom property of an image whose file holds encoded bytes: "RGBM" or "LOGLUV"."""
RGBM_RANGE_KEY = "radiosity_rgbm_range"
"""Custom property of an RGBM image: the range R of ``rgb = R * a * rgb8``."""
NON_COLOR = "Non-Color"

OUTPUT_FORMATS = tuple(_encode.FORMATS)
"""Keys of ``output_format``: EXR, EXR_HALF, HDR, PNG_RGBM, PNG_LOGLUV."""


def output_options(props) -> dict:
    """``write_images`` keyword arguments from ``scene.radiosity`` (its ``output_format``
    and ``atlas``; EXR float without an atlas when the properties are missing)."""
    return {"output_format": str(getattr(props, "output_format", "EXR") or "EXR"),
            "atlas": bool(getattr(props, "atlas", False))}


def _stage_file(fmt: str):
    """The ``stage(arr, path)`` function writing one file of ``fmt``."""
    if fmt == "EXR":
        return _stage_exr
    if fmt == "EXR_HALF":
        # half floats end at 65504: clip instead of writing inf
        return lambda arr, path: _stage_exr(np.clip(arr, -65504.0, 65504.0), path, "16")

    def stage(arr, path):
        with open(path, "wb") as f:
            f.write(_encode.encode_file(arr, fmt))
    return stage


def check_atlas(read_info: ReadInfo) -> None:
    """Raise :class:`InputError` if the baked objects cannot share an atlas (before a bake)."""
    _check_atlas_meshes(list(read_info.baked().values()))


def _check_atlas_meshes(entries) -> None:
    """The atlas rewrites each object's Lightmap UVs: they must be ours and not shared."""
    users: dict[int, list] = {}
    for entry in entries:
        mesh = entry.object.data
        if not mesh.get(UV_MARK):
            raise InputError(
                f"the atlas rewrites the '{UV_LAYER}' UVs, but mesh '{mesh.name}' of object "
                f"'{entry.name}' uses its own '{UV_LAYER}' layer (Reuse Existing Lightmap UVs): "
                "bake it without the atlas"
            )
        users.setdefault(mesh.as_pointer(), []).append(entry.name)
    for names in users.values():
        if len(names) > 1:
            raise InputError(
                f"objects '{names[0]}' and '{names[1]}' share one mesh (linked duplicates), so "
                "their Lightmap UVs cannot point at two places of an atlas: make them "
                "single-user, or bake without the atlas"
            )


def _claim_image(obj, name: str, width: int, height: int, claimed: set, shared: bool):
    """:func:`_target_image` for ``obj`` (None: the atlas). An atlas image is reused only as
    the atlas, a per-object image only per object."""
    current = getattr(getattr(obj, "radiosity", None), "image", None) if obj else None
    if current is not None and bool(current.get(ATLAS_RECTS) is not None) != shared:
        current = None
    return _target_image(SimpleNamespace(radiosity=SimpleNamespace(image=current)), name,
                         width, height, claimed)


def _set_image_format(img, fmt: str, path: str | None) -> None:
    """Colour space, alpha and encoding marks of a written image; file images of formats
    Blender reads differently from the float pixels (HDR, PNG) are loaded from the file."""
    for key in (ENCODING_KEY, RGBM_RANGE_KEY):
        if key in img:
            del img[key]
    if path is None:
        return  # a generated image: setting its colour space again would regenerate it
    encoding = _encode.ENCODINGS.get(fmt)
    img.colorspace_settings.name = NON_COLOR if encoding else LINEAR_COLORSPACE
    img.alpha_mode = "CHANNEL_PACKED"
    if encoding:
        img[ENCODING_KEY] = encoding
        if encoding == "RGBM":
            img[RGBM_RANGE_KEY] = float(_encode.RGBM_RANGE)
    if fmt != "EXR":
        img.reload()  # the file's (quantised / encoded) values, not the float bake


def _remap_lightmap_uvs(entry, offset, size, atlas_size) -> None:
    mesh = entry.object.data
    layer = mesh.uv_layers.get(UV_LAYER)
    n = len(mesh.loops)
    if layer is None or not n:
        return
    uv = np.empty(2 * n, dtype=np.float32)
    layer.uv.foreach_get("vector", uv)
    out = _atlas.remap_uvs(uv.reshape(n, 2), offset, size, atlas_size)
    layer.uv.foreach_set("vector", np.ascontiguousarray(out).ravel())
    mesh.update()


def write_images(
    result: BakeResult, read_info: ReadInfo, out_dir: str | None = None,
    output_format: str = "EXR", atlas: bool = False,
) -> dict:
    """Create or replace one float image per baked object (or one atlas); optionally save them.

    Images are named ``Lightmap_<object name>``, float, linear (``Linear Rec.709``), alpha
    ``CHANNEL_PACKED`` (alpha is coverage, colours are not premultiplied), and set as
    ``object.radiosity.image``. With ``out_dir``, each is saved to
    ``<out_dir>/<sanitised object name>.<ext>`` (names made distinct) and becomes a file image
    pointing there, relative to the blend file when it has been saved. All files are written
    (to temporary names, then renamed) before any image of the blend file changes, so a
    failure leaves the images as they were.

    Parameters
    ----------
    result : BakeResult
    read_info : ReadInfo
    out_dir : str, optional
    output_format : {"EXR", "EXR_HALF", "HDR", "PNG_RGBM", "PNG_LOGLUV"}
        The files' format (:data:`core.output.encode.FORMATS`): float or half OpenEXR RGBA, Radiance
        HDR (RGBE, no alpha), or 8-bit PNG holding RGBM (range 8) or LogLuv bytes exactly.
        A PNG image is ``Non-Color`` and marked with the custom properties
        ``radiosity_encoding`` ("RGBM" / "LOGLUV") and ``radiosity_rgbm_range``. Without
        ``out_dir`` the images stay float in the blend file whatever the format.
    atlas : bool
        Pack every object's whole lightmap into one image ``Lightmap_Atlas`` (file
        ``atlas.<ext>``; :func:`core.output.atlas.pack`, power-of-two size, 4-texel gaps), rewrite
        each object's "Lightmap" UVs by ``u' = (x0 + u w) / W``, ``v' = (y0 + v h) / H`` and
        point every ``object.radiosity.image`` at the atlas. The atlas image's custom property
        ``radiosity_atlas`` holds ``{object name: [x0, y0, w, h]}``. Needs Lightmap layers
        Radiosity Baker created, one mesh per object.

    Returns
    -------
    dict of str -> bpy.types.Image
        Object name -> image (the same image for all with ``atlas``). The file of each image
        is ``bpy.path.abspath(image.filepath)``.
    """
    try:
        fmt = _encode.check_format(output_format)
    except ValueError as e:
        raise InputError(str(e)) from None
    ext = _encode.FORMATS[fmt][0]
    baked = read_info.baked()
    order = [i for i in sorted(result.images) if i in baked]
    arrays = []
    for oi in order:
        arr = np.ascontiguousarray(result.images[oi], dtype=np.float32)
        if arr.ndim != 3 or arr.shape[2] != 4:
            raise InputError(f"the bake returned a {arr.shape} image for '{baked[oi].name}'")
        arrays.append(arr)
    packing = None
    if atlas and order:
        _check_atlas_meshes([baked[oi] for oi in order])
        try:
            packing = _atlas.pack([(a.shape[1], a.shape[0]) for a in arrays])
        except ValueError as e:
            raise InputError(f"atlas: {e}") from None
        to_write = [_atlas.compose(arrays, packing)]
        file_names = [ATLAS_FILE + ext]
    else:
        to_write = arrays
        file_names = paths.unique_file_names([baked[i].name for i in order], ext)
    files = [None] * len(to_write)
    if out_dir is not None:
        out_dir = os.path.abspath(out_dir)
        try:
            os.makedirs(out_dir, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the output folder {out_dir}: {e.strerror}") from None
        try:
            files = [paths.child_path(out_dir, f) for f in file_names]
        except ValueError as e:
            raise InputError(str(e)) from None
        if files:
            _save_all(to_write, files, _stage_file(fmt), ext)
    images = {}
    claimed: set[int] = set()
    written = []
    for arr, path, oi in zip(to_write, files, order if packing is None else [None],
                             strict=True):
        obj = None if oi is None else baked[oi].object
        name = ATLAS_IMAGE if oi is None else IMAGE_PREFIX + baked[oi].name
        height, width = arr.shape[:2]
        img = _claim_image(obj, name, width, height, claimed, shared=oi is None)
        claimed.add(img.as_pointer())
        img.colorspace_settings.name = LINEAR_COLORSPACE
        img.alpha_mode = "CHANNEL_PACKED"
        img.pixels.foreach_set(arr.ravel())
        img.update()
        if ATLAS_RECTS in img:
            del img[ATLAS_RECTS]
        if path is not None:
            img.filepath_raw = bpy.path.relpath(path) if bpy.data.filepath else path
            img.source = "FILE"
        _set_image_format(img, fmt, path)
        written.append(img)
    if packing is None:
        for oi, img in zip(order, written, strict=True):
            baked[oi].object.radiosity.image = img
            images[baked[oi].name] = img
        return images
    img = written[0] if written else None
    rects = {}
    for oi, (x0, y0), (w, h) in zip(order, packing.offsets, packing.sizes, strict=True):
        entry = baked[oi]
        _remap_lightmap_uvs(entry, (int(x0), int(y0)), (int(w), int(h)), packing.size)
        rects[entry.name] = [int(x0), int(y0), int(w), int(h)]
        entry.object.radiosity.image = img
        images[entry.name] = img
    if img is not None:
        img[ATLAS_RECTS] = rects
    return images


# --------------------------------------------------------------------------------------------
# clear


def clear_bake() -> dict:
    """Remove from the open blend file everything bakes added to it.

    The "Lightmap" UV layers Radiosity Baker created (not ones it found and reused), the
    images it created (unless something else, e.g. a material, uses them now: those are kept
    and named in ``kept``) and every ``object.radiosity.image``. Linked library data is not
    touched; the EXR files on disk are not deleted.

    Returns
    -------
    dict
        ``{"uv_layers": int, "images": int, "kept": [image names]}``.
    """
    ours = [im for im in bpy.data.images if im.get(IMAGE_MARK) and im.library is None]
    ours_ptr = {im.as_pointer() for im in ours}
    for obj in bpy.data.objects:
        settings = getattr(obj, "radiosity", None)
        if obj.library is not None or settings is None:
            continue
        img = settings.image
        if img is not None and img.as_pointer() in ours_ptr:
            settings.image = None
    layers = 0
    for mesh in bpy.data.meshes:
        if mesh.library is not None or UV_MARK not in mesh:
            continue
        layer = mesh.uv_layers.get(UV_LAYER)
        if layer is not None:
            mesh.uv_layers.remove(layer)
            layers += 1
        del mesh[UV_MARK]
        mesh.update()
    removed, kept = 0, []
    for im in ours:
        if im.users - int(im.use_fake_user) > 0:
            kept.append(im.name)
            continue
        bpy.data.images.remove(im)
        removed += 1
    return {"uv_layers": layers, "images": removed, "kept": kept}
