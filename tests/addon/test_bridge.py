"""addon/blender/: Lightmap UVs, reading the evaluated depsgraph, writing images."""

import math
import os

import bpy
import numpy as np
import pytest
from mathutils import Matrix, Vector
from radiosity_baker.addon.blender.images import write_images
from radiosity_baker.addon.blender.mesh import to_world
from radiosity_baker.addon.blender.scene import READ_OBJECTS_SHARE, default_bake_objects, read_scene
from radiosity_baker.addon.blender.uvs import ensure_lightmap_uvs
from radiosity_baker.addon.blender.world import world_color
from radiosity_baker.core import BakeReport, BakeResult, InputError
from radiosity_baker.core.materials.principled import diffuse_weight
from radiosity_baker.core.model.scene import AREA, DISK, POINT, RECTANGLE, SPOT, SUN
from radiosity_baker.core.uv.unwrap import resolution_for_area


@pytest.fixture
def world(addon, build):
    """Cube with a modifier, a mirrored cube, linked duplicates, emitters, a light, an instance."""
    b = build
    cube = b.link("Cube", b.cube_mesh("CubeMesh", 1.0))
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 1
    cube.data.materials.append(
        b.shader("DiffuseMat", "ShaderNodeBsdfDiffuse", Color=(0.5, 0.6, 0.7, 1.0)))

    mirrored = b.link("Mirrored", b.cube_mesh("MirrorMesh", 1.0), (5, 0, 0),
                      (0.3, 0.2, 0.1), (-1, 2, 1))
    shiny = b.shader("ShinyMat", "ShaderNodeBsdfGlossy")
    shiny.diffuse_color = (0.1, 0.2, 0.3, 1.0)
    mirrored.data.materials.append(shiny)

    box_mesh = b.cube_mesh("BoxMesh", 0.5)
    box = b.link("Box", box_mesh, (0, 5, 0))
    dup = b.link("BoxDup", box_mesh, (0, -5, 0), (0, 0, math.pi / 4))

    lamp = b.link("Lamp", b.plane_mesh("LampMesh", 0.5), (0, 0, 4), (math.pi, 0, 0))
    lamp.data.materials.append(b.principled("Glow", (0.2, 0.3, 0.4), (1.0, 0.5, 0.25), 4.0))
    spot = b.link("Spot", b.plane_mesh("SpotMesh", 0.25), (0, 0, -4))
    spot.data.materials.append(
        b.shader("EmitMat", "ShaderNodeEmission", Color=(0.0, 1.0, 0.0, 1.0), Strength=2.0))

    light = bpy.data.objects.new("Bulb", bpy.data.lights.new("Bulb", "POINT"))
    bpy.context.scene.collection.objects.link(light)

    # a collection instance of a (hidden-from-the-scene) cube: occludes, is not baked
    coll = bpy.data.collections.new("Props")
    prop = bpy.data.objects.new("Prop", b.cube_mesh("PropMesh", 0.25))
    coll.objects.link(prop)
    empty = bpy.data.objects.new("PropInstancer", None)
    empty.instance_type = "COLLECTION"
    empty.instance_collection = coll
    empty.location = (10, 0, 0)
    bpy.context.scene.collection.objects.link(empty)

    props = bpy.context.scene.radiosity
    props.resolution_mode = "FIXED"
    props.resolution = 32
    objs = dict(cube=cube, mirrored=mirrored, box=box, dup=dup, lamp=lamp, spot=spot)
    return objs


def _read(objects=None):
    """ensure_lightmap_uvs + read_scene as the pipeline does it."""
    scene = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    bake = objects if objects is not None else default_bake_objects(dg.view_layer)
    warnings = ensure_lightmap_uvs(bake, scene.radiosity, dg)
    dg.update()
    s, info = read_scene(dg, bake)
    return s, info, warnings


def _rows(s, name):
    idx = [i for i, o in enumerate(s.objects) if o.name == name]
    assert len(idx) == 1, name
    return np.flatnonzero(s.object_index == idx[0]), s.objects[idx[0]]


def _normals(tris):
    return np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])


def _world_vertices(obj):
    return np.array([tuple(obj.matrix_world @ Vector(v.co)) for v in obj.data.vertices])


def _same_point_sets(a, b, tol=1e-5):
    a = np.asarray(a).reshape(-1, 3)
    b = np.asarray(b).reshape(-1, 3)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    return bool((d.min(axis=1) < tol).all() and (d.min(axis=0) < tol).all())


