"""The texels' final gather into the patch radiosity (core.texels.final_gather) against closed
forms."""

import numpy as np
from radiosity_baker.core.texels.final_gather import RayGatherer

from ..support.scenes import closed_cube, quad_grid


def _disk(radius, height, segments=256):
    """A disk of triangles at ``height`` facing down (a fan: the polygon's area is within
    1e-4 of the circle's at 256 segments)."""
    a = np.linspace(0, 2 * np.pi, segments + 1)
    rim = np.c_[radius * np.cos(a), radius * np.sin(a), np.full(len(a), height)]
    centre = np.array([0.0, 0.0, height])
    # (centre, next, this): the normal points down
    return np.stack([np.broadcast_to(centre, (segments, 3)), rim[1:], rim[:-1]], axis=1)


def test_a_point_under_a_disk_gathers_its_configuration_factor():
    # point-to-coaxial-disk factor R^2 / (h^2 + R^2) times the disk's radiosity; the open
    # share is the rest of the hemisphere
    R, h = 1.0, 0.8
    disk = _disk(R, h)
    src = np.tile([2.0, 1.0, 0.5], (len(disk), 1))
    g = RayGatherer(disk, np.zeros(len(disk), bool), np.zeros(len(disk), bool))
    p = np.array([[0.0, 0.0, 0.0], [0.1, -0.05, 0.0]])
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    H, open_ = g.gather(p, n, src, 1e-6, 4096)
    F = R * R / (h * h + R * R)
    assert abs(H[0, 0] / (2.0 * F) - 1) < 2e-3
    assert np.allclose(H[0], [2.0 * H[0, 1], H[0, 1], 0.5 * H[0, 1]])
    assert abs(open_[0] - (1 - F)) < 2e-3
    # a point off the axis sees a little less (the factor falls off the axis)
    assert H[1, 0] < H[0, 0]
    assert g.rays_cast == 2 * 4096


def test_each_hit_reads_the_patch_it_lands_on():
    # a 2 x 2 ceiling of two halves of radiosity 1 and 3 seen from below its centre: each half
    # covers half of the view, so the gather is their mean times the square's factor
    h = 0.5
    left = quad_grid([-1, -1, h], [0, 2, 0], [1, 0, 0], 8)   # faces down
    right = quad_grid([0, -1, h], [0, 2, 0], [1, 0, 0], 8)
    corners = np.concatenate([left, right])
    src = np.concatenate([np.ones((len(left), 3)), np.full((len(right), 3), 3.0)])
    g = RayGatherer(corners, np.zeros(len(corners), bool), np.zeros(len(corners), bool))
    H, open_ = g.gather(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), src, 1e-6, 4096)
    # the square's factor from below its centre: four a x a rectangles seen from a corner,
    # each (1 / 2 pi) 2 X / sqrt(1 + X^2) atan(X / sqrt(1 + X^2)) with X = a / h
    X = 1.0 / h
    F = 4 * (1 / (2 * np.pi)) * 2 * X / np.sqrt(1 + X * X) * np.arctan(X / np.sqrt(1 + X * X))
    assert abs(H[0, 0] / (2.0 * (1 - open_[0])) - 1) < 5e-3  # the two halves' mean
    assert abs((1 - open_[0]) / F - 1) < 5e-3


def test_back_sides_read_their_own_patch_or_nothing():
    # a ceiling facing up (its front away from the point), once with an added back side of
    # radiosity 2 (reversed corners, as back_sides.add_back_sides adds them), once without
    h = 0.5
    up = quad_grid([-5, -5, h], [10, 0, 0], [0, 10, 0], 2)  # faces up
    down = up[:, ::-1].copy()
    corners = np.concatenate([up, down])
    src = np.concatenate([np.full((len(up), 3), 5.0), np.full((len(down), 3), 2.0)])
    back = np.r_[np.zeros(len(up), bool), np.ones(len(down), bool)]
    p, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    g = RayGatherer(corners, back, ~back)
    H, open_ = g.gather(p, n, src, 1e-6, 1024)
    seen = 1 - open_[0]
    assert seen > 0.95
    assert abs(H[0, 0] - 2.0 * seen) < 1e-9
    # without the back side the ceiling's back sends nothing, but it still blocks the sky
    g = RayGatherer(up, np.zeros(len(up), bool), np.zeros(len(up), bool))
    H, open_ = g.gather(p, n, src[: len(up)], 1e-6, 1024)
    assert H[0, 0] == 0.0 and abs(1 - open_[0] - seen) < 1e-9


