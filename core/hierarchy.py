"""A cluster hierarchy over patches and a lightcut-style gather cut (issue 7 groundwork).

Hierarchical radiosity with clustering (Hanrahan, Salzman & Aupperle 1991; Smits, Arvo &
Greenberg 1994) needs, for a receiving point, the *cut* of a cluster tree at which each node's
contribution is known well enough, so that a gather touches a few hundred nodes instead of
every patch. This module builds the tree and computes that cut; it is not yet used by
``core.bake`` (the dense path still is).

Measured against the dense exact gather (``tests/core/test_hierarchy.py``, hall scenes of
17,554 and 15,776 patches, 24 floor points, eps = 0.03): at worst 0.06 % error with 351 and 274
nodes per point (2 % of the patches).

Tree (built level by level, :func:`build_tree`): plane groups (coplanar patches of one
object) stay whole as long as possible: nodes holding several groups are split between groups
(the median group by group centroid along the centroids' longest axis), a node of one group
is split at its median patch. Each node stores its area,
area-weighted centroid, the radius of a sphere about that centroid holding all its corners,
and its *projected-area table* ``P[k, +/-] = sum_j A_j max(+/- n_jk, 0)``: the area the node
shows towards a direction ``w`` is ``sum_j A_j max(n_j . w, 0) <= sum_k P[k, sign(w_k)] |w_k|``,
with equality when the normals are axis-aligned (walls, boxes) and for a single plane.

Estimate of a node's factor at a point x (normal n), d = |c - x|, u = (c - x) / d:

    F(x, B) ~ max(n . u, 0) * Proj_B(-u) / (pi d^2)

which is exact up to O((R / d)^2) for a plane group (the first-order terms vanish about the
area centroid). Cut (as in Lightcuts, Walter et al. 2005): a node is accepted when its error
estimate ``kappa (R / d)^2 F W`` is at most ``eps`` times the point's current total estimate
``sum F W`` over its cut (W: the node's area-weighted mean radiosity); otherwise it is split.
Leaves that still fail (the near field, d < 1.5 R) are returned for exact evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tree", "Weighted", "build_tree", "weight_table", "node_estimate", "gather_cut",
           "CutGatherer", "cut_gather"]

KAPPA = 4.0  # second-order error constant of the centre kernel (measured on planar groups)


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

    def __len__(self) -> int:
        return len(self.start)

    @property
    def is_leaf(self) -> np.ndarray:
        return self.left < 0


def build_tree(corners, normals, area, group) -> Tree:
    """Build the tree (one patch per leaf); ``group`` is a plane-group id per patch.

    Built level by level (every node of one depth at once). A node holding several plane
    groups is split between groups, keeping each whole: the groups ordered by their area
    centroids along the longest axis of those centroids' bounding box, the cut before the
    group of rank ``G // 2`` (never at an end). A node of one group is split at its median
    patch along the longest axis of its corners' bounding box. Ties (equal centroids) go by
    patch index. Nodes are numbered breadth-first, so children have larger ids than parents.

    Measured (``bench/hierarchy_gather.py --tree``): 1.1 s at 116,168 patches, 11 s at
    996,168 (about 5 s of it the sigma points' 3 x 3 eigendecompositions), peak RSS 2.1 GB.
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
                      for a in range(3)], axis=1) / np.maximum(garea, 1e-300)[:, None]
    # rank[a, j]: patch j's place in the order (group centroid, group, patch centroid, j)
    # along axis a
    rank = np.empty((3, m), dtype=np.int64)
    for a in range(3):
        rank[a, np.lexsort((cent[:, a], ginv, gcent[ginv, a]))] = np.arange(m)
    cmin, cmax = corners.min(axis=1), corners.max(axis=1)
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
    pa = area[order]
    pn = normals[order]
    pc = cent[order]

    def range_sum(values):
        cs = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
        return cs[end] - cs[start]

    node_area = range_sum(pa)
    centre = range_sum(pa[:, None] * pc) / np.maximum(node_area, 1e-300)[:, None]
    proj = np.stack([range_sum(pa[:, None] * np.maximum(pn, 0.0)),
                     range_sum(pa[:, None] * np.maximum(-pn, 0.0))], axis=-1)
    pg = ginv[order]
    inner = np.concatenate([[0.0], np.cumsum(np.r_[False, pg[1:] != pg[:-1]])])
    planar = (inner[end] - inner[start + 1]) == 0 if m else np.zeros(K, bool)
    radius = np.zeros(K)
    leaves = np.flatnonzero(left < 0)
    lc = corners[order[start[leaves]]] if m else np.zeros((len(leaves), 3, 3))
    radius[leaves] = np.sqrt(((lc - centre[leaves][:, None, :]) ** 2).sum(axis=2).max(axis=1))
    for k in reversed(levels):
        cl, cr = left[k], right[k]
        radius[k] = np.maximum(
            np.sqrt(((centre[cl] - centre[k]) ** 2).sum(axis=1)) + radius[cl],
            np.sqrt(((centre[cr] - centre[k]) ** 2).sum(axis=1)) + radius[cr])
    sigma = _sigma_points(corners, area, order, start, end)
    return Tree(order, start, end, left, right, node_area, centre, radius, proj, planar, sigma)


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

    total = np.maximum(range_sum(w), 1e-300)
    c = range_sum(w[:, None] * cent) / total[:, None]
    rel = corners - cent[:, None, :]
    own = np.einsum("tix,tiy->txy", rel, rel) * (w / 12.0)[:, None, None]
    outer = w[:, None, None] * np.einsum("tx,ty->txy", cent, cent)
    cov = (range_sum(own + outer) / total[:, None, None]) - np.einsum("kx,ky->kxy", c, c)
    cov = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    var, axes = np.linalg.eigh(cov)
    spread = np.transpose(axes * np.sqrt(np.maximum(3.0 * var, 0.0))[:, None, :], (0, 2, 1))
    return np.concatenate([c[:, None, :] + spread, c[:, None, :] - spread], axis=1)


