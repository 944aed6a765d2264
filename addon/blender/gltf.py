"""glTF export of a baked scene with its lightmaps, through Blender's own glTF exporter.

The scene is exported by ``bpy.ops.export_scene.gltf`` (binary ``.glb``); a user extension of
that exporter (its hooks, for this one export only) adds the lightmaps:

- the ``Lightmap`` UV layer is ``TEXCOORD_1`` of every baked mesh (the exporter writes
  ``TEXCOORD_i`` for the i-th UV layer; the hook moves the Lightmap's accessor to 1 and the
  others up, or, when it is the only layer, shares its accessor as ``TEXCOORD_0`` and ``_1``;
  the materials' texture coordinates follow);
- every baked object gets its own copy of each of its materials (the primitives' ``material``),
  so objects sharing a Blender material each carry their own lightmap; a primitive without a
  material gets Blender's default surface (base colour 0.8, not metallic; glTF's own default
  is metallic and would show no lightmap);
- each copy carries ``MOZ_lightmap`` ``{"index": T, "texCoord": 1, "intensity": k}`` (Mozilla
  Hubs' extension, optional in ``extensionsUsed``): texture ``T`` holds the object's
  irradiance / pi / scale as 8-bit sRGB (:func:`core.output.encode.srgb8_scaled_encode`) and
  ``k = pi * scale``, so ``texel * k`` is the irradiance E and an engine's diffuse term
  ``E * albedo / pi`` (three.js' ``lightMap`` with ``lightMapIntensity = k``) is the radiance
  the bake computed. With an atlas the UVs already point into the one atlas texture, which
  every object's material shares.

Lights are not exported (the lightmaps hold their light already), cameras are. Nothing of the
user's data changes: the hooks work on the exporter's glTF objects only.
"""

from __future__ import annotations

import contextlib
import copy
import io
import os
import sys
import types
from dataclasses import dataclass

import bpy
import numpy as np

from ...core.model.errors import InputError
from ...core.output import atlas as _atlas
from ...core.output.encode import png_bytes, srgb8_scaled_encode
from .images import ATLAS_RECTS
from .uvs import UV_LAYER

HOOKS_MODULE = "radiosity_baker_gltf_lightmaps"
"""The module name under which the export's hooks are shown to the glTF exporter, which looks
for ``glTF2ExportUserExtension`` in the modules of the enabled add-ons."""
LIGHTMAP_EXTENSION = "MOZ_lightmap"
GLTF_ENCODING = "srgb8-scaled"
"""The lightmaps' encoding in the file (the report's name for it)."""
LIGHTMAP_TEXCOORD = 1
DEFAULT_BASE_COLOR = (0.8, 0.8, 0.8, 1.0)
"""Blender's default surface (no material): what the bake took as the albedo there."""
# the lightmap's sampler: bilinear, trilinear between mips, clamped at the edges
GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR, GL_CLAMP_TO_EDGE = 9729, 9987, 33071


@dataclass
class GltfLightmap:
    """One lightmap texture of the export: a PNG and the ``MOZ_lightmap`` intensity."""

    name: str
    png: bytes
    intensity: float


