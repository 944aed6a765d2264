"""Blender lights in the core: closed-form irradiance per light type, shadows, bounce, power."""

import numpy as np
import pytest
from radiosity_baker.core import Lights, ObjectInfo, Scene, preset
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.model.scene import AREA, DISK, POINT, SPOT, SQUARE, SUN
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.sources.lights import (
    light_irradiance,
    spot_mask,
    terminator_lift,
    terminator_share,
)

from ..support.scenes import closed_cube, grid_uvs, quad_grid


def lights(**fields):
    """A Lights value with one light; unspecified fields get neutral defaults."""
    base = dict(
        kind=[POINT],
        position=[[0, 0, 0]],
        direction=[[0, 0, -1]],
        axis_u=[[1, 0, 0]],
        axis_v=[[0, 1, 0]],
        color=[[1, 1, 1]],
        radius=[0.0],
        spot_size=[np.pi / 4],
        spot_blend=[0.0],
        shape=[SQUARE],
        size=[[1.0, 1.0]],
        cast_shadow=[True],
    )
    base.update(fields)
    arr = {k: np.asarray(v) for k, v in base.items()}
    return Lights(name=["L"], **arr)


def plane_points(n=20, z=0.0, half=1.0):
    c = (np.arange(n) + 0.5) / n * 2 * half - half
    X, Y = np.meshgrid(c, c)
    pts = np.c_[X.ravel(), Y.ravel(), np.full(n * n, z)]
    return pts, np.tile([0.0, 0.0, 1.0], (n * n, 1))


def test_point_light_inverse_square_and_cosine():
    pts, nrm = plane_points()
    L = lights(position=[[0.3, -0.2, 2.0]], color=[[100.0, 50.0, 10.0]])
    tr = make_tracer(quad_grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 1))
    H, st = light_irradiance(pts, nrm, L, tr, 1e-6, 10.0, 16, np.random.default_rng(0))
    d = L.position[0] - pts
    r = np.linalg.norm(d, axis=1)
    expect = (d[:, 2] / r) / r**2 / (4 * np.pi)
    np.testing.assert_allclose(H, expect[:, None] * L.color[0], rtol=1e-10)
    assert st["rays"] == len(pts)  # a hard light: one shadow ray per point


def test_spot_cone_masks_and_blends():
    size = np.radians(60)
    cos_half = np.cos(size / 2)
    c = np.array([1.0, cos_half + 1e-9, cos_half - 1e-9, 0.0])
    np.testing.assert_array_equal(spot_mask(c, size, 0.0), [1, 1, 0, 0])
    # blend: smoothstep over (1 - cos_half) * blend above the edge
    smooth = (1 - cos_half) * 0.5
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.5]) * smooth
    u = np.clip(t / smooth, 0, 1)
    np.testing.assert_allclose(spot_mask(cos_half + t, size, 0.5), u * u * (3 - 2 * u))
    pts, nrm = plane_points()
    L = lights(kind=[SPOT], position=[[0, 0, 1.0]], spot_size=[size], color=[[10.0] * 3])
    H, st = light_irradiance(pts, nrm, L, None, 1e-6, 10.0, 4, np.random.default_rng(0))
    inside = np.hypot(pts[:, 0], pts[:, 1]) < np.tan(size / 2) * 0.99
    outside = np.hypot(pts[:, 0], pts[:, 1]) > np.tan(size / 2) * 1.01
    r2 = (pts[:, :2] ** 2).sum(1) + 1
    np.testing.assert_allclose(H[inside, 0], 10 / (4 * np.pi) / r2[inside] ** 1.5, rtol=1e-10)
    assert (H[outside] == 0).all() and st["skipped"] >= outside.sum()


def test_sun_strength_is_irradiance_on_facing_surface():
    pts, nrm = plane_points(8)
    theta = np.radians(35)
    L = lights(kind=[SUN], direction=[[np.sin(theta), 0, -np.cos(theta)]], color=[[3.0] * 3])
    H, _ = light_irradiance(pts, nrm, L, None, 1e-6, 10.0, 4, np.random.default_rng(0))
    np.testing.assert_allclose(H, 3.0 * np.cos(theta), rtol=1e-12)