def test_triangle_counts_and_bake_flags(world):
    s, info, _ = _read()
    counts = {o.name: int((s.object_index == i).sum()) for i, o in enumerate(s.objects)}
    named = {k: v for k, v in counts.items() if "/" not in k}
    # subdivision level 1 turns the 6 quads into 24 quads = 48 triangles
    assert named == {"Cube": 48, "Mirrored": 12, "Box": 12, "BoxDup": 12, "Lamp": 2, "Spot": 2}
    instances = [o for o in s.objects if "/" in o.name]
    assert len(instances) == 1 and counts[instances[0].name] == 12
    assert instances[0].name.startswith("PropInstancer/Prop")
    assert not instances[0].bake
    assert all(o.bake for o in s.objects if "/" not in o.name)
    assert all(o.resolution == (32, 32) for o in s.objects if o.bake)
    assert len(s.triangles) == sum(counts.values())
    assert [r.name for r in info.objects] == [o.name for o in s.objects]


def test_unwrap_reports_its_progress_mesh_by_mesh(world):
    # (the command line's "prepare" stage moves while the meshes are unwrapped, and inside
    # a mesh after every xatlas call)
    dg = bpy.context.evaluated_depsgraph_get()
    bake = default_bake_objects(dg.view_layer)
    seen = []
    ensure_lightmap_uvs(bake, bpy.context.scene.radiosity, dg, check=seen.append)
    n = len({o.data.as_pointer() for o in bake})
    assert seen[0] == 0.0 and seen[-1] == 1.0 and np.all(np.diff(seen) > 0)
    starts = [f for f in seen if np.isclose(f * n, round(f * n))]
    assert len(starts) == n + 1  # each mesh's start, and the end
    assert len(seen) >= 2 * n + 1  # at least one report inside each mesh


def test_scene_read_reports_its_progress_instance_by_instance(world):
    dg = bpy.context.evaluated_depsgraph_get()
    bake = default_bake_objects(dg.view_layer)
    ensure_lightmap_uvs(bake, bpy.context.scene.radiosity, dg)
    dg.update()
    seen = []
    read_scene(dg, bake, check=seen.append)
    n = sum(1 for _ in dg.object_instances)
    assert seen[0] == 0.0 and np.all(np.diff(seen) > 0) and len(seen) == n + 1
    assert seen[-1] == READ_OBJECTS_SHARE  # no image textures: nothing after


def test_world_positions(world):
    s, _, _ = _read()
    for key in ("box", "dup", "mirrored", "lamp"):
        obj = world[key]
        rows, _ = _rows(s, obj.name)
        assert _same_point_sets(s.triangles[rows], _world_vertices(obj)), key
    rows, _ = _rows(s, "BoxDup")
    r = math.sqrt(0.5)  # 45 degree turn about z: corners on the axes
    assert np.allclose(np.abs(s.triangles[rows][..., 0]).max(), r)
    assert np.allclose(s.triangles[rows][..., 1].min(), -5 - r)
    assert np.allclose(s.triangles[rows][..., 1].max(), -5 + r)
    # the subdivided cube stays inside its cage
    rows, _ = _rows(s, "Cube")
    assert np.abs(s.triangles[rows]).max() <= 1.0 + 1e-6
    # the instance sits at the instancer
    inst = [i for i, o in enumerate(s.objects) if "/" in o.name][0]
    pts = s.triangles[s.object_index == inst].reshape(-1, 3)
    assert np.allclose(pts.min(axis=0), [9.75, -0.25, -0.25])
    assert np.allclose(pts.max(axis=0), [10.25, 0.25, 0.25])


def test_normals_outward_also_for_mirrored(world):
    s, _, _ = _read()
    assert world["mirrored"].matrix_world.determinant() < 0
    for name, centre in (("Mirrored", (5, 0, 0)), ("Box", (0, 5, 0)), ("BoxDup", (0, -5, 0)),
                         ("Cube", (0, 0, 0))):
        rows, _ = _rows(s, name)
        tris = s.triangles[rows]
        out = tris.mean(axis=1) - np.array(centre)
        assert (np.einsum("ij,ij->i", _normals(tris), out) > 0).all(), name
    rows, _ = _rows(s, "Lamp")
    n = _normals(s.triangles[rows])
    assert (n[:, 2] < 0).all()  # the lamp faces down
    rows, _ = _rows(s, "Spot")
    assert (_normals(s.triangles[rows])[:, 2] > 0).all()


def test_materials_from_nodes(world):
    s, _, _ = _read()

    def values(name):
        rows, _ = _rows(s, name)
        return s.albedo[rows], s.emission[rows]

    albedo, emission = values("Cube")  # Diffuse BSDF
    assert np.allclose(albedo, [0.5, 0.6, 0.7]) and np.allclose(emission, 0)
    # Principled BSDF: Base Color times the diffuse weight of its default specular layer,
    # Emission Color x Strength
    albedo, emission = values("Lamp")
    w = float(diffuse_weight(0.5, 1.5, 0.5))
    assert np.allclose(albedo, np.array([0.2, 0.3, 0.4]) * w)
    assert np.allclose(emission, [4.0, 2.0, 1.0])
    albedo, emission = values("Spot")  # Emission shader: no reflection
    assert np.allclose(albedo, 0) and np.allclose(emission, [0.0, 2.0, 0.0])
    albedo, emission = values("Box")  # no material
    assert np.allclose(albedo, 0.8) and np.allclose(emission, 0)
    albedo, emission = values("Mirrored")  # Glossy: unsupported -> viewport Display Color
    assert np.allclose(albedo, [0.1, 0.2, 0.3]) and np.allclose(emission, 0)


