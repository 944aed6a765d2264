"""What an engine shows of a baked .glb, two ways: three.js in headless Chromium (``viewer/``)
and Cycles rendering the same camera with every material replaced by its lightmap times its
albedo (the engine's diffuse term), plus the comparison of the two frames.

The Cycles side works on the open file, a bake's output copy (``DIR/<stem>/<stem>.blend``)
baked with ``--mode irradiance``: each baked object's image (``object.radiosity.image``) then
holds H / pi, and the engine's pixel is ``H / pi * albedo * (1 - metallic) + emission``.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector
from radiosity_baker.addon.blender.materials import surface_node
from radiosity_baker.addon.blender.uvs import UV_LAYER
from radiosity_baker.core.output.encode import png_bytes, srgb_decode, srgb_encode
from radiosity_baker.core.texels.directional import Y00, Y1
from scipy.ndimage import uniform_filter

REPO = Path(__file__).resolve().parents[2]
VIEWER = REPO / "viewer"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
LIT_SHARE = 0.02
"""Pixels below this share of the reference's 99th percentile are not "lit" (not compared)."""


class ViewerUnavailable(RuntimeError):
    """Node, the viewer's npm packages or Chromium are missing, or Chromium cannot start."""


def validator_missing() -> str | None:
    """Why the Khronos validator (viewer/validate.mjs) cannot run here (None when it can)."""
    if shutil.which("node") is None:
        return "node is not installed"
    if not (VIEWER / "node_modules" / "gltf-validator").is_dir():
        return "viewer/node_modules is missing (make viewer)"
    return None


def viewer_missing() -> str | None:
    """Why the viewer cannot run here (None when it can)."""
    missing = validator_missing()
    if missing:
        return missing
    if not (VIEWER / "node_modules" / "three").is_dir():
        return "viewer/node_modules is missing (make viewer)"
    if not os.path.exists(CHROMIUM):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    return None