@dataclass
class Weighted:
    """What a gather of one patch field needs per node: its projected table and the sigma
    points of its weighted distribution (:func:`weight_table`)."""

    table: np.ndarray
    sigma: np.ndarray


def weight_table(tree: Tree, corners, normals, area, values) -> Weighted:
    """Projected table of ``values`` per node: ``T[k, a, 0] = sum_j A_j v_j max(n_ja, 0)``
    (``[..., 1]`` for -n), so ``node_estimate(..., table=T)`` estimates ``sum_j F_j v_j``.
    With ``values = 1`` this is ``tree.proj``; with the patch radiosity it gives irradiance
    estimates that stay right when the radiosity varies inside a node (an emitter panel next to
    a dark ceiling)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    pa = (np.asarray(area, dtype=np.float64) * v)[tree.order]
    pn = np.asarray(normals, dtype=np.float64)[tree.order]

    def range_sum(a):
        cs = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        return cs[tree.end] - cs[tree.start]

    table = np.stack([range_sum(pa[:, None] * np.maximum(pn, 0.0)),
                      range_sum(pa[:, None] * np.maximum(-pn, 0.0))], axis=-1)
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    # the sigma points follow where the values are (an emitter panel inside a dark node),
    # with a little of the area so a node of zero values keeps sensible points
    w = np.asarray(area, dtype=np.float64) * (v + 1e-9 * max(float(v.max(initial=0.0)), 1e-300))
    return Weighted(table, _sigma_points(corners, w, tree.order, tree.start, tree.end))


def _kernel(sig, P, x, n):
    """The kernel ``cos_x shown(-u) / (pi r^2)`` averaged over sigma points ``sig``
    (p, ..., Q, 3) of tables ``P`` (p, ..., 3, 2), at points ``x`` / normals ``n`` (p, 3).

    With ``v = s - x`` and ``P = Pavg +- Pdiff``: ``shown(-u) = (Pavg . |v| - Pdiff . v) / |v|``
    and ``cos_x = max(n . v, 0) / |v|``, so a sigma point adds
    ``max(n . v, 0) (Pavg . |v| - Pdiff . v) / (pi |v|^4)`` (no square root)."""
    xs = x.reshape((len(x),) + (1,) * (sig.ndim - 2) + (3,))
    vs = sig - xs
    ds2 = np.einsum("...k,...k->...", vs, vs)
    np.maximum(ds2, 1e-150, out=ds2)
    nv = np.einsum("p...k,pk->p...", vs, n)
    np.maximum(nv, 0.0, out=nv)
    Pavg = (P[..., 0] + P[..., 1])[..., None, :]  # twice the mean; halved below
    Pdiff = (P[..., 0] - P[..., 1])[..., None, :]
    sh = np.einsum("...k,...k->...", np.abs(vs), Pavg)
    sh -= np.einsum("...k,...k->...", vs, Pdiff)
    ds2 *= ds2
    nv *= sh
    nv /= ds2
    return nv.sum(axis=-1) / (2.0 * np.pi * sig.shape[-2])


def _geometry(tree: Tree, nodes, x, n, F, total_shown):
    """``(ok, err)`` of :func:`node_estimate`: ``ok`` False where the node is behind the
    point (its estimate must be 0); ``err`` the error estimate of the estimate ``F``."""
    v = tree.centre[nodes] - x
    d = np.sqrt(np.maximum(np.einsum("pk,pk->p", v, v), 1e-300))
    R = tree.radius[nodes]
    above = np.einsum("pk,pk->p", n, v)  # height of the centre over x's tangent plane
    Pa = tree.proj[nodes]  # the area table: a plane group's unit normal, whatever the table
    normal = (Pa[:, :, 0] - Pa[:, :, 1]) / np.maximum(tree.area[nodes], 1e-300)[:, None]
    h = -np.einsum("pk,pk->p", normal, v)  # height of x over a plane group's plane
    planar = tree.planar[nodes]
    behind = (above <= -R) | (planar & (h <= 0.0))
    rough = (np.abs(above) < R) | (planar & (h < R))
    # (d - R) may vanish in the near field: those pairs get err = inf below anyway
    upper = total_shown / (np.pi * np.maximum(d - R, 1e-150) ** 2)
    err = np.where(rough, upper, KAPPA * np.minimum(R / d, 1e3) ** 3 * F)  # (d -> 0: near field)
    err = np.where(d > 1.5 * R, err, np.inf)
    err = np.where(behind, 0.0, err)
    return ~behind, err


def node_estimate(tree: Tree, nodes, x, n, table=None):
    """Centre-kernel estimates of ``nodes`` at points ``x`` (normals ``n``): the form factor,
    or with ``table`` (:func:`weight_table`) the factor-weighted sum of its values.

    Returns
    -------
    F : (p,) float
        The estimate (exactly 0 where the node is wholly behind the point's tangent plane, or
        a plane group the point is behind).
    err : (p,) float
        An estimate of ``|F_true - F|``: ``KAPPA (R / d)^3 F`` where the kernel is smooth over
        the node, else (the node's sphere crosses the point's tangent plane or, for a plane
        group, the point is within R of its plane) the factor's upper bound
        ``shown / (pi (d - R)^2)``; ``inf`` in the near field (``d <= 1.5 R``).
    """
    F = _kernel((tree.sigma if table is None else table.sigma)[nodes],
                (tree.proj if table is None else table.table)[nodes], x, n)
    ok, err = _geometry(tree, nodes, x, n, F,
                        (tree.proj if table is None else table.table)[nodes].sum(axis=(1, 2)))
    F = np.where(ok, F, 0.0)
    return F, err


def gather_cut(tree: Tree, x, n, table, eps: float = 0.01, max_pairs: int = 50_000_000):
    """The gather cut of every point (see the module docstring).

    Parameters
    ----------
    tree : Tree
    x, n : (s, 3) float
        Points and unit normals.
    table : Weighted
        :func:`weight_table` of the patch radiosity (luminance): what the cut must resolve.
    eps : float
        Each accepted node's estimated error is at most ``eps`` times its point's total.

    Returns
    -------
    (point, node, H) for the accepted nodes, ``H`` the estimate of ``sum_j F_j B_j`` over
    the node, and (point, leaf) for the near-field leaves (to be evaluated exactly).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    s = len(x)
    p = np.arange(s)
    k = np.zeros(s, dtype=np.int64)
    acc_p, acc_k, acc_f, near_p, near_k = [], [], [], [], []
    accepted_total = np.zeros(s)
    while len(p):
        if len(p) > max_pairs:
            raise MemoryError(f"the gather cut needs more than {max_pairs} point-node pairs")
        contrib, err = node_estimate(tree, k, x[p], n[p], table)
        finite = np.isfinite(err)
        # the point's total: what it accepted so far plus its frontier's estimates
        total = accepted_total + np.bincount(p, weights=np.where(finite, contrib, 0.0),
                                             minlength=s)
        zero = finite & (err == 0.0) & (contrib == 0.0)  # behind: exactly nothing
        keep = finite & (err <= eps * total[p])
        acc = keep & ~zero
        acc_p.append(p[acc])
        acc_k.append(k[acc])
        acc_f.append(contrib[acc])
        accepted_total += np.bincount(p[acc], weights=contrib[acc], minlength=s)
        split = ~keep
        leaf = tree.is_leaf[k]
        near = split & leaf
        near_p.append(p[near])
        near_k.append(k[near])
        go = split & ~leaf
        p = np.concatenate([p[go], p[go]])
        k = np.concatenate([tree.left[k[go]], tree.right[k[go]]])
    cat = np.concatenate
    return (cat(acc_p), cat(acc_k), cat(acc_f)), (cat(near_p), cat(near_k))


