"""Lightmap UVs: the "Lightmap" layer xatlas lays out, its size (fixed, by texel density or
within a texel budget), and a snapshot to put the layers back as they were."""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ...core.model.errors import InputError
from ...core.model.settings import MAX_OBJECT_SHARE
from .materials import material_info
from .mesh import mesh_geometry, to_world, world_area

UV_LAYER = "Lightmap"
UV_MARK = "radiosity_baker_uv"
# a hash of what a mesh's Lightmap UVs were unwrapped from (its triangles at the first user's
# scale, the emissive grouping, the resolution): a re-bake of an unchanged mesh keeps them
# instead of unwrapping again (seconds on a real level). UNWRAP_VERSION is in the hash: bump
# it when the unwrapper's output changes
UV_KEY = "radiosity_baker_uv_key"
UNWRAP_VERSION = 1
"""Mesh custom property marking a "Lightmap" UV layer that Radiosity Baker created. Its value
is 1, or the lightmap side the layer was laid out for where the unwrap had to grow the
lightmap to fit the charts (every object using the mesh then gets that side)."""
MAX_GROWN_RESOLUTION = 4096
"""Largest side an object's lightmap grows to when its charts do not fit the size asked."""
MAX_UV_LAYERS = 8
"""Blender's limit of UV layers per mesh."""
PADDING = 4  # texels between charts from 128 x 128 up (bilinear and two mip levels)


def chart_padding(resolution: int) -> int:
    """Empty texels between charts: 4 (bilinear filtering plus two mip levels) for maps of
    128 texels and more, 2 (bilinear filtering) for smaller maps, which could not fit 4."""
    return PADDING if resolution >= 128 else 2


def _core_uv():
    # Imported on first use so that registering the add-on does not load xatlas.
    from ...core.uv import unwrap as uv  # noqa: PLC0415 - xatlas on first use

    return uv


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
    todo = _meshes_to_unwrap(objects, props)
    for k, users in enumerate(todo):
        if check is not None:
            check(k / len(todo))
        mesh = users[0].data
        resolution = max(
            object_resolution(o, props, world_area(o, depsgraph), sizing) for o in users
        )
        inputs = _unwrap_inputs(users)
        if inputs is None:
            continue  # nothing to unwrap; read_scene skips the object with a warning
        key = _unwrap_key(inputs, resolution)
        if (mesh.uv_layers.get(UV_LAYER) is not None and mesh.get(UV_MARK)
                and mesh.get(UV_KEY) == key):
            continue  # unwrapped from the same mesh at the same size: the UVs stand
        unwrap = unwrap_mesh(mesh, inputs, resolution, None if check is None else (
            lambda f, k=k: check((k + f) / len(todo))))
        warnings.extend(f"{mesh.name}: {w}" for w in getattr(unwrap, "warnings", ()))
        n_loops = len(mesh.loops)
        loop_uvs = np.ascontiguousarray(unwrap.loop_uvs, dtype=np.float32).reshape(n_loops, 2)
        layer = mesh.uv_layers.get(UV_LAYER)
        if layer is None:
            layer = _new_lightmap_layer(mesh)
        grown = int(getattr(unwrap, "resolution", resolution) or resolution)
        mesh[UV_MARK] = grown if grown > resolution else 1
        mesh[UV_KEY] = key
        if n_loops:
            layer.uv.foreach_set("vector", loop_uvs.ravel())
        mesh.update()
    if check is not None:
        check(1.0)
    return warnings


def _meshes_to_unwrap(objects, props) -> list:
    """The users of each mesh datablock to unwrap, checked before the first change (a refused
    bake leaves no mesh modified); meshes whose own Lightmap layer is reused are left out."""
    by_mesh: dict[int, list] = {}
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
    return todo


def _unwrap_inputs(users):
    """What the users' mesh is unwrapped from, at the first user's scale (charts follow the
    world-space texel density): ``(positions, tri_v, tri_l, group)``, or None for a mesh with
    no finite triangle."""
    mesh = users[0].data
    co, tri_v, tri_l, tri_mat = mesh_geometry(mesh)
    if len(tri_v) == 0:
        return None
    positions = to_world(co, users[0].matrix_world)
    # NaN / infinite corners: those triangles are left out (their loops get UV (0, 0));
    # read_scene skips them with a warning naming the object
    finite = np.isfinite(positions).all(axis=1)
    if not finite.all():
        keep = finite[tri_v].all(axis=1)
        tri_v, tri_l, tri_mat = tri_v[keep], tri_l[keep], tri_mat[keep]
        fill = positions[finite].min(axis=0) if finite.any() else np.zeros(3)
        positions = np.where(finite[:, None], positions, fill)
        if len(tri_v) == 0:
            return None
    # emissive faces get charts of their own, so filtering never blends their bright
    # texels into the surfaces around them
    slots = users[0].material_slots
    emissive = np.array(
        [bool((material_info(sl.material).emission > 0).any()) for sl in slots] or [False]
    )
    group = emissive[np.clip(tri_mat, 0, len(emissive) - 1)].astype(np.int64)
    return positions, tri_v, tri_l, group


def _unwrap_key(inputs, resolution: int) -> str:
    """:data:`UV_KEY` of an unwrap of ``inputs`` at ``resolution``."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((UNWRAP_VERSION, int(resolution), MAX_GROWN_RESOLUTION)).encode())
    for a in inputs:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def unwrap_mesh(mesh, inputs, resolution: int, check):
    """xatlas's unwrap of ``mesh`` from its :func:`_unwrap_inputs`."""
    positions, tri_v, tri_l, group = inputs
    try:
        return _core_uv().unwrap(
            positions, tri_v, tri_l, len(mesh.loops), resolution,
            padding=chart_padding(resolution), tri_group=group,
            max_resolution=max(MAX_GROWN_RESOLUTION, resolution), check=check,
        )
    except InputError as e:
        raise InputError(f"mesh '{mesh.name}': {e}") from None


def _new_lightmap_layer(mesh):
    """A new Lightmap UV layer on ``mesh``; the active and active-render layers stay so."""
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
    return layer


@dataclass
class _UVState:
    mesh: object
    had_layer: bool
    data: np.ndarray | None
    mark: object
    active_index: int
    render_name: str | None
    key: str | None = None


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
                            mesh.uv_layers.active_index, render, mesh.get(UV_KEY)))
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
        for name, value in ((UV_MARK, st.mark), (UV_KEY, st.key)):
            if value is None:
                if name in mesh:
                    del mesh[name]
            else:
                mesh[name] = value
        if len(layers):
            if 0 <= st.active_index < len(layers):
                layers.active_index = st.active_index
            if st.render_name is not None and st.render_name in layers:
                layers[st.render_name].active_render = True
        mesh.update()