def test_warnings_unsupported_shader_and_lights(world):
    s, info, _ = _read()
    shiny = [w for w in info.warnings if "ShinyMat" in w]
    assert len(shiny) == 1 and "Display Color" in shiny[0]
    assert not any("light" in w for w in info.warnings)  # the point light is read, not ignored
    assert s.lights.name == ["Bulb"] and info.lights == 1
    assert s.warnings == info.warnings


def test_texture_on_base_color_falls_back_with_warning(world):
    mat = world["box"].data.materials
    tex_mat = bpy.data.materials.new("TexMat")
    tex_mat.diffuse_color = (0.25, 0.5, 0.75, 1.0)
    nodes = tex_mat.node_tree.nodes
    tex = nodes.new("ShaderNodeTexImage")
    tex_mat.node_tree.links.new(tex.outputs["Color"], nodes["Principled BSDF"].inputs[0])
    mat.append(tex_mat)
    s, info, _ = _read()
    assert any("TexMat" in w and "Base Color" in w for w in info.warnings)
    for name in ("Box", "BoxDup"):
        rows, _ = _rows(s, name)
        assert np.allclose(s.albedo[rows], [0.25, 0.5, 0.75])


def test_only_requested_objects_are_baked(world):
    s, info, _ = _read([world["cube"]])
    baked = [o.name for o in s.objects if o.bake]
    assert baked == ["Cube"]
    assert {"Mirrored", "Box", "Lamp"} <= {o.name for o in s.objects}  # still occluders
    assert "Lightmap" not in world["box"].data.uv_layers  # not unwrapped
    assert list(info.baked()) == [i for i, o in enumerate(s.objects) if o.bake]


def test_hidden_objects_neither_bake_nor_occlude(world):
    world["box"].hide_set(True)
    s, _, _ = _read()
    assert "Box" not in {o.name for o in s.objects}
    assert "BoxDup" in {o.name for o in s.objects}


def test_lightmap_uvs_read_per_loop(world):
    s, _, _ = _read()
    mesh = world["box"].data
    layer = mesh.uv_layers["Lightmap"]
    expected = np.array([[tuple(layer.uv[li].vector) for li in t.loops]
                         for t in mesh.loop_triangles])
    for name in ("Box", "BoxDup"):  # linked duplicates share one layout
        rows, _ = _rows(s, name)
        assert np.allclose(s.uvs[rows], expected, atol=1e-6)
    baked = np.isin(s.object_index, [i for i, o in enumerate(s.objects) if o.bake])
    assert s.uvs[baked].min() >= 0 and s.uvs[baked].max() <= 1


def _mesh_snapshot(mesh):
    def grab(coll, attr, n, dtype):
        a = np.empty(n, dtype)
        coll.foreach_get(attr, a)
        return a.tobytes()

    return {
        "counts": (len(mesh.vertices), len(mesh.edges), len(mesh.loops), len(mesh.polygons)),
        "co": grab(mesh.vertices, "co", 3 * len(mesh.vertices), np.float32),
        "loop_vertex": grab(mesh.loops, "vertex_index", len(mesh.loops), np.int32),
        "loop_start": grab(mesh.polygons, "loop_start", len(mesh.polygons), np.int32),
        "uv": {u.name: grab(u.uv, "vector", 2 * len(mesh.loops), np.float32)
               for u in mesh.uv_layers if u.name != "Lightmap"},
    }


def test_lightmap_layer_keeps_topology_user_uvs_and_active_layers(addon, build):
    mesh = build.cube_mesh("M", 1.0)
    second = mesh.uv_layers.new(name="Second")
    second.uv.foreach_set("vector", np.linspace(0, 1, 2 * len(mesh.loops)).astype(np.float32))
    mesh.uv_layers.active = second  # active for editing: Second; for rendering: UVMap
    mesh.uv_layers["UVMap"].active_render = True
    obj = build.link("Obj", mesh)
    before = _mesh_snapshot(mesh)
    for _ in range(2):  # a second bake re-uses our layer, it does not add another
        ensure_lightmap_uvs([obj], bpy.context.scene.radiosity,
                                   bpy.context.evaluated_depsgraph_get())
        assert [u.name for u in mesh.uv_layers] == ["UVMap", "Second", "Lightmap"]
        assert mesh.uv_layers.active.name == "Second"
        assert [u.name for u in mesh.uv_layers if u.active_render] == ["UVMap"]
        assert _mesh_snapshot(mesh) == before
        assert mesh.get("radiosity_baker_uv") == 1
    uv = np.empty(2 * len(mesh.loops), np.float32)
    mesh.uv_layers["Lightmap"].uv.foreach_get("vector", uv)
    assert uv.min() >= 0 and uv.max() <= 1 and np.ptp(uv) > 0.5


