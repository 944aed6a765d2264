"""Blender light units, verified with Cycles bakes against tests/support/light_units.py (closed
forms).

A white Lambertian 2 x 2 m receiver (Diffuse BSDF, albedo 1) is baked with Cycles' COMBINED
pass and ``max_bounces=0`` (direct light only) at 16 x 16 texels, twice (seeds 1 and 2); a
texel then holds H / pi. The analytic irradiance is averaged over Cycles' texel jitter (s.d.
~0.14 texel, see tests/support/cycles_ref.py); texels on the quad's diagonal (sampled one-sidedly by
Cycles) are left out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


RES = 16
OFF_DIAGONAL = ~np.eye(RES, dtype=bool)
JITTER = 0.14 * 2.0 / RES  # Cycles' texel jitter (s.d.) in metres on the 2 m receiver


from ..support import cycles_ref  # noqa: E402
from ..support import light_units as lu  # noqa: E402

_c = (np.arange(RES) + 0.5) / RES * 2.0 - 1.0
_X, _Y = np.meshgrid(_c, _c)  # [y, x] like the baked image
CENTRES = np.stack([_X, _Y, np.zeros_like(_X)], axis=-1).reshape(-1, 3)
UP = np.array([[0.0, 0.0, 1.0]])
# 3 x 3 Gauss-Hermite rule for the Gaussian texel jitter
_H = math.sqrt(3.0) * JITTER
_GH = [(0.0, 2.0 / 3.0), (_H, 1.0 / 6.0), (-_H, 1.0 / 6.0)]


def texel_reference(irradiance) -> np.ndarray:
    """(RES, RES) expected texel values H / pi: ``irradiance(points)`` averaged over the jitter."""
    total = sum(wi * wj * irradiance(CENTRES + np.array([hi, hj, 0.0]))
                for hi, wi in _GH for hj, wj in _GH)
    return np.asarray(total).reshape(RES, RES) / math.pi


# ------------------------------------------------------------------------------------------
# scene


@pytest.fixture
def receiver():
    """Empty factory scene, black world, a white diffuse 2 x 2 m quad at z = 0 facing +z."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    world = bpy.data.worlds.new("Black")
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world
    mesh = bpy.data.meshes.new("Receiver")
    mesh.from_pydata([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [], [(0, 1, 2, 3)])
    layer = mesh.uv_layers.new(name="Lightmap")
    layer.uv.foreach_set("vector", np.array([0, 0, 1, 0, 1, 1, 0, 1], np.float32))
    mat = bpy.data.materials.new("White")
    nodes = mat.node_tree.nodes
    for node in list(nodes):
        if node.bl_idname != "ShaderNodeOutputMaterial":
            nodes.remove(node)
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    mat.node_tree.links.new(diffuse.outputs[0], nodes["Material Output"].inputs["Surface"])
    mesh.materials.append(mat)
    obj = bpy.data.objects.new("Receiver", mesh)
    scene.collection.objects.link(obj)
    return obj


def add_light(kind, location=(0, 0, 2), rotation=(0, 0, 0), scale=(1, 1, 1), **settings):
    light = bpy.data.lights.new("Light", kind)
    for key, value in settings.items():
        setattr(light, key, value)
    obj = bpy.data.objects.new("Light", light)
    bpy.context.scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler, obj.scale = location, rotation, scale
    bpy.context.view_layer.update()
    return obj


def bake(samples: int):
    """Two Cycles bakes (seeds 1, 2) of the receiver: ((RES, RES, 3), (RES, RES, 3)) float64."""
    out = []
    for seed in (1, 2):
        images, _ = cycles_ref.bake_cycles(["Receiver"], samples, seed, {"Receiver": (RES, RES)},
                                           max_bounces=0)
        img = images["Receiver"]
        assert np.all(img[..., 3] == 1.0)
        out.append(img[..., :3].astype(np.float64))
    return out


def compare(runs, ref, channel=0, mask=OFF_DIAGONAL, texel_floor=2e-3):
    """Check mean and texels of ``runs`` (channel) against ``ref``; return the mean rel. error.

    Mean: within 4 standard errors of the two-bake noise plus 2e-4 relative. Texels: within
    5 x the pooled relative noise plus ``texel_floor`` x the maximum.
    """
    a, b = runs[0][..., channel][mask], runs[1][..., channel][mask]
    r = ref[mask]
    m = 0.5 * (a + b)
    var_mean_texel = 0.25 * (a - b) ** 2  # unbiased variance of each averaged texel
    sigma_mean = math.sqrt(var_mean_texel.sum()) / m.size
    err = m.mean() - r.mean()
    assert abs(err) <= 4.0 * sigma_mean + 2e-4 * r.mean(), (m.mean(), r.mean(), sigma_mean)
    lit = r > 1e-3 * r.max()
    rel_noise = math.sqrt(np.mean(var_mean_texel[lit] / r[lit] ** 2))
    worst = np.abs(m - r) - (5.0 * rel_noise * r + texel_floor * r.max())
    assert worst.max() <= 0.0, (np.abs(m - r).max(), rel_noise)
    return float(err / r.mean())


# ------------------------------------------------------------------------------------------
# point and spot


def test_point_power_and_colour(receiver):
    """Point of power P at height d: H = P / (4 pi d^2) cos; each channel scales by the colour."""
    add_light("POINT", (0.3, -0.2, 2.0), energy=100.0, color=(1.0, 0.5, 0.25),
              shadow_soft_size=0.0)
    runs = bake(16)
    ref = texel_reference(lambda p: lu.point_irradiance(p, UP, (0.3, -0.2, 2.0), 100.0))
    for ch, c in enumerate((1.0, 0.5, 0.25)):
        rel = compare(runs, c * ref, ch)
        assert abs(rel) < 5e-4
    below = runs[0][6, 10, 0]  # texel centre (0.3125, -0.1875), 1.3 cm off the foot point
    assert below == pytest.approx(100.0 / (4 * math.pi * 2.0**2) / math.pi, rel=1e-3)


def test_point_radius_sphere_and_soft_falloff(receiver):
    """Radius r without Soft Falloff: a sphere of the same power (same H as r = 0 outside it).
    With Soft Falloff (Blender's default) Cycles uses a disk of radius r facing the receiver:
    H = P / (4 pi (d^2 + r^2)) on axis, NOT the sphere's P / (4 pi d^2)."""
    light = add_light("POINT", (0, 0, 2.0), energy=100.0, shadow_soft_size=0.8,
                      use_soft_falloff=False)
    sphere = bake(64)
    point = texel_reference(lambda p: lu.point_irradiance(p, UP, (0, 0, 2.0), 100.0))
    assert abs(compare(sphere, point)) < 1e-3
    light.data.use_soft_falloff = True
    disk = bake(64)
    soft = texel_reference(lambda p: lu.point_irradiance(p, UP, (0, 0, 2.0), 100.0, 0.8, True))
    assert abs(compare(disk, soft)) < 1e-3
    assert soft.mean() < 0.9 * point.mean()  # the difference is real: 13 % here


def test_spot_inside_cone_is_the_point_light(receiver):
    """Inside its cone a spot of power P gives exactly what a point light of power P gives."""
    size = math.radians(150)
    add_light("SPOT", (0.1, 0.2, 1.5), energy=60.0, spot_size=size, spot_blend=0.2,
              shadow_soft_size=0.0)
    runs = bake(16)
    point = texel_reference(lambda p: lu.point_irradiance(p, UP, (0.1, 0.2, 1.5), 60.0))
    spot = texel_reference(
        lambda p: lu.spot_irradiance(p, UP, (0.1, 0.2, 1.5), (0, 0, -1), 60.0, size, 0.2))
    inside = OFF_DIAGONAL & np.isclose(spot, point, rtol=1e-12)
    assert inside.sum() > 150
    assert abs(compare(runs, point, mask=inside)) < 5e-4
    assert abs(compare(runs, spot)) < 5e-4


def test_spot_blend_edge_profile(receiver):
    """Across the edge: smoothstep((cos t - cos(s/2)) / ((1 - cos(s/2)) blend)), no extra cosine.

    The edge (cone radius 0.8 m on the receiver, blend 0.6) runs through the texels; the
    measured profile must follow Cycles' formula and reject two plausible alternatives.
    """
    size, blend, h = 2.0 * math.atan(0.8), 0.6, 1.0
    add_light("SPOT", (0, 0, h), energy=40.0, spot_size=size, spot_blend=blend,
              shadow_soft_size=0.0)
    runs = bake(64)

    def model(factor):
        def irr(p):
            d = np.array([0.0, 0.0, h]) - p
            dist = np.linalg.norm(d, axis=1)
            cos = h / dist
            return 40.0 / (4 * math.pi * dist**2) * cos * factor(cos)
        return texel_reference(irr)

    cycles = model(lambda c: lu.spot_factor(c, size, blend))
    assert abs(compare(runs, cycles)) < 1e-3
    ch = 0.5 * (runs[0] + runs[1])[..., 0]
    edge = OFF_DIAGONAL & (cycles > 0.02 * cycles.max()) & (cycles < 0.98 * model(
        lambda c: np.ones_like(c)))
    assert edge.sum() > 40  # many texels in the blend region
    err = np.abs(ch - cycles)[edge].max()
    cos_half = math.cos(size / 2)
    linear = model(lambda c: np.clip((c - cos_half) / ((1 - cos_half) * blend), 0, 1))
    in_angle = model(lambda c: lu.smoothstep(
        (size / 2 - np.arccos(np.clip(c, -1, 1))) / (blend * size / 2)))
    for alternative in (linear, in_angle):
        assert np.abs(ch - alternative)[edge].max() > 3.0 * err


@pytest.mark.parametrize("soft", [False, True])
def test_spot_with_radius_masks_per_ray(receiver, soft):
    """A spot of radius r: the sphere (or soft-falloff disk) of the point light, the cone mask
    applied per ray direction (light sample to receiver), which softens the edge."""
    size, blend, h, r = 2.0 * math.atan(0.7), 0.3, 1.0, 0.25
    add_light("SPOT", (0, 0, h), energy=40.0, spot_size=size, spot_blend=blend,
              shadow_soft_size=r, use_soft_falloff=soft)
    runs = bake(512)
    ref = texel_reference(lambda p: lu.spot_irradiance(
        p, UP, (0, 0, h), (0, 0, -1), 40.0, size, blend, r, soft))
    assert abs(compare(runs, ref)) < 1e-3
    sharp = texel_reference(lambda p: lu.spot_irradiance(
        p, UP, (0, 0, h), (0, 0, -1), 40.0, size, blend, 0.0))
    measured = 0.5 * (runs[0] + runs[1])[..., 0][OFF_DIAGONAL]
    err = np.abs(measured - ref[OFF_DIAGONAL]).max()
    # the radius changes the edge far beyond the noise: the r = 0 profile is rejected
    assert np.abs(measured - sharp[OFF_DIAGONAL]).max() > 5.0 * err


# ------------------------------------------------------------------------------------------
# sun


def test_sun_strength_oblique(receiver):
    """Sun of strength S at 0.6 rad from the normal, angular diameter 10 deg: H = S cos 0.6."""
    add_light("SUN", (0, 0, 5), (0.6, 0.0, 0.0), energy=3.0, angle=math.radians(10))
    runs = bake(16)
    ref = np.full((RES, RES), 3.0 * math.cos(0.6) / math.pi)
    direction = np.array([0.0, math.sin(0.6), -math.cos(0.6)])  # world -Z of the rotated sun
    assert lu.sun_irradiance(UP, direction, 3.0, math.radians(10))[0] == pytest.approx(
        3.0 * math.cos(0.6), rel=1e-9)
    assert abs(compare(runs, ref, mask=np.ones((RES, RES), bool))) < 3e-4


# ------------------------------------------------------------------------------------------
# area


@pytest.mark.parametrize("shape, sizes", [("SQUARE", (0.8,)), ("DISK", (0.8,)),
                                          ("RECTANGLE", (0.5, 1.2)), ("ELLIPSE", (0.5, 1.2))])
def test_area_light_shapes(receiver, shape, sizes):
    """Area light of power P, tilted and scaled: one-sided Lambertian radiance P / (pi A),
    sizes scaled by the object's X / Y scale, DISK / ELLIPSE sizes are diameters."""
    obj = add_light("AREA", (0.2, -0.1, 1.0), (0.3, 0.2, 0.1), (1.5, 0.7, 1.0), energy=50.0,
                    shape=shape, size=sizes[0], size_y=sizes[-1])
    runs = bake(128)
    m = np.array(obj.matrix_world)
    su, sv = sizes[0] * np.linalg.norm(m[:3, 0]), sizes[-1] * np.linalg.norm(m[:3, 1])
    ref = texel_reference(lambda p: lu.area_irradiance(
        p, UP, m[:3, 3], -m[:3, 2] / np.linalg.norm(m[:3, 2]), m[:3, 0] / np.linalg.norm(m[:3, 0]),
        m[:3, 1] / np.linalg.norm(m[:3, 1]), 50.0, su, sv, getattr(lu, shape)))
    assert abs(compare(runs, ref)) < 1e-3


def test_area_light_is_one_sided(receiver):
    """An area light facing away from the receiver gives exactly nothing; turned over, light."""
    obj = add_light("AREA", (0, 0, 1.0), (math.pi, 0, 0), energy=50.0, shape="DISK", size=1.0)
    obj.rotation_euler = (0.0, 0.0, 0.0)  # local -Z = world -Z: facing the receiver
    bpy.context.view_layer.update()
    front = bake(16)
    obj.rotation_euler = (math.pi, 0.0, 0.0)  # facing up, away from the receiver
    bpy.context.view_layer.update()
    back = bake(16)
    assert front[0].min() > 0.1
    assert np.all(back[0] == 0.0) and np.all(back[1] == 0.0)


def test_normalize_off_multiplies_by_the_area(receiver):
    """Light 'Normalize' off: Cycles drops 1 / area, so the light is A times brighter
    (A = 4 pi r^2, or 4 for r = 0, for point lights; the area for area lights)."""
    add_light("POINT", (0, 0, 2.0), energy=25.0, shadow_soft_size=0.0, normalize=False)
    runs = bake(16)
    ref = texel_reference(lambda p: lu.point_irradiance(p, UP, (0, 0, 2.0), 4 * 25.0))
    assert abs(compare(runs, ref)) < 5e-4
    bpy.data.objects.remove(bpy.data.objects["Light"])
    add_light("AREA", (0, 0, 1.0), energy=2.0, shape="RECTANGLE", size=0.5, size_y=0.8,
              normalize=False)
    runs = bake(128)
    ref = texel_reference(lambda p: lu.area_irradiance(
        p, UP, (0, 0, 1.0), (0, 0, -1), (1, 0, 0), (0, 1, 0), 2.0 * 0.4, 0.5, 0.8, lu.RECTANGLE))
    assert abs(compare(runs, ref)) < 1e-3


def test_uniform_world_colour(receiver):
    """A constant world of colour C and strength s: H = pi C s on an open plane."""
    bg = bpy.context.scene.world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.2, 0.4, 0.8, 1.0)
    bg.inputs["Strength"].default_value = 1.5
    runs = bake(64)
    for ch, c in enumerate((0.2, 0.4, 0.8)):
        ref = np.full((RES, RES), 1.5 * c)
        assert abs(compare(runs, ref, ch, mask=np.ones((RES, RES), bool))) < 1e-3
