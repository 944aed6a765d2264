"""Generate the sample scenes (run: ``.venv/bin/python sample_blends/make_samples.py``).

Every scene is built from scratch (factory settings, empty), so the output depends only on this
script. Units are metres, world colour black (0, 0, 0) and no Blender lights unless stated (the
accuracy scenes below), Cycles as render engine.
All materials are a Principled BSDF made pure diffuse (Lambertian): Roughness 1, Specular IOR
Level 0, Metallic 0, Diffuse Roughness 0, no coat / sheen / transmission / subsurface. Emitters use
the Principled emission (Emission Color x Emission Strength = radiance L_e) on top of the diffuse
base colour. In Cycles' Combined bake a texel of such a surface holds its outgoing radiance
L = L_e + rho * H / pi (H = irradiance); see docs/units.md.

``cornell_box.blend``
    The original Cornell box (Cornell University Program of Computer Graphics, "Cornell Box Data",
    http://www.graphics.cornell.edu/online/box/data.html), vertex data converted from mm to m and
    from the data's y-up frame to Blender's z-up frame by the proper rotation
    (x, y, z) -> (-x, z, y), which keeps the winding, so every face's front side is the side of the
    original data that faces the box interior (the side that sees the light). Objects (one mesh
    each): ``Floor``, ``Ceiling``, ``BackWall``, ``RightWall`` (green), ``LeftWall`` (red),
    ``ShortBlock``, ``TallBlock`` (5 faces each, no bottom, as in the data). The ceiling is a 3 x 3
    grid of quads whose centre face is the 130 x 105 mm light (vertices as in the data, coplanar
    with the ceiling, no hole, no overlap; the other faces share its edges); that face uses the
    second material slot ``Light``. The camera is the data's camera (position (278, 273, -800) mm
    looking into the box, focal length 35 mm, 25 x 25 mm film).
    Albedos (RGB, the usual fit of the measured spectra): white (0.725, 0.71, 0.68) for floor,
    ceiling, back wall and both blocks; red (0.63, 0.065, 0.05); green (0.14, 0.45, 0.091); the
    light face reflects with albedo 0.78 (grey; the data's value for the light) and emits
    L_e = (17, 12, 4) = Emission Color (1, 12/17, 4/17) x Emission Strength 17.
    No closed form; compare against a Cycles bake (bench/cycles_ref.py). Light texels bake to
    L_e + 0.78 * H / pi, slightly above (17, 12, 4).

``parallel_squares.blend``
    ``Emitter``: unit square [-0.5, 0.5]^2 at z = 1 facing down (-z), L_e = 1 (white), albedo 0.
    ``Receiver``: unit square [-0.5, 0.5]^2 at z = 0 facing up (+z), albedo 0.5. Nothing else.
    Form factor receiver -> emitter (coaxial parallel unit squares, distance 1): F = 0.19982, so
    the receiver's mean baked radiance is 0.5 * 0.19982 * 1 = 0.09991 (no interreflection: the
    emitter's albedo is 0); emitter texels bake to exactly 1.

``perpendicular_squares.blend``
    ``Receiver`` as above; ``Emitter``: unit square in the plane y = 0.5, x in [-0.5, 0.5],
    z in [0, 1], sharing the receiver's edge y = 0.5 and facing -y (over the receiver), L_e = 1,
    albedo 0. Form factor of perpendicular unit squares with a common edge: F = 0.20004, so the
    receiver's mean baked radiance is 0.5 * 0.20004 = 0.10002; emitter texels bake to exactly 1.

Accuracy scenes (compared with Cycles by ``bench/accuracy.py`` and
``tests/addon/test_accuracy_cycles.py``; all Lambertian as above, world black unless stated,
boxes are 5 faces without a bottom, resting on the floor; every object one simple mesh with an
identity transform):

``light_point.blend``
    ``Floor`` 2.4 x 2.4 m (z = 0, albedo 0.7), ``BackWall`` 2.4 x 1.8 m at y = 1.2 facing -y
    (albedo (0.6, 0.6, 0.5)), ``Box`` 0.5 m cube rotated 20 deg (albedo (0.8, 0.5, 0.3)); a point
    light of 100 W, radius 0.1 m, soft falloff (the default), at (-0.3, -0.2, 1.4).
``light_spot.blend``
    Floor, back wall and box as above; a spot light of 300 W, radius 0.05 m, cone 60 deg,
    blend 0.3, at (0.1, -0.1, 1.5) tilted 10 deg about x: the whole cone edge (with its blend)
    lies on the floor.
``light_sun.blend``
    Floor, back wall and box as above; a sun of strength 3, angle 5 deg, 40 deg from the
    zenith (rotation (40 deg, 0, 25 deg)), so the box throws a long shadow and the wall is lit.
``light_area.blend``
    Floor, back wall and box as above; ``Square``: 0.5 m square area light, 60 W, at
    (-0.4, -0.1, 1.3) facing down; ``Disk``: 0.4 m disk area light, 40 W, at (0.6, -0.4, 1.0)
    tilted 45 deg towards the wall.
``world.blend``
    ``Floor`` 2.4 x 2.4 m (albedo 0.7) and ``Box`` 0.6 m cube (albedo 0.8), no light but a
    uniform world colour (0.6, 0.7, 1.0) at strength 1: sky light with ambient-occlusion-like
    darkening at the contact edges.
``emissive_sphere.blend``
    ``Sphere``: UV sphere (24 segments, 12 rings) of radius 0.15 m at (0, 0.2, 0.35), emitting
    L_e = 20 (white, albedo 0.5); ``Floor`` 2 x 2 m (albedo 0.7) and ``BackWall`` 2 x 1.5 m at
    y = 0.6 facing -y (albedo 0.6).
``line_emitter.blend``
    ``Line``: a box 4 m x 0.02 m x 0.02 m along x, centre 0.5 m above the floor, all six faces
    emitting L_e = 50 (white, albedo 0, so there is no interreflection); ``Floor``
    4.4 x 3.6 m (albedo 0.5). Away from the ends an infinite line source gives irradiance
    ``H = L_e a (cos(alpha) + sin(alpha)) cos(alpha) / D * (phi0 + sin(phi0) cos(phi0))``
    at a floor point a distance D from the line (a = 0.02 m the side, alpha the angle of the
    point-to-line direction from the vertical, phi0 = atan(2 m / D) the half-angle the finite
    line subtends; phi0 -> pi/2 for an infinite line): the 1/r falloff of a line source times
    the floor's cosine and the box's apparent width. Baked floor radiance L = 0.5 H / pi.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy

HERE = Path(__file__).resolve().parent

MM = 0.001  # the Cornell data is in millimetres

WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)
LIGHT_ALBEDO = (0.78, 0.78, 0.78)
LIGHT_RADIANCE = (17.0, 12.0, 4.0)

# Cornell Box Data (mm, y up; camera at z = -800 looking +z). Each face lists its vertices in the
# data's order (front side = interior side).
CORNELL_FLOOR = [[(552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)]]
CORNELL_LIGHT = [(343.0, 548.8, 227.0), (343.0, 548.8, 332.0),
                 (213.0, 548.8, 332.0), (213.0, 548.8, 227.0)]
CORNELL_CEILING_OUTLINE = [(556.0, 548.8, 0.0), (556.0, 548.8, 559.2),
                           (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)]
CORNELL_BACK_WALL = [[(549.6, 0.0, 559.2), (0.0, 0.0, 559.2),
                      (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)]]
CORNELL_RIGHT_WALL = [[(0.0, 0.0, 559.2), (0.0, 0.0, 0.0),
                       (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)]]
CORNELL_LEFT_WALL = [[(552.8, 0.0, 0.0), (549.6, 0.0, 559.2),
                      (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)]]
CORNELL_SHORT_BLOCK = [
    [(130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)],
    [(290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)],
    [(130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)],
    [(82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)],
    [(240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)],
]
CORNELL_TALL_BLOCK = [
    [(423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)],
    [(423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)],
    [(472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)],
    [(314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)],
    [(265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)],
]
CORNELL_CAMERA = (278.0, 273.0, -800.0)  # looks along +z, up +y, 35 mm lens, 25 x 25 mm film


def to_blender(p_mm):
    """Cornell data point (mm, y up) -> Blender (m, z up): (x, y, z) -> (-x, z, y) * 0.001."""
    x, y, z = p_mm
    return (-x * MM, z * MM, y * MM)


def ceiling_faces():
    """The ceiling as a 3 x 3 grid of quads on the light's cut lines; index 4 is the light.

    Same winding as the data's ceiling and light ((x1, z0), (x1, z1), (x0, z1), (x0, z0) with
    x1 > x0, z1 > z0), i.e. facing down into the box.
    """
    y = CORNELL_CEILING_OUTLINE[0][1]
    xs = (0.0, 213.0, 343.0, 556.0)
    zs = (0.0, 227.0, 332.0, 559.2)
    faces = []
    for j in range(3):
        for i in range(3):
            x0, x1, z0, z1 = xs[i], xs[i + 1], zs[j], zs[j + 1]
            faces.append([(x1, y, z0), (x1, y, z1), (x0, y, z1), (x0, y, z0)])
    assert sorted(faces[4]) == sorted(CORNELL_LIGHT)
    return faces


# --------------------------------------------------------------------------------------------
# Blender helpers


def reset() -> bpy.types.Scene:
    """Empty factory scene with Cycles, a black world and a linear 'Standard' view."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 256
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    for node in world.node_tree.nodes:
        if node.type == "BACKGROUND":
            node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
            node.inputs["Strength"].default_value = 0.0
    scene.world = world
    return scene


