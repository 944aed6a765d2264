"""Cluster tree and lightcut-style gather cut (issue 7 groundwork)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from radiosity_baker.core.formfactor import point_triangle_factor
from radiosity_baker.core.hierarchy import build_tree, gather_cut, weight_table
from radiosity_baker.core.patches import make_patches, triangle_areas_normals
from radiosity_baker.core.shaft import plane_groups

_spec = importlib.util.spec_from_file_location(
    "hall", Path(__file__).resolve().parents[2] / "bench" / "hall.py"
)
hall = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hall)


def _patches(triangles, size=0.5):
    s = hall.hall(triangles)
    p = make_patches(s.triangles, s.albedo, s.emission, size)
    _, tri_n = triangle_areas_normals(s.triangles)
    groups = plane_groups(s.triangles, tri_n, s.object_index, 1e-6 * s.diagonal)[p.tri]
    return s, p, groups


def _exact(x, n, tris):
    p, m = len(x), len(tris)
    return point_triangle_factor(np.repeat(x, m, 0), np.repeat(n, m, 0),
                                 np.tile(tris, (p, 1, 1))).reshape(p, m)


def _floor_points(s, k, rng):
    side = s.triangles[s.object_index == 0].reshape(-1, 3).max(axis=0)[0]
    x = np.column_stack([rng.random(k) * side, rng.random(k) * side, np.full(k, 1e-6)])
    return x, np.tile([0.0, 0.0, 1.0], (k, 1))


def test_tree_partitions_the_patches_and_encloses_them():
    s, p, groups = _patches(1000)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    assert sorted(tree.order) == list(range(len(p.area)))
    leaves = np.flatnonzero(tree.is_leaf)
    assert (tree.end[leaves] - tree.start[leaves] == 1).all()
    np.testing.assert_allclose(tree.area[0], p.area.sum())
    for k in range(0, len(tree), 7):
        idx = tree.order[tree.start[k] : tree.end[k]]
        dist = np.linalg.norm(p.corners[idx].reshape(-1, 3) - tree.centre[k], axis=1)
        assert (dist <= tree.radius[k] * (1 + 1e-9) + 1e-12).all()
        assert tree.planar[k] == (len(np.unique(groups[idx])) == 1)


@pytest.mark.parametrize("triangles", [1000, 10000])
def test_cut_matches_the_dense_gather_with_few_nodes(triangles):
    s, p, groups = _patches(triangles)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    rng = np.random.default_rng(5)
    # a patch radiosity field: emitters bright, the rest by albedo
    # a patch radiosity field: the emitter panels bright, the rest by albedo
    B = 50.0 * p.emission.mean(axis=1) + p.albedo.mean(axis=1)
    table = weight_table(tree, p.corners, p.normal, p.area, B)
    x, n = _floor_points(s, 24, rng)
    (ap, ak, ah), (np_, nk) = gather_cut(tree, x, n, table, eps=0.03)
    F = _exact(x, n, p.corners)
    leaf = tree.order[tree.start[nk]]
    H = np.bincount(ap, weights=ah, minlength=len(x))
    H += np.bincount(np_, weights=F[np_, leaf] * B[leaf], minlength=len(x))
    dense = F @ B
    # measured: 0.06 % (1k triangles, 17,554 patches) and 0.05 % (10k, 15,776) at worst
    rel = np.abs(H / dense - 1)
    assert rel.max() < 0.005, rel.max()
    # measured: 351 and 274 nodes per point, about 2 % of the patches
    per_point = (len(ap) + len(np_)) / len(x)
    assert per_point < 0.05 * len(p.area), (per_point, len(p.area))


def test_cut_gather_with_shadows_matches_the_dense_gather():
    # the same estimator through the cut: against a 1024-ray dense gather, errors like the
    # dense 64-ray gather's (measured: mean 2.5 % against 1.9 %, bias -0.5 % against -0.2 %)
    from radiosity_baker.core.gather import gather_irradiance
    from radiosity_baker.core.hierarchy import cut_gather
    from radiosity_baker.core.rays import make_tracer

    s, p, groups = _patches(1000, size=1.0)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    src = 50.0 * p.emission + p.albedo
    tracer = make_tracer(s.triangles)
    offset = 3e-7 * s.diagonal
    rng = np.random.default_rng(3)
    x, n = _floor_points(s, 200, rng)
    x[:, 2] = 0.0
    Hd, _ = gather_irradiance(x, n, p.corners, src, tracer, offset, 64, np.random.default_rng(1))
    Hc, st = cut_gather(tree, p.corners, p.normal, p.area, src, x, n, tracer, offset, 64,
                        np.random.default_rng(1))
    Href, _ = gather_irradiance(x, n, p.corners, src, tracer, offset, 1024,
                                np.random.default_rng(2), refine_factor=1)
    ok = Href[:, 0] > 1e-3 * Href[:, 0].max()  # not under a box
    err_d = np.abs(Hd[ok] / Href[ok] - 1).mean()
    err_c = np.abs(Hc[ok] / Href[ok] - 1).mean()
    assert err_c < 1.5 * err_d + 0.005, (err_c, err_d)
    assert abs(Hc[ok].sum() / Href[ok].sum() - 1) < 0.015
    assert st["entries"] / len(x) < 0.1 * len(p.area)


def _reference_ranges(corners, area, group):
    """The tree's (start, end) ranges and leaf order by the one-node-at-a-time recursion
    (the former ``build_tree``), ties broken by patch index like the level-by-level build."""
    m = len(corners)
    cent = corners.mean(axis=1)
    _, ginv = np.unique(group, return_inverse=True)
    ginv = ginv.ravel()
    gcent = np.stack([np.bincount(ginv, weights=area * cent[:, a]) for a in range(3)], axis=1)
    gcent /= np.bincount(ginv, weights=area)[:, None]
    order = np.arange(m)
    ranges, stack = [(0, m)], [(0, m)]
    while stack:
        s, e = stack.pop()
        idx = order[s:e]
        here = np.unique(ginv[idx])
        if len(here) > 1:
            gc = gcent[here]
            axis = int(np.argmax(gc.max(axis=0) - gc.min(axis=0)))
            idx = idx[np.lexsort((idx, cent[idx, axis], ginv[idx], gcent[ginv[idx], axis]))]
            gs = ginv[idx]
            firsts = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]])
            mid = s + int(firsts[len(here) // 2])
        else:
            box = corners[idx].reshape(-1, 3)
            axis = int(np.argmax(box.max(axis=0) - box.min(axis=0)))
            idx = idx[np.lexsort((idx, cent[idx, axis]))]
            mid = s + (e - s) // 2
        order[s:e] = idx
        for a, b in ((s, mid), (mid, e)):
            ranges.append((a, b))
            if b - a > 1:
                stack.append((a, b))
    return order, set(ranges)


def test_level_built_tree_is_a_valid_tree_and_matches_the_recursion():
    s, p, groups = _patches(1000)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    m, K = len(p.area), len(tree)
    assert K == 2 * m - 1
    # every patch in exactly one leaf
    leaves = np.flatnonzero(tree.is_leaf)
    assert (tree.end[leaves] - tree.start[leaves] == 1).all()
    assert sorted(tree.order[tree.start[leaves]]) == list(range(m))
    assert tree.start[0] == 0 and tree.end[0] == m
    # children: larger ids, partition the parent's range
    inner = np.flatnonzero(~tree.is_leaf)
    l, r = tree.left[inner], tree.right[inner]
    assert (l > inner).all() and (r > inner).all() and (tree.right[leaves] < 0).all()
    assert (tree.start[l] == tree.start[inner]).all() and (tree.end[r] == tree.end[inner]).all()
    assert (tree.end[l] == tree.start[r]).all()
    assert ((tree.end[l] > tree.start[l]) & (tree.end[r] > tree.start[r])).all()
    parents = np.bincount(np.concatenate([l, r]), minlength=K)
    assert parents[0] == 0 and (parents[1:] == 1).all()
    # the same ranges and leaf order as the one-node-at-a-time recursion
    order, ranges = _reference_ranges(p.corners, p.area, groups)
    np.testing.assert_array_equal(tree.order, order)
    assert set(zip(tree.start.tolist(), tree.end.tolist(), strict=True)) == ranges
    g = groups[tree.order]
    for k in inner:
        idx = tree.order[tree.start[k] : tree.end[k]]
        gl = set(g[tree.start[k] : tree.end[tree.left[k]]])
        gr = set(g[tree.start[tree.right[k]] : tree.end[k]])
        if not tree.planar[k]:  # several groups: each whole on one side
            assert not gl & gr, k
        corners = p.corners[idx].reshape(-1, 3)
        assert (np.linalg.norm(corners - tree.centre[k], axis=1)
                <= tree.radius[k] * (1 + 1e-9) + 1e-12).all()
    for k in np.random.default_rng(0).choice(K, 12, replace=False):
        idx = tree.order[tree.start[k] : tree.end[k]]
        a, nrm = p.area[idx], p.normal[idx]
        proj = np.stack([(a[:, None] * np.maximum(nrm, 0)).sum(0),
                         (a[:, None] * np.maximum(-nrm, 0)).sum(0)], axis=-1)
        np.testing.assert_allclose(tree.proj[k], proj, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tree.area[k], a.sum(), rtol=1e-9)
        np.testing.assert_allclose(tree.centre[k], (a[:, None] * p.corners[idx].mean(1)).sum(0)
                                   / a.sum(), rtol=1e-9, atol=1e-12)


def test_cut_gatherer_reuses_its_tables_and_matches_cut_gather():
    from radiosity_baker.core.hierarchy import CutGatherer, cut_gather
    from radiosity_baker.core.rays import make_tracer

    s, p, groups = _patches(1000, size=1.0)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    src = 50.0 * p.emission + p.albedo
    tracer = make_tracer(s.triangles)
    offset = 3e-7 * s.diagonal
    x, n = _floor_points(s, 40, np.random.default_rng(4))
    g = CutGatherer(tree, p.corners, p.normal, p.area, src)
    calls = []
    H1, st1 = g.gather(x, n, tracer, offset, 16, np.random.default_rng(1), chunk=16,
                       check=calls.append)
    assert calls == [0.0, 0.4, 0.8, 1.0]  # after each chunk of 16 points, the share done
    H2, st2 = g.gather(x, n, tracer, offset, 16, np.random.default_rng(1), chunk=16)
    np.testing.assert_array_equal(H1, H2)
    assert st1 == st2
    # the chunks on two threads: each keeps its own random stream, so the same bytes
    calls2 = []
    H4, st4 = g.gather(x, n, tracer, offset, 16, np.random.default_rng(1), chunk=16,
                       check=calls2.append, threads=2)
    np.testing.assert_array_equal(H1, H4)
    assert st1 == st4 and calls2 == calls
    H3, st3 = cut_gather(tree, p.corners, p.normal, p.area, src, x, n, tracer, offset, 16,
                         np.random.default_rng(1), chunk=16)
    np.testing.assert_array_equal(H1, H3)

    def cancel(fraction):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        g.gather(x, n, tracer, offset, 16, np.random.default_rng(1), check=cancel)
    with pytest.raises(KeyboardInterrupt):
        g.gather(x, n, tracer, offset, 16, np.random.default_rng(1), chunk=8, check=cancel,
                 threads=2)


class _Clear:
    """A tracer that never blocks: the gather's unoccluded part alone."""

    def segments_occluded(self, a, b, offset):
        return np.zeros(len(a), dtype=bool)