def test_mesh_without_uvs_gets_lightmap(addon, build):
    mesh = build.make_mesh("Bare", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)],
                           uv_name=None)
    obj = build.link("Bare", mesh)
    ensure_lightmap_uvs([obj], bpy.context.scene.radiosity,
                               bpy.context.evaluated_depsgraph_get())
    assert [u.name for u in mesh.uv_layers] == ["Lightmap"]


def test_foreign_lightmap_layer_is_refused_unless_reused(addon, build):
    mesh = build.cube_mesh("M", 1.0)
    theirs = mesh.uv_layers.new(name="Lightmap")
    data = np.linspace(0, 1, 2 * len(mesh.loops)).astype(np.float32)
    theirs.uv.foreach_set("vector", data)
    obj = build.link("Obj", mesh)
    props = bpy.context.scene.radiosity
    dg = bpy.context.evaluated_depsgraph_get()
    with pytest.raises(InputError, match="Lightmap"):
        ensure_lightmap_uvs([obj], props, dg)
    props.reuse_uv = True
    ensure_lightmap_uvs([obj], props, dg)
    after = np.empty_like(data)
    mesh.uv_layers["Lightmap"].uv.foreach_get("vector", after)
    assert after.tobytes() == data.tobytes()
    assert "radiosity_baker_uv" not in mesh


def test_resolution_modes(world):
    props = bpy.context.scene.radiosity
    world["box"].radiosity.resolution = 24
    s, _, _ = _read()
    res = {o.name: o.resolution for o in s.objects if o.bake}
    assert res["Box"] == (24, 24) and res["BoxDup"] == (32, 32) and res["Cube"] == (32, 32)
    props.resolution_mode = "DENSITY"
    props.texels_per_meter = 10.0
    s, _, _ = _read()
    res = {o.name: o.resolution for o in s.objects if o.bake}
    assert res["Box"] == (24, 24)  # the per-object override wins
    assert res["BoxDup"] == (resolution_for_area(6 * 1.0, 10.0),) * 2
    # mirrored cube scaled (-1, 2, 1): 2 x 4 x 2 box, area 2 (8 + 4 + 8) = 40
    assert res["Mirrored"] == (resolution_for_area(40.0, 10.0),) * 2


def test_errors_nothing_to_bake_and_no_emitters(addon, build):
    floor = build.link("Floor", build.plane_mesh("F", 1.0))
    dg = bpy.context.evaluated_depsgraph_get()
    with pytest.raises(InputError, match="nothing to bake"):
        read_scene(dg, [])
    floor.radiosity.include = False
    assert default_bake_objects(dg.view_layer) == []
    floor.radiosity.include = True
    ensure_lightmap_uvs([floor], bpy.context.scene.radiosity, dg)
    dg.update()
    with pytest.raises(InputError, match="no emitters"):
        read_scene(dg, [floor])


def test_write_images(addon, build, tmp_path):
    floor, box, lamp = build.tiny_room()
    s, info, _ = _read([floor, box])
    rng = np.random.default_rng(1)
    arrays = {}
    for i, o in enumerate(s.objects):
        if o.bake:
            w, h = o.resolution[0] + i, o.resolution[1]  # non-square: catches x/y swaps
            a = rng.random((h, w, 4)).astype(np.float32) * 3
            a[..., 3] = rng.random((h, w)) > 0.5
            arrays[i] = a
    result = BakeResult(images=arrays, report=BakeReport())
    images = write_images(result, info, None)
    assert set(images) == {"Floor", "Box"}
    for i, a in arrays.items():
        obj = info.objects[i].object
        img = obj.radiosity.image
        assert img is images[obj.name] and img.name == "Lightmap_" + obj.name
        assert tuple(img.size) == (a.shape[1], a.shape[0]) and img.is_float
        assert img.colorspace_settings.name == "Linear Rec.709"
        px = np.empty(a.size, np.float32)
        img.pixels.foreach_get(px)
        assert np.array_equal(px.reshape(a.shape), a)

    # second write: replaced in place (same image, new size), saved as EXR, exact round trip
    arrays = {i: np.ascontiguousarray(a[:-2]) for i, a in arrays.items()}
    first = {n: img.name for n, img in images.items()}
    images = write_images(BakeResult(arrays, BakeReport()), info, str(tmp_path))
    assert {n: img.name for n, img in images.items()} == first
    assert len([im for im in bpy.data.images if im.name.startswith("Lightmap_")]) == 2
    assert sorted(os.listdir(tmp_path)) == ["Box.exr", "Floor.exr"]
    for i, a in arrays.items():
        img = info.objects[i].object.radiosity.image
        assert os.path.samefile(bpy.path.abspath(img.filepath_raw),
                                tmp_path / f"{info.objects[i].name}.exr")
        assert img.source == "FILE" and tuple(img.size) == (a.shape[1], a.shape[0])
        fresh = bpy.data.images.load(str(tmp_path / f"{info.objects[i].name}.exr"))
        for im in (img, fresh):
            px = np.empty(a.size, np.float32)
            im.pixels.foreach_get(px)
            assert np.array_equal(px.reshape(a.shape), a)  # 32-bit float, linear, straight


