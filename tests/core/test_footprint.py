"""Texel footprints: Cycles' bake jitter (uniform over a square 0.5 texel wide, measured in
tests/addon/test_cycles_jitter.py) as a 9-point rule built for the steps it meets (shadow
edges, contacts)."""

import numpy as np
import pytest
from radiosity_baker.core.texels.footprint import (
    FOOTPRINT_CENTRE,
    FOOTPRINT_OFFSETS,
    FOOTPRINT_WEIGHTS,
    footprint_bary,
    varying_texels,
)
from radiosity_baker.core.texels.raster import rasterize
from radiosity_baker.core.texels.samples import fold_centres

JITTER = 0.5  # the width of Cycles' bake jitter, in texels


def _filter_cdf(t):
    """Share of the jitter below ``t`` along one axis."""
    return np.clip((np.asarray(t) + JITTER / 2) / JITTER, 0.0, 1.0)


def _rule():
    nodes = np.r_[FOOTPRINT_OFFSETS, [[0.0, 0.0]]]
    weights = np.r_[FOOTPRINT_WEIGHTS, FOOTPRINT_CENTRE]
    return nodes, weights


def test_the_rule_takes_each_quantile_of_the_filter_once_per_axis():
    nodes, weights = _rule()
    assert abs(weights.sum() - 1.0) < 1e-12 and np.ptp(weights) < 1e-12
    for axis in (0, 1):
        q = np.sort(nodes[:, axis])
        np.testing.assert_allclose(_filter_cdf(q), (np.arange(9) + 0.5) / 9, atol=2e-6)
    # symmetric about the centre: the rule's mean is the centre, every odd moment vanishes
    np.testing.assert_allclose(np.sort(nodes, axis=0), np.sort(-nodes, axis=0), atol=1e-12)


def test_the_rule_follows_the_filter_across_straight_edges():
    # the share of the footprint beyond a straight edge (a shadow edge, a contact), against
    # the filter's own (a fine product grid of it): at random angles and along the texel
    # axes, where grid-aligned geometry (levels, architecture) puts its shadow edges
    nodes, weights = _rule()
    g = ((np.arange(300) + 0.5) / 300 - 0.5) * JITTER
    gw = np.full(g.size**2, 1.0 / g.size**2)
    gx, gy = (a.ravel() for a in np.meshgrid(g, g))
    rng = np.random.default_rng(7)
    for angles, bound in ((rng.uniform(0, np.pi, 600), 0.05), (np.zeros(600), 0.03)):
        c, s = np.cos(angles), np.sin(angles)
        off = rng.uniform(-0.45, 0.45, len(angles))
        ref = ((np.outer(c, gx) + np.outer(s, gy)) > off[:, None]) @ gw
        est = ((np.outer(c, nodes[:, 0]) + np.outer(s, nodes[:, 1])) > off[:, None]) @ weights
        assert np.sqrt(((est - ref) ** 2).mean()) < bound
    # an edge through the centre, along an axis: the centre point alone sits on it
    for axis in (0, 1):
        beyond = weights[nodes[:, axis] > 1e-12].sum()
        assert abs(beyond - 0.5) <= 1.0 / 18 + 1e-12


@pytest.mark.parametrize("split", [True, False])
def test_a_shadow_edge_through_the_texel_centres_takes_the_side_cycles_gives_them(split):
    # a wall standing on the floor, the sun casting its shadow from that line on, and the line
    # on a row of texel centres (xatlas puts chart corners on texel centres, and grid-built
    # levels their edges with them). Cycles folds a texel's jittered samples into the triangle
    # Blender's rasteriser gave it: a floor split along the wall gives that row the triangle
    # above the line, all in the shadow (bpy 5.0.1, 1024 samples: 0.005 of the sun); a
    # triangle across the line gives it half (0.53; the rule measures 0.49, the Gauss product
    # rule it replaced 0.72). tests/addon/test_real_surfaces.py bakes both in Cycles too.
    from radiosity_baker.core import preset
    from radiosity_baker.core.pipeline.bake import bake

    from ..support.scenes import floor_with_wall, sun_light

    scene = floor_with_wall(sun_light(np.radians(60.0)), split=split)
    img = bake(scene, preset("default")).images[0][..., 0]
    # row 8 (centres at y = 0): the edge; rows 9, 10 (y = 0.25, 0.5) in the shadow, which
    # ends at y = 1 / tan(60 deg) = 0.58; row 7 (y = -0.25) in the sun. (8, 8) lies on the
    # unsplit quad's diagonal too.
    cols = [c for c in range(2, 15) if split or c != 8]
    lit, edge, dark = img[7, cols], img[8, cols], img[9, cols]
    share = (edge - dark) / (lit - dark)
    assert np.all(np.abs(share - (0.0 if split else 0.5)) < 1.0 / 18 + 0.02), share