def _floor_lattice(s, spacing, k):
    side = s.triangles[s.object_index == 0].reshape(-1, 3).max(axis=0)[0]
    gx, gy = np.meshgrid(np.arange(k) * spacing, np.arange(k) * spacing)
    x = np.column_stack([side / 3 + gx.ravel(), side / 3 + gy.ravel(), np.zeros(k * k)])
    return x, np.tile([0.0, 0.0, 1.0], (k * k, 1))


def _shadowed_lattice():
    """A gatherer over the 1,000-triangle hall, a 30 x 30 floor lattice among its boxes and
    its 1,024-ray reference: ``(g, x, n, tracer, offset, ref, ok)``, ``ok`` the points not
    under a box."""
    from radiosity_baker.core.hierarchy import CutGatherer
    from radiosity_baker.core.rays import make_tracer

    s, p, groups = _patches(1000, size=1.0)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    src = 50.0 * p.emission + p.albedo
    tracer = make_tracer(s.triangles)
    offset = 3e-7 * s.diagonal
    x, n = _floor_lattice(s, 0.1, 30)
    g = CutGatherer(tree, p.corners, p.normal, p.area, src)
    ref, _ = g.gather(x, n, tracer, offset, 1024, np.random.default_rng(7), refine_factor=1)
    ok = ref[:, 0] > 1e-3 * ref[:, 0].max()
    return g, x, n, tracer, offset, ref, ok


