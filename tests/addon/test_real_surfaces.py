"""Surfaces as real files bring them, against Cycles bakes on the same Lightmap UVs.

An OBJ-importer-like floor (Principled BSDF, Image Texture without a Vector input, so the
active render UV map; UVs from -4.9 to 5.9 with Repeat; a non-square image; a second UV
layer), Mapping / UV Map nodes, a room whose walls' normals point outwards, a single-sided
plane lit from behind, and one mesh with many materials and degenerate / duplicate triangles.
Each compares our lightmap with two Cycles bakes (seeds 1, 2) with the noise-aware relative
RMSE of ``tests/support/cycles_ref.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


from ..support import cycles_ref  # noqa: E402


def _pixels(image):
    w, h = image.size
    buf = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)


def _bake_and_compare(objs, res, samples, max_bounces=128, preset="default"):
    """Our bake of every mesh, then two Cycles bakes of ``objs``; the relative RMSE dicts."""
    props = bpy.context.scene.radiosity
    props.preset, props.resolution_mode, props.resolution, props.output_dir = (
        preset, "FIXED", res, "")
    bpy.context.view_layer.update()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    ours = {o.name: _pixels(o.radiosity.image) for o in objs}
    refs = [cycles_ref.bake_cycles([o.name for o in objs], samples, seed,
                                   {o.name: (res, res) for o in objs},
                                   max_bounces=max_bounces)[0] for seed in (1, 2)]
    return {o.name: cycles_ref.relative_rmse(ours[o.name], refs[0][o.name], refs[1][o.name])
            for o in objs}, ours, refs


def _link(name, mesh):
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _mesh(name, verts, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in verts], [], [tuple(f) for f in faces])
    mesh.update()
    return mesh


def _set_uv(mesh, name, uv_of_vertex):
    layer = mesh.uv_layers.get(name) or mesh.uv_layers.new(name=name)
    vi = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", vi)
    layer.uv.foreach_set("vector", np.asarray(uv_of_vertex, np.float32)[vi].ravel())
    return layer


def _grey(name, c=0.7):
    mat = bpy.data.materials.new(name)
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (c, c, c, 1.0)
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    return mat


def _sun(strength=3.0, rotation=(0.0, 0.0, 0.0)):
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = strength
    sun.data.angle = 0.0
    sun.rotation_euler = rotation
    bpy.context.scene.collection.objects.link(sun)
    return sun


def _black_world():
    world = bpy.data.worlds.new("Black")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    bpy.context.scene.world = world


def _stone_image(w=80, h=59, seed=0):
    """A distinctive non-square sRGB byte image: slabs of random tone with dark joints."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    row = y // 8
    col = (x + 5 * (row % 2)) // 11
    tone = rng.uniform(0.45, 0.95, (row.max() + 1, col.max() + 2, 3))[row, col]
    joint = ((y % 8) == 0) | (((x + 5 * (row % 2)) % 11) == 0)
    rgb = np.where(joint[..., None], 0.08, tone).astype(np.float32)
    img = bpy.data.images.new("Stone", w, h, alpha=True, float_buffer=False)
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = rgb
    img.pixels.foreach_set(px.ravel())
    img.update()
    img.pack()
    return img


def _textured_floor(half=2.0, lo=-4.9, hi=5.9, vector=None, image=None):
    """A floor whose Principled Base Color is an Image Texture; ``vector(nt, tex)`` may link
    its Vector input. UV layers: "Extra" (active, not render) and "UVMap" (active render)."""
    mesh = _mesh("FloorMesh", [(-half, -half, 0), (half, -half, 0), (half, half, 0),
                               (-half, half, 0)], [(0, 1, 2, 3)])
    _set_uv(mesh, "Extra", [(0, 0), (1, 0), (1, 1), (0, 1)])
    _set_uv(mesh, "UVMap", [(lo, lo), (hi, lo), (hi, hi), (lo, hi)])
    mesh.uv_layers["UVMap"].active_render = True
    mesh.uv_layers.active_index = 0
    mat = bpy.data.materials.new("Stone")
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image if image is not None else _stone_image()
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    if vector is not None:
        vector(nt, tex)
    mesh.materials.append(mat)
    return _link("Floor", mesh)


