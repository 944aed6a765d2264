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
from ...core.output.encode import gradient_encode, png_bytes, srgb8_scaled_encode
from ...core.texels.directional import Y1
from .images import ATLAS_RECTS
from .uvs import UV_LAYER

HOOKS_MODULE = "radiosity_baker_gltf_lightmaps"
"""The module name under which the export's hooks are shown to the glTF exporter, which looks
for ``glTF2ExportUserExtension`` in the modules of the enabled add-ons."""
LIGHTMAP_EXTENSION = "MOZ_lightmap"
SH_EXTENSION = "RADIOSITY_BAKER_lightmap_sh"
"""The directional lightmaps on a material (our own extension, optional):
``{"textures": [Tx, Ty, Tz, Tr], "texCoord": 1}``, all linear bytes ``b``: ``Tx, Ty, Tz``
hold per colour ``q = 2 b / 255 - 1`` along glTF's world axes and ``Tr`` holds
``r = b / 255``. With ``E0`` the ``MOZ_lightmap`` irradiance and ``n0`` the surface's own
(interpolated) normal, the irradiance for a unit world normal ``n`` is
``E(n) = E0 max(0, 1 + (q / r) . (n - n0))``: the L1 decode of the ``_sh_`` EXRs, exact at
``n0``. (``q = d / M`` and ``r = E0 / M`` with ``d`` the decode's gradient and
``M = max(E0, |d|)``: both bounded, however steeply the light turns with the normal.)"""
SH_NAMES = ("x", "y", "z", "r")
GLTF_ENCODING = "srgb8-scaled"
"""The lightmaps' encoding in the file (the report's name for it)."""
LIGHTMAP_TEXCOORD = 1
DEFAULT_BASE_COLOR = (0.8, 0.8, 0.8, 1.0)
"""Blender's default surface (no material): what the bake took as the albedo there."""
# the lightmap's sampler: bilinear, trilinear between mips, clamped at the edges
GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR, GL_CLAMP_TO_EDGE = 9729, 9987, 33071


@dataclass
class GltfLightmap:
    """One lightmap texture of the export: a PNG and the ``MOZ_lightmap`` intensity; with
    directional lightmaps, ``sh``: the four PNGs of :data:`SH_EXTENSION`."""

    name: str
    png: bytes
    intensity: float
    sh: list | None = None  # [png_x, png_y, png_z, png_r] of SH_EXTENSION


class _LightmapHooks:
    """The glTF exporter's user extension for one export (see the module's docstring)."""

    def __init__(self, lightmaps: dict):
        self.lightmaps = lightmaps  # object name -> GltfLightmap
        self.textures = {}  # (id(GltfLightmap), sh) -> gltf2_io.Texture (shared by an atlas)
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
        if remap is None:
            return
        if lightmap is None and all(k == v for k, v in remap.items()):
            return  # (an object without a lightmap whose UVs kept their order)
        mesh = copy.copy(gltf_node.mesh)  # this object's own primitives and materials
        mesh.primitives = [copy.copy(p) for p in mesh.primitives]
        for prim in mesh.primitives:
            prim.material = self._material(prim.material, lightmap, remap)
        gltf_node.mesh = mesh
        if lightmap is not None:
            self.done.add(blender_object.name)

    # -- helpers ---------------------------------------------------------------------------

    def _texture(self, lightmap: GltfLightmap, sh: int | None = None):
        """The texture of the lightmap (or of its ``sh``-th directional image)."""
        from io_scene_gltf2.io.com import gltf2_io  # noqa: PLC0415 - Blender's exporter
        from io_scene_gltf2.io.exp import binary_data  # noqa: PLC0415 - Blender's exporter

        key = (id(lightmap), sh)
        tex = self.textures.get(key)
        if tex is None:
            png = lightmap.png if sh is None else lightmap.sh[sh]
            name = lightmap.name if sh is None else f"{lightmap.name}_sh_{SH_NAMES[sh]}"
            image = gltf2_io.Image(
                buffer_view=binary_data.BinaryData(data=png), extensions=None,
                extras=None, mime_type="image/png", name=name, uri=None)
            if self.sampler is None:
                self.sampler = gltf2_io.Sampler(
                    extensions=None, extras=None, mag_filter=GL_LINEAR,
                    min_filter=GL_LINEAR_MIPMAP_LINEAR, name=None, wrap_s=GL_CLAMP_TO_EDGE,
                    wrap_t=GL_CLAMP_TO_EDGE)
            tex = gltf2_io.Texture(extensions=None, extras=None, name=name,
                                   sampler=self.sampler, source=image)
            self.textures[key] = tex
        return tex

    def _material(self, material, lightmap: GltfLightmap | None, remap: dict):
        """A copy of ``material`` for one object: its texture coordinates by ``remap`` and,
        with a ``lightmap``, its ``MOZ_lightmap`` (and directional lightmaps)."""
        from io_scene_gltf2.io.com import gltf2_io  # noqa: PLC0415 - Blender's exporter
        from io_scene_gltf2.io.com.gltf2_io_extensions import Extension  # noqa: PLC0415

        if lightmap is None:
            return None if material is None else _remapped(material, remap)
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
        if lightmap.sh is not None:
            mat.extensions[SH_EXTENSION] = Extension(
                name=SH_EXTENSION,
                extension={"textures": [self._texture(lightmap, i) for i in range(4)],
                           "texCoord": LIGHTMAP_TEXCOORD},
                required=False)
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