def test_inside_a_uniform_closed_room_the_gather_is_the_walls_radiosity():
    # every ray meets a wall: irradiance = the walls' radiosity exactly, no open sky
    faces = np.concatenate(closed_cube(4))  # faces point inwards
    src = np.full((len(faces), 3), 0.7)
    g = RayGatherer(faces, np.zeros(len(faces), bool), np.zeros(len(faces), bool))
    rng = np.random.default_rng(3)
    p = 0.1 + 0.8 * rng.random((50, 3))
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    H, open_ = g.gather(p, n, src, 1e-6, 256)
    assert np.allclose(H, 0.7, rtol=1e-12) and np.all(open_ == 0)


def _sun_from_below(strength):
    """A sun shining straight up (it lights faces that face down)."""
    from radiosity_baker.core import Lights
    from radiosity_baker.core.model.scene import SQUARE, SUN

    return Lights(
        kind=np.array([SUN]), position=np.zeros((1, 3)), direction=np.array([[0.0, 0.0, 1.0]]),
        axis_u=np.array([[1.0, 0, 0]]), axis_v=np.array([[0, 1.0, 0]]),
        color=np.full((1, 3), float(strength)), radius=np.array([0.0]),
        spot_size=np.array([0.5]), spot_blend=np.array([0.0]), shape=np.array([SQUARE]),
        size=np.ones((1, 2)), cast_shadow=np.array([True]), name=["Sun"])


def _half_shadowed_ceiling(h=0.5, half=10.0, facing_down=True):
    """One patch pair (two triangles) of a ceiling 2 half x 2 half at height h, lit from
    below by a sun that a blocker (only in the shadow tracer) shades where x < 0."""
    from radiosity_baker.core.geometry.rays import make_tracer

    ceiling = quad_grid([-half, -half, h], [0, 2 * half, 0], [2 * half, 0, 0], 1)  # faces down
    if not facing_down:
        ceiling = ceiling[:, ::-1].copy()
    blocker = quad_grid([-half, -half, h / 2], [0, 2 * half, 0], [half, 0, 0], 1)
    shadows = make_tracer(np.concatenate([ceiling, blocker]))
    return ceiling, shadows


def test_a_near_hit_reads_the_light_at_the_hit_not_the_patch_mean():
    # a floor point under a ceiling far larger than its height: the ceiling is one patch,
    # lit (from below) on its x > 0 half only. Its mean radiosity rho S / 2 seen over the
    # whole view gives rho S F / 2 (F the view factor), and so does reading the light at
    # each hit: the halves are seen equally from x = 0. From x = 0.4 the lit half fills
    # more of the view (the factor of a half-plane at distance a: 1/2 + a / (2 sqrt(a^2 +
    # h^2))), which only the hits' own light shows.
    from radiosity_baker.core.texels.final_gather import NEAR_HIT, LocalRadiance

    h, S, rho = 0.5, 2.0, 0.5
    ceiling, shadows = _half_shadowed_ceiling(h)
    g = RayGatherer(ceiling, np.zeros(len(ceiling), bool), np.zeros(len(ceiling), bool))
    assert h < NEAR_HIT * g.size.min()
    mean = np.full((len(ceiling), 3), rho * S / 2)
    local = LocalRadiance(albedo=np.full((len(ceiling), 3), rho),
                          lights=_sun_from_below(S), tracer=shadows, far=100.0)
    p = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0]])
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    H0, open0 = g.gather(p, n, mean, 1e-6, 4096)
    H, open_ = g.gather(p, n, mean, 1e-6, 4096, local=local)
    assert np.array_equal(open_, open0)
    seen = 1 - open_
    # the secondary rays from the ceiling look down and meet nothing (no world): the light
    # at a hit is the sun's alone
    lit = 0.5 + 0.4 / (2 * np.sqrt(0.4**2 + h**2))
    assert abs(H0[1, 0] / (rho * S / 2 * seen[1]) - 1) < 1e-9
    assert abs(H[0, 0] / (rho * S * 0.5 * seen[0]) - 1) < 0.02
    assert abs(H[1, 0] / (rho * S * lit) - 1) < 0.02
    assert H[1, 0] > 1.5 * H0[1, 0]
    # (all but the grazing hits beyond the patch's size were read at the hit, in both calls)
    hits = 4096 * seen.sum()
    assert 0.99 * hits <= g.local_stats["near"] <= hits


