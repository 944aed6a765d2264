"""The Principled BSDF's diffuse weight under its specular layer, against Cycles' own bake."""

import bpy
import numpy as np
import pytest
from radiosity_baker.addon import bridge
from radiosity_baker.core.principled import diffuse_weight, normal_reflectance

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
    info = bridge.material_info(mat)
    np.testing.assert_allclose(info.offset, want, atol=1e-12)


def test_no_specular_layer_keeps_the_base_color():
    assert diffuse_weight(0.3, 1.5, 0.0) == 1.0
    assert diffuse_weight(0.3, 1.0, 0.5) == 1.0
    assert normal_reflectance(1.5, 0.5) == pytest.approx(0.04)
    # a smooth layer takes F0, a rough one less
    assert diffuse_weight(0.0, 1.5, 0.5) == pytest.approx(0.96, abs=1e-6)
    assert 0.96 < diffuse_weight(1.0, 1.5, 0.5) < 0.99
