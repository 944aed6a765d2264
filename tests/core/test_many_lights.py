"""Direct light from many emitter groups: a fixed ray budget per point, not one per group.

The direct gather keeps one channel per emitter group (a panel). Its visibility rays are
spread over all groups by importance; groups expected to get a ray keep their own ratio
estimator, the rest share one (``core.transport.gather.one_hot_visibility``). Checked against the
unoccluded closed form, fully hidden points, and a brute-force 2048-ray reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.transport.gather import gather_irradiance

from ..support import hall


def _setup(panels, n=60):
    s = hall.hall(3000, panels=panels)
    tris = s.triangles
    em = (s.emission > 0).any(axis=1)
    g = np.linspace(0.05, 0.95, n) * tris[:, :, 0].max()
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 1e-4)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    E = tris[em]
    group = np.repeat(np.arange(len(E) // 2), 2)  # two triangles per panel
    W = np.zeros((len(E), group.max() + 1))
    W[np.arange(len(E)), group] = 25.0
    return tris, em, pts, nrm, E, W


def test_unoccluded_points_get_the_closed_form_of_every_group():
    tris, em, pts, nrm, E, W = _setup(6, n=40)
    # only the walls occlude: every floor point sees every panel
    walls = tris[~em & (np.abs(tris[:, :, 2].max(axis=1) - tris[:, :, 2].min(axis=1)) > 1.0)]
    H, st = gather_irradiance(pts, nrm, E, W, make_tracer(walls), 1e-4, 32,
                              np.random.default_rng(1), near=3.0)
    H0, _ = gather_irradiance(pts, nrm, E, W, None, 1e-4, 32, np.random.default_rng(1),
                              near=3.0)
    assert W.shape[1] == 36 and st["rays"] > 0
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=1e-15)
    assert st["penumbra_points"] == 0


def test_points_inside_a_box_get_no_light_from_any_group():
    tris, em, pts, nrm, E, W = _setup(6, n=40)
    tracer = make_tracer(tris[~em])
    # the centre of the first box's footprint, on the floor (inside the box)
    inside = np.array([[0.9, 0.9, 1e-4], [1.1, 1.2, 1e-4]])
    H, _ = gather_irradiance(inside, nrm[:2], E, W, tracer, 1e-4, 32,
                             np.random.default_rng(2), near=3.0)
    assert np.abs(H).max() == 0.0


@pytest.fixture(scope="module")
def reference():
    tris, em, pts, nrm, E, W = _setup(6)
    tracer = make_tracer(tris[~em])
    # brute force: 2048 rays per point, no refinement
    ref = np.concatenate([
        gather_irradiance(pts[a:a + 600], nrm[a:a + 600], E, W, tracer, 1e-4, 2048,
                          np.random.default_rng(100 + a), near=3.0, refine_factor=1)[0]
        for a in range(0, len(pts), 600)])
    return tracer, pts, nrm, E, W, ref


@pytest.mark.parametrize("seed", [5, 6])
def test_many_groups_against_a_brute_force_reference(reference, seed):
    tracer, pts, nrm, E, W, ref = reference
    H, st = gather_irradiance(pts, nrm, E, W, tracer, 1e-4, 32,
                              np.random.default_rng(seed), near=3.0)
    tot, rt = H.sum(axis=1), ref.sum(axis=1)
    lit = rt > 0
    l1 = np.abs(tot - rt)[lit].sum() / rt[lit].sum()
    bias = (tot - rt)[lit].sum() / rt[lit].sum()
    # measured: L1 2.30 / 2.37 %, bias -0.58 / -0.62 % (the per-panel refinement before:
    # L1 3.7 / 3.4 %, bias +3.7 / +3.3 %, with twice the rays)
    assert l1 < 0.03 and abs(bias) < 0.012
    # rays per point: 32 first, refinement only where an important group's rays disagree
    assert st["rays"] / len(pts) < 80
    # deterministic
    H2, _ = gather_irradiance(pts, nrm, E, W, tracer, 1e-4, 32,
                              np.random.default_rng(seed), near=3.0)
    assert np.array_equal(H, H2)


def test_rays_per_point_do_not_grow_with_the_number_of_groups():
    rays = {}
    for p in (2, 10):
        tris, em, pts, nrm, E, W = _setup(p, n=40)
        _, st = gather_irradiance(pts, nrm, E, W, make_tracer(tris[~em]), 1e-4, 32,
                                  np.random.default_rng(3), near=3.0)
        rays[p] = st["rays"] / len(pts)
    # (4 and 100 panels; the refinement's rays follow the penumbra share, not the count)
    assert rays[10] < 1.5 * rays[2] and rays[10] <= 32 * 5


def _split4(T):
    """Each triangle as its 4 midpoint sub-triangles (same winding), and the parent of each."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    parts = np.stack([np.stack(q, axis=1) for q in
                      ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], axis=1)
    return parts.reshape(-1, 3, 3), np.repeat(np.arange(len(T)), 4)