def test_footprint_points_stay_in_the_triangle_mirrored_at_edges():
    uv = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])  # the lower-left half of the image
    w = h = 16
    inside = footprint_bary(np.array([[3, 3]]), uv, w, h)
    pos = inside @ (uv[0] * 16)
    np.testing.assert_allclose(pos, 3.5 + FOOTPRINT_OFFSETS, atol=1e-9)
    # a texel on the diagonal edge: the points beyond it are mirrored back across it
    edge = footprint_bary(np.array([[7, 8]]), uv, w, h)
    assert (edge >= 0).all()
    np.testing.assert_allclose(edge.sum(axis=1), 1.0)
    p = edge @ (uv[0] * 16)
    raw = np.array([7.5, 8.5]) + FOOTPRINT_OFFSETS
    beyond = raw.sum(axis=1) > 16
    mirrored = raw[beyond] - (raw[beyond].sum(axis=1, keepdims=True) - 16)  # across x + y = 16
    np.testing.assert_allclose(p[beyond], mirrored, atol=1e-9)
    np.testing.assert_allclose(p[~beyond], raw[~beyond], atol=1e-9)


def test_only_texels_next_to_a_jump_or_a_hidden_texel_are_flagged():
    y, x = np.mgrid[0:8, 0:8]
    xy = np.c_[x.ravel(), y.ravel()]
    values = np.where(xy[:, 0] < 4, 1.0, 0.2)  # a shadow edge between columns 3 and 4
    hidden = np.zeros(64, bool)
    hidden[(xy[:, 0] == 0) & (xy[:, 1] == 0)] = True
    island = np.zeros(64, int)
    flag = varying_texels(xy, island, values, hidden, 8, 8, 0.1)
    expect = np.isin(xy[:, 0], (3, 4))
    expect |= ((xy[:, 0] == 1) & (xy[:, 1] == 0)) | ((xy[:, 0] == 0) & (xy[:, 1] == 1))
    np.testing.assert_array_equal(flag, expect)
    # another island is never a neighbour
    island = (xy[:, 0] >= 4).astype(int)
    assert not varying_texels(xy, island, values, np.zeros(64, bool), 8, 8, 0.1).any()


def _penumbra_scene():
    """A 1 m emitter facing down 2 m over a floor point, half hidden by a blocker's edge."""
    from radiosity_baker.core.geometry.rays import make_tracer

    em = np.array([[[-0.5, -0.5, 2.0], [0.5, 0.5, 2.0], [0.5, -0.5, 2.0]],
                   [[-0.5, -0.5, 2.0], [-0.5, 0.5, 2.0], [0.5, 0.5, 2.0]]])
    blocker = np.array([[[-3.0, -3.0, 1.0], [0.0, 3.0, 1.0], [0.0, -3.0, 1.0]],
                        [[-3.0, -3.0, 1.0], [-3.0, 3.0, 1.0], [0.0, 3.0, 1.0]]])
    return em, make_tracer(np.concatenate([em, blocker]), threads=1)


