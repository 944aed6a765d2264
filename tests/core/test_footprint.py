"""Texel footprints: Cycles' bake jitter (Blackman-Harris, width 1 texel) as a 9-point rule."""

import numpy as np
from radiosity_baker.core.bake import (
    FOOTPRINT_CENTRE,
    FOOTPRINT_OFFSETS,
    FOOTPRINT_WEIGHTS,
    _footprint_bary,
    _varying_texels,
)


def _blackman_harris(x, width=1.0):
    t = x / width + 0.5
    return (0.35875 - 0.48829 * np.cos(2 * np.pi * t) + 0.14128 * np.cos(4 * np.pi * t)
            - 0.01168 * np.cos(6 * np.pi * t))


def test_the_rule_integrates_the_filter_exactly_to_degree_five():
    x = np.linspace(-0.5, 0.5, 400001)  # the filter's support
    w = _blackman_harris(x)
    w /= np.trapz(w, x)
    nodes = np.r_[FOOTPRINT_OFFSETS[:, 0], 0.0]
    weights = np.r_[FOOTPRINT_WEIGHTS, FOOTPRINT_CENTRE]
    assert abs(weights.sum() - 1.0) < 1e-12
    for k in (2, 4):  # odd moments vanish by symmetry
        exact = np.trapz(w * x**k, x)
        # marginal in x of the tensor rule
        assert abs((weights * nodes**k).sum() - exact) < 1e-4 * max(exact, 1e-3)
    # a step 0.13 texel from the centre: the rule's share beyond it is the filter's own
    beyond = np.trapz(np.where(x > 0.13, w, 0.0), x)
    rule = weights[nodes > 0.13].sum()
    assert abs(rule - beyond) < 0.05


def test_footprint_points_stay_in_the_triangle_mirrored_at_edges():
    uv = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])  # the lower-left half of the image
    w = h = 16
    inside = _footprint_bary(np.array([[3, 3]]), uv, w, h)
    pos = inside @ (uv[0] * 16)
    np.testing.assert_allclose(pos, 3.5 + FOOTPRINT_OFFSETS, atol=1e-9)
    # a texel on the diagonal edge: the points beyond it are mirrored back across it
    edge = _footprint_bary(np.array([[7, 8]]), uv, w, h)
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
    flag = _varying_texels(xy, island, values, hidden, 8, 8, 0.1)
    expect = np.isin(xy[:, 0], (3, 4))
    expect |= ((xy[:, 0] == 1) & (xy[:, 1] == 0)) | ((xy[:, 0] == 0) & (xy[:, 1] == 1))
    np.testing.assert_array_equal(flag, expect)
    # another island is never a neighbour
    island = (xy[:, 0] >= 4).astype(int)
    assert not _varying_texels(xy, island, values, np.zeros(64, bool), 8, 8, 0.1).any()


def _penumbra_scene():
    """A 1 m emitter facing down 2 m over a floor point, half hidden by a blocker's edge."""
    from radiosity_baker.core.rays import make_tracer

    em = np.array([[[-0.5, -0.5, 2.0], [0.5, 0.5, 2.0], [0.5, -0.5, 2.0]],
                   [[-0.5, -0.5, 2.0], [-0.5, 0.5, 2.0], [0.5, 0.5, 2.0]]])
    blocker = np.array([[[-3.0, -3.0, 1.0], [0.0, 3.0, 1.0], [0.0, -3.0, 1.0]],
                        [[-3.0, -3.0, 1.0], [-3.0, 3.0, 1.0], [0.0, 3.0, 1.0]]])
    return em, make_tracer(np.concatenate([em, blocker]), threads=1)


def test_a_texels_filter_points_share_out_their_strata():
    from radiosity_baker.core.gather import gather_irradiance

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
    from radiosity_baker.core.gather import far_from_sources, gather_irradiance

    em, tracer = _penumbra_scene()
    k = len(FOOTPRINT_OFFSETS)
    centre = np.array([[0.0, 0.0, 0.0]])
    x = centre + np.c_[0.05 * FOOTPRINT_OFFSETS, np.zeros(k)]
    n = np.tile([[0.0, 0.0, 1.0]], (k, 1))
    W = np.ones((2, 1))
    kw = dict(near=None, refine_factor=1, phase=(np.arange(k), k))
    reach = np.linalg.norm(x - centre, axis=1).max()
    assert far_from_sources(centre, [reach], em, 16.0).all()
    assert not far_from_sources(centre, [reach], em, 80.0).any()  # 0.024 x 80 > 2 - 0.75 m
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
    from radiosity_baker.core.gather import far_from_sources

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
