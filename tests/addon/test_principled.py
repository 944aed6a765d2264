"""The Principled BSDF's diffuse weight under its specular layer, against Cycles' own bake."""

import bpy
import numpy as np
import pytest
from radiosity_baker.addon.blender.materials import material_info
from radiosity_baker.core.materials.principled import (
    diffuse_weight,
    normal_reflectance,
    specular_mean,
)

# (roughness, IOR, Specular IOR Level) away from the measured table's IOR 1.5 / level 0.5
CASES = [(0.35, 1.45, 0.6), (0.8, 1.33, 0.5), (0.65, 1.5, 0.3), (0.25, 1.4, 0.8),
         (0.05, 1.6, 0.5), (1.0, 1.5, 1.0), (0.5, 1.5, 0.0), (0.9, 2.4, 0.5), (0.45, 3.5, 0.5),
         (0.72, 1.5, 0.5)]


def _cycles_diffuse_color(roughness, ior, level):
    """Cycles' DIFFUSE COLOR bake of a white Principled plane (1 sample, 4 x 4 texels)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=1)
    ob = bpy.context.active_object
    mat = bpy.data.materials.new("white")
    ob.data.materials.append(mat)
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (1, 1, 1, 1)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["IOR"].default_value = ior
    bsdf.inputs["Specular IOR Level"].default_value = level
    out = bpy.data.images.new("out", 4, 4, float_buffer=True, is_data=True)
    target = nt.nodes.new("ShaderNodeTexImage")
    target.image = out
    nt.nodes.active = target
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.bake(type="DIFFUSE", pass_filter={"COLOR"}, margin=0, use_clear=True,
                        target="IMAGE_TEXTURES")
    px = np.empty(4 * 4 * 4, np.float32)
    out.pixels.foreach_get(px)
    return px.reshape(-1, 4)[:, :3], mat


@pytest.mark.parametrize("roughness,ior,level", CASES)
def test_diffuse_weight_matches_cycles_and_the_bridge_reads_it(roughness, ior, level):
    cyc, mat = _cycles_diffuse_color(roughness, ior, level)
    want = float(diffuse_weight(roughness, ior, level))
    np.testing.assert_allclose(cyc, want, atol=3e-4)
    info = material_info(mat)
    np.testing.assert_allclose(info.offset, want, atol=1e-12)


def test_no_specular_layer_keeps_the_base_color():
    assert diffuse_weight(0.3, 1.5, 0.0) == 1.0
    assert diffuse_weight(0.3, 1.0, 0.5) == 1.0
    assert normal_reflectance(1.5, 0.5) == pytest.approx(0.04)
    # a smooth layer takes F0, a rough one less
    assert diffuse_weight(0.0, 1.5, 0.5) == pytest.approx(0.96, abs=1e-6)
    assert 0.96 < diffuse_weight(1.0, 1.5, 0.5) < 0.99


def _cycles_glossy_color(roughness, ior, level, mu):
    """Cycles' GLOSSY COLOR (the specular layer's directional albedo) of a white Principled
    plane seen from a camera at ``acos(mu)`` to its normal."""
    _, mat = _cycles_diffuse_color(roughness, ior, level)
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.type = "ORTHO"
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.bake.view_from = "ACTIVE_CAMERA"
    out = bpy.data.images["out"]
    vals = []
    for m in np.atleast_1d(mu):
        th = float(np.arccos(m))
        cam.location = (0.0, -10.0 * np.sin(th), 10.0 * np.cos(th))
        cam.rotation_euler = (th, 0.0, 0.0)
        bpy.ops.object.bake(type="GLOSSY", pass_filter={"COLOR"}, margin=0, use_clear=True,
                            target="IMAGE_TEXTURES")
        px = np.empty(4 * 4 * 4, np.float32)
        out.pixels.foreach_get(px)
        vals.append(float(px.reshape(-1, 4)[:, 0].mean()))
    return np.array(vals), mat


@pytest.mark.parametrize("roughness,ior,level", CASES)
def test_specular_mean_matches_cycles_and_the_bridge_passes_it_on(roughness, ior, level):
    # the cosine-weighted hemispherical mean of Cycles' directional albedo, by 8-point
    # Gauss-Legendre quadrature in mu, away from the table's points (measured: at most 6e-4
    # off)
    x, w = np.polynomial.legendre.leggauss(8)
    mu, w = (x + 1.0) / 2.0, w / 2.0
    E, mat = _cycles_glossy_color(roughness, ior, level, mu)
    e_mean = 2.0 * float((w * mu * E).sum())
    assert float(specular_mean(roughness, ior, level)) == pytest.approx(e_mean, abs=1e-3)
    # a white Principled BSDF passes on all it receives: 1 - E_mean diffusely, E_mean glossily
    info = material_info(mat)
    offset, scale = info.passed_on()
    np.testing.assert_allclose(offset, 1.0, atol=1e-9)
    # a grey one passes on grey x (1 - E_mean) + E_mean, more than its lightmap albedo
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.5, 0.5, 0.5, 1)
    info = material_info(mat)
    want = 0.5 * (1.0 - float(specular_mean(roughness, ior, level))) + float(
        specular_mean(roughness, ior, level))
    np.testing.assert_allclose(info.passed_on()[0], want, atol=1e-9)
    assert (info.passed_on()[0] >= info.offset - 1e-12).all()


def _closed_room_blend(path, roughness):
    """A closed 2 m cube seen from inside, one grey Principled material, a point light."""
    import bmesh

    bpy.ops.wm.read_factory_settings(use_empty=True)
    me = bpy.data.meshes.new("Room")
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=2.0)
    bmesh.ops.reverse_faces(bm, faces=bm.faces[:])  # normals inwards
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new("Room", me)
    bpy.context.scene.collection.objects.link(ob)
    mat = bpy.data.materials.new("grey")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.6, 0.6, 0.6, 1)
    bsdf.inputs["Roughness"].default_value = roughness
    me.materials.append(mat)
    light = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    light.data.energy = 200.0
    light.data.shadow_soft_size = 0.0
    light.location = (0.3, -0.2, 0.4)
    bpy.context.scene.collection.objects.link(light)
    bpy.context.scene.world = None
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def test_a_closed_principled_room_matches_cycles(tmp_path):
    """In a closed room most light has bounced, and a Principled wall passes on its specular
    layer's reflection too (Base Color x (1 - E_mean) + E_mean, core.materials.principled). Measured
    against Cycles (Filter Glossy off): +3.6 % at roughness 0.3 (the point light's first
    bounce meets the layer near normal incidence, where it reflects less than its mean),
    +0.7 % at roughness 1; with the lightmap albedo alone -9.9 % and -3.4 %."""

    import radiosity_baker

    from ..support import cycles_compare

    blend = tmp_path / "room.blend"
    _closed_room_blend(blend, 0.3)
    try:
        out = cycles_compare.compare(str(blend), 64, "default", 64, cache=False)
    finally:
        if hasattr(bpy.types.Scene, "radiosity"):
            radiosity_baker.unregister()
    np.testing.assert_allclose(out["mean_ratio"]["Room"], 1.0, atol=0.05)
    assert out["pooled"]["relative_rmse"] < 0.06, out["pooled"]