def test_a_texels_filter_points_share_out_their_strata():
    from radiosity_baker.core.transport.gather import gather_irradiance

    em, tracer = _penumbra_scene()
    k, rays = len(FOOTPRINT_OFFSETS), 4
    x = np.tile([[0.01, 0.0, 0.0]], (k, 1))  # one texel's points, all at one place
    n = np.tile([[0.0, 0.0, 1.0]], (k, 1))
    W = np.ones((2, 1))
    kw = dict(near=None, refine_factor=1)
    # phased, the K points cast the K R rays one point with K R rays casts, so (one source
    # radiosity: every ray weighs the same) their mean is that point's estimate
    H_ph, _ = gather_irradiance(x, n, em, W, tracer, 1e-6, rays, np.random.default_rng(3),
                                phase=(np.arange(k), k), **kw)
    H_one, _ = gather_irradiance(x[:1], n[:1], em, W, tracer, 1e-6, k * rays,
                                 np.random.default_rng(3), **kw)
    np.testing.assert_allclose(H_ph.mean(), H_one[0, 0], rtol=1e-12)
    # without phases the points all cast the same R rays: their mean is no better than one
    H_same, _ = gather_irradiance(x, n, em, W, tracer, 1e-6, rays, np.random.default_rng(3),
                                  **kw)
    assert np.ptp(H_same) == 0.0 and np.ptp(H_ph) > 0.0
    # and over random streams the phased mean is nearer the 4,096-ray value
    H_ref, _ = gather_irradiance(x[:1], n[:1], em, W, tracer, 1e-6, 4096,
                                 np.random.default_rng(0), **kw)
    errs = np.array([[abs(gather_irradiance(x, n, em, W, tracer, 1e-6, rays,
                                            np.random.default_rng(s), phase=ph, **kw)[0].mean()
                          - H_ref[0, 0]) for ph in ((np.arange(k), k), None)]
                     for s in range(20)])
    rms = np.sqrt((errs ** 2).mean(axis=0))
    assert rms[0] < 0.5 * rms[1]


def test_filter_points_far_from_the_sources_share_their_centre_s_factors():
    # a texel 2 m under a 1 m emitter, its filter points 0.02 m around its centre, in the
    # penumbra of the blocker's edge: with the centre's unoccluded factors the texel's
    # filtered light is the per-point filter's within the footprint's second order; only the
    # visibility is per point
    from radiosity_baker.core.transport.gather import far_from_sources, gather_irradiance

    em, tracer = _penumbra_scene()
    k = len(FOOTPRINT_OFFSETS)
    centre = np.array([[0.0, 0.0, 0.0]])
    x = centre + np.c_[0.05 * FOOTPRINT_OFFSETS, np.zeros(k)]
    n = np.tile([[0.0, 0.0, 1.0]], (k, 1))
    W = np.ones((2, 1))
    kw = dict(near=None, refine_factor=1, phase=(np.arange(k), k))
    reach = np.linalg.norm(x - centre, axis=1).max()
    assert far_from_sources(centre, [reach], em, 16.0).all()
    # the emitter's nearest point may lie 2 - 0.71 m away: beyond that bound it is not far
    assert not far_from_sources(centre, [reach], em, 1.3 / reach).any()
    own, _ = gather_irradiance(x, n, em, W, tracer, 1e-6, 256, np.random.default_rng(1), **kw)
    shared, _ = gather_irradiance(x, n, em, W, tracer, 1e-6, 256, np.random.default_rng(1),
                                  shared=(np.zeros(k, np.int64), centre, n[:1]), **kw)
    assert 0.0 < shared.min() < shared.max()  # the shadow edge runs through the footprint
    np.testing.assert_allclose(shared.mean(), own.mean(), rtol=2e-3)
    # a point that keeps its own factors (index -1) gets exactly the unshared answer
    mixed, _ = gather_irradiance(x, n, em, W, tracer, 1e-6, 256, np.random.default_rng(1),
                                 shared=(np.r_[-1, np.zeros(k - 1, np.int64)], centre, n[:1]),
                                 **kw)
    assert mixed[0, 0] == own[0, 0]


def test_far_from_sources_is_the_bound_it_states():
    # True exactly where every source's centroid lies beyond the bound plus the source's
    # radius about its centroid (then every point of every source lies beyond the bound)
    from radiosity_baker.core.transport.gather import far_from_sources

    rng = np.random.default_rng(4)
    src = rng.random((30, 3, 3)) * [10, 10, 1] + [0, 0, 3]
    src[:5] *= 0.2  # small ones among large ones
    pts = rng.random((400, 3)) * [10, 10, 3]
    reach = rng.random(400) * 0.2
    got = far_from_sources(pts, reach, src, 8.0)
    c = src.mean(axis=1)
    r = np.linalg.norm(src - c[:, None], axis=2).max(axis=1)
    d = np.linalg.norm(pts[:, None] - c[None], axis=2) - r[None]
    np.testing.assert_array_equal(got, (d > 8.0 * reach[:, None]).all(axis=1))
    assert got.any() and not got.all()
    w = rng.dirichlet([1, 1, 1], (30, 50))
    on_src = np.einsum("ekb,ebx->ekx", w, src).reshape(-1, 3)
    closest = np.linalg.norm(pts[got, None] - on_src[None], axis=2).min(axis=1)
    assert (closest > 8.0 * reach[got]).all()
    assert far_from_sources(pts, reach, np.zeros((0, 3, 3)), 8.0).all()