class _LightmapHooks:
    """The glTF exporter's user extension for one export (see the module's docstring)."""

    def __init__(self, lightmaps: dict):
        self.lightmaps = lightmaps  # object name -> GltfLightmap
        self.textures = {}  # id(GltfLightmap) -> gltf2_io.Texture (shared by an atlas)
        self.sampler = None  # the one sampler every lightmap texture uses
        self.remaps = {}  # id(glTF mesh) -> {old texCoord: new}
        self.done = set()

    # -- the exporter's hooks --------------------------------------------------------------

    def gather_mesh_hook(self, gltf_mesh, blender_mesh, blender_object, vertex_groups,
                         modifiers, materials, export_settings):
        k = blender_mesh.uv_layers.find(UV_LAYER)
        if k < 0:
            return
        n = len(blender_mesh.uv_layers)
        if k == LIGHTMAP_TEXCOORD:
            remap = {i: i for i in range(n)}
        elif k == 0 and n == 1:
            remap = {0: 0}
        else:  # Lightmap to 1, the layers between up by one
            order = [i for i in range(n) if i != k]
            order.insert(LIGHTMAP_TEXCOORD, k)
            remap = {old: new for new, old in enumerate(order)}
        for prim in gltf_mesh.primitives:
            attrs = prim.attributes
            uv = {i: attrs.pop(f"TEXCOORD_{i}") for i in range(n) if f"TEXCOORD_{i}" in attrs}
            if k not in uv:
                continue
            for old, acc in uv.items():
                attrs[f"TEXCOORD_{remap[old]}"] = acc
            attrs.setdefault(f"TEXCOORD_{LIGHTMAP_TEXCOORD}", uv[k])
        self.remaps[id(gltf_mesh)] = remap

    def gather_node_hook(self, gltf_node, blender_object, export_settings):
        if blender_object is None or gltf_node.mesh is None:
            return
        lightmap = self.lightmaps.get(blender_object.name)
        remap = self.remaps.get(id(gltf_node.mesh))
        if lightmap is None or remap is None:
            return
        mesh = copy.copy(gltf_node.mesh)  # this object's own primitives and materials
        mesh.primitives = [copy.copy(p) for p in mesh.primitives]
        for prim in mesh.primitives:
            prim.material = self._material(prim.material, lightmap, remap)
        gltf_node.mesh = mesh
        self.done.add(blender_object.name)

    # -- helpers ---------------------------------------------------------------------------

    def _texture(self, lightmap: GltfLightmap):
        from io_scene_gltf2.io.com import gltf2_io  # noqa: PLC0415 - Blender's exporter
        from io_scene_gltf2.io.exp import binary_data  # noqa: PLC0415 - Blender's exporter

        tex = self.textures.get(id(lightmap))
        if tex is None:
            image = gltf2_io.Image(
                buffer_view=binary_data.BinaryData(data=lightmap.png), extensions=None,
                extras=None, mime_type="image/png", name=lightmap.name, uri=None)
            if self.sampler is None:
                self.sampler = gltf2_io.Sampler(
                    extensions=None, extras=None, mag_filter=GL_LINEAR,
                    min_filter=GL_LINEAR_MIPMAP_LINEAR, name=None, wrap_s=GL_CLAMP_TO_EDGE,
                    wrap_t=GL_CLAMP_TO_EDGE)
            tex = gltf2_io.Texture(extensions=None, extras=None, name=lightmap.name,
                                   sampler=self.sampler, source=image)
            self.textures[id(lightmap)] = tex
        return tex

    def _material(self, material, lightmap: GltfLightmap, remap: dict):
        from io_scene_gltf2.io.com import gltf2_io  # noqa: PLC0415 - Blender's exporter
        from io_scene_gltf2.io.com.gltf2_io_extensions import Extension  # noqa: PLC0415

        if material is None:
            pbr = gltf2_io.MaterialPBRMetallicRoughness(
                base_color_factor=list(DEFAULT_BASE_COLOR), base_color_texture=None,
                extensions=None, extras=None, metallic_factor=0.0,
                metallic_roughness_texture=None, roughness_factor=0.5)
            mat = gltf2_io.Material(
                alpha_cutoff=None, alpha_mode=None, double_sided=False, emissive_factor=None,
                emissive_texture=None, extensions=None, extras=None, name="Default",
                normal_texture=None, occlusion_texture=None, pbr_metallic_roughness=pbr)
        else:
            mat = _remapped(material, remap)
        mat.extensions = dict(mat.extensions or {})
        mat.extensions[LIGHTMAP_EXTENSION] = Extension(
            name=LIGHTMAP_EXTENSION,
            extension={"index": self._texture(lightmap), "texCoord": LIGHTMAP_TEXCOORD,
                       "intensity": float(lightmap.intensity)},
            required=False)
        return mat