def diffuse_material(name, albedo, emission=(0.0, 0.0, 0.0)):
    """Principled BSDF made Lambertian; emission given as radiance L_e (RGB).

    L_e is stored as Emission Color = L_e / max(L_e) (in [0, 1], what the UI allows) times
    Emission Strength = max(L_e).
    """
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*albedo, 1.0)  # viewport colour only
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    inp = bsdf.inputs
    inp["Base Color"].default_value = (*albedo, 1.0)
    inp["Metallic"].default_value = 0.0
    inp["Roughness"].default_value = 1.0
    inp["Diffuse Roughness"].default_value = 0.0
    inp["Specular IOR Level"].default_value = 0.0
    inp["Coat Weight"].default_value = 0.0
    inp["Sheen Weight"].default_value = 0.0
    inp["Transmission Weight"].default_value = 0.0
    inp["Subsurface Weight"].default_value = 0.0
    strength = max(emission)
    if strength > 0.0:
        inp["Emission Color"].default_value = (*(c / strength for c in emission), 1.0)
        inp["Emission Strength"].default_value = strength
    else:
        inp["Emission Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        inp["Emission Strength"].default_value = 0.0
    return mat


def mesh_object(scene, name, faces, materials, material_index=None):
    """A mesh object at the origin (identity transform) from faces given as vertex tuples (m).

    Vertices shared by several faces are welded (exact match).
    """
    verts: list[tuple[float, float, float]] = []
    index: dict[tuple[float, float, float], int] = {}
    polys = []
    for face in faces:
        poly = []
        for v in face:
            key = tuple(round(c, 9) for c in v)
            if key not in index:
                index[key] = len(verts)
                verts.append(key)
            poly.append(index[key])
        polys.append(poly)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], polys)
    for mat in materials:
        mesh.materials.append(mat)
    if material_index is not None:
        mesh.polygons.foreach_set("material_index", material_index)
    mesh.validate()
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


