"""A cluster hierarchy over patches and a lightcut-style gather cut.

Hierarchical radiosity with clustering (Hanrahan, Salzman & Aupperle 1991; Smits, Arvo &
Greenberg 1994) needs, for a receiving point, the *cut* of a cluster tree at which each node's
contribution is known well enough, so that a gather touches a few hundred nodes instead of
every patch. This module builds the tree (which ``core.hr`` links) and gathers the texels'
indirect light through cuts of it (:class:`CutGatherer`, used by ``core.bake`` with the
hierarchical solver).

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
with equality when the normals are axis-aligned (walls, boxes). Tilted normals (terrain,
roofs, ramps) it overstates: by 31 % for a single normal 37 degrees off an axis seen 17
degrees off the other way, +2.6 % on average and +37 % at the 99th percentile of truck_town's
texels (unoccluded, against the exact sum). The gather therefore brackets the shown area
between that bound and a lower one (the weighted normal sum's ``max(-Pdiff . w, 0)``, or the
bound minus the node's :func:`table_excess`), takes the middle and counts the bracket's half
width in the error; a plane node takes its exact cosine.

Estimate of a node's factor at a point x (normal n), d = |c - x|, u = (c - x) / d:

    F(x, B) ~ max(n . u, 0) * Proj_B(-u) / (pi d^2)

which is exact up to O((R / d)^2) for a plane group (the first-order terms vanish about the
area centroid); the estimate used averages the kernel over 6 sigma points of the node's
radiosity-weighted area. Cut (as in Lightcuts, Walter et al. 2005): a node is accepted when its
error estimate is at most ``eps`` times the point's current total estimate over its cut,
otherwise it is split. The estimate is ``KAPPA (R / d)^3 F``, or, where the node's sphere
reaches across the point's tangent plane, the factor's bound with the cosine limited by the
sphere's highest point over that plane; either way plus the half width of the shown area's
bracket. Leaves that still fail (the near field, d < 1.5 R) are
returned for exact evaluation.

Texel groups (Lightcuts' reconstruction cuts, in the spirit of irradiance caching): coplanar
texels within a cube of a few texel spacings share one cut of the far field, accepted only when
the bound also holds for a linear fit across the group's disc (``KLIN (r / d)^2 F``). That cut
is evaluated at the disc's centre and at 3 points of its rim and fitted per point by a plane
plus a radial quadratic term (a convex kernel's plain linear fit would overstate every node
alike: +0.36 % at 8-texel groups, +0.01 % with the quadratic term); the nodes too close for
the group (no larger than its disc) are cut per point. Shadow rays stay per point: to the
group's far entries, drawn by their estimates at the centre and weighted by the point's own
estimate of the drawn entry, and to the point's own entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tree", "Weighted", "build_tree", "weight_table", "node_estimate", "gather_cut",
           "CutGatherer", "cut_gather", "group_points", "nearest_distance"]

KAPPA = 4.0  # second-order error constant of the centre kernel (measured on planar groups)
#: Error constant of a linear interpolation of a node's kernel across a disc of radius r at
#: distance d: the kernel falls as 1 / d^2, whose second derivative is 6 / d^2 times it, and a
#: linear fit through a circle's points misses half of that times r^2.
KLIN = 3.0
#: A point's second pass of shadow rays (``refine_factor`` times as many) is cast where its
#: first pass's rays disagree and their standard error (binomial, of the visible share of its
#: gathered light) exceeds this share of ``eps`` times the point's whole light (gathered plus
#: ``base``): a sunlit texel whose bounce light is a tenth of its light needs no second pass
#: for a partly hidden sky of sources
REFINE_SE_SHARE = 1.0 / 3.0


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
    lo, hi = np.zeros((K, 3)), np.zeros((K, 3))
    if m:
        lo[leaves], hi[leaves] = cmin[order[start[leaves]]], cmax[order[start[leaves]]]
    for k in reversed(levels):
        cl, cr = left[k], right[k]
        radius[k] = np.maximum(
            np.sqrt(((centre[cl] - centre[k]) ** 2).sum(axis=1)) + radius[cl],
            np.sqrt(((centre[cr] - centre[k]) ** 2).sum(axis=1)) + radius[cr])
        lo[k], hi[k] = np.minimum(lo[cl], lo[cr]), np.maximum(hi[cl], hi[cr])
    sigma = _sigma_points(corners, area, order, start, end)
    return Tree(order, start, end, left, right, node_area, centre, radius, proj, planar, sigma,
                lo, hi)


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
    """What a gather of one patch field needs per node: its projected table, the sigma
    points of its weighted distribution and how much its table may overstate the shown
    area in any direction (:func:`weight_table`)."""

    table: np.ndarray
    sigma: np.ndarray
    excess: np.ndarray


def table_excess(tree: Tree, normals, weight) -> np.ndarray:
    """(K,) the most each node's projected table of ``weight`` may overstate its shown area
    ``sum_j w_j max(n_j . u, 0)`` in any direction ``u``: for a unit normal,
    ``sum_a max(u_a n_a, 0) - max(n . u, 0) <= (|n|_1^2 - 1) / 2`` (0 for axis-aligned
    normals, 0.28 for a wall turned by 17 degrees), summed over the node with ``w_j``."""
    n1 = np.abs(np.asarray(normals, dtype=np.float64)).sum(axis=1)
    e = np.asarray(weight, dtype=np.float64).ravel() * np.maximum(n1 * n1 - 1.0, 0.0) / 2.0
    cs = np.concatenate([[0.0], np.cumsum(e[tree.order])])
    return cs[tree.end] - cs[tree.start]


def _table(tree: Tree, normals, area, values) -> np.ndarray:
    """(K, 3, 2) projected table of ``values`` per node (:func:`weight_table`)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    pa = (np.asarray(area, dtype=np.float64) * v)[tree.order]
    pn = np.asarray(normals, dtype=np.float64)[tree.order]

    def range_sum(a):
        cs = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        return cs[tree.end] - cs[tree.start]

    return np.stack([range_sum(pa[:, None] * np.maximum(pn, 0.0)),
                     range_sum(pa[:, None] * np.maximum(-pn, 0.0))], axis=-1)