def render_three(glb: str, png: str, width: int, height: int, query: str = "") -> dict:
    """The viewer's frame of ``glb`` saved as ``png`` (``query``: more page parameters,
    ``sh=1&force=x,y,z``); returns its stats (meshes, lightmapped and directional meshes,
    cameras). Raises :class:`ViewerUnavailable` when it cannot run."""
    why = viewer_missing()
    if why:
        raise ViewerUnavailable(why)
    proc = subprocess.run(
        ["node", str(VIEWER / "render.mjs"), glb, png, "--width", str(width), "--height",
         str(height), "--chromium", CHROMIUM] + (["--query", query] if query else []),
        capture_output=True, text=True, timeout=300, check=False)
    if proc.returncode == 2:
        raise ViewerUnavailable(proc.stderr.strip().splitlines()[-1])
    if proc.returncode != 0:
        raise RuntimeError(f"viewer failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["stats"]


def validate_glb(glb: str) -> dict:
    """The Khronos glTF validator's report of ``glb`` (viewer/validate.mjs)."""
    proc = subprocess.run(["node", str(VIEWER / "validate.mjs"), glb], capture_output=True,
                          text=True, timeout=300, check=False)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"validator failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout)


def read_glb_json(glb: str) -> dict:
    """The JSON chunk of a binary glTF file."""
    data = Path(glb).read_bytes()
    if data[:4] != b"glTF":
        raise ValueError(f"{glb} is not a binary glTF file")
    length = int.from_bytes(data[12:16], "little")
    if data[16:20] != b"JSON":
        raise ValueError(f"{glb}: the first chunk is not JSON")
    return json.loads(data[20:20 + length])


# --------------------------------------------------------------------------------------------
# a textured scene


def textured_cornell(src: str, dst: str, texels: int = 32, repeat: float = 2.0) -> None:
    """Save ``src`` (the Cornell box) as ``dst`` with the floor and the back wall
    image-textured: a packed 8-bit sRGB image of 4 x 4 tiles (a seeded random tone each),
    smoothed over a quarter tile so that it varies slowly at the frame's pixel scale (three.js
    takes one bilinear sample per pixel, Cycles the pixel's area: sharp texel edges would
    differ by the filter, not by the lightmap), through an Image Texture on the default UV
    map via a Mapping node (``repeat`` times across: KHR_texture_transform in the glTF), in
    a new pure diffuse material per object (the others keep theirs)."""
    bpy.ops.wm.open_mainfile(filepath=src)
    rng = np.random.default_rng(17)
    y, x = np.mgrid[0:texels, 0:texels]
    tile = texels // 4
    tone = rng.uniform(0.25, 0.9, (4, 4, 3))[y // tile, x // tile]
    # a periodic box blur, so the repeat stays seamless
    tone = uniform_filter(tone, size=(max(1, tile // 2),) * 2 + (1,), mode="wrap")
    px = np.ones((texels, texels, 4), np.float32)
    px[..., :3] = tone
    img = bpy.data.images.new("Tiles", texels, texels, alpha=True, float_buffer=False)
    img.pixels.foreach_set(px.ravel())
    img.update()
    img.pack()
    for name in ("Floor", "BackWall"):
        obj = bpy.data.objects[name]
        mat = bpy.data.materials.new(f"{name}Tiles")
        nt = mat.node_tree
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = img
        mapping = nt.nodes.new("ShaderNodeMapping")
        mapping.inputs["Scale"].default_value = (repeat, repeat, 1.0)
        coord = nt.nodes.new("ShaderNodeTexCoord")
        nt.links.new(coord.outputs["UV"], mapping.inputs["Vector"])
        nt.links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
        bsdf = nt.nodes["Principled BSDF"]
        nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        # pure diffuse like the sample scenes: three.js (r16x+) takes its specular lobe's
        # share from the diffuse term, which would show beside the lightmap's convention
        bsdf.inputs["Specular IOR Level"].default_value = 0.0
        bsdf.inputs["Roughness"].default_value = 1.0
        obj.data.materials.clear()
        obj.data.materials.append(mat)
    bpy.ops.wm.save_as_mainfile(filepath=dst)


def frame_meshes(width: int, height: int) -> None:
    """Point the open file's camera (made if missing) at its meshes: at the mean of their
    bounding boxes' centres, from 0.45 / -0.45 / 0.35 of their spread (the 90th percentile of
    the centres' distances from it, so that one huge ground does not decide), and set the
    render size (the glTF export takes the camera's aspect from it)."""
    scene = bpy.context.scene
    centres = np.array([np.mean([o.matrix_world @ Vector(c) for c in o.bound_box], axis=0)
                        for o in scene.objects if o.type == "MESH"])
    c = centres.mean(axis=0)
    spread = max(float(np.quantile(np.linalg.norm(centres - c, axis=1), 0.9)) * 2.0, 1e-3)
    cam = scene.camera
    if cam is None:
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(cam)
        scene.camera = cam
    eye = Vector(c) + Vector((0.45 * spread, -0.45 * spread, 0.35 * spread))
    cam.location = eye
    cam.rotation_euler = (Vector(c) - eye).to_track_quat("-Z", "Y").to_euler()
    cam.data.clip_end = 20.0 * spread
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100


# --------------------------------------------------------------------------------------------
# Cycles: the lightmap-only frame


def _principled(mat):
    nt = mat.node_tree
    node = surface_node(nt, "ShaderNodeOutputMaterial")[0] if nt is not None else None
    return node if node is not None and node.bl_idname == "ShaderNodeBsdfPrincipled" else None


def _source(nt, sock):
    """The socket feeding ``sock`` (None when unlinked)."""
    return sock.links[0].from_socket if sock.is_linked else None


def _lightmap_texture(nt, image):
    """An Image Texture of ``image`` on the Lightmap UVs (bilinear, extended)."""
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = UV_LAYER
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image, tex.interpolation, tex.extension = image, "Linear", "EXTEND"
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    return tex.outputs["Color"]


def _sh_decode(nt, images, normal):
    """The socket of ``max(0, Y00 L00 + (2/3) Y1 L1 . normal)`` (E / pi) from the four
    coefficient images, ``normal`` a Blender world vector."""
    socks = [_lightmap_texture(nt, im) for im in images]
    weights = [Y00] + [(2.0 / 3.0) * Y1 * float(c) for c in normal]
    acc = None
    for sock, w in zip(socks, weights, strict=True):
        sc = nt.nodes.new("ShaderNodeVectorMath")
        sc.operation = "SCALE"
        nt.links.new(sock, sc.inputs[0])
        sc.inputs["Scale"].default_value = w
        if acc is None:
            acc = sc.outputs[0]
            continue
        add = nt.nodes.new("ShaderNodeVectorMath")
        add.operation = "ADD"
        nt.links.new(acc, add.inputs[0])
        nt.links.new(sc.outputs[0], add.inputs[1])
        acc = add.outputs[0]
    mx = nt.nodes.new("ShaderNodeVectorMath")
    mx.operation = "MAXIMUM"
    nt.links.new(acc, mx.inputs[0])
    mx.inputs[1].default_value = (0.0, 0.0, 0.0)
    return mx.outputs[0]


def _lightmap_material(mat, light):
    """A copy of ``mat`` whose surface is Emission(light x base colour x (1 - metallic))
    plus the Principled emission; ``light(node_tree)`` makes the light's socket (a lightmap
    texture, an SH decode); ``mat`` None is Blender's default surface."""
    if mat is None:
        mat = bpy.data.materials.new("Default")
    out = mat.copy()
    out.name = f"{mat.name}.lightmap"
    nt = out.node_tree
    p = _principled(out)
    nodes, links = nt.nodes, nt.links
    mul = nodes.new("ShaderNodeVectorMath")
    mul.operation = "MULTIPLY"
    links.new(light(nt), mul.inputs[0])
    base = p.inputs["Base Color"] if p is not None else None
    if base is not None and base.is_linked:
        links.new(_source(nt, base), mul.inputs[1])
    else:
        mul.inputs[1].default_value = tuple(base.default_value[:3]) if base else (0.8,) * 3
    metal = float(p.inputs["Metallic"].default_value) if p is not None else 0.0
    scale = nodes.new("ShaderNodeVectorMath")
    scale.operation = "SCALE"
    scale.inputs["Scale"].default_value = 1.0 - metal
    links.new(mul.outputs[0], scale.inputs[0])
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    links.new(scale.outputs[0], em.inputs["Color"])
    add = nodes.new("ShaderNodeAddShader")
    links.new(em.outputs[0], add.inputs[0])
    own = nodes.new("ShaderNodeEmission")
    if p is not None:
        color = p.inputs["Emission Color"]
        if color.is_linked:
            links.new(_source(nt, color), own.inputs["Color"])
        else:
            own.inputs["Color"].default_value = color.default_value
        own.inputs["Strength"].default_value = p.inputs["Emission Strength"].default_value
    else:
        own.inputs["Strength"].default_value = 0.0
    links.new(own.outputs[0], add.inputs[1])
    output = next(n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial"
                  and n.is_active_output)
    links.new(add.outputs[0], output.inputs["Surface"])
    return out


def _flat_material(name, value):
    mat = bpy.data.materials.new(name)
    nodes = mat.node_tree.nodes
    for n in list(nodes):
        if n.bl_idname != "ShaderNodeOutputMaterial":
            nodes.remove(n)
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*value, 1.0)
    em.inputs["Strength"].default_value = 1.0
    mat.node_tree.links.new(em.outputs[0], nodes["Material Output"].inputs["Surface"])
    return mat


def _assign(obj, materials):
    if not obj.material_slots:
        obj.data.materials.append(None)
    for slot, mat in zip(obj.material_slots, materials, strict=True):
        slot.link = "OBJECT"
        slot.material = mat


def _render(path: str, width: int, height: int, samples: int) -> np.ndarray:
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 0
    scene.cycles.seed = 1
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    bg = scene.world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Strength"].default_value = 0.0
    for obj in scene.objects:
        if obj.type == "LIGHT":
            obj.hide_render = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path, check_existing=False)
    px = np.empty(width * height * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(height, width, 4)[..., :3].astype(np.float64)


def cycles_lightmap_frame(folder: str, width: int, height: int, samples: int = 64,
                          sh: tuple | None = None):
    """Render the open file's camera twice with Cycles (in ``folder``): every baked object
    as Emission(lightmap x albedo) + its emission, every other mesh as its emission only
    (black here); then every mesh as its index + 1 (for the edge mask). Returns
    ``(linear (h, w, 3), ids (h, w) int)``, rows from the bottom. Changes the open file.
    ``sh`` ``(files, normal)``: the light is the directional lightmaps' decode at the one
    Blender world ``normal`` instead (``files``: object name -> its four ``_sh_`` EXRs)."""
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    for obj in meshes:
        image = obj.radiosity.image
        mats = [s.material for s in obj.material_slots] or [None]
        if image is not None and sh is not None:
            files, normal = sh
            ims = [bpy.data.images.load(f, check_existing=True) for f in files[obj.name]]
            for im in ims:
                im.colorspace_settings.name = "Non-Color"
            _assign(obj, [_lightmap_material(m, functools.partial(_sh_decode, images=ims,
                                                                   normal=normal))
                          for m in mats])
        elif image is not None:
            _assign(obj, [_lightmap_material(m, functools.partial(_lightmap_texture,
                                                                   image=image))
                          for m in mats])
        else:
            _assign(obj, [_flat_material(f"{obj.name}.dark", (0, 0, 0)) for _ in mats])
    frame = _render(os.path.join(folder, "cycles_frame.exr"), width, height, samples)
    for i, obj in enumerate(meshes):
        idm = _flat_material(f"{obj.name}.id", (i + 1.0, i + 1.0, i + 1.0))
        _assign(obj, [idm] * len(obj.material_slots))
    ids = _render(os.path.join(folder, "cycles_ids.exr"), width, height, 16)[..., 0]
    pure = np.abs(ids - np.rint(ids)) < 1e-4
    return frame, np.where(pure, np.rint(ids), -1).astype(np.int64)


def read_png_linear(png: str) -> np.ndarray:
    """(h, w, 3) linear values of an 8-bit sRGB PNG, rows from the bottom (Blender's order)."""
    img = bpy.data.images.load(png, check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(px)  # the stored bytes / 255 for an 8-bit image
    bpy.data.images.remove(img)
    return srgb_decode(px.reshape(h, w, 4)[..., :3].astype(np.float64))


def write_png_srgb(linear: np.ndarray, png: str) -> None:
    """Save linear ``(h, w, 3)`` (rows from the bottom) as an 8-bit sRGB PNG."""
    h, w = linear.shape[:2]
    rgba = np.full((h, w, 4), 255, dtype=np.uint8)
    rgba[..., :3] = np.rint(srgb_encode(linear) * 255.0).astype(np.uint8)
    Path(png).write_bytes(png_bytes(rgba))


def compare_frames(engine: np.ndarray, reference: np.ndarray, ids: np.ndarray) -> dict:
    """Mean relative difference of the engine's frame to the reference over the lit
    interior pixels: a mesh (id > 0) on the pixel and its eight neighbours (silhouettes and
    the pixels Cycles' box filter mixes are left out), no channel at 1 or above (where an
    8-bit frame clips), luminance at least :data:`LIT_SHARE` of the reference's 99th
    percentile."""
    lum = reference @ np.array([0.2126, 0.7152, 0.0722])
    eng = engine @ np.array([0.2126, 0.7152, 0.0722])
    pad = np.pad(ids, 1, constant_values=-1)
    h, w = ids.shape
    same = np.ones((h, w), dtype=bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            same &= pad[dy:dy + h, dx:dx + w] == ids
    # (an 8-bit frame clips at 1: the emitters' own pixels cannot be compared)
    interior = same & (ids > 0) & (reference.max(axis=2) < 1.0)
    lit = interior & (lum >= LIT_SHARE * np.quantile(lum[ids > 0], 0.99))
    rel = np.abs(eng[lit] - lum[lit]) / lum[lit]
    rgb_rel = np.abs(engine[lit] - reference[lit]).sum(axis=1) / reference[lit].sum(axis=1)
    return {"mean_relative": float(rel.mean()), "rgb_mean_relative": float(rgb_rel.mean()),
            "p95_relative": float(np.quantile(rel, 0.95)),
            "mean_ratio": float(eng[lit].sum() / lum[lit].sum()),
            "pixels": int(lit.sum()), "interior": int(interior.sum())}