def test_a_back_without_a_patch_reads_the_light_on_that_side():
    # the ceiling faces up (away from the point) and has no back-side patch: before, its
    # back sent nothing; read at the hit, it sends what the sun puts on the side the point
    # sees (lit where x > 0)
    from radiosity_baker.core.texels.final_gather import LocalRadiance

    h, S, rho = 0.5, 2.0, 0.5
    ceiling, shadows = _half_shadowed_ceiling(h, facing_down=False)
    g = RayGatherer(ceiling, np.zeros(len(ceiling), bool), np.zeros(len(ceiling), bool))
    zero = np.zeros((len(ceiling), 3))
    local = LocalRadiance(albedo=np.full((len(ceiling), 3), rho),
                          lights=_sun_from_below(S), tracer=shadows, far=100.0)
    p, n = np.array([[0.4, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    H0, _ = g.gather(p, n, zero, 1e-6, 4096)
    H, _ = g.gather(p, n, zero, 1e-6, 4096, local=local)
    lit = 0.5 + 0.4 / (2 * np.sqrt(0.4**2 + h**2))
    assert H0[0, 0] == 0.0
    assert abs(H[0, 0] / (rho * S * lit) - 1) < 0.02
    assert g.local_stats["open_back"] > 0


def test_far_hits_read_the_patch_mean():
    # a ceiling of small patches high above: no hit is nearer than its patch's size, so
    # reading locally changes nothing
    from radiosity_baker.core.texels.final_gather import LocalRadiance

    ceiling = quad_grid([-40, -40, 20.0], [0, 80, 0], [80, 0, 0], 64)  # faces down
    g = RayGatherer(ceiling, np.zeros(len(ceiling), bool), np.zeros(len(ceiling), bool))
    rng = np.random.default_rng(5)
    src = rng.random((len(ceiling), 3))
    local = LocalRadiance(albedo=np.full((len(ceiling), 3), 0.5),
                          lights=_sun_from_below(1.0), tracer=g.front, far=200.0)
    p, n = np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1))
    H0, o0 = g.gather(p, n, src, 1e-6, 1024)
    H, o1 = g.gather(p, n, src, 1e-6, 1024, local=local)
    assert np.array_equal(H, H0) and np.array_equal(o0, o1)
    assert g.local_stats == {"near": 0, "open_back": 0}


def test_a_pocket_of_backs_passes_light_on_by_them_alone():
    # a point between two large planes whose backs face it and have no patches: the one
    # above faces up, the one below faces down. A sun shining down lights only the lower
    # plane's back (the shadow tracer holds that plane alone). The backs light each other:
    # B_low = rho (S + B_up), B_up = rho B_low, so the point gathers B_up = rho^2 S /
    # (1 - rho^2) (the chain of backs read LOCAL_BACK_DEPTH deep: rho^8 of it left out).
    # Read at the first back alone (LOCAL_BACK_DEPTH 0), it gathered nothing.
    from radiosity_baker.core import Lights
    from radiosity_baker.core.geometry.rays import make_tracer
    from radiosity_baker.core.model.scene import SQUARE, SUN
    from radiosity_baker.core.texels.final_gather import LOCAL_BACK_DEPTH, LocalRadiance

    assert LOCAL_BACK_DEPTH >= 6
    S, rho, half = 3.0, 0.5, 200.0
    up = quad_grid([-half, -half, 1.0], [2 * half, 0, 0], [0, 2 * half, 0], 1)  # faces up
    down = quad_grid([-half, -half, -1.0], [0, 2 * half, 0], [2 * half, 0, 0], 1)  # down
    corners = np.concatenate([up, down])
    g = RayGatherer(corners, np.zeros(len(corners), bool), np.zeros(len(corners), bool))
    sun = Lights(
        kind=np.array([SUN]), position=np.zeros((1, 3)), direction=np.array([[0.0, 0.0, -1.0]]),
        axis_u=np.array([[1.0, 0, 0]]), axis_v=np.array([[0, 1.0, 0]]),
        color=np.full((1, 3), S), radius=np.array([0.0]), spot_size=np.array([0.5]),
        spot_blend=np.array([0.0]), shape=np.array([SQUARE]), size=np.ones((1, 2)),
        cast_shadow=np.array([True]), name=["Sun"])
    zero = np.zeros((len(corners), 3))
    local = LocalRadiance(albedo=np.full((len(corners), 3), rho), lights=sun,
                          tracer=make_tracer(down), far=1000.0)
    records = []
    H, open_ = g.gather(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), zero, 1e-6, 1024,
                        local=local, record=records)
    assert open_[0] < 0.01
    assert abs(H[0, 0] / (rho**2 * S / (1 - rho**2)) - 1) < 0.02, H
    # what the rays met, re-lit (the geometry cache): the same estimate for these values,
    # and the closed form for other albedos and sun strengths with no ray cast
    assert len(records) == 1 and len(records[0].levels) > LOCAL_BACK_DEPTH
    assert np.array_equal(records[0].values(local.light(zero)), H)
    cast = g.rays_cast
    for rho2, S2 in ((0.7, 3.0), (0.3, 10.0)):
        sun.color = np.full((1, 3), S2)
        relit = LocalRadiance(albedo=np.full((len(corners), 3), rho2), lights=sun,
                              tracer=None, far=1000.0)
        H2 = records[0].values(relit.light(zero))
        # (the chain of backs stops LOCAL_BACK_DEPTH deep: rho^8 of the series left out)
        want = rho2**2 * S2 * (1 - rho2**LOCAL_BACK_DEPTH) / (1 - rho2**2)
        assert abs(H2[0, 0] / want - 1) < 0.02, H2
    assert g.rays_cast == cast