def weight_table(tree: Tree, corners, normals, area, values) -> Weighted:
    """Projected table of ``values`` per node: ``T[k, a, 0] = sum_j A_j v_j max(n_ja, 0)``
    (``[..., 1]`` for -n), so ``node_estimate(..., table=T)`` estimates ``sum_j F_j v_j``.
    With ``values = 1`` this is ``tree.proj``; with the patch radiosity it gives irradiance
    estimates that stay right when the radiosity varies inside a node (an emitter panel next to
    a dark ceiling)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    table = _table(tree, normals, area, v)
    excess = table_excess(tree, normals, np.asarray(area, dtype=np.float64) * v)
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    # the sigma points follow where the values are (an emitter panel inside a dark node),
    # with a little of the area so a node of zero values keeps sensible points
    w = np.asarray(area, dtype=np.float64) * (v + 1e-9 * max(float(v.max(initial=0.0)), 1e-300))
    return Weighted(table, _sigma_points(corners, w, tree.order, tree.start, tree.end), excess)


def _kernel(sig, P, x, n, planar=None, excess=None):
    """The kernel ``cos_x shown(-u) / (pi r^2)`` averaged over sigma points ``sig``
    (p, ..., Q, 3) of tables ``P`` (p, ..., 3, 2), at points ``x`` / normals ``n`` (p, 3).
    Returns ``(F, G)``: the estimate and the half width of its bracket.

    With ``v = s - x`` and ``P = Pavg +- Pdiff`` (``Pdiff`` is the node's weighted normal
    sum), the table's ``shown_T(-u) = (Pavg . |v| - Pdiff . v) / (2 |v|)`` is an upper bound
    of the shown area ``sum_j w_j max(-n_j . u, 0)``: exact for axis-aligned normals, it
    overstates a tilted one (31 % for a normal 37 degrees off an axis seen 17 degrees off the
    other way) by at most the node's ``excess`` (:func:`table_excess`). The shown area is at
    least ``shown_L = max(-Pdiff . u, 0, shown_T - excess)`` (``-Pdiff . u`` is exact when
    every patch faces the point). The estimate takes the middle of the two and ``G`` is half
    their difference, each times ``cos_x / (pi r^2)``, ``cos_x = max(n . v, 0) / |v|``. Where
    ``planar`` (p, ...) is True the node is one plane: ``-Pdiff . u`` is exact, ``G`` 0.
    ``excess`` None: 0 (the table exact, as for the area table of axis-aligned scenes)."""
    xs = x.reshape((len(x),) + (1,) * (sig.ndim - 2) + (3,))
    vs = sig - xs
    ds2 = np.einsum("...k,...k->...", vs, vs)
    np.maximum(ds2, 1e-150, out=ds2)
    nv = np.einsum("p...k,pk->p...", vs, n)
    np.maximum(nv, 0.0, out=nv)
    high, low, _ = _shown_bounds(vs, P, ds2, planar, excess)
    ds2 *= ds2
    nv /= ds2
    scale = 1.0 / (4.0 * np.pi * sig.shape[-2])
    F = np.einsum("...s,...s->...", nv, high + low) * scale
    G = np.einsum("...s,...s->...", nv, high - low) * scale
    return F, G


def _shown_bounds(vs, P, ds2, planar, excess):
    """Twice ``|v|`` times the upper and lower bounds of :func:`_kernel`'s shown area at
    each sigma point and the table's value: ``(high, low, table)``, shaped as ``vs``
    without its last axis."""
    Pavg = (P[..., 0] + P[..., 1])[..., None, :]
    Pdiff = (P[..., 0] - P[..., 1])[..., None, :]
    low = np.einsum("...k,...k->...", vs, Pdiff)
    high = np.einsum("...k,...k->...", np.abs(vs), Pavg)
    high -= low
    low *= -2.0
    np.maximum(low, 0.0, out=low)
    table = high
    if excess is None:  # (the table taken as exact for a cluster)
        low = high if planar is None else np.where(planar[..., None], low, high)
    else:
        np.maximum(low, high - 2.0 * excess[..., None] * np.sqrt(ds2), out=low)
    if planar is not None and planar.any():
        high = np.where(planar[..., None], low, high)
    return high, low, table


def _geometry(tree: Tree, nodes, x, n, F, total_shown, pad=0.0, bracket=0.0):
    """``(ok, err)`` of :func:`node_estimate`: ``ok`` False where the node is behind the
    point (its estimate must be 0); ``err`` the error estimate of the estimate ``F``.

    ``pad`` (per pair, or 0) is the radius of a disc of coplanar points about ``x`` that the
    estimate must serve (a group of texels, :meth:`CutGatherer.gather`): the node must be
    behind, or clear of the near field, for all of them, and ``err`` adds the error of a linear
    interpolation of the kernel across the disc, ``KLIN (pad / d)^2 F``. ``bracket`` (per pair, or
    0): the half width of the estimate's bracket for the node's shown area (:func:`_kernel`),
    added to ``err``."""
    v = tree.centre[nodes] - x
    d = np.sqrt(np.maximum(np.einsum("pk,pk->p", v, v), 1e-300))
    R = tree.radius[nodes]
    # the lowest and highest point of the node's bounding box over x's tangent plane (tighter
    # than its sphere: boxes standing on the floor do not reach below the floor's plane)
    lo, hi = tree.lo[nodes], tree.hi[nodes]
    mid = np.einsum("pk,pk->p", n, 0.5 * (lo + hi) - x)
    spread = np.einsum("pk,pk->p", np.abs(n), 0.5 * (hi - lo))
    low, high = mid - spread, mid + spread
    tol = 1e-9 * R
    Pa = tree.proj[nodes]  # the area table: a plane group's unit normal, whatever the table
    normal = (Pa[:, :, 0] - Pa[:, :, 1]) / np.maximum(tree.area[nodes], 1e-300)[:, None]
    h = -np.einsum("pk,pk->p", normal, v)  # height of x over a plane group's plane
    planar = tree.planar[nodes]
    # (the points of a disc share the tangent plane, so ``above`` is theirs too; their
    # heights over a plane group's plane differ from ``h`` by at most ``pad``)
    behind = (high <= tol) | (planar & (h + pad <= 0.0))
    rough = (low < -tol) | (planar & (h < R + pad))
    # (d - R) may vanish in the near field: those pairs get err = inf below anyway. A node
    # straddling the point's horizon shows itself at a cosine of at most high / (d - R) (its
    # highest point over the tangent plane, seen from the nearest distance): far objects
    # standing on the receiver's plane are bounded by their low elevation, not by the whole
    # hemisphere
    gap = np.maximum(d - R - pad, 1e-150)
    cos_max = np.clip(high / gap, 0.0, 1.0)
    upper = total_shown * cos_max / (np.pi * gap**2)
    smooth = (KAPPA * np.minimum(R / d, 1e3) ** 3 + KLIN * np.minimum(pad / d, 1e3) ** 2) * F
    smooth += bracket
    err = np.where(rough, upper, smooth)
    err = np.where(d > 1.5 * (R + pad), err, np.inf)  # (d -> 0: the near field)
    err = np.where(behind, 0.0, err)
    return ~behind, err


def node_estimate(tree: Tree, nodes, x, n, table=None, pad=0.0):
    """Centre-kernel estimates of ``nodes`` at points ``x`` (normals ``n``): the form factor,
    or with ``table`` (:func:`weight_table`) the factor-weighted sum of its values.

    Returns
    -------
    F : (p,) float
        The estimate (exactly 0 where the node is wholly behind the point's tangent plane, or
        a plane group the point is behind).
    err : (p,) float
        An estimate of ``|F_true - F|``: ``KAPPA (R / d)^3 F`` plus the half width of the
        bracket of a cluster's shown area (:func:`_kernel`) where the kernel is smooth over
        the node, else (the node's sphere crosses the point's tangent plane or, for a plane
        group, the point is within R of its plane) the factor's upper bound
        ``shown / (pi (d - R)^2)``; ``inf`` in the near field (``d <= 1.5 R``).
    """
    F, bracket = _kernel((tree.sigma if table is None else table.sigma)[nodes],
                         (tree.proj if table is None else table.table)[nodes], x, n,
                         tree.planar[nodes], None if table is None else table.excess[nodes])
    ok, err = _geometry(tree, nodes, x, n, F,
                        (tree.proj if table is None else table.table)[nodes].sum(axis=(1, 2)),
                        pad, bracket)
    F = np.where(ok, F, 0.0)
    return F, err


def gather_cut(tree: Tree, x, n, table, eps: float = 0.01, max_pairs: int = 50_000_000,
               pad=None, start=None, base=None):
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
    pad : (s,) float, optional
        Each "point" stands for a disc of coplanar points of this radius about it (a group of
        texels): a node is accepted only when its estimate, interpolated linearly across the
        disc, meets the bound for all of them (:func:`_geometry`), and a failing node no
        larger than the disc is left for the disc's points instead of split.
    start : (p, k) int arrays, optional
        The starting frontier of (point, node) pairs; by default every point at the root.
    base : (s,) float, optional
        Irradiance each point has already accounted for elsewhere: it adds to the total the
        criterion is relative to.

    Returns
    -------
    (point, node, H) for the accepted nodes, ``H`` the estimate of ``sum_j F_j B_j`` over
    the node, and (point, node) for the nodes left over: near-field leaves (to be evaluated
    exactly) and, with ``pad``, the nodes left for the disc's points.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    s = len(x)
    if start is None:
        p = np.arange(s)
        k = np.zeros(s, dtype=np.int64)
    else:
        p, k = (np.asarray(a, dtype=np.int64) for a in start)
    pad = np.zeros(s) if pad is None else np.asarray(pad, dtype=np.float64)
    none = np.zeros(0, dtype=np.int64)
    acc_p, acc_k, acc_f, near_p, near_k = [none], [none], [np.zeros(0)], [none], [none]
    accepted_total = np.zeros(s) if base is None else np.asarray(base, dtype=np.float64).copy()
    while len(p):
        if len(p) > max_pairs:
            raise MemoryError(f"the gather cut needs more than {max_pairs} point-node pairs")
        contrib, err = node_estimate(tree, k, x[p], n[p], table, pad[p])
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
        left = tree.is_leaf[k] | (tree.radius[k] <= pad[p])
        near = split & left
        near_p.append(p[near])
        near_k.append(k[near])
        go = split & ~left
        p = np.concatenate([p[go], p[go]])
        k = np.concatenate([tree.left[k[go]], tree.right[k[go]]])
    cat = np.concatenate
    return (cat(acc_p), cat(acc_k), cat(acc_f)), (cat(near_p), cat(near_k))


def _kernel_channels(sig, P, x, n, P_lum, excess, planar):
    """:func:`_kernel`'s estimate of several tables at once, with one set of sigma points:
    ``sig`` (p, Q, 3), tables ``P`` (p, C, 3, 2), points ``x`` / normals ``n`` (p, 3);
    returns (p, C). ``P_lum`` (p, 3, 2), ``excess`` and ``planar`` (p,): the luminance's
    table and its :func:`_kernel` bounds, whose estimate over the table's (the middle of the
    bracket over its top) scales every channel.

    The table's kernel is linear in the table, so the sigma points' geometry is reduced to two
    moments first: ``sum_s w_s |v_s|`` and ``sum_s w_s v_s`` with
    ``w_s = max(n . v_s, 0) / |v_s|^4``."""
    vs = sig - x[:, None, :]
    ds2 = np.einsum("psk,psk->ps", vs, vs)
    np.maximum(ds2, 1e-150, out=ds2)
    w = np.einsum("psk,pk->ps", vs, n)
    np.maximum(w, 0.0, out=w)
    high, low, table = _shown_bounds(vs, P_lum, ds2, planar, excess)
    ds2 *= ds2
    w /= ds2
    top = np.einsum("ps,ps->p", w, table)
    mid = np.einsum("ps,ps->p", w, high + low)
    ratio = np.divide(mid, 2.0 * top, out=np.ones_like(top), where=top > 0)
    m_abs = np.einsum("ps,psk->pk", w, np.abs(vs))
    m_vec = np.einsum("ps,psk->pk", w, vs)
    out = np.einsum("pk,pck->pc", m_abs, P[..., 0] + P[..., 1])
    out -= np.einsum("pk,pck->pc", m_vec, P[..., 0] - P[..., 1])
    return out * (ratio / (2.0 * np.pi * sig.shape[1]))[:, None]


def nearest_distance(x) -> np.ndarray:
    """(s,) distance of each point (s, 3) to its nearest other point (inf when alone)."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    if len(x) < 2:
        return np.full(len(x), np.inf)
    d, _ = cKDTree(x).query(x, k=2)
    return d[:, 1]


