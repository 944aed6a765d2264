"""The material node interpreter: albedo (constant plus a scaled image texture), the albedo
light is passed on with, emission and warnings of a material, and the pixels of its image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ...core.materials.principled import diffuse_weight, specular_mean
from ...core.materials.textures import CLIP, CLOSEST, EXTEND, LINEAR, MIRROR, REPEAT, srgb_to_linear

DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


def surface_node(node_tree, output_type: str):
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
        pixels = image_pixels(m.texture.image)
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

    node, reason = surface_node(mat.node_tree, "ShaderNodeOutputMaterial")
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


def is_srgb_bytes(image) -> bool:
    """Byte images that are not in a linear colour space: read as sRGB-encoded."""
    return not image.is_float and image.colorspace_settings.name not in _LINEAR_SPACES


def image_pixels(image, decode: bool = True) -> np.ndarray:
    """(h, w, 3) float32 RGB of ``image`` (y = 0 the bottom row), linear unless ``decode`` is
    False and the image is an sRGB byte image (:func:`is_srgb_bytes`: then as stored, for a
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
    if decode and is_srgb_bytes(image):
        rgb = srgb_to_linear(rgb)
    return np.ascontiguousarray(rgb, dtype=np.float32)