def save(path: Path) -> None:
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False, check_existing=False)
    print(f"wrote {path}")


# --------------------------------------------------------------------------------------------
# Scenes


def build_cornell_box() -> bpy.types.Scene:
    scene = reset()
    white = diffuse_material("White", WHITE)
    red = diffuse_material("Red", RED)
    green = diffuse_material("Green", GREEN)
    light = diffuse_material("Light", LIGHT_ALBEDO, LIGHT_RADIANCE)

    def conv(faces):
        return [[to_blender(p) for p in f] for f in faces]

    mesh_object(scene, "Floor", conv(CORNELL_FLOOR), [white])
    ceiling = ceiling_faces()
    mesh_object(scene, "Ceiling", conv(ceiling), [white, light],
                material_index=[1 if i == 4 else 0 for i in range(len(ceiling))])
    mesh_object(scene, "BackWall", conv(CORNELL_BACK_WALL), [white])
    mesh_object(scene, "RightWall", conv(CORNELL_RIGHT_WALL), [green])
    mesh_object(scene, "LeftWall", conv(CORNELL_LEFT_WALL), [red])
    mesh_object(scene, "ShortBlock", conv(CORNELL_SHORT_BLOCK), [white])
    mesh_object(scene, "TallBlock", conv(CORNELL_TALL_BLOCK), [white])

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 35.0
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = 25.0
    cam_data.sensor_height = 25.0
    cam_data.clip_start = 0.01
    cam = bpy.data.objects.new("Camera", cam_data)
    cam.location = to_blender(CORNELL_CAMERA)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)  # looks along +y (into the box), up +z
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.resolution_x = 512
    scene.render.resolution_y = 512
    return scene