def test_obj_like_texture_on_default_uvs_far_outside_the_unit_square(addon):
    """The Sponza floor's set-up: the texture repeats 10.8 times across the floor, about 6.5
    texture pixels per lightmap texel. Cycles' bake jitters each texel's samples uniformly
    over half a texel around its centre and interpolates the 8-bit sRGB image before
    decoding it; ours averages the texture over the same square. Before (4 points over a
    whole texel, around the sample pulled inside, the image decoded before interpolating):
    34.6 % relative RMSE here, a moire of the joints; now 1.8 %."""
    floor = _textured_floor()
    _sun()
    _black_world()
    r, ours, refs = _bake_and_compare([floor], 128, 32, max_bounces=0)
    err = r["Floor"]
    assert err["relative_rmse"] < 0.03, err
    # the pattern itself, not only its mean: ours correlates with Cycles texel by texel
    ref = (refs[0]["Floor"] + refs[1]["Floor"]) / 2
    m = (ours["Floor"][..., 3] == 1) & (ref[..., 3] == 1)
    a, b = ours["Floor"][m, :3].ravel(), ref[m, :3].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.97
    assert abs(a.mean() / b.mean() - 1) < 0.01


def _mapping(kind, loc, rot, scale, source="UV"):
    def link(nt, tex):
        mp = nt.nodes.new("ShaderNodeMapping")
        mp.vector_type = kind
        if kind != "VECTOR":  # (a Vector mapping has no Location)
            mp.inputs["Location"].default_value = loc
        mp.inputs["Rotation"].default_value = rot
        mp.inputs["Scale"].default_value = scale
        if source == "UV":
            co = nt.nodes.new("ShaderNodeTexCoord")
            nt.links.new(co.outputs["UV"], mp.inputs["Vector"])
        else:
            uvmap = nt.nodes.new("ShaderNodeUVMap")
            uvmap.uv_map = source
            nt.links.new(uvmap.outputs["UV"], mp.inputs["Vector"])
        nt.links.new(mp.outputs["Vector"], tex.inputs["Vector"])
    return link


@pytest.mark.parametrize("kind, loc, rot, scale, source", [
    ("POINT", (0.3, -0.2, 0.0), (0.0, 0.0, 0.5), (0.5, 0.8, 1.0), "UV"),
    ("TEXTURE", (0.1, 0.4, 0.0), (0.0, 0.0, -0.3), (2.0, 1.5, 1.0), "Extra"),
    ("VECTOR", (5.0, 5.0, 0.0), (0.0, 0.0, 1.0), (0.4, 0.4, 1.0), "UV"),
])
def test_mapping_and_uv_map_nodes_match_cycles(addon, kind, loc, rot, scale, source):
    """Mapping nodes (Point, Texture, Vector) on Texture Coordinate > UV or a UV Map node
    naming the non-render layer (they fell back to the Display Color before)."""
    floor = _textured_floor(vector=_mapping(kind, loc, rot, scale, source))
    _sun()
    _black_world()
    r, _, _ = _bake_and_compare([floor], 64, 32, max_bounces=0)
    assert r["Floor"]["relative_rmse"] < 0.03, r["Floor"]


def _box(name, half, z0, outward=True):
    h = half
    v = [(-h, -h, z0), (h, -h, z0), (h, h, z0), (-h, h, z0),
         (-h, -h, z0 + 2 * h), (h, -h, z0 + 2 * h), (h, h, z0 + 2 * h), (-h, h, z0 + 2 * h)]
    f = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    if not outward:
        f = [tuple(reversed(q)) for q in f]
    return _mesh(name, v, f)