def test_matrix_helper_matches_mathutils():
    m = Matrix.Translation((1, 2, 3)) @ Matrix.Rotation(0.4, 4, "Y") @ Matrix.Diagonal(
        (2, -1, 0.5, 1))
    co = np.array([[0.1, 0.2, 0.3], [1, -2, 4]])
    expected = np.array([tuple(m @ Vector(c)) for c in co])
    assert np.allclose(to_world(co, m), expected)


def test_write_images_replaces_saved_file_images(addon, build, tmp_path):
    floor, box, lamp = build.tiny_room()
    s, info, _ = _read([floor])
    oi = next(i for i, o in enumerate(s.objects) if o.bake)
    for k, size in enumerate([(8, 12), (8, 12), (10, 6)]):
        a = np.full((*size, 4), float(k + 1), np.float32)
        a[0, 0] = (7.0, 8.0, 9.0, 0.0)  # colour under alpha 0 must survive (dilated texels)
        images = write_images(BakeResult({oi: a}, BakeReport()), info, str(tmp_path))
        img = images["Floor"]
        assert img.source == "FILE" and tuple(img.size) == (size[1], size[0])
        px = np.empty(a.size, np.float32)
        img.pixels.foreach_get(px)
        assert np.array_equal(px.reshape(a.shape), a), k
    assert [im.name for im in bpy.data.images] == ["Lightmap_Floor"]
    assert os.listdir(tmp_path) == ["Floor.exr"]  # no temporary files left


def test_warnings_for_repeating_modifiers_and_curves(world):
    mod = world["box"].modifiers.new("Array", "ARRAY")
    mod.count = 2
    curve = bpy.data.curves.new("Text", "FONT")
    txt = bpy.data.objects.new("Text", curve)
    bpy.context.scene.collection.objects.link(txt)
    s, info, _ = _read()
    assert any("'Box'" in w and "repeat" in w for w in info.warnings)
    assert not any("'Cube'" in w and "repeat" in w for w in info.warnings)  # subdivision is ok
    assert any(w.startswith("1 curve, surface, text") for w in info.warnings)
    rows, _ = _rows(s, "Box")
    assert len(rows) == 24


def test_world_color_from_background_node(addon):
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    bg.inputs["Strength"].default_value = 2.0
    color, warning = world_color(bpy.context.scene)
    assert np.allclose(color, [0.2, 0.4, 0.6]) and warning is None
    # a texture on the colour: black, with a warning naming the world
    tex = world.node_tree.nodes.new("ShaderNodeTexSky")
    world.node_tree.links.new(tex.outputs["Color"], bg.inputs["Color"])
    color, warning = world_color(bpy.context.scene)
    assert np.all(color == 0) and "'Sky'" in warning and "black" in warning
    # another shader on the output: black, with a warning
    world.node_tree.nodes.remove(tex)
    emit = world.node_tree.nodes.new("ShaderNodeEmission")
    out = world.node_tree.nodes["World Output"]
    world.node_tree.links.new(emit.outputs[0], out.inputs["Surface"])
    color, warning = world_color(bpy.context.scene)
    assert np.all(color == 0) and "Background" in warning
    bpy.context.scene.world = None
    color, warning = world_color(bpy.context.scene)
    assert np.all(color == 0) and warning is None


# --------------------------------------------------------------------------------------------
# Blender lights


def _light(name, kind, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1), **settings):
    data = bpy.data.lights.new(name, kind)
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler, obj.scale = location, rotation, scale
    return obj


@pytest.fixture
def lit_floor(addon, build):
    """A floor (no emissive material) to bake; the tests add lights."""
    floor = build.link("Floor", build.plane_mesh("FloorMesh", 2.0))
    props = bpy.context.scene.radiosity
    props.resolution_mode = "FIXED"
    props.resolution = 8
    return floor


def _read_lights():
    s, info, _ = _read([bpy.data.objects["Floor"]])
    return s.lights, info.warnings, s


def _row(lights, name):
    assert lights.name.count(name) == 1, lights.name
    return lights.name.index(name)


def _world_axes(obj):
    m = np.array(obj.matrix_world)
    cols = [m[:3, k] / np.linalg.norm(m[:3, k]) for k in range(3)]
    return m[:3, 3], cols[0], cols[1], -cols[2]