def gltf_lightmaps(irradiance: dict, images: dict, directional: dict | None = None) -> dict:
    """Object name -> :class:`GltfLightmap` of a bake's irradiance layer (``irradiance``:
    object name -> (h, w, 4) irradiance / pi, ``settings.keep_irradiance``): one texture per
    object, or one atlas texture all share when ``images`` (object name -> the image
    :func:`images.write_images` made) is an atlas. ``directional``: object name -> its L1
    coefficients (``(4, h, w, 4)``), for :data:`SH_EXTENSION`."""
    named = dict(irradiance)
    directional = directional or {}
    if not named:
        return {}
    first = images.get(next(iter(named)))
    rects = first.get(ATLAS_RECTS) if first is not None else None
    if rects is not None:
        order = [n for n in named if n in rects]
        r = np.array([list(rects[n]) for n in order], dtype=np.int64).reshape(-1, 4)
        packing = _atlas.Packing(offsets=r[:, :2], sizes=r[:, 2:], size=tuple(first.size),
                                 gap=_atlas.GAP)
        sh = None
        if order and all(n in directional for n in order):
            sh = np.stack([_atlas.compose([directional[n][k] for n in order], packing)
                           for k in range(4)])
        shared = _encoded("Lightmap_Atlas", _atlas.compose([named[n] for n in order], packing),
                          sh)
        return {n: shared for n in order}
    return {n: _encoded(f"Lightmap_{n}", arr, directional.get(n)) for n, arr in named.items()}


def _encoded(name: str, h_pi, sh=None) -> GltfLightmap:
    rgba8, scale = srgb8_scaled_encode(h_pi)
    lm = GltfLightmap(name=name, png=png_bytes(rgba8), intensity=float(np.pi * scale))
    if sh is not None:
        lm.sh = _sh_textures(sh, h_pi)
    return lm


def _sh_textures(coeffs, h_pi) -> list:
    """The four PNGs of :data:`SH_EXTENSION` from ``(4, h, w, 4)`` L1 coefficients
    (Blender axes, ``core.texels.directional``) and the irradiance / pi ``h_pi``."""
    c = np.asarray(coeffs, dtype=np.float64)[..., :3]
    d_pi = (2.0 / 3.0) * Y1 * c[1:]  # (3, h, w, 3) the gradient along Blender's x, y, z
    gltf = np.stack([d_pi[0], d_pi[2], -d_pi[1]])  # glTF axes: x, z, -y
    e0 = np.maximum(np.asarray(h_pi, dtype=np.float64)[..., :3], 0.0)
    m = np.maximum(e0, np.linalg.norm(gltf, axis=0))
    q = np.divide(gltf, m[None], out=np.zeros_like(gltf), where=m[None] > 1e-30)
    r = np.divide(e0, m, out=np.ones_like(e0), where=m > 1e-30)
    rgba = np.full(r.shape[:-1] + (4,), 255, dtype=np.uint8)
    rgba[..., :3] = np.rint(np.clip(r, 0.0, 1.0) * 255.0).astype(np.uint8)
    return [png_bytes(gradient_encode(q[k])) for k in range(3)] + [png_bytes(rgba)]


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