def test_texels_centred_on_a_wall_standing_on_them_see_the_sky_of_either_side():
    # the wall stands on texel row 8's centres: every hemisphere ray of those texels met it
    # at t = 0 (they came out black, zdm2), while Cycles' jittered samples, folded into the
    # floor triangle on one side, see the sky but for the (black) wall. The closed form: the
    # texel sees 1 - F of the sky, F the view factor from a point at the wall's foot to the
    # wall (the mean of both sides' limits, the exact contour integral)
    from radiosity_baker.core import preset
    from radiosity_baker.core.pipeline.bake import bake
    from radiosity_baker.core.transport.contour import point_triangle_factor

    from ..support.scenes import floor_with_wall

    scene = floor_with_wall(world=(1.0, 1.0, 1.0), wall_albedo=0.0)
    img = bake(scene, preset("default")).images[0][..., 0]
    wall = scene.triangles[scene.object_index == 1]
    facing = {1e-4: wall, -1e-4: wall[:, ::-1]}  # its side towards the point (factors are
    for x in (1.0, 2.0, 3.0):                      # one-sided)
        F = np.mean([
            point_triangle_factor(np.repeat([[x, y, 0.0]], 2, 0), np.repeat([[0, 0, 1.0]], 2, 0),
                                  tris).sum()
            for y, tris in facing.items()])
        assert 0.45 < F < 0.5  # nearly half the hemisphere, but for the wall's ends
        col = int(round(0.5 + 4 * x - 0.5))
        expect = 0.5 * (1.0 - F)  # albedo x sky radiance x the sky's share
        assert abs(img[8, col] / expect - 1.0) < 0.06, (x, img[8, col], expect)



def test_centres_move_to_the_mean_of_their_folded_footprint():
    # Cycles folds a texel's jittered samples into its triangle: a texel centred on an edge
    # samples on average 0.125 texel inside it (the mean |x| of the jitter, uniform over 0.5
    # texel; the rule's 9 points 0.1235), one well inside keeps its centre, and one at
    # a sliver's sharp corner stays near that corner (pulling it 0.1 texel from both long
    # edges would send it to the far end)
    w = h = 16
    uv = np.array([[[2.5, 2.5], [12.5, 2.5], [12.5, 12.5]],      # lower right of a square
                   [[2.5, 2.5], [12.5, 12.5], [2.5, 12.5]],
                   [[0.5, 14.5], [15.5, 14.5], [15.5, 15.0]]]) / w  # a sliver, corner (0.5, 14.5)
    s = rasterize(uv, w, h)
    b = fold_centres(s, uv[s.tri], w, h)
    p = np.einsum("sk,skd->sd", b, uv[s.tri]) * w
    at = {tuple(xy): i for i, xy in enumerate(s.xy)}
    i = at[(7, 2)]  # centre (7.5, 2.5) on the square's lower edge
    assert s.inside[i] and abs(p[i, 1] - 2.5 - 0.125) < 0.005 and abs(p[i, 0] - 7.5) < 0.01
    i = at[(6, 6)]  # centre on the diagonal both triangles share: folded into its own
    assert 0.07 < abs(p[i, 0] - p[i, 1]) / np.sqrt(2) < 0.12
    assert (b[i] > 0).all()
    i = at[(9, 5)]  # well inside: the sample stays where it is
    np.testing.assert_allclose(p[i], s.xy[i] + 0.5, atol=1e-9)
    i = at[(0, 14)]
    assert s.tri[i] == 2 and np.linalg.norm(p[i] - [0.5, 14.5]) < 0.3