class CutGatherer:
    """The shadowed gather through the cut for one source radiosity ``src``, called many times.

    The weight tables (luminance, each channel) and the leaf cumulative weights are built once
    here; :meth:`gather` then costs only the cuts and the rays, so a bake can call it per
    object and per refinement level with the same source radiosity.

    Parameters
    ----------
    tree : Tree
        Over the source patches ``corners`` / ``normals`` / ``area``.
    src : (m, c) float
        Radiosity of each patch per channel, >= 0.
    eps : float
        The cut's relative error bound (:func:`gather_cut`).
    """

    def __init__(self, tree: Tree, corners, normals, area, src, eps: float = 0.03):
        self.tree = tree
        self.corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
        self.normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        area = np.asarray(area, dtype=np.float64).ravel()
        # (a solved radiosity may dip below 0 by its residual: negative weights would break
        # the tables and the sampling)
        self.src = np.maximum(np.asarray(src, dtype=np.float64), 0.0)
        self.eps = eps
        lum = self.src.sum(axis=1)
        self.t_lum = weight_table(tree, self.corners, self.normals, area, lum)
        self.t_ch = [weight_table(tree, self.corners, self.normals, area, self.src[:, c])
                     for c in range(self.src.shape[1])]
        self.cw = np.concatenate([[0.0], np.cumsum((area * lum)[tree.order])])
        # every channel's sigma points and table side by side: one kernel pass for all
        self.sig_ch = np.stack([t.sigma for t in self.t_ch], axis=1)  # (K, C, 6, 3)
        self.tab_ch = np.stack([t.table for t in self.t_ch], axis=1)  # (K, C, 3, 2)

    def gather(self, points, point_normals, tracer, offset: float, rays: int,
               rng: np.random.Generator, refine_factor: int = 4, chunk: int = 2048,
               check=None):
        """``(H, stats)`` at the points, as :func:`cut_gather`; ``check()`` (if given) is
        called once per chunk of points, e.g. to raise on cancellation."""
        from .formfactor import point_triangle_factor
        from .gather import point_in_triangles, r2_sequence

        tree, corners, normals, src, cw = self.tree, self.corners, self.normals, self.src, self.cw
        t_lum, eps = self.t_lum, self.eps
        C = src.shape[1]
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pn = np.asarray(point_normals, dtype=np.float64).reshape(-1, 3)
        H = np.zeros((len(pts), C))
        stats = {"rays": 0, "entries": 0}
        for s0 in range(0, len(pts), chunk):
            if check is not None:
                check()
            x, n = pts[s0 : s0 + chunk], pn[s0 : s0 + chunk]
            c = len(x)
            (ap, ak, _), (np_, nk) = gather_cut(tree, x, n, t_lum, eps)
            # entries: accepted nodes and near leaves, with per-channel values h and patch ranges
            # (accepted nodes are never behind their point: no mask needed)
            h_nodes = np.empty((len(ak), C))
            for b0 in range(0, len(ak), 65536):
                sl = slice(b0, b0 + 65536)
                k = ak[sl]
                h_nodes[sl] = _kernel(self.sig_ch[k], self.tab_ch[k], x[ap[sl]], n[ap[sl]])
            leaf = tree.order[tree.start[nk]]
            F_near = point_triangle_factor(x[np_], n[np_], corners[leaf])
            h = np.concatenate([h_nodes, F_near[:, None] * src[leaf]])
            ep = np.concatenate([ap, np_])
            lo = np.concatenate([tree.start[ak], tree.start[nk]])
            hi = np.concatenate([tree.end[ak], tree.end[nk]])
            w = h.sum(axis=1)
            stats["entries"] += len(ep)
            H_unocc = np.stack([np.bincount(ep, weights=h[:, ch], minlength=c)
                                for ch in range(C)], axis=1)
            vis_w = np.zeros((c, C))
            all_w = np.zeros((c, C))
            order = np.argsort(ep, kind="stable")
            ep, h, lo, hi, w = ep[order], h[order], lo[order], hi[order], w[order]
            count = np.bincount(ep, minlength=c)
            first = np.concatenate([[0], np.cumsum(count)[:-1]])
            total = np.bincount(ep, weights=w, minlength=c)
            # a per-point normalised CDF in one flat array, each point shifted into [2p, 2p + 1]
            cdf = np.cumsum(w)
            cdf -= np.repeat(np.concatenate([[0.0], np.cumsum(total)[:-1]]), count)
            # (points whose total is 0 keep their rounding residue out of the array: divided
            # by 1e-300 it would break the order every later point's search relies on)
            tot_e = np.repeat(total, count)
            cdf = np.clip(np.divide(cdf, tot_e, out=np.zeros_like(cdf), where=tot_e > 0),
                          0.0, 1.0) + 2.0 * ep
            todo = np.flatnonzero(total > 0)
            n_rays = rays
            for _pass in range(2):
                if len(todo) == 0:
                    break
                R = n_rays
                point_of = np.repeat(todo, R)
                u = (np.tile(np.arange(R), len(todo)) + rng.random()) / R
                e = np.searchsorted(cdf, u + 2.0 * point_of, side="right")
                e = np.clip(e, first[point_of], first[point_of] + count[point_of] - 1)
                # a patch of the entry, proportional to A B, then a point on it
                v = rng.random(len(e))
                target = cw[lo[e]] + v * (cw[hi[e]] - cw[lo[e]])
                pos = np.clip(np.searchsorted(cw, target, side="right") - 1, lo[e], hi[e] - 1)
                j = tree.order[pos]
                uv = (r2_sequence(R) + rng.random(2)) % 1.0
                y = point_in_triangles(corners[j], np.tile(uv, (len(todo), 1)))
                xo = x[point_of] + n[point_of] * offset
                yo = y + normals[j] * offset
                # a segment carries light when it leaves the front of both ends: points on
                # patches of the node facing away from x (the far side of a box) would read
                # as blocked and darken the estimate
                seg = y - x[point_of]
                valid = (np.einsum("ij,ij->i", seg, n[point_of]) > 0) & (
                    np.einsum("ij,ij->i", seg, normals[j]) < 0)
                blocked = np.zeros(len(e), dtype=bool)
                if valid.any():
                    blocked[valid] = tracer.segments_occluded(xo[valid], yo[valid], offset)
                stats["rays"] += int(valid.sum())
                wr = h[e] / np.maximum(w[e], 1e-300)[:, None] * valid[:, None]
                for ch in range(C):
                    all_w[:, ch] += np.bincount(point_of, weights=wr[:, ch], minlength=c)
                    vis_w[:, ch] += np.bincount(point_of, weights=wr[:, ch] * ~blocked, minlength=c)
                seen = np.bincount(point_of, weights=valid & ~blocked, minlength=c)
                cast = np.bincount(point_of, weights=valid, minlength=c)
                todo = np.flatnonzero((seen > 0) & (seen < cast)) if refine_factor > 1 else []
                n_rays = rays * refine_factor
            frac = np.divide(vis_w, all_w, out=np.ones_like(vis_w), where=all_w > 0)
            H[s0 : s0 + c] = H_unocc * frac
        return H, stats