def test_room_with_outward_normals_reflects_like_cycles(addon):
    """A closed room modelled from outside (walls' normals point out) with a table inside,
    lit by a point light: Cycles' diffuse reflects on both sides, so the walls' insides
    light the table. Before back sides reflected, the table got its direct light only:
    65 % relative RMSE (mean 1.33 against Cycles' 3.85)."""
    room = _link("Room", _box("RoomMesh", 1.0, 0.0, outward=True))
    room.data.materials.append(_grey("Walls"))
    table = _link("Table", _mesh("TableMesh", [(-.4, -.4, .5), (.4, -.4, .5), (.4, .4, .5),
                                              (-.4, .4, .5)], [(0, 1, 2, 3)]))
    table.data.materials.append(_grey("Top"))
    light = bpy.data.objects.new("Light", bpy.data.lights.new("Light", "POINT"))
    light.data.energy = 100.0
    light.location = (0.3, 0.2, 1.5)
    bpy.context.scene.collection.objects.link(light)
    _black_world()
    r, ours, refs = _bake_and_compare([table], 32, 64)
    assert r["Table"]["relative_rmse"] < 0.03, r["Table"]
    m = (ours["Table"][..., 3] == 1) & (refs[0]["Table"][..., 3] == 1)
    ref = (refs[0]["Table"] + refs[1]["Table"]) / 2
    assert abs(ours["Table"][m, :3].mean() / ref[m, :3].mean() - 1) < 0.02


def test_single_sided_plane_lit_from_behind_bounces_like_cycles(addon):
    """A floor under a single-sided plane that faces away from it (up), a spot light
    between them pointing down: the floor outside the cone is lit only by the plane's back
    side. Before, that back side was black (floor 98 % black texels)."""
    plane = _link("Plane", _mesh("PlaneMesh", [(-1, -1, .6), (1, -1, .6), (1, 1, .6),
                                              (-1, 1, .6)], [(0, 1, 2, 3)]))
    plane.data.materials.append(_grey("PlaneMat", 0.8))
    floor = _link("Floor", _mesh("FloorMesh", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)],
                                 [(0, 1, 2, 3)]))
    floor.data.materials.append(_grey("FloorMat"))
    spot = bpy.data.objects.new("Spot", bpy.data.lights.new("Spot", "SPOT"))
    spot.data.energy = 50.0
    spot.data.spot_size = 1.0
    spot.location = (0, 0, 0.3)
    bpy.context.scene.collection.objects.link(spot)
    _black_world()
    r, ours, refs = _bake_and_compare([floor], 32, 64)
    assert r["Floor"]["relative_rmse"] < 0.10, r["Floor"]
    m = (ours["Floor"][..., 3] == 1) & (refs[0]["Floor"][..., 3] == 1)
    ref = (refs[0]["Floor"] + refs[1]["Floor"]) / 2
    assert abs(ours["Floor"][m, :3].mean() / ref[m, :3].mean() - 1) < 0.03


def _overhanging_house(ground_half: float, ring: bool):
    """A 4 x 4 x 3 m house of walls facing out on a grey ground ``2 ground_half`` across,
    under a white sky, its top overhanging the walls by 0.5 m as one-sided faces facing up:
    a top face inside a ring of four rim faces (``ring``), or one face over it all."""
    world = bpy.data.worlds.new("Sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (1, 1, 1, 1)
    bpy.context.scene.world = world
    g = ground_half
    ground = _link("Ground", _mesh("GroundMesh", [(-g, -g, 0), (g, -g, 0), (g, g, 0),
                                                  (-g, g, 0)], [(0, 1, 2, 3)]))
    ground.data.materials.append(_grey("GroundMat", 0.5))
    h, top, rim = 2.0, 3.0, 2.5
    v = [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0),
         (-h, -h, top), (h, -h, top), (h, h, top), (-h, h, top),
         (-rim, -rim, top), (rim, -rim, top), (rim, rim, top), (-rim, rim, top)]
    walls = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    if ring:  # the top, and the rim round it
        f = walls + [(4, 5, 6, 7), (8, 9, 5, 4), (9, 10, 6, 5), (10, 11, 7, 6), (11, 8, 4, 7)]
    else:
        f = walls + [(8, 9, 10, 11)]
    house = _link("House", _mesh("HouseMesh", v, f))
    house.data.materials.append(_grey("HouseMat", 0.8))
    return house


