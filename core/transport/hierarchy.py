"""A cluster hierarchy over patches, for the hierarchical links (:mod:`core.transport.hr`).

Hierarchical radiosity with clustering (Hanrahan, Salzman & Aupperle 1991; Smits, Arvo &
Greenberg 1994) links nodes of a cluster tree instead of every pair of patches. This module
builds the tree.

Tree (built level by level, :func:`build_tree`): plane groups (coplanar patches of one
object) stay whole as long as possible: nodes holding several groups are split between groups
(the median group by group centroid along the centroids' longest axis), a node of one group
is split at its median patch. Each node stores its area,
area-weighted centroid, the radius of a sphere about that centroid holding all its corners,
and its *projected-area table* ``P[k, +/-] = sum_j A_j max(+/- n_jk, 0)``: the area the node
shows towards a direction ``w`` is ``sum_j A_j max(n_j . w, 0) <= sum_k P[k, sign(w_k)] |w_k|``,
with equality when the normals are axis-aligned (walls, boxes). Tilted normals (terrain,
roofs, ramps) it overstates: by 31 % for a single normal 37 degrees off an axis seen 17
degrees off the other way; :func:`table_excess` bounds that excess per node.

(Until 2026-12-24 the texels' indirect light was gathered through cuts of this tree, a
lightcut-style gather with shadow rays; the final gather by rays into the patches,
:mod:`core.texels.final_gather`, replaced it: on truck_town's lattice texels 0.74 % RMS of the whole
light against 5.1 %, in a twelfth of the time.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.numeric import TINY

__all__ = ["Tree", "build_tree", "table_excess"]

@dataclass
class Tree:
    """A binary cluster tree; node 0 is the root.

    Attributes
    ----------
    order : (m,) int
        Patch indices in leaf order: node ``k`` holds ``order[start[k]:end[k]]``.
    start, end, left, right : (K,) int
        Ranges of ``order``; children (-1 for a leaf).
    area : (K,) float
    centre : (K, 3) float
        Area-weighted centroid.
    radius : (K,) float
        Every corner of every patch of the node lies within this distance of ``centre``.
    proj : (K, 3, 2) float
        Projected-area table: ``proj[k, a, 0] = sum A_j max(n_ja, 0)``, ``[..., 1]`` for -n.
    planar : (K,) bool
        All patches of the node lie in one plane group.
    sigma : (K, 6, 3) float
        Sigma points of the node's area distribution: ``centre +- sqrt(3) s_a e_a`` along
        the principal axes ``e_a`` of its second moment (variances ``s_a^2``). Their mean of
        a kernel integrates every quadratic exactly, so the estimate's first and second
        order terms vanish (unscented quadrature).
    lo, hi : (K, 3) float
        The bounding box of the node's corners.
    """

    order: np.ndarray
    start: np.ndarray
    end: np.ndarray
    left: np.ndarray
    right: np.ndarray
    area: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    proj: np.ndarray
    planar: np.ndarray
    sigma: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    @property
    def is_leaf(self) -> np.ndarray:
        # (kept: the cuts ask for it every round, and the tree's arrays do not change)
        leaf = self.__dict__.get("_is_leaf")
        if leaf is None or len(leaf) != len(self.left):
            leaf = self.__dict__["_is_leaf"] = self.left < 0
        return leaf


def build_tree(corners, normals, area, group) -> Tree:
    """Build the tree (one patch per leaf); ``group`` is a plane-group id per patch.

    Built level by level (every node of one depth at once). A node holding several plane
    groups is split between groups, keeping each whole: the groups ordered by their area
    centroids along the longest axis of those centroids' bounding box, the cut before the
    group of rank ``G // 2`` (never at an end). A node of one group is split at its median
    patch along the longest axis of its corners' bounding box. Ties (equal centroids) go by
    patch index. Nodes are numbered breadth-first, so children have larger ids than parents.

    Measured (the former ``bench/hierarchy_gather.py --tree``, 2026-12): 1.1 s at 116,168
    patches, 11 s at 996,168 (about 5 s of it the sigma points' 3 x 3 eigendecompositions),
    peak RSS 2.1 GB.
    """
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    area = np.asarray(area, dtype=np.float64).ravel()
    group = np.asarray(group).ravel()
    m = len(corners)
    cent = corners.mean(axis=1)
    gid, ginv = np.unique(group, return_inverse=True)
    ginv = ginv.ravel()
    garea = np.bincount(ginv, weights=area, minlength=len(gid))
    gcent = np.stack([np.bincount(ginv, weights=area * cent[:, a], minlength=len(gid))
                      for a in range(3)], axis=1) / np.maximum(garea, TINY)[:, None]
    # rank[a, j]: patch j's place in the order (group centroid, group, patch centroid, j)
    # along axis a
    rank = np.empty((3, m), dtype=np.int64)
    for a in range(3):
        rank[a, np.lexsort((cent[:, a], ginv, gcent[ginv, a]))] = np.arange(m)
    cmin, cmax = corners.min(axis=1), corners.max(axis=1)
    order, start, end, left, right, levels = _split(m, ginv, gcent, rank, cmin, cmax)
    K = len(start)
    pa = area[order]
    pn = normals[order]
    pc = cent[order]

    def range_sum(values):
        cs = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
        return cs[end] - cs[start]

    node_area = range_sum(pa)
    centre = range_sum(pa[:, None] * pc) / np.maximum(node_area, TINY)[:, None]
    proj = np.stack([range_sum(pa[:, None] * np.maximum(pn, 0.0)),
                     range_sum(pa[:, None] * np.maximum(-pn, 0.0))], axis=-1)
    pg = ginv[order]
    inner = np.concatenate([[0.0], np.cumsum(np.r_[False, pg[1:] != pg[:-1]])])
    planar = (inner[end] - inner[start + 1]) == 0 if m else np.zeros(K, bool)
    radius, lo, hi = _bounds(corners, order, start, left, right, levels, centre, cmin, cmax)
    sigma = _sigma_points(corners, area, order, start, end)
    return Tree(order, start, end, left, right, node_area, centre, radius, proj, planar, sigma,
                lo, hi)


def _split(m, ginv, gcent, rank, cmin, cmax):
    """The nodes of :func:`build_tree`, level by level: ``(order, start, end, left, right,
    levels)``, node ``k`` holding the patches ``order[start[k]:end[k]]``, its children
    ``left[k]`` and ``right[k]`` (-1 for a leaf), ``levels`` the inner nodes of each
    depth."""
    K = max(2 * m - 1, 1)
    start = np.zeros(K, dtype=np.int64)
    end = np.zeros(K, dtype=np.int64)
    left = np.full(K, -1, dtype=np.int64)
    right = np.full(K, -1, dtype=np.int64)
    end[0] = m
    order = np.arange(m)
    nodes = np.array([0] if m > 1 else [], dtype=np.int64)
    levels = []
    nxt = 1
    while len(nodes):
        levels.append(nodes)
        s, e = start[nodes], end[nodes]
        lens = e - s
        offs = np.concatenate([[0], np.cumsum(lens)[:-1]])
        tot = int(lens.sum())
        seg = np.repeat(np.arange(len(nodes)), lens)
        pos = np.arange(tot) + np.repeat(s - offs, lens)
        idx = order[pos]
        multi = ginv[order[s]] != ginv[order[e - 1]]
        gc = gcent[ginv[idx]]
        ext_g = np.maximum.reduceat(gc, offs) - np.minimum.reduceat(gc, offs)
        ext_b = np.maximum.reduceat(cmax[idx], offs) - np.minimum.reduceat(cmin[idx], offs)
        axis = np.where(multi, np.argmax(ext_g, axis=1), np.argmax(ext_b, axis=1))
        key = seg * m + rank[axis[seg], idx]
        idx = idx[np.argsort(key, kind="stable")]
        order[pos] = idx
        mid = s + lens // 2
        if multi.any():
            gi = ginv[idx]
            change = np.ones(tot, dtype=bool)
            change[1:] = gi[1:] != gi[:-1]
            change[offs] = True
            cs = np.cumsum(change)
            grank = cs - cs[offs][seg]  # the group's rank in its segment
            ngroups = grank[offs + lens - 1] + 1
            hit = np.flatnonzero(change & (grank == (ngroups // 2)[seg]) & multi[seg])
            mid[seg[hit]] = pos[hit]
        ch = nxt + 2 * np.arange(len(nodes))
        left[nodes], right[nodes] = ch, ch + 1
        start[ch], end[ch] = s, mid
        start[ch + 1], end[ch + 1] = mid, e
        nxt += 2 * len(nodes)
        kids = np.stack([ch, ch + 1], axis=1).ravel()
        nodes = kids[end[kids] - start[kids] > 1]
    return order, start, end, left, right, levels


def _bounds(corners, order, start, left, right, levels, centre, cmin, cmax):
    """``(radius, lo, hi)`` per node: the radius of a sphere about its centre holding its
    patches and their bounding box, from the leaves up."""
    K, m = len(start), len(order)
    radius = np.zeros(K)
    leaves = np.flatnonzero(left < 0)
    lc = corners[order[start[leaves]]] if m else np.zeros((len(leaves), 3, 3))
    radius[leaves] = np.sqrt(((lc - centre[leaves][:, None, :]) ** 2).sum(axis=2).max(axis=1))
    lo, hi = np.zeros((K, 3)), np.zeros((K, 3))
    if m:
        lo[leaves], hi[leaves] = cmin[order[start[leaves]]], cmax[order[start[leaves]]]
    for k in reversed(levels):
        cl, cr = left[k], right[k]
        radius[k] = np.maximum(
            np.sqrt(((centre[cl] - centre[k]) ** 2).sum(axis=1)) + radius[cl],
            np.sqrt(((centre[cr] - centre[k]) ** 2).sum(axis=1)) + radius[cr])
        lo[k], hi[k] = np.minimum(lo[cl], lo[cr]), np.maximum(hi[cl], hi[cr])
    return radius, lo, hi


def _sigma_points(corners, weight, order, start, end) -> np.ndarray:
    """(K, 6, 3) sigma points of the ``weight``-weighted area distribution of each node's
    patches: ``c +- sqrt(3) s_a e_a`` along the principal axes of its second moment, which
    is the triangles' centroids plus each triangle's own inertia,
    ``int (y - g)(y - g)^T dA = A / 12 sum_i (v_i - g)(v_i - g)^T``."""
    cent = corners.mean(axis=1)
    w = np.asarray(weight, dtype=np.float64)

    def range_sum(a):
        a = a[order]
        cs = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        return cs[end] - cs[start]

    total = np.maximum(range_sum(w), TINY)
    c = range_sum(w[:, None] * cent) / total[:, None]
    rel = corners - cent[:, None, :]
    own = np.einsum("tix,tiy->txy", rel, rel) * (w / 12.0)[:, None, None]
    outer = w[:, None, None] * np.einsum("tx,ty->txy", cent, cent)
    cov = (range_sum(own + outer) / total[:, None, None]) - np.einsum("kx,ky->kxy", c, c)
    cov = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    var, axes = np.linalg.eigh(cov)
    spread = np.transpose(axes * np.sqrt(np.maximum(3.0 * var, 0.0))[:, None, :], (0, 2, 1))
    return np.concatenate([c[:, None, :] + spread, c[:, None, :] - spread], axis=1)


def table_excess(tree: Tree, normals, weight) -> np.ndarray:
    """(K,) the most each node's projected table of ``weight`` may overstate its shown area
    ``sum_j w_j max(n_j . u, 0)`` in any direction ``u``: for a unit normal,
    ``sum_a max(u_a n_a, 0) - max(n . u, 0) <= (|n|_1^2 - 1) / 2`` (0 for axis-aligned
    normals, 0.28 for a wall turned by 17 degrees), summed over the node with ``w_j``."""
    n1 = np.abs(np.asarray(normals, dtype=np.float64)).sum(axis=1)
    e = np.asarray(weight, dtype=np.float64).ravel() * np.maximum(n1 * n1 - 1.0, 0.0) / 2.0
    cs = np.concatenate([[0.0], np.cumsum(e[tree.order])])
    return cs[tree.end] - cs[tree.start]