def _remapped(node, remap: dict):
    """A copy of a glTF material's own parts (not its textures, which stay shared) with every
    texture reference's ``tex_coord`` (and ``KHR_texture_transform``'s ``texCoord``) mapped by
    ``remap``."""
    from io_scene_gltf2.io.com import gltf2_io  # noqa: PLC0415 - Blender's exporter
    from io_scene_gltf2.io.com.gltf2_io_extensions import Extension  # noqa: PLC0415

    if isinstance(node, list):
        return [_remapped(v, remap) for v in node]
    if isinstance(node, dict):
        out = {k: _remapped(v, remap) for k, v in node.items()}
        if isinstance(out.get("texCoord"), int):
            out["texCoord"] = remap.get(out["texCoord"], out["texCoord"])
        return out
    if isinstance(node, Extension):
        ext = copy.copy(node)
        ext.extension = _remapped(node.extension, remap)
        return ext
    if isinstance(node, (gltf2_io.Texture, gltf2_io.Image, gltf2_io.Sampler)):
        return node
    if type(node).__module__ == gltf2_io.__name__:
        out = copy.copy(node)
        for name, value in vars(node).items():
            setattr(out, name, _remapped(value, remap))
        if hasattr(out, "tex_coord") and hasattr(out, "index"):  # a texture reference
            tc = out.tex_coord or 0
            out.tex_coord = remap.get(tc, tc) or None  # 0 is glTF's default: left out
        return out
    return node


def gltf_lightmaps(irradiance: dict, images: dict) -> dict:
    """Object name -> :class:`GltfLightmap` of a bake's irradiance layer (``irradiance``:
    object name -> (h, w, 4) irradiance / pi, ``settings.keep_irradiance``): one texture per
    object, or one atlas texture all share when ``images`` (object name -> the image
    :func:`images.write_images` made) is an atlas."""
    named = dict(irradiance)
    if not named:
        return {}
    first = images.get(next(iter(named)))
    rects = first.get(ATLAS_RECTS) if first is not None else None
    if rects is not None:
        order = [n for n in named if n in rects]
        r = np.array([list(rects[n]) for n in order], dtype=np.int64).reshape(-1, 4)
        packing = _atlas.Packing(offsets=r[:, :2], sizes=r[:, 2:], size=tuple(first.size),
                                 gap=_atlas.GAP)
        shared = _encoded("Lightmap_Atlas", _atlas.compose([named[n] for n in order], packing))
        return {n: shared for n in order}
    return {n: _encoded(f"Lightmap_{n}", arr) for n, arr in named.items()}


def _encoded(name: str, h_pi) -> GltfLightmap:
    rgba8, scale = srgb8_scaled_encode(h_pi)
    return GltfLightmap(name=name, png=png_bytes(rgba8), intensity=float(np.pi * scale))


def export_glb(path: str, lightmaps: dict) -> tuple[list, list]:
    """Export the open scene to the ``.glb`` ``path`` with the lightmaps of ``lightmaps``
    (object name -> :class:`GltfLightmap`); returns the names of the objects that got theirs
    and the exporter's warnings.

    Raises :class:`InputError` (one line) if the exporter fails or a baked object was not
    exported (hidden from the view layer, not a mesh the exporter writes).
    """
    hooks = _LightmapHooks(lightmaps)
    module = types.ModuleType(HOOKS_MODULE)
    module.glTF2ExportUserExtension = lambda: hooks
    prefs = bpy.context.preferences
    sys.modules[HOOKS_MODULE] = module
    entry = prefs.addons.new()
    entry.module = HOOKS_MODULE
    tmp = path + ".part.glb"
    log = io.StringIO()  # the exporter logs every step to stdout
    try:
        with contextlib.redirect_stdout(log):
            result = bpy.ops.export_scene.gltf(
                filepath=tmp, export_format="GLB", export_apply=True, export_texcoords=True,
                export_normals=True, export_materials="EXPORT", export_lights=False,
                export_cameras=True, export_extras=False, export_yup=True,
                export_animations=False, use_visible=False, use_selection=False)
        if "FINISHED" not in result or not os.path.isfile(tmp):
            raise InputError(f"the glTF exporter did not write {path}")
        os.replace(tmp, path)
    except RuntimeError as e:
        raise InputError(f"glTF export failed: {str(e).strip().splitlines()[-1]}") from None
    finally:
        prefs.addons.remove(entry)
        sys.modules.pop(HOOKS_MODULE, None)
        if os.path.exists(tmp):
            os.remove(tmp)
    warnings = [line.split("WARNING:", 1)[1].strip() for line in log.getvalue().splitlines()
                if "WARNING:" in line]
    missing = sorted(set(lightmaps) - hooks.done)
    if missing:
        raise InputError(f"glTF export: {', '.join(repr(m) for m in missing)} not exported "
                         "(hidden, or not a mesh the exporter writes)")
    return sorted(hooks.done), warnings