def test_an_eave_in_a_town_sized_scene_lights_the_wall_below_like_cycles(addon):
    """A house whose top overhangs its walls as a one-sided rim 3 m above a ground 2 km
    across, under a white sky: the walls' top rows see the rim's back side, which the ground
    lights. The back side was left out as "in contact" because all its rays end on the
    ground within 0.5 % of the scene's diagonal (15 m in truck_town, where House02's wall
    under its eave baked 0.56 against Cycles' 0.82); the contact distance is now also bounded
    by the triangle's size. Measured at 32 x 32, 256 spp: 3.4 % relative RMSE (the top rows
    0.24 against 0.365) before, 0.9 % after."""
    house = _overhanging_house(1000.0, ring=True)
    r, ours, refs = _bake_and_compare([house], 32, 64)
    assert r["House"]["relative_rmse"] < 0.02, r["House"]


def test_an_overhanging_top_face_lights_the_wall_below_like_cycles(addon):
    """A house whose walls are covered by one large one-sided top face facing up that
    overhangs them by 0.5 m, under a white sky. The face's back side probes at its inner
    points all lie over the house (enclosed), so its back side was left out and the eave
    was black from below; points near its corners see the open side. Measured at 32 x 32,
    256 spp: 7.1 % relative RMSE before, 0.9 % after (with a dark roof 1 cm above the top:
    10.0 % and 2.7 %)."""
    house = _overhanging_house(10.0, ring=False)
    r, ours, refs = _bake_and_compare([house], 32, 256)
    assert r["House"]["relative_rmse"] < 0.03, r["House"]


def test_a_panel_under_an_eave_lights_it_like_cycles(addon):
    """An emissive panel (albedo 0.5, facing down) 0.24 m under a house's one-sided eave, 3 um
    under a dark roof, black world: the panel's back side lights the eave's back side, which
    the panel reflects back onto it and the wall's top row sees. The panel's light was one
    patch: its probes see no light of its own, so it was never split, and what it reflects
    was spread over the whole panel instead of gathering under the eave (measured at 64 x 64,
    256 spp: 2.9 % relative RMSE, the wall's top row 7.05 against Cycles' 7.54 before; 1.0 %
    and 7.28 with the emitter split where it is looked at from close by)."""
    def mat(name, a, strength=0.0):
        m = _grey(name, a)
        if strength:
            bsdf = m.node_tree.nodes["Principled BSDF"]
            bsdf.inputs["Emission Color"].default_value = (1, 1, 1, 1)
            bsdf.inputs["Emission Strength"].default_value = strength
        return m

    def add(name, v, f, m):
        obj = _link(name, _mesh(name + "Mesh", v, f))
        obj.data.materials.append(m)
        return obj

    _black_world()
    g = 10.0
    add("Ground", [(-g, -g, 0), (g, -g, 0), (g, g, 0), (-g, g, 0)], [(0, 1, 2, 3)],
        mat("GroundMat", 0.5))
    h, top, rim = 2.0, 2.75, 2.36
    v = [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0),
         (-h, -h, top), (h, -h, top), (h, h, top), (-h, h, top),
         (-rim, -rim, top), (rim, -rim, top), (rim, rim, top), (-rim, rim, top)]
    f = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 6, 7),
         (8, 9, 5, 4), (9, 10, 6, 5), (10, 11, 7, 6), (11, 8, 4, 7)]
    house = add("House", v, f, mat("HouseMat", 0.8))
    z0, z1 = top + 3e-6, top + 1.0
    v = [(-rim, -rim, z0), (rim, -rim, z0), (rim, rim, z0), (-rim, rim, z0),
         (-rim, -rim, z1), (rim, -rim, z1), (rim, rim, z1), (-rim, rim, z1)]
    f = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    add("Roof", v, f, mat("RoofMat", 0.03))
    z, y = top - 0.24, -h - 0.64
    add("Panel", [(-0.5, y - 0.5, z), (0.5, y - 0.5, z), (0.5, y + 0.5, z), (-0.5, y + 0.5, z)],
        [(0, 3, 2, 1)], mat("PanelMat", 0.5, 20.0))
    r, ours, refs = _bake_and_compare([house], 64, 256)
    assert r["House"]["relative_rmse"] < 0.02, r["House"]