def _squares_scene(emitter_faces) -> bpy.types.Scene:
    scene = reset()
    emitter_mat = diffuse_material("Emitter", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    receiver_mat = diffuse_material("Receiver", (0.5, 0.5, 0.5))
    h = 0.5
    # counter-clockwise seen from +z: faces up
    receiver = [[(-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0)]]
    mesh_object(scene, "Receiver", receiver, [receiver_mat])
    mesh_object(scene, "Emitter", emitter_faces, [emitter_mat])
    return scene


def build_parallel_squares() -> bpy.types.Scene:
    h = 0.5
    # clockwise seen from +z: faces down
    return _squares_scene([[(-h, -h, 1.0), (-h, h, 1.0), (h, h, 1.0), (h, -h, 1.0)]])


def build_perpendicular_squares() -> bpy.types.Scene:
    h = 0.5
    # in the plane y = 0.5; (x, z) order chosen so that the normal is -y
    return _squares_scene([[(-h, h, 0.0), (h, h, 0.0), (h, h, 1.0), (-h, h, 1.0)]])


# --------------------------------------------------------------------------------------------
# Accuracy scenes: geometry helpers (faces as vertex tuples, oriented by an outward direction)


def _newell(face):
    """Unnormalised normal of a planar polygon (Newell's method)."""
    nx = ny = nz = 0.0
    for (x0, y0, z0), (x1, y1, z1) in zip(face, face[1:] + face[:1], strict=True):
        nx += (y0 - y1) * (z0 + z1)
        ny += (z0 - z1) * (x0 + x1)
        nz += (x0 - x1) * (y0 + y1)
    return nx, ny, nz


def oriented(face, outward):
    """``face`` (list of points), reversed if needed so that its normal points along ``outward``."""
    n = _newell(face)
    if sum(a * b for a, b in zip(n, outward, strict=True)) < 0.0:
        return face[::-1]
    return face


def quad_xy(x0, x1, y0, y1, z=0.0):
    """Rectangle in the plane z facing +z."""
    return oriented([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], (0.0, 0.0, 1.0))


def wall_y(y, x0, x1, z0, z1):
    """Rectangle in the plane y facing -y (towards the origin for y > 0)."""
    return oriented([(x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1)], (0.0, -1.0, 0.0))


def box_faces(center, size, angle_z=0.0, bottom=False):
    """Faces of an axis-aligned box of ``size`` (sx, sy, sz) rotated by ``angle_z`` about its
    vertical axis, outward normals; without its bottom face unless ``bottom``."""
    cx, cy, cz = center
    hx, hy, hz = (0.5 * v for v in size)
    c, s = math.cos(angle_z), math.sin(angle_z)

    def p(ix, iy, iz):
        x, y = ix * hx, iy * hy
        return (cx + c * x - s * y, cy + s * x + c * y, cz + iz * hz)

    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            if axis == 2 and sign == -1 and not bottom:
                continue
            corners = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                idx = [0, 0, 0]
                idx[axis] = sign
                others = [k for k in range(3) if k != axis]
                idx[others[0]], idx[others[1]] = a, b
                corners.append(p(*idx))
            local = [0.0, 0.0, 0.0]
            local[axis] = float(sign)
            out = (c * local[0] - s * local[1], s * local[0] + c * local[1], local[2])
            faces.append(oriented(corners, out))
    return faces


def uv_sphere_faces(center, radius, segments=24, rings=12):
    """Faces of a UV sphere (triangles at the poles, quads elsewhere), outward normals."""
    cx, cy, cz = center

    def p(i, j):  # ring i in 0..rings (0 = south pole), segment j
        theta = math.pi * i / rings
        phi = 2.0 * math.pi * (j % segments) / segments
        if i == 0:
            return (cx, cy, cz - radius)
        if i == rings:
            return (cx, cy, cz + radius)
        st = math.sin(theta)
        return (cx + radius * st * math.cos(phi), cy + radius * st * math.sin(phi),
                cz - radius * math.cos(theta))

    faces = []
    for i in range(rings):
        for j in range(segments):
            if i == 0:
                f = [p(0, 0), p(1, j), p(1, j + 1)]
            elif i == rings - 1:
                f = [p(i, j), p(i + 1, 0), p(i, j + 1)]
            else:
                f = [p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1)]
            mid = [sum(v[k] for v in f) / len(f) - center[k] for k in range(3)]
            faces.append(oriented(f, mid))
    return faces