def group_points(x, n, extent) -> np.ndarray:
    """Labels of groups of coplanar points within cubes of edge ``extent`` (a scalar, or one
    per point, rounded up to a power of 2 so points of one cube agree): the same normal (to
    1e-3) and plane offset (to 1e-3 of the cube). Points of extent <= 0 stay alone."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    s = len(x)
    ext = np.broadcast_to(np.asarray(extent, dtype=np.float64), (s,))
    alone = ~(np.isfinite(ext) & (ext > 0))
    if s == 0 or alone.all():
        return np.arange(s)
    level = np.where(alone, 0, np.ceil(np.log2(np.where(alone, 1.0, ext)))).astype(np.int64)
    cube = np.ldexp(1.0, level)
    tag = np.zeros(s, dtype=np.int64)
    tag[alone] = 1 + np.arange(int(alone.sum()))  # each its own group
    key = np.column_stack([
        tag,
        level,
        np.round(n * 1e3),
        np.round(np.einsum("pk,pk->p", n, x) / (1e-3 * cube)),
        np.floor(x / cube[:, None]),
    ]).astype(np.int64)
    key[alone, 1:] = 0
    _, label = np.unique(key, axis=0, return_inverse=True)
    return label.ravel()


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
        self.cw = np.concatenate([[0.0], np.cumsum((area * lum)[tree.order])])
        # every channel's table beside the luminance's sigma points: one kernel pass gives all
        # channels (an accepted node's kernel hardly varies over it, so where in the node the
        # sigma points sit matters to second order only)
        self.tab_ch = np.stack([_table(tree, self.normals, area, self.src[:, c])
                                for c in range(self.src.shape[1])], axis=1)  # (K, C, 3, 2)

    def _channels(self, nodes, x, n):
        """(p, C) estimates of ``sum_j F_j B_jc`` over ``nodes`` at points ``x`` / ``n``."""
        out = np.empty((len(nodes), self.src.shape[1]))
        for b0 in range(0, len(nodes), 65536):
            sl = slice(b0, b0 + 65536)
            k = nodes[sl]
            out[sl] = _kernel_channels(self.t_lum.sigma[k], self.tab_ch[k], x[sl], n[sl],
                                       self.t_lum.table[k], self.t_lum.excess[k],
                                       self.tree.planar[k])
        return out

    def gather(self, points, point_normals, tracer, offset: float, rays: int,
               rng: np.random.Generator, refine_factor: int = 4, chunk: int = 1024,
               check=None, group_extent=0.0, threads: int = 1, group_normals=None,
               base=None):
        """``(H, stats)`` at the points, as :func:`cut_gather`; ``check(fraction)`` (if given)
        is called once per chunk of points with the share of the points done (progress; it
        may raise to cancel). Chunks of 1,024 points: 2,048 took 6-10 s each on truck_town
        (the progress then stood still that long).

        ``group_normals`` (s, 3): the surfaces' geometric normals, which decide the groups'
        planes where ``point_normals`` are shading normals (smooth shading varies them).

        The chunks (whole groups, about ``chunk`` points) run on ``threads`` threads (numpy
        and Embree release the GIL for most of their work), each with its own random stream
        drawn from ``rng`` beforehand: the result does not depend on ``threads``.

        ``group_extent > 0`` (a scalar or one per point) gathers the far field once per group
        of coplanar points within cubes of that edge (:func:`group_points`; a few texels): the
        group's cut, with the
        bound holding across the group's disc, is evaluated at 3 points of the disc and
        interpolated linearly to each point; only the nodes too close for that are cut per
        point. Shadow rays stay per point.

        ``base`` (s,) float, optional: the light each point gets otherwise (direct light, the
        sky; summed over the channels, as the luminance of ``src``). The cut's bound and the
        second pass of rays (:data:`REFINE_SE_SHARE`) are relative to the point's whole light,
        so a point lit mostly otherwise gathers coarser. None: 0 (relative to the gathered
        light alone)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pn = np.asarray(point_normals, dtype=np.float64).reshape(-1, 3)
        base = (np.zeros(len(pts)) if base is None
                else np.maximum(np.asarray(base, dtype=np.float64).ravel(), 0.0))
        C = self.src.shape[1]
        H = np.zeros((len(pts), C))
        stats = {"rays": 0, "entries": 0, "groups": 0}
        # (groups are coplanar by the geometric normals when the points shade with others)
        gn = pn if group_normals is None else np.asarray(group_normals,
                                                         dtype=np.float64).reshape(-1, 3)
        label = group_points(pts, gn, group_extent)
        order = np.argsort(label, kind="stable")
        n_groups = int(label.max()) + 1 if len(label) else 0
        gstart = np.concatenate([[0], np.cumsum(np.bincount(label, minlength=n_groups))])
        # whole groups, about ``chunk`` points each
        bounds, g0 = [], 0
        while g0 < n_groups:
            g1 = max(g0 + 1, int(np.searchsorted(gstart, gstart[g0] + chunk, side="right")) - 1)
            g1 = min(g1, n_groups)
            bounds.append((g0, g1))
            g0 = g1
        seeds = rng.integers(0, 2**63, size=len(bounds))

        def work(c):
            g0, g1 = bounds[c]
            idx = order[gstart[g0] : gstart[g1]]
            st = {"rays": 0, "entries": 0, "groups": 0}
            vals = self._gather_chunk(pts[idx], pn[idx], label[idx] - g0, base[idx], tracer,
                                      offset, rays, np.random.default_rng(seeds[c]),
                                      refine_factor, st)
            return idx, vals, st

        def take(res):
            idx, vals, st = res
            H[idx] = vals
            for k in stats:
                stats[k] += st[k]

        done = 0
        if check is not None:
            check(0.0)
        if threads <= 1 or len(bounds) <= 1:
            for c in range(len(bounds)):
                take(work(c))
                done += gstart[bounds[c][1]] - gstart[bounds[c][0]]
                if check is not None:
                    check(done / max(len(pts), 1))
            return H, stats
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(int(threads))
        try:
            # (at most 2 chunks per thread in flight: a cancel stops within a few chunks)
            pending = [pool.submit(work, c) for c in range(min(len(bounds), 2 * threads))]
            nxt = len(pending)
            for c in range(len(bounds)):
                take(pending[c].result())
                pending[c] = None
                if nxt < len(bounds):
                    pending.append(pool.submit(work, nxt))
                    nxt += 1
                done += gstart[bounds[c][1]] - gstart[bounds[c][0]]
                if check is not None:
                    check(done / max(len(pts), 1))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return H, stats

    def _gather_chunk(self, x, n, gl, base, tracer, offset, rays, rng, refine_factor, stats):
        """The gather of one chunk of points ``x`` / ``n`` sorted by their group ``gl``, with
        the light ``base`` they get otherwise."""
        from .formfactor import point_triangle_factor

        tree, corners, src = self.tree, self.corners, self.src
        C = src.shape[1]
        c = len(x)
        G = int(gl.max()) + 1
        cnt = np.bincount(gl, minlength=G)
        first_pt = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        cg = np.stack([np.bincount(gl, weights=x[:, a], minlength=G) for a in range(3)], 1)
        cg /= cnt[:, None]
        ng = np.stack([np.bincount(gl, weights=n[:, a], minlength=G) for a in range(3)], 1)
        ng /= np.maximum(np.linalg.norm(ng, axis=1), 1e-300)[:, None]
        rg = np.zeros(G)
        np.maximum.at(rg, gl, np.linalg.norm(x - cg[gl], axis=1))
        rg[cnt == 1] = 0.0
        stats["groups"] += G

        # -- the far field per group: its cut, evaluated at the disc's centre and 3 points of
        # its rim and fitted by a plane plus a radial quadratic term --
        # (a group's cut holds for each of its points: relative to the least lit one's base)
        bg = np.full(G, np.inf)
        np.minimum.at(bg, gl, base)
        (fg, fk, _), (hg, hk) = gather_cut(tree, cg, ng, self.t_lum, self.eps, pad=rg, base=bg)
        e1, e2 = _tangents(ng)
        disc = rg > 0
        na = np.where(disc, 4, 1)[fg]
        ent = np.repeat(np.arange(len(fk)), na)
        # anchor 3 is the centre (a single point's only one); 0, 1, 2 on the rim
        j = np.arange(len(ent)) - np.repeat(np.cumsum(na) - na, na) + 3 * (na == 1)[ent]
        theta = 2.0 * np.pi * j / 3.0
        g_of = fg[ent]
        rim = rg[g_of] * (j < 3)
        xa = cg[g_of] + rim[:, None] * (np.cos(theta)[:, None] * e1[g_of]
                                        + np.sin(theta)[:, None] * e2[g_of])
        ha = self._channels(fk[ent], xa, ng[g_of])
        at_centre = j == 3
        h_far = np.zeros((len(fk), C))
        h_far[ent[at_centre]] = ha[at_centre]
        slot = g_of * 4 + j
        Hs = np.stack([np.bincount(slot, weights=ha[:, ch], minlength=4 * G)
                       for ch in range(C)], axis=1).reshape(G, 4, C)
        # with rim values v_k = f0 + b . (cos, sin)_k + c: b = 2/3 sum_k v_k (cos, sin)_k and
        # c = mean_k v_k - f0 (the isotropic curvature; a convex kernel's linear fit would
        # overstate every node of the disc alike)
        ang = 2.0 * np.pi * np.arange(3) / 3.0
        f0 = Hs[:, 3]
        curv = np.where(disc[:, None], Hs[:, :3].mean(axis=1) - f0, 0.0)
        rim3 = Hs[:, :3] * disc[:, None, None]
        beta_s = (2.0 / 3.0) * np.einsum("gjc,j->gc", rim3, np.cos(ang))
        beta_t = (2.0 / 3.0) * np.einsum("gjc,j->gc", rim3, np.sin(ang))
        dx = x - cg[gl]
        inv = np.divide(1.0, rg, out=np.zeros(G), where=disc)[gl]
        s_ = np.einsum("pk,pk->p", dx, e1[gl]) * inv
        t_ = np.einsum("pk,pk->p", dx, e2[gl]) * inv
        H_far = np.maximum(f0[gl] + beta_s[gl] * s_[:, None] + beta_t[gl] * t_[:, None]
                           + curv[gl] * (s_ * s_ + t_ * t_)[:, None], 0.0)

        # -- the rest per point: the nodes left by the group's cut, for each of its points --
        rep = cnt[hg]
        hp = np.repeat(first_pt[hg], rep) + (np.arange(rep.sum())
                                             - np.repeat(np.cumsum(rep) - rep, rep))
        (ap, ak, _), (np_, nk) = gather_cut(tree, x, n, self.t_lum, self.eps,
                                            start=(hp, np.repeat(hk, rep)),
                                            base=H_far.sum(axis=1) + base)
        leaf = tree.order[tree.start[nk]]
        F_near = point_triangle_factor(x[np_], n[np_], corners[leaf])
        h_pt = np.concatenate([self._channels(ak, x[ap], n[ap]), F_near[:, None] * src[leaf]])
        e_pt = np.concatenate([ap, np_])
        k_pt = np.concatenate([ak, nk])
        stats["entries"] += len(fk) + len(e_pt)
        H_near = np.stack([np.bincount(e_pt, weights=h_pt[:, ch], minlength=c)
                           for ch in range(C)], axis=1)

        # -- shadow rays per point, to the far entries of its group and to its own --
        sets = [_RaySet(fg, fk, h_far, tree, G, shared=cnt > 1),
                _RaySet(e_pt, k_pt, h_pt, tree, c)]
        key = [gl, np.arange(c)]
        wf, wn = H_far.sum(axis=1), H_near.sum(axis=1)
        share = np.divide(wf, wf + wn, out=np.zeros(c), where=wf + wn > 0)
        vis_w = [np.zeros((c, C)), np.zeros((c, C))]
        all_w = [np.zeros((c, C)), np.zeros((c, C))]
        todo = np.flatnonzero(wf + wn > 0)
        n_rays = rays
        for _pass in range(2):
            if len(todo) == 0:
                break
            r_far = np.where(wf[todo] > 0, np.clip(np.rint(n_rays * share[todo]), 1, n_rays), 0)
            r_near = np.where(wn[todo] > 0, np.maximum(n_rays - r_far, 1), 0)
            seen = np.zeros(c)
            cast = np.zeros(c)
            for si, r in enumerate((r_far, r_near)):
                r = r.astype(np.int64)
                owner = np.repeat(todo, r)
                if len(owner) == 0:
                    continue
                jj = np.arange(len(owner)) - np.repeat(np.cumsum(r) - r, r)
                u = (jj + rng.random()) / np.repeat(r, r)
                wr, valid, blocked = self._cast(sets[si], key[si][owner], u, jj, x[owner],
                                                n[owner], tracer, offset, rng, stats)
                for ch in range(C):
                    all_w[si][:, ch] += np.bincount(owner, weights=wr[:, ch], minlength=c)
                    vis_w[si][:, ch] += np.bincount(owner, weights=wr[:, ch] * ~blocked,
                                                    minlength=c)
                seen += np.bincount(owner, weights=valid & ~blocked, minlength=c)
                cast += np.bincount(owner, weights=valid, minlength=c)
            if refine_factor <= 1 or _pass:
                break
            # the second pass where the rays disagree and their standard error matters
            f = np.divide(seen, cast, out=np.ones(c), where=cast > 0)
            se = (wf + wn) * np.sqrt(f * (1.0 - f) / np.maximum(cast, 1.0))
            whole = (wf + wn) * f + base
            todo = np.flatnonzero((seen > 0) & (seen < cast)
                                  & (se > REFINE_SE_SHARE * self.eps * whole))
            n_rays = rays * refine_factor
        frac = [np.divide(v, a, out=np.ones_like(v), where=a > 0)
                for v, a in zip(vis_w, all_w, strict=True)]
        return H_far * frac[0] + H_near * frac[1]

    def _cast(self, rs, key, u, jj, x, n, tracer, offset, rng, stats):
        """Shadow rays from points ``x`` (normals ``n``) to entries of ray set ``rs`` drawn by
        systematic sampling ``u`` of the CDF of their owner ``key``: an entry by its
        estimate, one of its patches by ``A_j B_j``, a point on it by the R-sequence ``jj``.
        Returns the rays' ratio weights (valid only), validity and blocking."""
        from .gather import point_in_triangles, r2_sequence

        tree, corners, normals, cw = self.tree, self.corners, self.normals, self.cw
        e = np.searchsorted(rs.cdf, u + 2.0 * key, side="right")
        e = np.clip(e, rs.first[key], rs.first[key] + rs.count[key] - 1)
        v = rng.random(len(e))
        lo, hi = rs.lo[e], rs.hi[e]
        target = cw[lo] + v * (cw[hi] - cw[lo])
        pos = np.clip(np.searchsorted(cw, target, side="right") - 1, lo, hi - 1)
        j = tree.order[pos]
        uv = (r2_sequence(int(jj.max()) + 1)[jj] + rng.random(2)) % 1.0
        y = point_in_triangles(corners[j], uv)
        # a segment carries light when it leaves the front of both ends: points on patches of
        # the node facing away from x (the far side of a box) would read as blocked and
        # darken the estimate
        seg = y - x
        valid = (np.einsum("ij,ij->i", seg, n) > 0) & (np.einsum("ij,ij->i", seg, normals[j]) < 0)
        blocked = np.zeros(len(e), dtype=bool)
        if valid.any():
            blocked[valid] = tracer.segments_occluded(
                x[valid] + n[valid] * offset, y[valid] + normals[j[valid]] * offset, offset)
        stats["rays"] += int(valid.sum())
        # the ray's weight: the entry's estimate at this point over its sampling weight (a
        # group's far entries are sampled by their estimates at the group's disc, but each
        # point's visible share must weight them as that point sees them)
        h = rs.h[e]
        if rs.shared is not None:
            sh = np.flatnonzero(rs.shared[key])
            h[sh] = self._channels(rs.node[e[sh]], x[sh], n[sh])
        wr = h / np.maximum(rs.w[e], 1e-300)[:, None] * valid[:, None]
        return wr, valid, blocked


