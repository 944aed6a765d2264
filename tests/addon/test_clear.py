"""Nothing lost: bpy.ops.radiosity.clear() after a bake gives back exactly the file before it;
the open .blend file is never written by a bake."""

import hashlib
import os

import bpy
import numpy as np

from .conftest import draw_panel, files_under, snapshot_file


def _user_scene(build, tmp_path):
    """The tiny room plus user data a bake must not disturb: two UV layers with another one
    active, a mesh without UVs, linked duplicates, a textured material and a user image."""
    floor, box, lamp = build.tiny_room(resolution=16)
    second = box.data.uv_layers.new(name="Second")
    second.uv.foreach_set("vector", np.linspace(0, 1, 2 * len(box.data.loops), dtype=np.float32))
    box.data.uv_layers.active = second
    bare = build.link("Bare", build.make_mesh(
        "BareMesh", [(1.2, 1.2, 0.01), (1.8, 1.2, 0.01), (1.8, 1.8, 0.01)], [(0, 1, 2)],
        uv_name=None))
    twin_mesh = build.cube_mesh("TwinMesh", 0.2)
    build.link("TwinA", twin_mesh, (-1.2, -1.2, 0.2))
    build.link("TwinB", twin_mesh, (-1.2, 1.2, 0.2))
    user_image = bpy.data.images.new("Wood", 2, 2)
    user_image.pixels.foreach_set(np.array([0.2, 0.3, 0.4, 1.0] * 4, np.float32))
    mat = build.principled("Wooden", (0.6, 0.5, 0.4))
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = user_image
    mat.node_tree.links.new(tex.outputs["Color"],
                            mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    floor.data.materials.append(mat)
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "maps")
    return floor, box, bare


def test_bake_then_clear_restores_the_file_exactly(addon, build, tmp_path):
    floor, box, bare = _user_scene(build, tmp_path)
    before = snapshot_file()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    baked = snapshot_file()
    assert baked != before
    assert baked["mesh_data"]["BoxMesh"]["uv_names"] == ["UVMap", "Second", "Lightmap"]
    assert baked["mesh_data"]["BareMesh"]["uv_names"] == ["Lightmap"]
    assert "Lightmap_Floor" in baked["images"]
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert snapshot_file() == before
    # the EXR files on disk are the user's to delete
    assert files_under(tmp_path / "maps") == [
        "Bare.exr", "Box.exr", "Floor.exr", "Lamp.exr", "TwinA.exr", "TwinB.exr"]
    # and the file can be baked again after a clear
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert box.radiosity.image.name == "Lightmap_Box"
    assert [u.name for u in box.data.uv_layers] == ["UVMap", "Second", "Lightmap"]


def test_clear_twice_and_without_a_bake_changes_nothing(addon, build, tmp_path):
    _user_scene(build, tmp_path)
    before = snapshot_file()
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert snapshot_file() == before
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert snapshot_file() == before


def test_clear_keeps_a_reused_user_lightmap_layer(addon, build, tmp_path):
    floor, box, bare = _user_scene(build, tmp_path)
    theirs = floor.data.uv_layers.new(name="Lightmap")
    theirs.uv.foreach_set("vector", np.linspace(0, 1, 2 * len(floor.data.loops),
                                                dtype=np.float32))
    bpy.context.scene.radiosity.reuse_uv = True
    before = snapshot_file()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert floor.radiosity.image is not None
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert snapshot_file() == before
    assert "Lightmap" in floor.data.uv_layers  # the user's layer, with the user's UVs


def test_clear_keeps_a_lightmap_the_user_put_in_a_material(addon, build, tmp_path, capfd):
    floor, box, bare = _user_scene(build, tmp_path)
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    used = box.radiosity.image
    mat = build.principled("Baked", (0.8, 0.8, 0.8))
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = used
    capfd.readouterr()
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "image 'Lightmap_Box' is still used elsewhere (e.g. by a material): kept" in out
    assert node.image == used and used.name in bpy.data.images
    assert box.radiosity.image is None and floor.radiosity.image is None
    assert sorted(im.name for im in bpy.data.images) == ["Lightmap_Box", "Wood"]
    assert "Lightmap" not in box.data.uv_layers


def test_bake_never_writes_the_open_blend_file(addon, build, tmp_path):
    _user_scene(build, tmp_path)
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    mtime = os.stat(path).st_mtime_ns
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest
    assert os.stat(path).st_mtime_ns == mtime
    assert sorted(os.listdir(tmp_path)) == ["maps", "scene.blend"]  # no scene.blend1 either
    assert bpy.data.is_dirty


def test_clear_is_registered_and_in_the_panel(addon):
    from radiosity_baker.addon import operators, panels

    assert hasattr(bpy.types, "RADIOSITY_OT_clear")
    assert operators.RADIOSITY_OT_clear in operators.CLASSES
    assert bpy.ops.radiosity.clear.poll()
    layout = draw_panel(panels.RENDER_PT_radiosity_baker)
    assert [op.idname for op in layout.operators] == [
        "radiosity.bake", "radiosity.bake", "radiosity.clear", "radiosity.preview",
        "radiosity.export_gltf"]