def add_light(scene, name, kind, location, rotation=(0.0, 0.0, 0.0), **props):
    """A Blender light object; ``props`` are set on its light data."""
    data = bpy.data.lights.new(name, kind)
    for key, value in props.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = rotation
    scene.collection.objects.link(obj)
    return obj


def _room(scene, box_size=0.5):
    """Floor 2.4 x 2.4 m, back wall at y = 1.2, a box rotated 20 deg: the light scenes' stage."""
    floor = diffuse_material("Floor", (0.7, 0.7, 0.7))
    wall = diffuse_material("Wall", (0.6, 0.6, 0.5))
    box = diffuse_material("Box", (0.8, 0.5, 0.3))
    mesh_object(scene, "Floor", [quad_xy(-1.2, 1.2, -1.2, 1.2)], [floor])
    mesh_object(scene, "BackWall", [wall_y(1.2, -1.2, 1.2, 0.0, 1.8)], [wall])
    h = box_size
    mesh_object(scene, "Box", box_faces((0.2, 0.1, 0.5 * h), (h, h, h), math.radians(20.0)),
                [box])


def build_light_point() -> bpy.types.Scene:
    scene = reset()
    _room(scene)
    add_light(scene, "Point", "POINT", (-0.3, -0.2, 1.4), energy=100.0, shadow_soft_size=0.1,
              use_soft_falloff=True)
    return scene


def build_light_spot() -> bpy.types.Scene:
    scene = reset()
    _room(scene)
    add_light(scene, "Spot", "SPOT", (0.1, -0.1, 1.5), (math.radians(10.0), 0.0, 0.0),
              energy=300.0, shadow_soft_size=0.05, spot_size=math.radians(60.0),
              spot_blend=0.3, use_soft_falloff=True)
    return scene


