"""Materials as addon/blender/ reads them: image textures on the diffuse colour, Add / Mix
Shaders, and linked duplicates that each get their own lightmap."""

import bpy
import numpy as np
import pytest
from radiosity_baker.addon import pipeline
from radiosity_baker.addon.blender.materials import image_pixels, material_info, material_values
from radiosity_baker.addon.blender.scene import default_bake_objects, read_scene
from radiosity_baker.addon.blender.uvs import ensure_lightmap_uvs
from radiosity_baker.core.materials.principled import diffuse_weight
from radiosity_baker.core.materials.textures import CLIP, CLOSEST, LINEAR, REPEAT

SQUARE_UV = [(0, 0), (1, 0), (1, 1), (0, 1)]


def _read(objects=None):
    scene = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    bake = objects if objects is not None else default_bake_objects(dg.view_layer)
    ensure_lightmap_uvs(bake, scene.radiosity, dg)
    dg.update()
    return read_scene(dg, bake)


def _rows(s, name):
    idx = [i for i, o in enumerate(s.objects) if o.name == name]
    assert len(idx) == 1, name
    return np.flatnonzero(s.object_index == idx[0])


def _set_uv(mesh, name, per_vertex):
    """A UV layer ``name`` whose loop UVs are ``per_vertex[vertex index]``."""
    layer = mesh.uv_layers.get(name) or mesh.uv_layers.new(name=name)
    vi = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", vi)
    layer.uv.foreach_set("vector", np.asarray(per_vertex, np.float32)[vi].ravel())
    return layer


def _image(name, rgb, float_buffer=True, colorspace=None, pack=True):
    """A ``w x h`` image from an (h, w, 3) array (row 0 at the bottom), alpha 1."""
    h, w = rgb.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=float_buffer)
    if colorspace:
        img.colorspace_settings.name = colorspace
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = rgb
    img.pixels.foreach_set(px.ravel())
    img.update()
    if pack:
        img.pack()
    return img


def _textured(name, img, uv_map=None, extension="REPEAT", interpolation="Linear",
              multiply=None):
    """Principled material whose Base Color is an Image Texture (optionally via a UV Map node
    and a Multiply colour mix with ``multiply``)."""
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    # no specular layer: these tests are about the texture (the layer's diffuse weight is
    # tested against Cycles in test_principled.py)
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.extension = extension
    tex.interpolation = interpolation
    out = tex.outputs["Color"]
    if multiply is not None:
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.inputs["Factor"].default_value = 1.0
        nt.links.new(out, mix.inputs[6])  # A (colour)
        mix.inputs[7].default_value = (*multiply, 1.0)  # B (colour)
        out = mix.outputs[2]  # Result (colour)
    nt.links.new(out, bsdf.inputs["Base Color"])
    if uv_map is not None:
        uvnode = nt.nodes.new("ShaderNodeUVMap")
        uvnode.uv_map = uv_map
        nt.links.new(uvnode.outputs["UV"], tex.inputs["Vector"])
    return mat


@pytest.fixture
def lit_plane(addon, build):
    """A 2 x 2 m square (user UVs = the unit square) under an emissive lamp."""
    plane = build.link("Plane", build.plane_mesh("PlaneMesh", 1.0))
    _set_uv(plane.data, "UVMap", SQUARE_UV)
    build.emissive_lamp(z=2.0)
    props = bpy.context.scene.radiosity
    props.resolution_mode = "FIXED"
    props.resolution = 16
    return plane


def _area_means(tri_uv, pixel_of_uv, n=800):
    """Independent per-triangle mean: a dense grid of UV points, point-in-triangle tests."""
    g = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(g, g)
    p = np.stack([u.ravel(), v.ravel()], 1)
    val = pixel_of_uv(p)
    out = []
    for t in tri_uv:
        a, b, c = t
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        l1 = ((p[:, 0] - a[0]) * (c[1] - a[1]) - (p[:, 1] - a[1]) * (c[0] - a[0])) / d
        l2 = ((b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])) / d
        inside = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
        out.append(val[inside].mean(axis=0))
    return np.array(out)