def test_point_light_position_power_radius(lit_floor):
    """Position = world translation (parent included), colour x power, radius not scaled."""
    parent = bpy.data.objects.new("Rig", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location = (1.0, 0.0, 0.0)
    bulb = _light("Bulb", "POINT", (0.5, 2.0, 3.0), scale=(2, 2, 2), energy=40.0,
                  color=(1.0, 0.5, 0.25), shadow_soft_size=0.3)
    bulb.parent = parent
    lights, warnings, s = _read_lights()  # a scene lit by lights alone is no error
    i = _row(lights, "Bulb")
    assert len(lights) == 1 and lights.kind[i] == POINT
    assert np.allclose(lights.position[i], [1.5, 2.0, 3.0])
    assert np.allclose(lights.color[i], [40.0, 20.0, 10.0])
    assert lights.radius[i] == pytest.approx(0.3)  # Cycles ignores the object scale here
    assert lights.cast_shadow[i]
    assert np.allclose(lights.direction[i], [0, 0, -1])
    assert s.lights is lights and not (s.emission > 0).any()
    # Blender's default Soft Falloff: Cycles' radius is a disk facing the receiver (the core
    # models it: irradiance P cos / (4 pi (d^2 + r^2)))
    assert lights.soft_falloff[i]
    assert not any("Soft Falloff" in w for w in warnings)
    bulb.data.use_soft_falloff = False
    _, warnings, _ = _read_lights()
    assert not any("'Bulb'" in w for w in warnings)


def test_spot_and_sun_fields(lit_floor):
    spot = _light("Spot", "SPOT", (0, 0, 3), (0.4, -0.2, 0.3), energy=200.0,
                  spot_size=math.radians(60), spot_blend=0.25, shadow_soft_size=0.0)
    sun = _light("Sun", "SUN", (5, 5, 5), (0.3, 0.5, 0.0), energy=3.5, color=(1.0, 0.9, 0.8),
                 angle=math.radians(2.0))
    lights, warnings, _ = _read_lights()
    assert len(lights) == 2 and not warnings
    i = _row(lights, "Spot")
    pos, u, v, d = _world_axes(spot)
    assert lights.kind[i] == SPOT and np.allclose(lights.position[i], pos)
    assert np.allclose(lights.direction[i], d) and np.allclose(lights.axis_u[i], u)
    assert np.allclose(lights.axis_v[i], v)
    assert lights.spot_size[i] == pytest.approx(math.radians(60))
    assert lights.spot_blend[i] == pytest.approx(0.25)
    assert np.allclose(lights.color[i], 200.0)
    j = _row(lights, "Sun")
    _, _, _, d = _world_axes(sun)
    assert lights.kind[j] == SUN and np.allclose(lights.direction[j], d)
    assert d[2] < 0  # travels downwards
    assert np.allclose(lights.color[j], [3.5, 3.15, 2.8])
    assert lights.radius[j] == pytest.approx(math.radians(2.0))  # angular diameter


def test_rotated_scaled_area_lights(lit_floor):
    """Area light axes and normal from the world matrix; sizes scale with the object's X / Y."""
    rect = _light("Panel", "AREA", (1, 2, 3), (0.5, 0.2, -0.4), (2.0, 0.5, 3.0), energy=80.0,
                  shape="RECTANGLE", size=1.0, size_y=0.4)
    _light("Disk", "AREA", (0, 0, 2), (math.pi, 0, 0), (2.0, 3.0, 1.0), energy=10.0,
           shape="DISK", size=0.6)
    lights, warnings, _ = _read_lights()
    assert not warnings
    i = _row(lights, "Panel")
    pos, u, v, d = _world_axes(rect)
    assert lights.kind[i] == AREA and lights.shape[i] == RECTANGLE
    assert np.allclose(lights.position[i], pos) and np.allclose(lights.direction[i], d)
    assert np.allclose(lights.axis_u[i], u) and np.allclose(lights.axis_v[i], v)
    assert np.allclose(np.cross(lights.axis_u[i], lights.axis_v[i]), -lights.direction[i])
    assert np.allclose(lights.size[i], [2.0, 0.2])
    assert np.allclose(lights.color[i], 80.0)
    j = _row(lights, "Disk")
    assert lights.shape[j] == DISK and np.allclose(lights.size[j], [1.2, 1.8])
    assert np.allclose(lights.direction[j], [0, 0, 1], atol=1e-6)  # turned over: faces up


def test_shadow_zero_power_and_instances(lit_floor):
    _light("NoShadow", "POINT", (0, 0, 2), energy=5.0, use_shadow=False)
    _light("Off", "POINT", (0, 0, 2), energy=0.0)
    _light("Black", "SPOT", (0, 0, 2), energy=5.0, color=(0, 0, 0))
    coll = bpy.data.collections.new("Lamps")
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy = 7.0
    lamp.location = (0.0, 0.0, 1.0)
    coll.objects.link(lamp)
    for k, x in enumerate((-3.0, 3.0)):
        empty = bpy.data.objects.new(f"LampInstancer{k}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = coll
        empty.location = (x, 0.0, 0.0)
        bpy.context.scene.collection.objects.link(empty)
    lights, _, _ = _read_lights()
    assert "Off" not in lights.name and "Black" not in lights.name
    i = _row(lights, "NoShadow")
    assert not lights.cast_shadow[i]
    inst = [k for k, n in enumerate(lights.name) if "/Lamp#" in n]
    assert len(inst) == 2 and len(lights) == 3
    assert sorted(lights.position[inst][:, 0]) == pytest.approx([-3.0, 3.0])
    assert np.allclose(lights.position[inst][:, 2], 1.0)
    assert np.allclose(lights.color[inst], 7.0)


def test_light_unit_conversions(lit_floor):
    """Exposure doubles per stop; Normalize off multiplies by Cycles' light area; blackbody."""
    _light("Exposed", "POINT", energy=10.0, exposure=1.0)
    _light("Raw", "POINT", energy=10.0, normalize=False)
    _light("RawSphere", "POINT", energy=10.0, normalize=False, shadow_soft_size=0.5,
           use_soft_falloff=False)
    _light("RawPanel", "AREA", energy=10.0, normalize=False, shape="RECTANGLE", size=0.5,
           size_y=2.0)
    _light("Warm", "POINT", energy=10.0, use_temperature=True, temperature=3000.0)
    lights, _, _ = _read_lights()
    c = dict(zip(lights.name, lights.color, strict=True))
    assert np.allclose(c["Exposed"], 20.0)
    assert np.allclose(c["Raw"], 40.0)
    assert np.allclose(c["RawSphere"], 10.0 * 4 * math.pi * 0.25)
    assert np.allclose(c["RawPanel"], 10.0)
    warm = np.array(bpy.data.lights["Warm"].temperature_color[:3])
    assert np.allclose(c["Warm"], 10.0 * warm) and warm[0] > warm[2]


def test_unsupported_light_features_warn(lit_floor):
    _light("Louvre", "AREA", energy=10.0, spread=math.radians(60))
    noded = _light("Noded", "POINT", energy=10.0)
    noded.data.use_nodes = True
    linked = _light("Linked", "POINT", energy=10.0)
    linked.light_linking.receiver_collection = bpy.data.collections.new("Receivers")
    hidden = _light("Hidden", "POINT", energy=10.0)
    hidden.visible_diffuse = False
    _light("Portal", "AREA", energy=10.0).data.cycles.is_portal = True
    lights, warnings, _ = _read_lights()
    for name, word in (("Louvre", "Spread"), ("Noded", "nodes"), ("Linked", "linking"),
                       ("Hidden", "diffuse")):
        assert any(f"'{name}'" in w and word in w for w in warnings), name
    assert sorted(lights.name) == ["Linked", "Louvre", "Noded"]  # hidden and portal: no light


def test_world_colour_reaches_the_scene(lit_floor):
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.5, 0.25, 1.0, 1.0)
    bg.inputs["Strength"].default_value = 0.5
    _, warnings, s = _read_lights()  # the world alone lights the scene: no error
    assert np.allclose(s.world_color, [0.25, 0.125, 0.5]) and not warnings
    tex = world.node_tree.nodes.new("ShaderNodeTexNoise")
    world.node_tree.links.new(tex.outputs["Fac"], bg.inputs["Strength"])
    _light("Bulb", "POINT", energy=1.0)
    _, warnings, s = _read_lights()
    assert np.all(s.world_color == 0) and any("'Sky'" in w for w in warnings)


def test_corner_uvs_follow_corners_when_winding_flips(world):
    s, _, _ = _read()
    obj = world["mirrored"]
    mesh = obj.data
    layer = mesh.uv_layers["Lightmap"]
    wv = _world_vertices(obj)
    pairs = np.array([(*wv[loop.vertex_index], *layer.uv[loop.index].vector)
                      for loop in mesh.loops])  # (loops, 5): world xyz + uv
    rows, _ = _rows(s, "Mirrored")
    corners = np.concatenate([s.triangles[rows].reshape(-1, 3), s.uvs[rows].reshape(-1, 2)], 1)
    d = np.abs(corners[:, None, :] - pairs[None]).max(axis=2)
    assert (d.min(axis=1) < 1e-5).all()


def _read_exr(path):
    """Minimal independent OpenEXR reader: scanline, FLOAT channels, NONE/ZIPS/ZIP codecs."""
    import struct
    import zlib

    data = open(path, "rb").read()
    assert data[:4] == b"\x76\x2f\x31\x01"
    i, header = 8, {}
    while data[i] != 0:
        j = data.index(b"\0", i)
        name = data[i:j].decode()
        k = data.index(b"\0", j + 1)
        (size,) = struct.unpack("<i", data[k + 1:k + 5])
        header[name] = data[k + 5:k + 5 + size]
        i = k + 5 + size
    i += 1
    chans, ch = [], header["channels"]
    c = 0
    while ch[c] != 0:
        j = ch.index(b"\0", c)
        chans.append((ch[c:j].decode(), struct.unpack("<i", ch[j + 1:j + 5])[0]))
        c = j + 17
    x0, y0, x1, y1 = struct.unpack("<4i", header["dataWindow"])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    codec = header["compression"][0]
    lines_per_chunk = {0: 1, 2: 1, 3: 16}[codec]
    n_chunks = -(-h // lines_per_chunk)
    i += 8 * n_chunks  # offset table
    out = {name: np.zeros((h, w), np.float32) for name, _ in chans}
    for _ in range(n_chunks):
        y, size = struct.unpack("<ii", data[i:i + 8])
        raw = data[i + 8:i + 8 + size]
        i += 8 + size
        lines = min(lines_per_chunk, y1 - y + 1)
        expected = lines * w * 4 * len(chans)
        if codec and size < expected:
            t = np.frombuffer(zlib.decompress(raw), np.uint8).astype(np.int64)
            t = (np.cumsum(np.concatenate([[t[0]], t[1:] - 128])) % 256).astype(np.uint8)
            half = (len(t) + 1) // 2
            raw = np.empty_like(t)
            raw[0::2], raw[1::2] = t[:half], t[half:]
            raw = raw.tobytes()
        buf = np.frombuffer(raw, "<f4").reshape(lines, len(chans), w)
        for ci, (name, ptype) in enumerate(chans):
            assert ptype == 2, "expected 32-bit FLOAT channels"
            out[name][y - y0:y - y0 + lines] = buf[:, ci]
    return out, header


def test_exr_file_is_linear_float_rgba_bottom_row_first(addon, build, tmp_path):
    """Decode the saved EXR without Blender: 32-bit float, straight values, y flipped."""
    floor, box, lamp = build.tiny_room()
    s, info, _ = _read([floor])
    oi = next(i for i, o in enumerate(s.objects) if o.bake)
    a = np.random.default_rng(3).random((5, 7, 4)).astype(np.float32) * 4
    a[..., 3] = np.arange(7)[None] % 2  # colour under alpha 0 too
    write_images(BakeResult({oi: a}, BakeReport()), info, str(tmp_path))
    chans, header = _read_exr(tmp_path / "Floor.exr")
    assert sorted(chans) == ["A", "B", "G", "R"]
    rgba = np.stack([chans[c] for c in "RGBA"], axis=-1)[::-1]  # EXR row 0 is the top
    assert np.array_equal(rgba, a)
    assert header.get("colorInteropID", b"").startswith(b"lin_rec709")
    # a smooth image compresses, so the ZIP path of the reader is exercised as well
    g = np.zeros((20, 12, 4), np.float32)
    g[..., 0] = np.arange(12)[None] / 4.0
    g[..., 1] = np.arange(20)[:, None] / 8.0
    g[..., 3] = 1.0
    write_images(BakeResult({oi: g}, BakeReport()), info, str(tmp_path))
    size = os.path.getsize(tmp_path / "Floor.exr")
    assert size < 20 * 12 * 16  # really compressed
    chans, _ = _read_exr(tmp_path / "Floor.exr")
    assert np.array_equal(np.stack([chans[c] for c in "RGBA"], axis=-1)[::-1], g)


def test_shading_normals_are_the_corner_normals_in_world_space(world):
    # flat cubes: every corner normal is its face's normal; the subdivided cube shaded
    # smooth: unit normals, turned from their faces' but facing out of them; the mirrored
    # (negative scale) cube: still its faces' normals after the corner order is reversed
    cube = world["cube"]
    cube.data.shade_smooth()
    s, _, _ = _read()
    assert s.shading_normals is not None and s.shading_normals.shape == s.triangles.shape
    geo = _normals(s.triangles)
    geo /= np.linalg.norm(geo, axis=1)[:, None]
    for name in ("Mirrored", "Box", "BoxDup"):
        rows, _ = _rows(s, name)
        np.testing.assert_allclose(
            s.shading_normals[rows], np.repeat(geo[rows, None, :], 3, axis=1), atol=1e-5)
    rows, _ = _rows(s, "Cube")
    sn = s.shading_normals[rows]
    np.testing.assert_allclose(np.linalg.norm(sn, axis=2), 1.0, atol=1e-5)
    cos = np.einsum("tvx,tx->tv", sn, geo[rows])
    assert cos.min() > 0.3 and (cos < 0.999).mean() > 0.5  # smooth: turned, not flipped
    # the corner normal points away from the smooth cube's centre
    corners = s.triangles[rows]
    assert (np.einsum("tvx,tvx->tv", sn, corners - corners.reshape(-1, 3).mean(0)) > 0).all()