class _RaySet:
    """Entries ``(owner, node, h)`` sorted by owner, with each owner's normalised CDF of the
    entries' luminance in one flat array (owner ``o`` shifted into ``[2 o, 2 o + 1]``)."""

    def __init__(self, owner, node, h, tree: Tree, n_owners: int, shared=None):
        # (n_owners,) bool, optional: owners that are groups of several points, whose own
        # estimates differ from the entries' ``h``
        self.shared = shared
        order = np.argsort(owner, kind="stable")
        owner, self.node, self.h = owner[order], node[order], h[order]
        node = self.node
        self.lo, self.hi = tree.start[node], tree.end[node]
        self.w = self.h.sum(axis=1)
        self.count = np.bincount(owner, minlength=n_owners)
        self.first = np.concatenate([[0], np.cumsum(self.count)[:-1]])
        total = np.bincount(owner, weights=self.w, minlength=n_owners)
        cdf = np.cumsum(self.w)
        cdf -= np.repeat(np.concatenate([[0.0], np.cumsum(total)[:-1]]), self.count)
        # (owners whose total is 0 keep their rounding residue out of the array: divided by
        # 1e-300 it would break the order every later owner's search relies on)
        tot_e = np.repeat(total, self.count)
        self.cdf = np.clip(np.divide(cdf, tot_e, out=np.zeros_like(cdf), where=tot_e > 0),
                           0.0, 1.0) + 2.0 * owner


