"""The cluster tree of the hierarchical links (core.transport.hierarchy)."""

from __future__ import annotations

import numpy as np
from radiosity_baker.core.geometry.patches import make_patches, triangle_areas_normals
from radiosity_baker.core.geometry.shaft import plane_groups
from radiosity_baker.core.transport.hierarchy import build_tree

from ..support import hall


def _patches(triangles, size=0.5):
    s = hall.hall(triangles)
    p = make_patches(s.triangles, s.albedo, s.emission, size)
    _, tri_n = triangle_areas_normals(s.triangles)
    groups = plane_groups(s.triangles, tri_n, s.object_index, 1e-6 * s.diagonal)[p.tri]
    return s, p, groups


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