@pytest.mark.parametrize("shape", [SQUARE, DISK])
def test_area_light_is_one_sided_lambertian_of_radiance_p_over_pi_a(shape):
    # a 0.5 m area light 1 m above the receiver: H at a point right below = (P / A) * F_point
    P = 40.0
    s = 0.5
    L = lights(kind=[AREA], position=[[0, 0, 1.0]], shape=[shape], size=[[s, s]], color=[[P] * 3])
    x = np.array([[0.0, 0.0, 0.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    H, _ = light_irradiance(x, n, L, None, 1e-6, 10.0, 4, np.random.default_rng(0))
    if shape == SQUARE:
        a = s / 2  # point under the centre of a square: 4 x corner rectangle a x a at height 1
        F = 4 * (1 / (2 * np.pi)) * (a / np.sqrt(1 + a * a) * np.arctan(a / np.sqrt(1 + a * a)) * 2)
        area = s * s
    else:
        R = s / 2
        F = R * R / (R * R + 1)
        area = np.pi * R * R
    np.testing.assert_allclose(H[0], P / area * F, rtol=2e-3)
    # behind the light: nothing
    H2, _ = light_irradiance(
        np.array([[0, 0, 2.0]]),
        np.array([[0, 0, -1.0]]),
        L,
        None,
        1e-6,
        10.0,
        4,
        np.random.default_rng(0),
    )
    assert (H2 == 0).all()


def test_shadows_hard_and_soft():
    # a 0.4 m plate at z = 1 between a light at z = 2 and the floor casts a shadow
    plate = quad_grid([-0.2, -0.2, 1.0], [0.4, 0, 0], [0, 0.4, 0], 1)
    tr = make_tracer(plate)
    pts, nrm = plane_points(40, half=0.8)
    hard = lights(position=[[0, 0, 2.0]], color=[[10.0] * 3])
    H, _ = light_irradiance(pts, nrm, hard, tr, 1e-6, 10.0, 16, np.random.default_rng(0))
    umbra = (np.abs(pts[:, :2]) < 0.39).all(axis=1)
    lit = (np.abs(pts[:, :2]) > 0.41).any(axis=1)
    assert (H[umbra] == 0).all() and (H[lit] > 0).all()
    soft = lights(position=[[0, 0, 2.0]], color=[[10.0] * 3], radius=[0.2])
    Hs, _ = light_irradiance(pts, nrm, soft, tr, 1e-6, 10.0, 64, np.random.default_rng(0))
    partial = (Hs[:, 0] > 0) & (Hs[:, 0] < 0.95 * H[:, 0].max())
    assert partial.sum() > partial.size * 0.05  # a penumbra band exists
    off = lights(position=[[0, 0, 2.0]], color=[[10.0] * 3], cast_shadow=[False])
    Ho, st = light_irradiance(pts, nrm, off, tr, 1e-6, 10.0, 16, np.random.default_rng(0))
    assert st["rays"] == 0 and (Ho[umbra] > 0).all()


def test_point_light_in_closed_box_injects_its_power_and_bounces():
    # all the light's power lands on the walls: sum A H_direct = P, so the solve's source is
    # rho * P; every wall texel sees light (direct + bounce), the energy balance closes
    faces = closed_cube(2)
    rho = 0.5
    n = len(faces[0])
    P = 12.0
    scene = Scene(
        triangles=np.concatenate(faces),
        albedo=np.full((6 * n, 3), rho),
        emission=np.zeros((6 * n, 3)),
        object_index=np.repeat(np.arange(6), n),
        uvs=np.concatenate([grid_uvs(2)] * 6),
        objects=[ObjectInfo(f"f{i}", True, (8, 8)) for i in range(6)],
        lights=lights(position=[[0.5, 0.5, 0.5]], color=[[P] * 3]),
    )
    result = bake(scene, preset("draft", patch_size=0.25))
    energy = result.report.energy
    np.testing.assert_allclose(energy["emitted"], rho * P, rtol=0.01)
    np.testing.assert_allclose(energy["absorbed"], rho * P, rtol=0.01)
    # mean radiance of a wall: direct P/6 per face -> (rho/pi) (P/6 + reflected share)
    # reflected: total reflected power rho P / (1 - rho) spread over 6 faces of area 1
    expect = rho / np.pi * (P / 6 + rho * P / (1 - rho) / 6)
    means = [result.images[i][..., :3][result.images[i][..., 3] == 1].mean() for i in range(6)]
    np.testing.assert_allclose(means, expect, rtol=0.03)


def test_textured_floor_bakes_texture_times_light():
    # a 2 x 2 checker (albedo 0.2 / 0.8, closest lookup) on a floor under a point light: each
    # texel = albedo of its checker cell x the point light's closed-form irradiance / pi
    from radiosity_baker.core.materials.textures import CLOSEST, EXTEND, Textures

    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    n = len(floor)
    checker = np.array([[0.2, 0.8], [0.8, 0.2]])[:, :, None] * np.ones(3)
    uvs = grid_uvs(2)
    tex = Textures(
        images=[checker],
        tri_texture=np.zeros(n, dtype=np.int64),
        tri_uv=uvs,
        wrap=np.array([EXTEND]),
        interpolation=np.array([CLOSEST]),
    )
    P = 5.0
    scene = Scene(
        triangles=floor,
        albedo=np.full((n, 3), 0.5),
        emission=np.zeros((n, 3)),
        object_index=np.zeros(n, dtype=np.int64),
        uvs=uvs,
        objects=[ObjectInfo("floor", True, (16, 16))],
        lights=lights(position=[[0.5, 0.5, 1.0]], color=[[P] * 3]),
        textures=tex,
    )
    img = bake(scene, preset("draft")).images[0]
    ys, xs = np.nonzero(img[..., 3] == 1)
    u, v = (xs + 0.5) / 16, (ys + 0.5) / 16
    cell = checker[(v * 2).astype(int), (u * 2).astype(int), 0]
    d2 = (u - 0.5) ** 2 + (v - 0.5) ** 2 + 1.0
    expect = cell * P / (4 * np.pi * d2) / d2**0.5 / np.pi  # rho * I cos / d^2 / pi
    inner = (np.abs(u - 0.5) > 0.07) & (np.abs(v - 0.5) > 0.07)  # texels off the cell borders
    # and off the quads' diagonals, whose texels sample their folded footprint's mean
    fu, fv = u % 0.5, v % 0.5
    inner &= (np.abs(fu - fv) > 0.03) & (np.abs(fu + fv - 0.5) > 0.03)
    np.testing.assert_allclose(img[ys, xs, 0][inner], expect[inner], rtol=1e-6)


def test_spot_on_a_red_wall_bleeds_red_onto_the_floor():
    # the spot lights only the wall (the floor is outside its cone): all floor light is the
    # wall's first bounce, so it carries the wall's colour
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    wall = quad_grid([0, 1, 0], [1, 0, 0], [0, 0, 1], 2)  # y = 1, facing -y
    n = len(floor)
    scene = Scene(
        triangles=np.concatenate([floor, wall]),
        albedo=np.concatenate([np.full((n, 3), 0.7), np.tile([0.8, 0.1, 0.1], (n, 1))]),
        emission=np.zeros((2 * n, 3)),
        object_index=np.repeat([0, 1], n),
        uvs=np.concatenate([grid_uvs(2)] * 2),
        objects=[ObjectInfo("floor", True, (16, 16)), ObjectInfo("wall", True, (16, 16))],
        lights=lights(
            kind=[SPOT],
            position=[[0.5, 0.2, 0.6]],
            direction=[[0, 1, 0]],
            spot_size=[np.radians(40)],
            spot_blend=[0.0],
            color=[[50.0] * 3],
        ),
    )
    result = bake(scene, preset("draft"))
    floor_rgb = result.images[0][..., :3][result.images[0][..., 3] == 1].mean(axis=0)
    # first bounce: the wall's 0.8 / 0.1 ratio; later bounces (floor -> wall -> floor) redden
    # it further, towards (0.8 / 0.1)^2
    ratio = floor_rgb[0] / floor_rgb[1]
    assert floor_rgb[0] > 0 and 8.0 < ratio < 9.0
    assert result.report.rays["lights_patches"] > 0


def test_textured_scene_with_an_emitter_bakes_with_two_sided_emission():
    # the back sides of emitters are added to a textured scene: the texture table grows too
    from radiosity_baker.core.materials.textures import CLOSEST, EXTEND, Textures

    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    lamp = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    tris = np.concatenate([floor, lamp])
    n = len(floor)
    tex = Textures(
        images=[np.full((2, 2, 3), 0.5)],
        tri_texture=np.r_[np.zeros(n, dtype=np.int64), np.full(n, -1)],
        tri_uv=np.concatenate([grid_uvs(2)] * 2),
        wrap=np.array([EXTEND]),
        interpolation=np.array([CLOSEST]),
    )
    scene = Scene(
        triangles=tris,
        albedo=np.r_[np.full((n, 3), 0.5), np.zeros((n, 3))],
        emission=np.r_[np.zeros((n, 3)), np.ones((n, 3))],
        object_index=np.repeat([0, 1], n),
        uvs=np.concatenate([grid_uvs(2)] * 2),
        objects=[ObjectInfo("floor", True, (16, 16)), ObjectInfo("lamp", False, (4, 4))],
        textures=tex,
    )
    img = bake(scene, preset("default")).images[0]
    cov = img[..., 3] == 1
    np.testing.assert_allclose(img[cov, :3].mean(), 0.5 * 0.19982, rtol=0.02)  # 0.5 F_parallel


@pytest.mark.parametrize("tilt", [0.0, 30.0])
def test_smooth_shading_normals_set_the_texels_cosine_under_a_sun(tilt):
    # a unit floor under a sun from straight above: with corner normals turned about y by
    # -tilt at x = 0 and +tilt at x = 1, each texel takes the cosine of its interpolated,
    # renormalised normal, cos(t) / sqrt(cos(t)^2 + ((2 x - 1) sin(t))^2), as Cycles shades a
    # smooth surface; flat shading (no normals) gives 1 everywhere
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    n = len(floor)
    t = np.radians(tilt)
    x = floor[:, :, 0]
    normals = np.stack([(2 * x - 1) * np.sin(t), np.zeros_like(x), np.full_like(x, np.cos(t))],
                       axis=2)
    E, rho, res = 2.0, 0.5, 16
    scene = Scene(
        triangles=floor,
        albedo=np.full((n, 3), rho),
        emission=np.zeros((n, 3)),
        object_index=np.zeros(n, dtype=np.int64),
        uvs=grid_uvs(1),
        objects=[ObjectInfo("floor", True, (res, res))],
        lights=lights(kind=[SUN], direction=[[0, 0, -1]], color=[[E] * 3]),
        shading_normals=normals,
    )
    img = bake(scene, preset("draft")).images[0]
    xc = (np.arange(res) + 0.5) / res
    cos = np.cos(t) / np.sqrt(np.cos(t) ** 2 + ((2 * xc - 1) * np.sin(t)) ** 2)
    expect = rho * E * cos / np.pi  # per column x (the image is indexed [y, x])
    inner = slice(1, res - 1)  # (edge texels are sampled pulled inside their triangle)
    got, want = img[inner, inner, 0], np.broadcast_to(expect[inner], (res - 2, res - 2)).copy()
    # so are the texels centred on the quad's diagonal, the edge its triangles share: their
    # samples fold into their own triangle, on average 0.12 texel from the centre (Cycles'
    # square jitter), where the cosine has moved by up to 0.2 %
    off = ~np.eye(res - 2, dtype=bool)
    np.testing.assert_allclose(got[off], want[off], rtol=2e-3)
    np.testing.assert_allclose(got[~off], want[~off], rtol=5e-3)


@pytest.mark.parametrize("elevation", [10.0, -10.0])
def test_light_below_the_geometric_plane_follows_the_shading_normal(elevation):
    # Cycles' diffuse BSDF takes light from the shading normal's hemisphere alone (it lets
    # light leak "around the shadow terminator"); what stops it is the shadow ray. A sun 10
    # degrees under (or over) the horizon of a floor whose shading normal leans 30 degrees
    # towards it, nothing to cast a shadow: the shading normal's cosine either way
    pts, geo = plane_points(4)
    t = np.radians(30)
    shade = np.tile([np.sin(t), 0.0, np.cos(t)], (len(pts), 1))
    e = np.radians(elevation)
    to_light = np.array([np.cos(e), 0.0, np.sin(e)])
    L = lights(kind=[SUN], direction=[-to_light], color=[[2.0] * 3])
    H, _ = light_irradiance(pts, shade, L, None, 1e-6, 10.0, 4, np.random.default_rng(0),
                            geometric=geo)
    expect = 2.0 * (shade @ to_light)
    assert (expect > 0).all()
    np.testing.assert_allclose(H, np.repeat(expect[:, None], 3, axis=1), atol=1e-12)


def test_a_flat_floor_shadows_light_from_below_its_plane_whatever_its_normals():
    # the same floor as geometry (0.5 m facets), its corner normals all leaning 30 degrees:
    # the lift of a plane is the envelope of its corners' tilted tangent planes, and a ray
    # from there towards a sun under the horizon still meets the floor (Cycles skips no
    # self-hit then)
    floor = quad_grid([-4, -4, 0], [8, 0, 0], [0, 8, 0], 16)
    t = np.radians(30)
    n = np.array([np.sin(t), 0.0, np.cos(t)])
    inner = np.flatnonzero((np.abs(floor.mean(axis=1)[:, :2]) < 1.0).all(axis=1))
    pts = floor[inner].mean(axis=1)
    geo = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    bary = np.full((len(pts), 3), 1.0 / 3.0)
    lift = terminator_lift(floor[inner], np.broadcast_to(n, (len(pts), 3, 3)), bary, geo)
    assert (lift[:, 2] > 0).all()
    e = np.radians(-10)
    to_light = np.array([np.cos(e), 0.0, np.sin(e)])
    L = lights(kind=[SUN], direction=[-to_light], color=[[2.0] * 3])
    shade = np.broadcast_to(n, pts.shape)
    H, _ = light_irradiance(pts, shade, L, make_tracer(floor), 1e-6, 100.0, 4,
                            np.random.default_rng(0), geometric=geo, lift=lift)
    np.testing.assert_array_equal(H, 0.0)


def _sphere_triangle(R, centre_dir, spread):
    """A triangle inscribed in the sphere of radius R about the origin, its corners
    ``spread`` radians from ``centre_dir``, with the sphere's (radial) corner normals."""
    c = np.asarray(centre_dir, float) / np.linalg.norm(centre_dir)
    a = np.cross(c, [0.0, 0.0, 1.0] if abs(c[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(c, a)
    dirs = [np.cos(spread) * c + np.sin(spread) * (np.cos(k) * a + np.sin(k) * b)
            for k in (0.0, 2.1, 4.0)]
    return R * np.array(dirs), np.array(dirs)


def test_terminator_lift_moves_facet_points_onto_the_round_surface():
    # Hanika's lift of a facet inscribed in a sphere (radial corner normals) puts its points
    # on or just outside the sphere (the envelope of the corners' tangent planes), where the
    # flat facet lies inside by up to its sagitta
    R = 2.0
    rng = np.random.default_rng(3)
    for spread in (0.15, 0.3, 0.5):
        V, N = _sphere_triangle(R, rng.normal(size=3), spread)
        bary = rng.dirichlet([2.0, 2.0, 2.0], size=200)
        P = bary @ V
        g = np.cross(V[1] - V[0], V[2] - V[0])
        g = np.broadcast_to(g / np.linalg.norm(g) * np.sign(g @ V.sum(0)), (200, 3))
        lift = terminator_lift(np.broadcast_to(V, (200, 3, 3)), np.broadcast_to(N, (200, 3, 3)),
                               bary, g)
        flat_gap = R - np.linalg.norm(P, axis=1)
        above = np.linalg.norm(P + lift, axis=1) - R
        assert flat_gap.max() > 0.005 * R  # a facet visibly inside the sphere
        # out of the sphere (the rays clear the facets), by less than the facet was inside
        assert above.min() > -1e-9 * R and above.max() < flat_gap.max(), (
            spread, above.min(), above.max(), flat_gap.max())
    # a flat-shaded facet (corner normals = its normal) is not lifted
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    N = np.broadcast_to([0, 0, 1.0], (3, 3))
    lift = terminator_lift(V[None], N[None], np.array([[0.2, 0.3, 0.5]]), np.array([[0, 0, 1.0]]))
    np.testing.assert_array_equal(lift, 0.0)


def test_terminator_share_follows_cycles_shadow_ray_offset():
    # all of the lift below the geometric plane and within the cutoff of the terminator,
    # fading to none by twice the cutoff of the geometric cosine; no cutoff, no lift
    cos_n = np.array([0.05, 0.5, 0.5, 0.5, 0.05])
    cos_g = np.array([-0.2, -0.1, 0.05, 0.3, 0.12])
    np.testing.assert_allclose(terminator_share(cos_n, cos_g, 0.1),
                               [1.0, 1.0, 0.5, 0.0, 0.3], atol=1e-12)
    np.testing.assert_array_equal(terminator_share(cos_n, cos_g, 0.0), 0.0)