def test_many_materials_and_a_degenerate_triangle(addon, capfd):
    """One mesh with six materials (one per face of a box standing on a floor, lit by a
    sun and a grey sky) and a zero-area face on the floor: the degenerate face is skipped
    with a warning and every face keeps its own colour, as in Cycles. (Measured at 32 x 32:
    box 7.1 %, floor 17 % relative RMSE, both mostly the sun's hard shadow edges; the same
    scene with one material: 7.6 % and 16.5 %.)"""
    colours = [(0.8, 0.2, 0.2), (0.2, 0.8, 0.2), (0.2, 0.2, 0.8), (0.8, 0.8, 0.2),
               (0.2, 0.8, 0.8), (0.8, 0.2, 0.8)]
    box = _box("BoxMesh", 0.4, 0.0)
    for k, c in enumerate(colours):
        mat = _grey(f"M{k}")
        mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*c, 1)
        box.materials.append(mat)
    box.polygons.foreach_set("material_index", np.arange(6, dtype=np.int32))
    box.update()
    obj = _link("Box", box)
    floor = _link("Floor", _mesh("FloorMesh", [(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0),
                                               (0, 0, 0.5), (0.3, 0, 0.5), (0.6, 0, 0.5)],
                                 [(0, 1, 2, 3), (4, 5, 6)]))
    floor.data.materials.append(_grey("FloorMat"))
    _sun(3.0, (math.radians(30), 0.0, math.radians(20)))
    world = bpy.data.worlds.new("Sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.1, 0.1, 1)
    bpy.context.scene.world = world
    r, ours, refs = _bake_and_compare([obj, floor], 32, 64)
    warnings = "".join(capfd.readouterr())
    assert "degenerate" in warnings, warnings
    assert r["Box"]["relative_rmse"] < 0.10, r["Box"]
    assert r["Floor"]["relative_rmse"] < 0.22, r["Floor"]
    for name in ("Box", "Floor"):
        m = (ours[name][..., 3] == 1) & (refs[0][name][..., 3] == 1)
        ref = (refs[0][name] + refs[1][name]) / 2
        np.testing.assert_allclose(ours[name][m, :3].mean(axis=0), ref[m, :3].mean(axis=0),
                                   rtol=0.09)


def test_coarse_smooth_sphere_is_lit_past_its_facets_like_cycles(addon):
    """A 12 x 6 UV sphere, smooth shaded, under a low sun, nothing else: Cycles lights it by
    the smooth normal up to the terminator, its shadow rays starting from the lifted round
    surface (Hanika's shadow terminator offset). Before, light from below a facet's plane
    was cut: the terminator band came out in dark facets, 3.2 % relative RMSE against
    Cycles (64 x 64 texels, 1,024 samples; 0.6 % now)."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, radius=1.0)
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    sphere.data.materials.append(_grey("Grey", 0.5))
    _sun(3.0, (math.radians(70), 0.0, math.radians(30)))
    _black_world()
    r, ours, refs = _bake_and_compare([sphere], 48, 256)
    assert r[sphere.name]["relative_rmse"] < 0.015, r[sphere.name]
    m = (ours[sphere.name][..., 3] == 1) & (refs[0][sphere.name][..., 3] == 1)
    ref = (refs[0][sphere.name] + refs[1][sphere.name]) / 2
    assert abs(ours[sphere.name][m, :3].mean() / ref[m, :3].mean() - 1) < 0.01


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.6, 0.0, 0.8)])
def test_shading_normals_turned_away_from_their_face_light_it_like_cycles(addon, normal):
    """A plane facing down (winding) whose corner normals point up or up and sideways (as
    truck_town's terrain rims, smoothed with the terrain's top), under a black ceiling, in
    a white world: Cycles takes the light from the shading normal's side, the ceiling, so
    the plane is about black. We replaced such a normal by the face's and baked the open
    world below: 0.5 where Cycles gives 0.00-0.02 (truck_town's rims, 0.11 against 0.001)."""
    mesh = _mesh("RimMesh", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 3, 2, 1)])
    for poly in mesh.polygons:
        poly.use_smooth = True
    mesh.normals_split_custom_set_from_vertices([normal] * 4)
    mesh.materials.append(_grey("RimMat", 0.5))
    rim = _link("Rim", mesh)
    ceiling = _link("Ceiling", _mesh("CeilingMesh", [(-5, -5, .5), (5, -5, .5), (5, 5, .5),
                                                     (-5, 5, .5)], [(0, 3, 2, 1)]))
    ceiling.data.materials.append(_grey("CeilingMat", 0.0))
    world = bpy.data.worlds.new("White")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (1, 1, 1, 1)
    bpy.context.scene.world = world
    _, ours, refs = _bake_and_compare([rim], 16, 64)
    m = (ours["Rim"][..., 3] == 1) & (refs[0]["Rim"][..., 3] == 1)
    ref = (refs[0]["Rim"] + refs[1]["Rim"]) / 2
    assert ref[m, :3].mean() < 0.03  # (the reference is what the test says it is)
    assert abs(ours["Rim"][m, :3].mean() - ref[m, :3].mean()) < 0.01