def _tangents(n):
    """Two unit vectors spanning the plane normal to each unit ``n`` (p, 3)."""
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.maximum(np.linalg.norm(e1, axis=1), 1e-300)[:, None]
    return e1, np.cross(n, e1)


def cut_gather(tree: Tree, corners, normals, area, src, points, point_normals, tracer,
               offset: float, rays: int, rng: np.random.Generator, eps: float = 0.03,
               refine_factor: int = 4, chunk: int = 2048, group_extent: float = 0.0):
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

    Measured on this code (``tests/core/test_hierarchy.py``, 1k-triangle hall, floor lattice
    at 0.1 m): unoccluded against the exact sum over every patch, mean 0.07 % (at most
    0.24 %) per point and 0.12 % (at most 0.57 %) with 0.4 m groups, whose cuts hold 9x fewer
    entries; with shadows against a 1024-ray gather, 1.66 / 1.76 % per point and
    1.75 / 1.69 % grouped (64 rays, two seeds). At 996,168 triangles (999k patches, 1,000
    random surface points, no groups): 260 entries and 1.1 ms per point (1,087 entries and
    4.6 ms before the horizon tests used the nodes' bounding boxes); the tables take 7 s.
    """
    return CutGatherer(tree, corners, normals, area, src, eps).gather(
        points, point_normals, tracer, offset, rays, rng, refine_factor, chunk,
        group_extent=group_extent)
