"""Cycles' bake jitter, the model both texel filters are built on: uniform over a square
``core.materials.texel_filter.TEXEL_JITTER`` = 0.5 texel wide about the texel's centre.

A texture with a sharp step (black, then white, nearest-pixel lookups) is baked onto a
lightmap whose texels are moved across the step by sub-texel shifts: the texel the step
crosses takes the share of its jittered samples beyond the step, which is the jitter's
distribution along that axis. Measured in bpy 5.0.1 (2048 samples, 21 shifts): the value
falls linearly from 1 to 0 between offsets -0.25 and +0.25, for a DIFFUSE COLOR bake and for
the COMBINED bake of an emitting surface alike, not along the Blackman-Harris of width 1 that
the light's footprint rule assumed before (0.75 where the square gives 0.70 at -0.1).
"""

import numpy as np
import pytest
from radiosity_baker.core.materials.texel_filter import TEXEL_JITTER, filter_points
from radiosity_baker.core.texels.footprint import FOOTPRINT_OFFSETS

bpy = pytest.importorskip("bpy")

RES = 16


def _step_plane(emit: bool):
    """A 1 m plane, its texture UVs 0..1 over a step texture (black for u < 0.5), and a
    ``Lightmap`` layer to shift; the material shows the texture as base colour or emission."""
    me = bpy.data.meshes.new("P")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [], [(0, 1, 2, 3)])
    me.update()
    ob = bpy.data.objects.new("P", me)
    bpy.context.scene.collection.objects.link(ob)
    tex_uv, lightmap = me.uv_layers.new(name="UVMap"), me.uv_layers.new(name="Lightmap")
    im = bpy.data.images.new("step", width=4096, height=4, float_buffer=True, is_data=True)
    px = np.zeros((4, 4096, 4), np.float32)
    px[..., 3] = 1.0
    px[:, 2048:, :3] = 1.0
    im.pixels.foreach_set(px.ravel())
    mat = bpy.data.materials.new("M")
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    tn = nt.nodes.new("ShaderNodeTexImage")
    tn.image, tn.interpolation = im, "Closest"
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "UVMap"
    nt.links.new(uvn.outputs["UV"], tn.inputs["Vector"])
    if emit:
        nt.links.new(tn.outputs["Color"], bsdf.inputs["Emission Color"])
        bsdf.inputs["Emission Strength"].default_value = 1.0
        bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    else:
        nt.links.new(tn.outputs["Color"], bsdf.inputs["Base Color"])
    me.materials.append(mat)
    target = bpy.data.images.new("T", width=RES, height=RES, float_buffer=True, is_data=True)
    bn = nt.nodes.new("ShaderNodeTexImage")
    bn.image, bn.select = target, True
    nt.nodes.active = bn
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    corners = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], np.float64)
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    tex_uv.uv.foreach_set("vector", corners[loops].ravel().astype(np.float32))
    return me, lightmap, corners[loops], target


@pytest.mark.parametrize("emit", [False, True])
def test_cycles_jitters_a_texels_samples_over_a_square_half_a_texel_wide(blank, emit):
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 512
    sc.cycles.use_denoising = False
    sc.cycles.use_adaptive_sampling = False
    me, lightmap, uv, target = _step_plane(emit)
    offsets = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    got = []
    for off in offsets:
        # texel column RES / 2 has its centre ``off`` texels left of the step
        lightmap.uv.foreach_set("vector", (uv + [(off + 0.5) / RES, 0.0]).ravel()
                                .astype(np.float32))
        me.update()
        kind = dict(type="COMBINED", pass_filter={"EMIT"}) if emit else dict(
            type="DIFFUSE", pass_filter={"COLOR"})
        assert bpy.ops.object.bake(**kind, margin=0, use_clear=True, target="IMAGE_TEXTURES",
                                   save_mode="INTERNAL", uv_layer="Lightmap") == {"FINISHED"}
        px = np.empty(RES * RES * 4, np.float32)
        target.pixels.foreach_get(px)
        img = px.reshape(RES, RES, 4)[..., 0]
        white = img[4:12, RES // 2 + 3].mean()  # (a texel wholly past the step)
        got.append(img[4:12, RES // 2].mean() / white)
    got = np.array(got)
    box = np.clip(0.5 - offsets / TEXEL_JITTER, 0.0, 1.0)  # the share beyond the step
    # 8 texels x 512 samples: binomial noise under 0.01
    np.testing.assert_allclose(got, box, atol=0.03)
    # the footprint rule takes the same square's quantiles on each axis
    np.testing.assert_allclose(np.sort(np.unique(np.r_[FOOTPRINT_OFFSETS[:, 0], 0.0])),
                               filter_points(9), atol=1e-12)