def test_image_texture_on_base_color(lit_plane):
    # 4 x 4 float image, one colour per texel, CLOSEST: each texel a constant square of UV
    rgb = np.random.default_rng(0).uniform(0.05, 0.95, (4, 4, 3)).astype(np.float32)
    img = _image("Tex", rgb)
    lit_plane.data.materials.append(_textured("TexMat", img, interpolation="Closest"))
    s, info = _read()
    assert not [w for w in info.warnings if "TexMat" in w]
    tx = s.textures
    assert tx is not None and len(tx.images) == 1
    np.testing.assert_array_equal(tx.images[0], rgb)  # [y, x], bottom row first
    assert tx.interpolation[0] == CLOSEST and tx.wrap[0] == REPEAT
    rows = _rows(s, "Plane")
    assert (tx.tri_texture[rows] == 0).all()
    assert (tx.tri_texture[_rows(s, "Lamp")] == -1).all()
    np.testing.assert_allclose(tx.tri_scale[rows], 1.0)
    np.testing.assert_allclose(tx.tri_offset[rows], 0.0)
    # texture UVs = the user's UVMap at each corner (the plane is 2 x 2 around the origin)
    corners = s.triangles[rows][..., :2]
    np.testing.assert_allclose(tx.tri_uv[rows], (corners + 1.0) / 2.0, atol=1e-6)
    # lightmap UVs are a different layer
    assert not np.allclose(s.uvs[rows], tx.tri_uv[rows])

    # Scene.albedo holds each triangle's area mean of the texture
    def texel(p):
        return rgb[np.floor(p[:, 1] * 4).astype(int), np.floor(p[:, 0] * 4).astype(int)]

    expected = _area_means(tx.tri_uv[rows], texel)
    np.testing.assert_allclose(s.albedo[rows], expected, atol=4e-3)
    assert abs(s.albedo[rows].mean(axis=0) - rgb.reshape(-1, 3).mean(axis=0)).max() < 4e-3


def test_uv_map_node_wrap_and_multiply(lit_plane):
    mesh = lit_plane.data
    _set_uv(mesh, "Second", [(2 * u, 3 * v) for u, v in SQUARE_UV])  # not the render layer
    assert mesh.uv_layers["UVMap"].active_render
    rgb = np.full((4, 4, 3), 0.5, np.float32)
    img = _image("Grey", rgb)
    mat = _textured("Mul", img, uv_map="Second", extension="CLIP", multiply=(0.5, 1.0, 0.2))
    mesh.materials.append(mat)
    s, info = _read()
    rows = _rows(s, "Plane")
    tx = s.textures
    corners = s.triangles[rows][..., :2]
    np.testing.assert_allclose(tx.tri_uv[rows], (corners + 1.0) / 2.0 * [2, 3], atol=1e-6)
    assert tx.wrap[0] == CLIP and tx.interpolation[0] == LINEAR
    np.testing.assert_allclose(tx.tri_scale[rows], [[0.5, 1.0, 0.2]] * len(rows))
    # CLIP: black outside [0, 1]^2, which is 1 / 6 of the second layer's square
    # (minus the half-texel fade to black at the image border, 1.5 of 24 texel widths)
    grey = 0.5 * np.array([0.5, 1.0, 0.2])
    covered = (1 - 0.5 / 4) ** 2 / 6  # the fully grey part: u in [0, 7/8], v in [0, 7/8]
    fade = (1.0 - 0.5 / 4) * (0.5 / 4) * 0.5 * 2 / 6 + (0.5 / 4) ** 2 * 0.25 / 6
    mean = np.average(s.albedo[rows], axis=0)
    np.testing.assert_allclose(mean, grey * (covered + fade), rtol=0.02)


