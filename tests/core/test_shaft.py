"""Shaft culling: a pair called clear must have no blocked segment; a blocker must be found."""

from __future__ import annotations

import numpy as np
from radiosity_baker.core.geometry.patches import triangle_areas_normals
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.geometry.shaft import clear_pairs, make_clusters, plane_groups

from ..support.scenes import closed_cube, quad_grid


def _patch_clusters(tris, leaf, lift):
    _, n = triangle_areas_normals(tris)
    groups = plane_groups(tris, n, np.zeros(len(tris)), 1e-9)
    return make_clusters(tris + lift * n[:, None, :], n, groups, leaf=leaf), n


def _segments_blocked(A, B, a, b, tracer, rng, k, offset):
    """Segments between every pair of the two clusters' points, and ``k`` segments between
    random points on segments joining them (the hull's extremes and its inside)."""
    pa = A.points[A.start[a] : A.start[a + 1]]
    pb = B.points[B.start[b] : B.start[b + 1]]
    sa, sb = np.repeat(pa, len(pb), axis=0), np.tile(pb, (len(pa), 1))
    i, j = rng.integers(0, len(sa), (2, k))
    w = rng.random((k, 1))
    a_end = np.concatenate([sa, w * sa[i] + (1 - w) * sa[j]])
    b_end = np.concatenate([sb, w * sb[i] + (1 - w) * sb[j]])
    return tracer.segments_occluded(a_end, b_end, offset)


def test_convex_room_pairs_are_all_clear():
    tris = np.concatenate(closed_cube(4))
    C, _ = _patch_clusters(tris, 4, 1e-5)
    pa, pb = np.nonzero(np.ones((len(C), len(C)), dtype=bool))
    other = pa != pb
    clear = clear_pairs(C, C, pa[other], pb[other], tris, 1e-9)
    # inside a convex room nothing lies between two walls; only coplanar pairs of one wall,
    # whose shaft is flat on that wall, may be called blocked
    assert clear.mean() > 0.95


def test_blocker_between_plates_is_found_and_clear_pairs_are_unblocked():
    rng = np.random.default_rng(3)
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 6)
    ceiling = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 6)  # facing down
    blocker = quad_grid([0.3, 0.3, 0.5], [0.3, 0, 0], [0, 0.3, 0], 1)
    tris = np.concatenate([floor, ceiling, blocker])
    offset = 1e-5
    C, n = _patch_clusters(tris, 4, offset)
    nf = len(floor)
    fl = np.unique(C.member[:nf])
    ce = np.unique(C.member[nf : 2 * nf])
    pa = np.repeat(fl, len(ce))
    pb = np.tile(ce, len(fl))
    clear = clear_pairs(C, C, pa, pb, tris, 1e-9)
    tracer = make_tracer(tris)
    blocked_any = np.array([
        _segments_blocked(C, C, a, b, tracer, rng, 512, offset).any()
        for a, b in zip(pa, pb, strict=True)
    ])
    # sound: no clear pair has a blocked segment
    assert not (clear & blocked_any).any()
    # and useful: the blocker hides only part of the pairs; of the pairs no sampled segment
    # finds blocked (an upper bound on the truly clear ones), most are proven clear (measured:
    # 33 of 46)
    assert blocked_any.any() and clear.any()
    assert clear.sum() >= 0.6 * (~blocked_any).sum()


def test_random_soup_is_sound():
    rng = np.random.default_rng(11)
    tris = rng.random((60, 3, 3))
    tris = tris[:, :1] + 0.25 * (tris - tris[:, :1])  # smallish triangles in the unit cube
    offset = 1e-5
    C, _ = _patch_clusters(tris, 3, offset)
    k = len(C)
    pa, pb = np.nonzero(np.triu(np.ones((k, k), dtype=bool), 1))
    clear = clear_pairs(C, C, pa, pb, tris, 1e-9)
    tracer = make_tracer(tris)
    for a, b in zip(pa[clear], pb[clear], strict=True):
        assert not _segments_blocked(C, C, a, b, tracer, rng, 32, offset).any()
    assert clear.any()


def test_padded_sphere_source():
    # a point light of radius 0.1 above a floor, a small blocker under it
    rng = np.random.default_rng(5)
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 8)
    blocker = quad_grid([0.45, 0.45, 0.6], [0.1, 0, 0], [0, 0.1, 0], 1)
    tris = np.concatenate([floor, blocker])
    _, n = triangle_areas_normals(floor)
    x = floor.mean(axis=1) + 1e-5 * n
    A = make_clusters(x, n, np.zeros(len(floor)), leaf=1)
    centre = np.array([0.5, 0.5, 1.0])
    light = make_clusters(centre[None], np.zeros((1, 3)), [0], pad=0.1)
    pa = np.arange(len(A))
    clear = clear_pairs(A, light, pa, np.zeros_like(pa), tris, 1e-9)
    # reference: 2000 segments from each point to points on the sphere's surface
    d = rng.normal(size=(2000, 3))
    ends = centre + 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    tracer = make_tracer(tris)
    xi = x[A.member.argsort()]  # cluster c holds item argsort()[c]
    blocked = np.array([
        tracer.segments_occluded(np.broadcast_to(p, ends.shape), ends, 1e-5).any() for p in xi
    ])
    assert not (clear & blocked).any()
    assert blocked.any()
    # useful: measured 58 of the 96 unblocked points proven clear (the cone around the
    # blocker's edge is bounded by the sphere's box)
    assert clear.sum() >= 0.5 * (~blocked).sum()