def test_whole_triangles_keep_the_closed_form_light_of_their_patches():
    # 100 panels split into patches: every panel triangle is one source, at every point, and
    # its unoccluded light is the closed form's (exact near it, the 3-point rule and the
    # centroid kernel further, as for the patches)
    from radiosity_baker.core.transport.source_cut import whole_triangles

    tris, em, pts, nrm, E, W = _setup(10, n=60)
    leaves, parent = _split4(E)
    Wl = W[parent]
    sources, _ = whole_triangles(parent, E, leaves, Wl)
    assert len(sources) == len(E)
    exact, _ = gather_irradiance(pts, nrm, E, W, None, 1e-4, 32, np.random.default_rng(1),
                                 near=None)
    H, _ = gather_irradiance(pts, nrm, leaves, Wl, None, 1e-4, 32, np.random.default_rng(1),
                             near=3.0, parents=(parent, E), whole=True)
    H0, _ = gather_irradiance(pts, nrm, leaves, Wl, None, 1e-4, 32,
                              np.random.default_rng(1), near=3.0)
    tot, t0, te = H.sum(axis=1), H0.sum(axis=1), exact.sum(axis=1)
    # measured: per point at most 0.039 % from the closed form (the patches: 0.041 %)
    assert np.abs(tot / te - 1).max() < 1e-3 and np.abs(t0 / te - 1).max() < 1e-3
    # per panel (each channel is one panel): at most 0.39 % (the patches: 0.15 %)
    lit = exact > 1e-3 * exact.max()
    assert np.abs(H[lit] / exact[lit] - 1).max() < 0.01


def test_a_triangle_patches_of_several_radiosities_stays_in_patches():
    # a triangle whose patches differ (or do not cover it) is not taken whole
    from radiosity_baker.core.transport.source_cut import whole_triangles

    _, _, _, _, E, W = _setup(2, n=4)
    leaves, parent = _split4(E)
    Wl = W[parent].copy()
    Wl[0] *= 2.0  # the first triangle's first patch
    sources, Ws = whole_triangles(parent, E, leaves, Wl)
    assert len(sources) == 4 + (len(E) - 1)
    np.testing.assert_array_equal(sources[:4], leaves[:4])
    np.testing.assert_array_equal(Ws[:4], Wl[:4])
    assert whole_triangles(parent[1:], E, leaves[1:], Wl[1:]) is not None  # (3 of 4 cover)
    part, _ = whole_triangles(parent[1:], E, leaves[1:], Wl[1:])
    assert len(part) == 3 + (len(E) - 1)


def test_whole_triangles_keep_the_light_and_its_shadows(reference):
    # the unoccluded light is the patches' (exact near-field integrals on either), the
    # shadows the brute-force reference's within the patch-wise gather's own error
    tracer, pts, nrm, E, W, ref = reference
    leaves, parent = _split4(E)
    kw = dict(near=3.0, parents=(parent, E), whole=True)
    U, _ = gather_irradiance(pts, nrm, leaves, W[parent], None, 1e-4, 32,
                             np.random.default_rng(5), **kw)
    U0, _ = gather_irradiance(pts, nrm, leaves, W[parent], None, 1e-4, 32,
                              np.random.default_rng(5), near=3.0)
    # (measured: at most 0.081 %, the 3-point rule and the far kernel on a triangle against
    # its patches)
    np.testing.assert_allclose(U.sum(axis=1), U0.sum(axis=1), rtol=2e-3)
    H, _ = gather_irradiance(pts, nrm, leaves, W[parent], tracer, 1e-4, 32,
                             np.random.default_rng(5), **kw)
    tot, rt = H.sum(axis=1), ref.sum(axis=1)
    lit = rt > 0
    l1 = np.abs(tot - rt)[lit].sum() / rt[lit].sum()
    bias = (tot - rt)[lit].sum() / rt[lit].sum()
    # measured: L1 2.40 %, bias -0.69 % (patch-wise: 2.40 %, -0.43 %)
    assert l1 < 0.03 and abs(bias) < 0.012, (l1, bias)


def test_sources_a_chunk_is_behind_are_skipped_without_changing_the_light(monkeypatch):
    # two-sided panels (each front has a back facing up): the floor's chunks lie behind every
    # back, so the factors leave the backs' columns at 0 and the sampling tables drop them;
    # the images must be those of the full tables, ray for ray
    import radiosity_baker.core.transport.gather as gather
    import radiosity_baker.core.transport.gather_visibility as gather_visibility

    tris, em, pts, nrm, E, W = _setup(4, n=30)
    backs = E[:, ::-1, :] + [0.0, 0.0, 0.005]
    E2 = np.concatenate([E, backs])
    W2 = np.concatenate([W, W])
    pts = np.concatenate([pts, pts * [1, 1, 0] + [0, 0, tris[:, :, 2].max() - 1e-4]])
    nrm = np.concatenate([nrm, -nrm])  # the floor and the ceiling
    tracer = make_tracer(tris[~em])

    def run():
        # (a chunk of floor points, then one of ceiling points)
        return gather_irradiance(pts, nrm, E2, W2, tracer, 1e-4, 16,
                                 np.random.default_rng(3), near=3.0,
                                 chunk_pairs=len(E2) * len(pts) // 2)

    H, st = run()
    ahead = {"n": 0}
    original = gather.unoccluded_factors

    def counting(x, n, src, near, origin, mid=gather.MID_ZONE):
        F = original(x, n, src, near, origin, mid)
        ahead["n"] += int((F == 0).all(axis=0).sum())
        return F

    monkeypatch.setattr(gather, "unoccluded_factors", counting)
    run()
    assert ahead["n"] > 0  # some chunk skipped some source
    monkeypatch.setattr(gather, "BEHIND_TOLERANCE", np.inf)  # every source of every chunk
    monkeypatch.setattr(gather_visibility, "TABLE_COMPACT", 2.0)  # full tables
    H_full, st_full = run()
    assert st["rays"] == st_full["rays"] > 0
    np.testing.assert_allclose(H, H_full, rtol=1e-6, atol=1e-12)
    lit = H.sum(axis=1) > 0
    assert lit[: len(pts) // 2].mean() > 0.5 and lit[len(pts) // 2 :].mean() > 0.5