def cut_gather(tree: Tree, corners, normals, area, src, points, point_normals, tracer,
               offset: float, rays: int, rng: np.random.Generator, eps: float = 0.03,
               refine_factor: int = 4, chunk: int = 2048):
    """Irradiance ``H(x) = sum_j F(x, j) V(x, j) B_j`` at points, gathered through the cut.

    ``CutGatherer(tree, corners, normals, area, src, eps).gather(...)`` for one call; a bake
    gathering the same ``src`` many times keeps the :class:`CutGatherer` (its tables).

    The unoccluded part comes from the cut of :func:`gather_cut` (node estimates per channel,
    exact contour integrals for the near-field leaves). Visibility: ``rays`` shadow rays per
    point, spread over the point's cut entries by systematic sampling proportional to their
    estimates; a ray to a node goes to one of its patches chosen proportionally to
    ``A_j * sum_c B_jc`` and to a uniform point on it. Each channel is the unoccluded
    irradiance times the visible share of that channel's ray weights (the ratio estimator of
    ``core.gather``: exact where everything is visible or hidden); points whose rays disagree
    get ``refine_factor * rays`` more.

    Parameters
    ----------
    tree : Tree
        Over the source patches ``corners`` / ``normals`` / ``area``.
    src : (m, c) float
        Radiosity of each patch per channel, >= 0.
    points, point_normals : (s, 3) float
    tracer : Tracer
    offset : float
    rays : int
    rng : numpy.random.Generator

    Returns
    -------
    H : (s, c) float
    stats : dict
        ``rays`` cast and ``entries`` (cut nodes and leaves per point, summed).

    Measured (``bench/hierarchy_gather.py TRIANGLES 3000 --reference``: 3,000 floor points,
    64 rays, against a 1024-ray dense gather): mean error 2.56 % / 2.78 % (5,966 / 116,168
    patches) against the dense 64-ray gather's 2.11 % / 2.14 %, bias -0.60 % / -0.68 %
    against -0.03 %. Time: 2.9 s against the dense 1.7 s at 5,966 patches, 6.9 s against
    13.6 s at 116,168, of which the tables (:class:`CutGatherer`, once per ``src``) take
    2.6 s; the gather itself about 0.9 ms per point at 6k patches and 1.4 ms at 116k (was 1.35
    and 1.95 ms before the kernel without square roots and the one pass over all channels),
    about half of it the cut's numpy rounds, a third the per-channel estimates of the accepted
    nodes. The next step is one cut per texel cluster (Lightcuts' reconstruction cuts),
    dividing the per-point cost by the cluster size.
    """
    return CutGatherer(tree, corners, normals, area, src, eps).gather(
        points, point_normals, tracer, offset, rays, rng, refine_factor, chunk)
