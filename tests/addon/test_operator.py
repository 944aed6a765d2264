"""bpy.ops.radiosity.bake() on tiny scenes."""

import os

import bpy
import numpy as np
import pytest


def _pixels(img):
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)


def test_bake_operator_sets_images(addon, build):
    floor, box, lamp = build.tiny_room(resolution=16)
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    for obj in (floor, box, lamp):
        img = obj.radiosity.image
        assert img is not None, obj.name
        assert tuple(img.size) == (16, 16)
        assert img.is_float and img.colorspace_settings.name == "Linear Rec.709"
        px = _pixels(img)
        assert set(np.unique(px[..., 3])) <= {0.0, 1.0}
        assert px[..., 3].sum() > 0
        assert np.isfinite(px).all() and (px[..., :3] >= 0).all()
    # the floor is lit, the lamp shows at least its own emission (radiance mode)
    fl = _pixels(floor.radiosity.image)
    assert fl[fl[..., 3] == 1, :3].max() > 0
    la = _pixels(lamp.radiosity.image)
    assert (la[la[..., 3] == 1, :3] >= 5.0 - 1e-4).all()
    assert "Lightmap" in floor.data.uv_layers and "Lightmap" in box.data.uv_layers


def test_bake_operator_saves_exr(addon, build, tmp_path):
    floor, box, lamp = build.tiny_room(resolution=16)
    box.radiosity.include = False
    bpy.context.scene.radiosity.output_dir = str(tmp_path)
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert sorted(os.listdir(tmp_path)) == ["Floor.exr", "Lamp.exr"]
    assert box.radiosity.image is None
    assert floor.radiosity.image.source == "FILE"


def test_bake_operator_error_is_reported_and_cancelled(addon, build):
    build.link("Floor", build.plane_mesh("F", 1.0))
    bpy.context.scene.radiosity.resolution_mode = "FIXED"
    bpy.context.scene.radiosity.resolution = 16
    bpy.context.scene.radiosity.output_dir = ""
    # in background mode an ERROR report of a CANCELLED operator surfaces as RuntimeError
    with pytest.raises(RuntimeError, match="no emitters"):
        bpy.ops.radiosity.bake()


def test_bright_texel_maps_back_under_the_lamp(addon, build):
    """Whole chain: Lightmap UVs per loop, texel order, y = 0 bottom row, foreach_set layout."""
    floor = build.link("Floor", build.plane_mesh("FloorMesh", 2.0))
    build.emissive_lamp("Lamp", z=0.4, half=0.2, strength=20.0).location = (1.2, -0.7, 0.4)
    props = bpy.context.scene.radiosity
    props.preset, props.resolution_mode, props.resolution, props.output_dir = (
        "draft", "FIXED", 32, "")
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    px = _pixels(floor.radiosity.image)
    lum = np.where(px[..., 3] == 1, px[..., :3].sum(axis=2), -1)
    y, x = np.unravel_index(np.argmax(lum), lum.shape)
    uv = np.array([(x + 0.5) / 32, (y + 0.5) / 32])
    mesh = floor.data
    layer = mesh.uv_layers["Lightmap"]
    for tri in mesh.loop_triangles:
        t_uv = np.array([tuple(layer.uv[li].vector) for li in tri.loops])
        t_xyz = np.array([tuple(mesh.vertices[v].co) for v in tri.vertices])
        m = np.column_stack([t_uv[1] - t_uv[0], t_uv[2] - t_uv[0]])
        b1, b2 = np.linalg.solve(m, uv - t_uv[0])
        if b1 >= -1e-3 and b2 >= -1e-3 and b1 + b2 <= 1 + 1e-3:
            world = t_xyz[0] + b1 * (t_xyz[1] - t_xyz[0]) + b2 * (t_xyz[2] - t_xyz[0])
            break
    else:
        raise AssertionError("brightest texel is outside every triangle's UVs")
    assert np.hypot(world[0] - 1.2, world[1] + 0.7) < 0.35, world


def test_bake_operator_unsaved_file_keeps_images_in_memory(addon, build, tmp_path):
    floor, box, lamp = build.tiny_room(resolution=16)
    props = bpy.context.scene.radiosity
    props.output_dir = "//lightmaps/"  # the default, relative to a file that does not exist
    assert not bpy.data.filepath
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert floor.radiosity.image.source == "GENERATED"
    # once the file is saved, the same default writes next to it
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "room.blend"))
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert sorted(os.listdir(tmp_path / "lightmaps")) == ["Box.exr", "Floor.exr", "Lamp.exr"]
    assert floor.radiosity.image.filepath == "//lightmaps/Floor.exr"


def test_rebake_after_a_light_change_reuses_the_geometry(addon, build):
    floor, box, lamp = build.tiny_room(resolution=16)
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    before = _pixels(floor.radiosity.image).copy()
    from radiosity_baker.addon import pipeline

    cache = pipeline.session_cache()
    assert len(cache) == 1
    node = lamp.data.materials[0].node_tree.nodes["Principled BSDF"]
    node.inputs["Emission Strength"].default_value *= 3.0
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    after = _pixels(floor.radiosity.image)
    cov = before[..., 3] == 1
    # one emitter and nothing else: the floor scales with it, and no ray was cast
    np.testing.assert_allclose(after[cov, :3], 3.0 * before[cov, :3], rtol=1e-5, atol=1e-7)
    # moving an object changes the geometry: a fresh bake, not the cached one
    box.location.x += 0.25
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    moved = _pixels(floor.radiosity.image)
    assert not np.allclose(moved[cov, :3], after[cov, :3])


def test_rebake_of_unchanged_meshes_keeps_their_lightmap_uvs(addon, build, monkeypatch):
    # the UVs of a mesh unwrapped before from the same triangles at the same size stand:
    # no unwrap on a re-bake; a new resolution unwraps again
    from radiosity_baker.addon.blender import uvs

    floor, box, lamp = build.tiny_room(resolution=16)
    calls = []
    real = uvs.unwrap_mesh

    def counted(mesh, *args, **kwargs):
        calls.append(mesh.name)
        return real(mesh, *args, **kwargs)

    monkeypatch.setattr(uvs, "unwrap_mesh", counted)
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    first = sorted(calls)
    assert "FloorMesh" in first
    before = np.array([d.vector[:] for d in floor.data.uv_layers["Lightmap"].uv])
    calls.clear()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert calls == []
    np.testing.assert_array_equal(
        np.array([d.vector[:] for d in floor.data.uv_layers["Lightmap"].uv]), before)
    bpy.context.scene.radiosity.resolution = 32
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert sorted(calls) == first