def test_a_back_without_a_patch_does_not_take_its_fronts_emitter_light():
    # a floor lit from above by emitters (its patch's mean emitter light), seen from below:
    # the light on its front must not leak to its back
    from radiosity_baker.core.texels.final_gather import LocalRadiance

    floor = quad_grid([-5, -5, 1.0], [10, 0, 0], [0, 10, 0], 1)  # faces up, away from p
    g = RayGatherer(floor, np.zeros(len(floor), bool), np.zeros(len(floor), bool))
    zero = np.zeros((len(floor), 3))
    local = LocalRadiance(albedo=np.full((len(floor), 3), 0.5), lights=None,
                          tracer=g.front, far=100.0, emitter_light=np.full((len(floor), 3), 7.0))
    H, open_ = g.gather(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), zero, 1e-6, 256,
                        local=local)
    assert open_[0] < 0.2 and H[0, 0] == 0.0


def test_the_dense_gathers_near_hits_read_the_light_where_they_are():
    # the dense path's gather (analytic factors, shadow rays to points of the patches) on the
    # half-lit ceiling: each of its two triangles shows its mean (its lit share of the sun),
    # and from x = 0.4 the lit half fills more of the view than those means say. The points
    # whose rays end near cast cosine rays into the patches, and the near hits take the
    # sun's light there (near_light, near_correction): the estimate must reach the closed
    # form of the lit half (a contour integral over its rectangle), from either side of it
    from radiosity_baker.core.geometry.rays import make_tracer
    from radiosity_baker.core.texels.final_gather import NEAR_HIT, near_correction, near_light
    from radiosity_baker.core.transport.contour import point_triangle_factor
    from radiosity_baker.core.transport.gather import gather_irradiance, regather

    h, S, rho, half = 0.5, 2.0, 0.5, 10.0
    ceiling, shadows = _half_shadowed_ceiling(h, half=half)
    # each triangle's lit share, by a fine grid of its area (independent of the bake)
    u, v = np.meshgrid((np.arange(400) + 0.5) / 400, (np.arange(400) + 0.5) / 400)
    u, v = u.ravel(), v.ravel()
    inside = u + v < 1
    pts = (ceiling[:, 0, None] + u[inside, None] * (ceiling[:, 1] - ceiling[:, 0])[:, None]
           + v[inside, None] * (ceiling[:, 2] - ceiling[:, 0])[:, None])
    lit_share = (pts[..., 0] > 0).mean(axis=1)  # (2,)
    assert 0.1 < lit_share.min() < 0.4 and lit_share.max() > 0.6
    B = rho * S * np.repeat(lit_share[:, None], 3, axis=1)
    p = np.array([[0.4, 0.0, 0.0], [-0.4, 0.0, 0.0]])
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    rec = {}
    gather_irradiance(p, n, ceiling, B, make_tracer(ceiling), 1e-6, 1024,
                      np.random.default_rng(7), record=rec, near_hit=NEAR_HIT)
    assert (rec["near"] > 0).all()
    g = RayGatherer(ceiling, np.zeros(len(ceiling), bool), np.zeros(len(ceiling), bool))
    near_light(rec, p, n, g, _sun_from_below(S), shadows, 1e-6, 100.0, False,
               np.random.default_rng(8))
    H0 = regather(rec, B)
    H = H0 + near_correction(rec, np.full((2, 3), rho), lit_share[None, :],
                             np.full((1, 3), S), None, None)
    lit = quad_grid([0.0, -half, h], [0, 2 * half, 0], [half, 0, 0], 1)  # x > 0, faces down
    F = np.array([point_triangle_factor(np.repeat(q[None], 2, axis=0), n[:2], lit).sum()
                  for q in p])
    expect = rho * S * F
    # (measured: 0.8095 / 0.1923 against 0.8113 / 0.1867 of rho S = 1; the means alone
    # 0.6209 / 0.3751; what is left is the 64 local rays' noise)
    assert np.all(np.abs(H[:, 0] - expect) < 0.015 * rho * S), (H[:, 0], expect, H0[:, 0])
    assert np.all(np.abs(H0[:, 0] - expect) > 0.15 * rho * S)  # the patches' means alone