@pytest.mark.parametrize("split", [True, False])
def test_texel_row_on_a_wall_foot_takes_the_side_cycles_gives_it(addon, split):
    """A floor with a wall standing on a row of texel centres (xatlas puts chart corners on
    texel centres, grid-built levels their walls on the same lines), the sun casting the
    wall's shadow from that line on. Cycles folds a texel's jittered samples into the one
    triangle Blender's rasteriser gave it: where the floor is split along the wall, that row
    lies wholly on the shadow side (measured: 0.005 of the sun); where one triangle spans
    both sides, half its samples are lit (0.53). Ours took half on both before."""
    wall_mesh = _mesh("WallMesh", [(0, 0, 0), (4, 0, 0), (4, 0, 1), (0, 0, 1)], [(0, 1, 2, 3)])
    wall_mesh.materials.append(_grey("WallMat", 0.5))
    _set_uv(wall_mesh, "Lightmap", [(0.05, 0.05), (0.95, 0.05), (0.95, 0.95), (0.05, 0.95)])
    _link("Wall", wall_mesh)
    if split:
        verts = [(0, -2, 0), (4, -2, 0), (4, 0, 0), (0, 0, 0), (4, 2, 0), (0, 2, 0)]
        faces = [(0, 1, 2, 3), (3, 2, 4, 5)]
    else:
        verts = [(0, -2, 0), (4, -2, 0), (4, 2, 0), (0, 2, 0)]
        faces = [(0, 1, 2, 3)]
    mesh = _mesh("FloorMesh", verts, faces)
    mesh.materials.append(_grey("FloorMat", 0.5))
    # texel (x, y) of 20 x 20 has its centre at x = x / 4, y = y / 4 - 2: row 8 on y = 0
    _set_uv(mesh, "Lightmap", [((0.5 + 4 * x) / 20, (0.5 + 4 * (y + 2)) / 20)
                               for x, y, _ in verts])
    floor = _link("Floor", mesh)
    _sun(3.0, (math.radians(30.0), 0.0, 0.0))  # towards +y, 60 degrees up
    _black_world()
    bpy.context.scene.radiosity.reuse_uv = True
    _, ours, refs = _bake_and_compare([floor], 20, 256)
    ref = (refs[0]["Floor"] + refs[1]["Floor"]) / 2
    cols = [c for c in range(2, 15) if split or c != 8]  # (8, 8) lies on the quad's diagonal

    def share(img):  # row 8 between the sunlit row 7 and the shadowed row 9
        lit, edge, dark = (img[r, cols, :3].mean(axis=1) for r in (7, 8, 9))
        return (edge - dark) / (lit - dark)

    theirs, mine = share(ref), share(ours["Floor"])
    expect = 0.0 if split else 0.5
    assert np.all(np.abs(theirs - expect) < 0.12), theirs  # Cycles, 2 x 256 samples
    assert np.all(np.abs(mine - expect) < 1.0 / 18 + 0.02), mine