def test_srgb_byte_images_are_linearised_float_images_are_not(lit_plane):
    floor = lit_plane
    rgb = np.full((4, 4, 3), 0.5, np.float32)
    byte = _image("Byte", rgb, float_buffer=False, colorspace="sRGB")
    floor.data.materials.append(_textured("ByteMat", byte))
    s, _ = _read()
    value = 128 / 255  # what the byte image stores
    # kept as stored and decoded after the lookup (Cycles interpolates sRGB bytes as stored)
    assert s.textures.srgb[0]
    np.testing.assert_allclose(s.textures.images[0], value, atol=1e-6)
    np.testing.assert_allclose(s.albedo[_rows(s, "Plane")], 0.2158605, atol=1e-4)
    # Non-Color byte images and float images (whatever their tag) are used as they are
    byte.colorspace_settings.name = "Non-Color"
    s, _ = _read()
    assert not s.textures.srgb[0]
    np.testing.assert_allclose(s.textures.images[0], value, atol=1e-6)
    flt = _image("Float", rgb, float_buffer=True, colorspace="sRGB")
    floor.data.materials[0].node_tree.nodes["Image Texture"].image = flt
    s, _ = _read()
    np.testing.assert_allclose(s.textures.images[0], 0.5, atol=1e-6)


def test_image_colour_matches_cycles(lit_plane, tmp_path):
    """Independent check of the colour handling: Cycles renders an Emission shader fed by the
    same images; the emitted radiance equals the linear value addon/blender/ reads."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.use_denoising = False
    scene.cycles.device = "CPU"
    scene.view_settings.view_transform = "Standard"
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.render.image_settings.file_format = "OPEN_EXR"
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 0.5
    cam.location = (0, 0, 1)
    scene.collection.objects.link(cam)
    scene.camera = cam
    bpy.data.objects.remove(bpy.data.objects["Lamp"])
    mat = bpy.data.materials.new("Glow")
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    tex = nt.nodes.new("ShaderNodeTexImage")
    nt.links.new(tex.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    lit_plane.data.materials.append(mat)
    rgb = np.full((4, 4, 3), [0.2, 0.5, 0.8], np.float32)
    for i, (is_float, space) in enumerate([(False, "sRGB"), (False, "Non-Color"),
                                           (True, "sRGB")]):
        img = _image(f"Img{i}", rgb, float_buffer=is_float, colorspace=space)
        tex.image = img
        ours = image_pixels(img)[0, 0]
        scene.render.filepath = str(tmp_path / f"r{i}.exr")
        bpy.ops.render.render(write_still=True)
        r = bpy.data.images.load(scene.render.filepath)
        px = np.empty(16 * 4, np.float32)
        r.pixels.foreach_get(px)
        np.testing.assert_allclose(px.reshape(-1, 4)[:, :3].mean(axis=0), ours, rtol=0.01)


def _mix_material(name, kind, first, second, factor=0.5):
    """A Mix / Add Shader material of two shaders ``(bl_idname, {input: value})``."""
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    mix = nt.nodes.new(kind)
    offset = 0
    if kind == "ShaderNodeMixShader":
        mix.inputs[0].default_value = factor
        offset = 1
    for k, (idname, inputs) in enumerate((first, second)):
        if idname is None:
            continue
        node = nt.nodes.new(idname)
        for key, value in inputs.items():
            node.inputs[key].default_value = value
        nt.links.new(node.outputs[0], mix.inputs[offset + k])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


DIFFUSE = ("ShaderNodeBsdfDiffuse", {"Color": (0.2, 0.4, 0.6, 1.0)})
# (rough and a weaker specular layer: its diffuse weight, 0.9932, scales the Base Color)
PRINCIPLED = ("ShaderNodeBsdfPrincipled", {"Base Color": (0.8, 0.4, 0.2, 1.0),
                                           "Roughness": 1.0, "Specular IOR Level": 0.25})
W = float(diffuse_weight(1.0, 1.5, 0.25))
EMISSION = ("ShaderNodeEmission", {"Color": (1.0, 0.5, 0.0, 1.0), "Strength": 3.0})


@pytest.mark.parametrize(
    "kind, first, second, factor, albedo, emission",
    [
        ("ShaderNodeAddShader", DIFFUSE, EMISSION, None, [0.2, 0.4, 0.6], [3.0, 1.5, 0.0]),
        ("ShaderNodeAddShader", EMISSION, PRINCIPLED, None, [0.8 * W, 0.4 * W, 0.2 * W],
         [3.0, 1.5, 0.0]),
        # Mix: (1 - f) of the first shader, f of the second
        ("ShaderNodeMixShader", PRINCIPLED, EMISSION, 0.25,
         [0.6 * W, 0.3 * W, 0.15 * W], [0.75, 0.375, 0.0]),
        ("ShaderNodeMixShader", EMISSION, DIFFUSE, 0.25, [0.05, 0.1, 0.15], [2.25, 1.125, 0.0]),
        ("ShaderNodeMixShader", DIFFUSE, (None, {}), 0.5, [0.1, 0.2, 0.3], [0, 0, 0]),
    ],
)
def test_add_and_mix_shaders(addon, kind, first, second, factor, albedo, emission):
    mat = _mix_material("MixMat", kind, first, second, factor)
    info = material_info(mat)
    assert info.warning is None
    np.testing.assert_allclose(info.offset, albedo, atol=1e-6)
    np.testing.assert_allclose(info.emission, emission, atol=1e-6)
    a, e, w = material_values(mat)
    np.testing.assert_allclose(a, albedo, atol=1e-6)
    assert w is None


def test_mix_shader_of_a_textured_diffuse_scales_the_texture(lit_plane):
    rgb = np.full((2, 2, 3), 0.6, np.float32)
    img = _image("Tex", rgb)
    mat = _mix_material("MixTex", "ShaderNodeMixShader", DIFFUSE, EMISSION, 0.25)
    nt = mat.node_tree
    diffuse = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeBsdfDiffuse")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], diffuse.inputs["Color"])
    lit_plane.data.materials.append(mat)
    s, info = _read()
    rows = _rows(s, "Plane")
    np.testing.assert_allclose(s.textures.tri_scale[rows], 0.75)
    np.testing.assert_allclose(s.albedo[rows], 0.45, atol=1e-6)
    np.testing.assert_allclose(s.emission[rows], [[0.75, 0.375, 0.0]] * len(rows))


def test_unsupported_set_ups_fall_back_with_a_warning(addon, build):
    # a linked Mix factor
    mat = _mix_material("LinkedFac", "ShaderNodeMixShader", DIFFUSE, EMISSION)
    mat.diffuse_color = (0.1, 0.2, 0.3, 1.0)
    nt = mat.node_tree
    nt.links.new(nt.nodes.new("ShaderNodeValue").outputs[0], nt.nodes["Mix Shader"].inputs[0])
    info = material_info(mat)
    assert "Factor" in info.warning and "Display Color" in info.warning
    np.testing.assert_allclose(info.offset, [0.1, 0.2, 0.3])
    # Generated texture coordinates (through a Mapping node) on the texture's Vector
    img = _image("T", np.full((2, 2, 3), 0.5, np.float32))
    mat = _textured("Mapped", img)
    nt = mat.node_tree
    mapping = nt.nodes.new("ShaderNodeMapping")
    nt.links.new(mapping.outputs[0], nt.nodes["Image Texture"].inputs["Vector"])
    coords = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    info = material_info(mat)
    assert info.texture is None and "Vector" in info.warning
    # a Normal-type Mapping node
    nt.links.new(coords.outputs["UV"], mapping.inputs["Vector"])
    mapping.vector_type = "NORMAL"
    info = material_info(mat)
    assert info.texture is None and "Normal-type Mapping" in info.warning
    # a Glossy shader inside an Add
    mat = _mix_material("Gloss", "ShaderNodeAddShader", DIFFUSE, ("ShaderNodeBsdfGlossy", {}))
    assert "Glossy" in material_info(mat).warning
    # an image without pixels (missing file)
    missing = bpy.data.images.new("Missing", 4, 4)
    missing.source = "FILE"
    missing.filepath = "//does/not/exist.png"
    info = material_info(_textured("Missing", missing))
    assert info.texture is None and "without pixels" in info.warning


def test_linked_duplicates_bake_their_own_lightmaps(addon, build):
    mesh = build.plane_mesh("Shared", 1.0)
    mesh.materials.append(build.principled("Grey", (0.5, 0.5, 0.5)))
    a = build.link("A", mesh, (0, 0, 0))
    b = build.link("B", mesh, (3, 0, 0))
    light = bpy.data.objects.new("Bulb", bpy.data.lights.new("Bulb", "POINT"))
    light.data.energy = 100.0
    light.data.shadow_soft_size = 0.0
    light.location = (0, 0, 1)
    bpy.context.scene.collection.objects.link(light)
    props = bpy.context.scene.radiosity
    props.preset = "draft"
    props.resolution_mode = "FIXED"
    props.resolution = 16
    props.output_dir = ""
    dg = bpy.context.evaluated_depsgraph_get()
    result, images, report = pipeline.bake_scene(bpy.context.scene, dg, [a, b])
    assert set(images) == {"A", "B"}
    assert images["A"] != images["B"]
    assert a.radiosity.image == images["A"] and b.radiosity.image == images["B"]
    assert len(mesh.uv_layers) == 2  # one Lightmap layer, shared by the mesh's users

    def pixels(img):
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(16, 16, 4)

    pa, pb = pixels(images["A"]), pixels(images["B"])
    assert not np.allclose(pa, pb)
    # texel centres inside a Lightmap triangle -> world points; closed-form radiance there:
    # L = albedo / pi * P cos / (4 pi r^2), cos = d / r (nothing else reflects: coplanar)
    layer = mesh.uv_layers["Lightmap"]
    co = np.array([v.co[:] for v in mesh.vertices])
    g = (np.arange(16) + 0.5) / 16
    u, v = np.meshgrid(g, g)  # [y, x]
    centre = np.stack([u, v], -1).reshape(-1, 2)
    world = np.full((256, 3), np.nan)
    for t in mesh.loop_triangles:
        uv = np.array([layer.uv[i].vector[:] for i in t.loops])
        m = np.array([uv[1] - uv[0], uv[2] - uv[0]]).T
        lam = np.linalg.solve(m, (centre - uv[0]).T).T
        inside = (lam >= 1e-3).all(axis=1) & (lam.sum(axis=1) <= 1 - 1e-3)
        p = co[list(t.vertices)]
        world[inside] = p[0] + lam[inside] @ np.array([p[1] - p[0], p[2] - p[0]])
    ok = np.isfinite(world[:, 0])
    assert ok.sum() > 50
    for obj, px in ((a, pa), (b, pb)):
        x = world[ok] + np.array(obj.location)
        r = np.linalg.norm(x - np.array(light.location), axis=1)
        albedo = 0.5 * float(diffuse_weight(0.5, 1.5, 0.5))  # the default Principled layer
        expect = albedo / np.pi * 100.0 / (4 * np.pi * r**2) * (1.0 / r)
        got = px.reshape(-1, 4)[ok]
        assert (got[:, 3] == 1).all()
        np.testing.assert_allclose(got[:, 0], expect, rtol=0.03)
    # and the object under the light is much brighter
    assert pa[..., 0][pa[..., 3] > 0].mean() > 3 * pb[..., 0][pb[..., 3] > 0].mean()