def test_grouped_far_field_matches_the_exact_unoccluded_sum():
    # texel-like points share their far field in groups (a 4-spacing cube: up to 16 points);
    # against the exact contour-integral sum over every patch, unoccluded
    from radiosity_baker.core.hierarchy import CutGatherer, group_points

    s, p, groups = _patches(1000, size=0.5)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    src = 50.0 * p.emission + p.albedo
    x, n = _floor_lattice(s, 0.1, 24)
    g = CutGatherer(tree, p.corners, p.normal, p.area, src)
    dense = _exact(x, n, p.corners) @ src
    out = {}
    for ext in (0.0, 0.4):
        H, st = g.gather(x, n, _Clear(), 1e-6, 8, np.random.default_rng(1), group_extent=ext)
        out[ext] = (H, st)
        rel = np.abs(H / dense - 1)
        # measured: ungrouped mean 0.07 %, at most 0.24 %, total -0.06 %; grouped mean
        # 0.12 %, at most 0.57 %, total -0.09 %
        assert rel.mean() < 0.002 and rel.max() < 0.01, (ext, rel.mean(), rel.max())
        assert abs(H.sum() / dense.sum() - 1) < 0.002, ext
    assert out[0.4][1]["groups"] == len(np.unique(group_points(x, n, 0.4)))
    assert out[0.4][1]["groups"] < len(x) / 8
    # the point of the groups: far fewer cut entries per point (measured: 94,462 -> 10,591)
    assert out[0.4][1]["entries"] < 0.5 * out[0.0][1]["entries"]