@pytest.mark.parametrize("solver", ["AUTO", "RAYS"])
def test_a_crevice_under_a_ledge_is_dark_like_cycles(addon, solver):
    """A ledge (a closed slab 1 x 4 m, 0.1 m thick) 3 cm over a sunlit ground, the sun 40
    degrees up across it: the ledge's underside sees the ground 3 cm away, in the ledge's
    shadow but for a strip of about 4 cm at the sunward edge. The ground's patches, a
    texel or more across, carry their sunlit means into the gap (zdm2's crevices: a strip
    0.5-0.7 against Cycles' 0.05-0.08); both final gathers read the light at such near hits
    (the large scenes': core.texels.final_gather.LocalRadiance; the dense path's, which this small
    scene takes by default: near_light). Measured at 32 x 32, 64 spp: the ray transport
    15.4 % relative RMSE before, 6.9 % after, 1.2 % with the near hits read in turn; the
    dense path 15.1 % before, 6.3-6.5 % after."""
    _black_world()
    _sun(3.0, rotation=(np.radians(50.0), 0.0, 0.0))
    g = 4.0
    ground = _link("Ground", _mesh("GroundMesh", [(-g, -g, 0), (g, -g, 0), (g, g, 0),
                                                  (-g, g, 0)], [(0, 1, 2, 3)]))
    ground.data.materials.append(_grey("GroundMat", 0.8))
    z0, z1, hx, hy = 0.03, 0.13, 2.0, 0.5
    v = [(-hx, -hy, z0), (hx, -hy, z0), (hx, hy, z0), (-hx, hy, z0),
         (-hx, -hy, z1), (hx, -hy, z1), (hx, hy, z1), (-hx, hy, z1)]
    f = [(3, 2, 1, 0), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    ledge = _link("Ledge", _mesh("LedgeMesh", v, f))
    ledge.data.materials.append(_grey("LedgeMat", 0.8))
    bpy.context.scene.radiosity.solver = solver  # (AUTO: the dense path; RAYS: the large one)
    r, ours, refs = _bake_and_compare([ledge, ground], 32, 64)
    # (the ray transport's near hits read the light where their own rays meet the other
    # face near in turn: 7.0 % with one level, 3.2 % with final_gather.LOCAL_NEAR_DEPTH,
    # 1.2 % with its Russian roulette after those levels, LOCAL_NEAR_ROULETTE; 2.1 % with
    # the final gather's footprint filter, bake.indirect_footprint)
    bound = 0.03 if solver == "RAYS" else 0.10
    assert r["Ledge"]["relative_rmse"] < bound, r["Ledge"]