def build_light_sun() -> bpy.types.Scene:
    scene = reset()
    _room(scene)
    add_light(scene, "Sun", "SUN", (0.0, -1.0, 2.0),
              (math.radians(40.0), 0.0, math.radians(25.0)), energy=3.0,
              angle=math.radians(5.0))
    return scene


def build_light_area() -> bpy.types.Scene:
    scene = reset()
    _room(scene)
    add_light(scene, "Square", "AREA", (-0.4, -0.1, 1.3), energy=60.0, shape="SQUARE", size=0.5)
    add_light(scene, "Disk", "AREA", (0.6, -0.4, 1.0), (math.radians(45.0), 0.0, 0.0),
              energy=40.0, shape="DISK", size=0.4)
    return scene


def build_world() -> bpy.types.Scene:
    scene = reset()
    color = (0.6, 0.7, 1.0)
    scene.world.color = color
    for node in scene.world.node_tree.nodes:
        if node.type == "BACKGROUND":
            node.inputs["Color"].default_value = (*color, 1.0)
            node.inputs["Strength"].default_value = 1.0
    floor = diffuse_material("Floor", (0.7, 0.7, 0.7))
    box = diffuse_material("Box", (0.8, 0.8, 0.8))
    mesh_object(scene, "Floor", [quad_xy(-1.2, 1.2, -1.2, 1.2)], [floor])
    mesh_object(scene, "Box", box_faces((0.0, 0.0, 0.3), (0.6, 0.6, 0.6), math.radians(30.0)),
                [box])
    return scene


def build_emissive_sphere() -> bpy.types.Scene:
    scene = reset()
    floor = diffuse_material("Floor", (0.7, 0.7, 0.7))
    wall = diffuse_material("Wall", (0.6, 0.6, 0.6))
    lamp = diffuse_material("SphereLight", (0.5, 0.5, 0.5), (20.0, 20.0, 20.0))
    mesh_object(scene, "Floor", [quad_xy(-1.0, 1.0, -1.0, 1.0)], [floor])
    mesh_object(scene, "BackWall", [wall_y(0.6, -1.0, 1.0, 0.0, 1.5)], [wall])
    mesh_object(scene, "Sphere", uv_sphere_faces((0.0, 0.2, 0.35), 0.15), [lamp])
    return scene


LINE_HEIGHT = 0.5
LINE_LENGTH = 4.0
LINE_SIDE = 0.02
LINE_RADIANCE = 50.0
LINE_FLOOR_ALBEDO = 0.5


def build_line_emitter() -> bpy.types.Scene:
    scene = reset()
    floor = diffuse_material("Floor", (LINE_FLOOR_ALBEDO,) * 3)
    lamp = diffuse_material("LineLight", (0.0, 0.0, 0.0), (LINE_RADIANCE,) * 3)
    mesh_object(scene, "Floor", [quad_xy(-2.2, 2.2, -1.8, 1.8)], [floor])
    mesh_object(scene, "Line", box_faces((0.0, 0.0, LINE_HEIGHT),
                                         (LINE_LENGTH, LINE_SIDE, LINE_SIDE), bottom=True),
                [lamp])
    return scene


SCENES = {
    "cornell_box": build_cornell_box,
    "parallel_squares": build_parallel_squares,
    "perpendicular_squares": build_perpendicular_squares,
    "light_point": build_light_point,
    "light_spot": build_light_spot,
    "light_sun": build_light_sun,
    "light_area": build_light_area,
    "world": build_world,
    "emissive_sphere": build_emissive_sphere,
    "line_emitter": build_line_emitter,
}

#: The scenes of the accuracy benchmark (bench/accuracy.py), Cornell box last.
ACCURACY_SCENES = ("light_point", "light_spot", "light_sun", "light_area", "world",
                   "emissive_sphere", "line_emitter", "cornell_box")


def main(argv=None) -> int:
    out = Path(argv[0]) if argv else HERE
    out.mkdir(parents=True, exist_ok=True)
    for stem, build in SCENES.items():
        build()
        save(out / f"{stem}.blend")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