def test_grouped_gather_with_shadows_is_as_accurate_as_per_point():
    # each point's visible share weights the group's far entries as the point sees them: the
    # error against a 1024-ray gather stays that of the per-point cut (measured: 1.66 / 1.76 %
    # per point, 1.75 / 1.69 % grouped, seeds 1 / 2; at 30k triangles 2.67 % both)
    g, x, n, tracer, offset, ref, ok = _shadowed_lattice()
    err = {}
    for ext in (0.0, 0.4):
        e = []
        for seed in (1, 2):
            H, _ = g.gather(x, n, tracer, offset, 64, np.random.default_rng(seed),
                            group_extent=ext)
            e.append(np.abs(H[ok] / ref[ok] - 1).mean())
            assert abs(H[ok].sum() / ref[ok].sum() - 1) < 0.01, (ext, seed)
        err[ext] = np.mean(e)
    assert err[0.4] < 1.15 * err[0.0] + 0.002, err


def test_gather_cut_from_an_empty_frontier_returns_empty_cuts():
    # a chunk whose groups leave nothing to their points
    s, p, groups = _patches(1000)
    tree = build_tree(p.corners, p.normal, p.area, groups)
    table = weight_table(tree, p.corners, p.normal, p.area, np.ones(len(p.area)))
    x, n = _floor_points(s, 3, np.random.default_rng(0))
    empty = np.zeros(0, dtype=np.int64)
    (ap, ak, af), (np_, nk) = gather_cut(tree, x, n, table, start=(empty, empty),
                                         base=np.ones(3))
    assert len(ap) == len(ak) == len(af) == len(np_) == len(nk) == 0