def test_a_kept_level_stores_sparse_lights_and_evaluates_the_same():
    # many lights each reaching few hits: the kept level stores their irradiance sparse, and
    # its radiance is the dense one's to rounding
    from radiosity_baker.core.texels.ray_record import HitLevel, RayLight, RayRecord

    rng = np.random.default_rng(4)
    n, k, m, rays = 500, 6, 40, 4
    unit = np.where(rng.random((k, n)) < 0.1, rng.random((k, n)), 0.0)
    level = HitLevel(ray=np.arange(n) * rays, weight=np.ones(n), which=rng.integers(0, m, n),
                     emit=rng.random(n) < 0.5, unit=unit, reads=rng.integers(-1, m, n),
                     miss=rng.random(n) < 0.2, rays=1)
    rec = RayRecord(reads=rng.integers(-1, m, n * rays), rays=rays, levels=[level])
    light = RayLight(radiosity=rng.random((m, 3)), albedo=rng.random((m, 3)),
                     colors=rng.random((k, 3)) * 10, emitter_light=rng.random((m, 3)),
                     world=np.array([0.1, 0.2, 0.3]))
    kept = rec.compact()
    from scipy import sparse

    assert sparse.issparse(kept.levels[0].unit)
    assert kept.nbytes < rec.nbytes
    np.testing.assert_allclose(kept.values(light), rec.values(light), rtol=1e-12)
    # and against the definition: each point's mean over its rays, a hit's value
    # albedo (lights + emitter light + its gather ray's read + world)
    E = (unit.T @ light.colors + np.where(level.emit[:, None], light.emitter_light[
        level.which], 0.0) + light.read[level.reads]
        + np.pi * light.world[None, :] * level.miss[:, None])
    per_ray = light.read[rec.reads]
    per_ray[level.ray] = light.albedo[level.which] * E
    np.testing.assert_allclose(rec.values(light), per_ray.reshape(n, rays, 3).mean(axis=1),
                               rtol=1e-12)