def test_a_point_lit_otherwise_gathers_coarser_within_its_whole_light():
    # ``base``: light the points get otherwise (here 10x their gathered light, as a sunlit
    # texel's bounce light is a tenth of its light). The cut and the second pass of rays are
    # relative to the whole light: fewer entries and rays, and the error against a 1024-ray
    # gather, measured on the whole light, within the preset's eps (measured: rays 242k ->
    # 100k, entries 135k -> 112k, mean error of the whole light 0.16 % -> 0.29 %)
    g, x, n, tracer, offset, ref, ok = _shadowed_lattice()
    base = 10.0 * ref.sum(axis=1)
    H0, st0 = g.gather(x, n, tracer, offset, 64, np.random.default_rng(1))
    H1, st1 = g.gather(x, n, tracer, offset, 64, np.random.default_rng(1), base=base)
    assert st1["rays"] < 0.6 * st0["rays"], (st0, st1)
    assert st1["entries"] < st0["entries"], (st0, st1)
    whole = ref.sum(axis=1) + base
    err0 = np.abs(H0.sum(axis=1) - ref.sum(axis=1))[ok] / whole[ok]
    err1 = np.abs(H1.sum(axis=1) - ref.sum(axis=1))[ok] / whole[ok]
    assert err0.mean() < err1.mean() < g.eps / 3, (err0.mean(), err1.mean())
    assert abs(H1[ok].sum() / ref[ok].sum() - 1) < 0.02


def _rough_terrain(k=24, size=12.0, seed=3):
    """Triangles of a k x k height field with random slopes (facets 10-40 degrees off the
    vertical, each its own plane, as low-poly terrain): ``(corners, normals, area, group)``."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, size, k + 1)
    X, Y = np.meshgrid(g, g)
    Z = 0.25 * size / k * rng.normal(size=X.shape) * 2.0
    P = np.stack([X, Y, Z], axis=-1)
    a, b, c, d = P[:-1, :-1], P[1:, :-1], P[1:, 1:], P[:-1, 1:]
    tris = np.concatenate([np.stack([a, c, b], -2).reshape(-1, 3, 3),
                           np.stack([a, d, c], -2).reshape(-1, 3, 3)])
    area, normal = triangle_areas_normals(tris)
    normal = np.where((normal[:, 2] < 0)[:, None], -normal, normal)
    tris = np.where((np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])[:, 2] < 0)
                    [:, None, None], tris[:, [0, 2, 1]], tris)
    return tris, normal, area, np.arange(len(tris))


def test_tilted_clusters_are_not_overstated_by_their_table():
    # Low-poly terrain seen from a wall standing on it: every facet is tilted, so a cluster's
    # projected-area table overstates what it shows. The estimate takes the middle of the
    # table and a lower bound (plane nodes their exact cosine), and the bracket's half width
    # counts in the cut's error. Measured against the exact sum, unoccluded: the table alone
    # +38 % in total (each point 38 % on average, at most 45 %); now +7.3 % (8.2 %, at most
    # 15 %; what remains converges only slowly with the tolerance: +0.6 % at eps 1e-4)
    from radiosity_baker.core.hierarchy import CutGatherer

    tris, normal, area, group = _rough_terrain()
    tree = build_tree(tris, normal, area, group)
    src = np.ones((len(tris), 3))
    g = CutGatherer(tree, tris, normal, area, src, eps=0.03)
    ys, zs = np.meshgrid(np.linspace(1.0, 11.0, 12), np.linspace(0.8, 3.0, 6))
    x = np.column_stack([np.full(ys.size, -0.5), ys.ravel(), zs.ravel()])
    n = np.tile([1.0, 0.0, 0.0], (len(x), 1))  # a wall facing the terrain
    # (the exact sum over the facets whose front the point is in front of)
    front = np.einsum("pjk,jk->pj", x[:, None, :] - tris[None, :, 0], normal) > 0
    dense = (_exact(x, n, tris) * front) @ src
    H, _ = g.gather(x, n, _Clear(), 1e-6, 8, np.random.default_rng(1))
    rel = H[:, 0] / dense[:, 0] - 1.0
    assert abs(H[:, 0].sum() / dense[:, 0].sum() - 1.0) < 0.09
    assert np.abs(rel).mean() < 0.1 and np.abs(rel).max() < 0.2, (np.abs(rel).mean(),
                                                                   np.abs(rel).max())
    # every channel alike (one colour)
    np.testing.assert_allclose(H[:, 1], H[:, 0], rtol=1e-12)
    # and far tighter at a fine tolerance: the estimate converges to the exact sum
    fine, _ = CutGatherer(tree, tris, normal, area, src, eps=1e-4).gather(
        x, n, _Clear(), 1e-6, 8, np.random.default_rng(1))
    assert abs(fine[:, 0].sum() / dense[:, 0].sum() - 1.0) < 0.01
