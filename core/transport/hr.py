"""Hierarchical radiosity with clustering: links between nodes of a cluster tree.

The dense path stores a form factor for every pair of patches (N^2 memory and work). Here the
interaction between two groups of patches far enough apart, or dim enough, is one *link*
between two nodes of the cluster tree (:func:`core.transport.hierarchy.build_tree`), as in Hanrahan,
Salzman & Aupperle (1991) with the clusters of Smits, Arvo & Greenberg (1994) and Sillion
(1995). A link is refined (replaced by the links of the larger node's children) while its
estimated error ``B x F`` exceeds the tolerance, while its visibility is partial and its
transport large (shadow boundaries), and where the nodes' bounding spheres come too close
(near field). Two leaves that still fail get an exact link: the patch pair's contour-integral
factor (:func:`core.transport.formfactor.pair_factors`) times its ray-traced visibility. A leaf and
a
plane node small against its distance get a polygon link instead of one exact link per patch
of the node (the point-to-polygon factor at the node's sigma points), near pairs whose
rigorous bound meets the tolerance are links where they are, and nodes of at most
``LinkSettings.min_area`` (Hanrahan's A_eps) are not split by the error test.

Transport kernel of a link between nodes ``p`` and ``q`` (centres ``d`` apart, ``u`` the unit
vector from ``p`` to ``q``, visibility ``V``): the power patch ``i`` of ``p`` gathers from patch
``j`` of ``q`` is

    K_ij = V / (pi d^2) * A_i k_i(u) * A_j k_j(-u) * B_j

with ``k_i(u) = max(n_i . u, 0)`` when the node is one plane group (exact) and
``k_i(u) = sum_a |u_a| max(sign(u_a) n_ia, 0)`` (the projected-area table, exact for
axis-aligned normals, an upper bound otherwise) for a cluster of several groups. The same
link serves both directions with the same ``V / (pi d^2)``, so the leaf operator ``K`` is
symmetric: ``(diag(A / rho) - K) B = A E / rho`` stays SPD and :func:`core.transport.solve.solve`
runs
conjugate gradients on it matrix-free. Push-pull in 7 channels: the pull sums ``A_j B_j`` times
the leaf's basis ``[1, max(n_x, 0), max(-n_x, 0), ...]`` over each node by prefix sums in leaf
order; the links move them into the receivers' channels; the push adds every node's channels
to its leaves by a difference array (O(N + links) per product, no Python loop).

Error criterion, per direction: the largest irradiance the link brings to a patch of the
receiver is ``H = V / (pi d^2) k_p S_q`` (``S_q`` the source's kernel-weighted power); its
error is estimated as ``(KAPPA ((R_p + R_q) / d)^2 + xi_p + xi_q) H`` (``xi``: how much a
cluster's table may overstate its tilted normals, 0 for plane nodes and axis-aligned
clusters) and must be at most ``eps * H_ref``, ``H_ref`` the scene's area-mean radiosity.
A pair reaching across a plane node's plane (a box standing on the floor, seen from the floor)
may have any kernel up to its bound, so there the error is that bound: the irradiance with the
receiving plane's cosine at most (the source's height over the plane) / (the nearest distance).
Far and low pairs pass it; the others are split. Leaf pairs that only reach across each
other's planes while well apart get the centre kernel of their parts in front of each other.
Accepted node links get the unscented kernel (the average over the two nodes' 6 x 6
sigma-point pairs). Refinement runs twice: once with
an estimate of the radiosity before the solve (exitance, first bounce of the lights and an
ambient term), then again with the solved radiosity, re-splitting the links that fail with
it (Hanrahan's iteration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix

from ..model.chunks import STEP_BLOCK, TRACE_BLOCK
from ..model.numeric import TINY
from .hierarchy import Tree, table_excess
from .hr_leaves import KAPPA, LeafLinks
from .hr_operator import CHANNELS, HierarchicalOperator
from .hr_refine import REFINE_CHUNK, LinkRefinement, Pairs

__all__ = ["LinkSettings", "build_operator", "link_allowance"]

# link_allowance's range: a patch's received light may err by ALLOW_MIN .. ALLOW_MAX times
# the links' eps (1: a closed room of albedo 0.5)
ALLOW_MIN = 0.02
ALLOW_MAX = 10.0


@dataclass
class LinkSettings:
    """Tolerances of the link refinement.

    eps : float
        A link's estimated irradiance error must be at most ``eps`` times the scene's mean
        radiosity.
    theta : float
        Largest ``(R_p + R_q) / d`` of a node link (bounding spheres this far apart at least).
    vis_rays, vis_refine_rays : int
        Rays per link; links whose rays disagree get ``vis_refine_rays`` more.
    vis_eps : float
        A partly visible link is split (shadow boundary) while its irradiance exceeds
        ``vis_eps`` times the mean radiosity.
    min_area : float
        Hanrahan's ``A_eps``: a node of at most this area is not split by the error test
        (0: only leaves stop); two such nodes that fail it are linked where they are
        (``small`` in the stats), while two in each other's near field are still split;
        the bake passes the area of one texel of its finest lightmap, below which the texel
        gather, which takes every texel's light from the patches itself, resolves nothing
        more of them.
    budget_bytes : int
        Memory of the links (as the operator will hold them at its peak, see
        ``NODE_LINK_BYTES``); when the refinement could pass it, it stops refining: the
        remaining pairs are linked where they are (``forced_links``) and the error bound is
        stated for the others.
    """

    eps: float = 0.005
    theta: float = 0.6
    vis_rays: int = 4
    vis_refine_rays: int = 12
    vis_eps: float = 0.01
    min_area: float = 0.0
    budget_bytes: int = 4 * 1024**3
    threads: int = 2


def node_normals(tree: Tree) -> np.ndarray:
    P = tree.proj
    return (P[:, :, 0] - P[:, :, 1]) / np.maximum(tree.area, TINY)[:, None]


def _leaf_basis(normals, area, order) -> np.ndarray:
    n = np.asarray(normals, dtype=np.float64)[order]
    a = np.asarray(area, dtype=np.float64)[order]
    b = np.empty((len(order), CHANNELS))
    b[:, 0] = 1.0
    for ax in range(3):
        b[:, 1 + 2 * ax] = np.maximum(n[:, ax], 0.0)
        b[:, 2 + 2 * ax] = np.maximum(-n[:, ax], 0.0)
    return b * a[:, None]


def _kernel_terms(planar, normal, u):
    """Channels (L, 3) and coefficients (L, 3) of ``k(u)`` at nodes (see the module doc)."""
    L = len(u)
    ch = np.zeros((L, 3), dtype=np.int64)
    co = np.zeros((L, 3))
    cos = np.maximum(np.einsum("lk,lk->l", normal, u), 0.0)
    for a in range(3):
        ch[:, a] = np.where(planar, 0, 1 + 2 * a + (u[:, a] < 0))
        co[:, a] = np.where(planar, 0.0, np.abs(u[:, a]))
    co[:, 0] = np.where(planar, cos, co[:, 0])
    return ch, co


class _Builder(LinkRefinement, LeafLinks):
    """The link refinement (see the module docstring); state between the two passes."""

    def __init__(self, tree, corners, normals, area, tracer, offset, rng, settings, check,
                 allowance=None):
        self.t = tree
        self.corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
        self.normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        self.area = np.asarray(area, dtype=np.float64).ravel()
        self.tracer = tracer
        self.offset = float(offset)
        self.rng = rng
        self.s = settings
        self.check = check or (lambda f: None)
        self.nn = node_normals(tree)
        # nodes that are not split: leaves, and nodes of at most ``min_area``
        self.terminal = tree.is_leaf | (tree.area <= settings.min_area)
        # per node, its patches' allowance as their light's errors come back on average: a
        # pair's error may be ``eps`` times the smaller of its two nodes' (build_operator)
        self.allow = (np.ones(len(tree.area)) if allowance is None
                      else node_allowance(tree, self.area, allowance))
        self.basis = _leaf_basis(self.normals, self.area, tree.order)
        lo = tree.centre - tree.radius[:, None]
        self.size = float(np.linalg.norm(tree.centre[0] + tree.radius[0] - lo[0])) or 1.0
        self.plane_tol = 1e-7 * self.size
        self.cw = np.concatenate([[0.0], np.cumsum(self.area[tree.order])])
        # the patches in leaf order (a node's points are drawn from its contiguous range)
        self.corners_lo = self.corners[tree.order]
        self.normals_lo = self.normals[tree.order]
        # how far a cluster's projected-area table may overstate a patch's cosine
        # (hierarchy.table_excess), area-weighted per node; plane nodes use their cosine
        self.xi = np.where(tree.planar, 0.0, table_excess(tree, self.normals, self.area)
                           / np.maximum(tree.area, TINY))
        # accepted node links (undirected) and exact leaf links
        self.P = np.zeros(0, np.int32)
        self.Q = np.zeros(0, np.int32)
        self.V = np.zeros(0)
        self.F = np.zeros(0, dtype=bool)  # links made where they were by the memory budget
        self.X = np.zeros(0, dtype=bool)  # polygon links (a leaf and a plane node, _polygon)
        self.G = np.zeros(0)  # a link's kernel once the operator has computed it (NaN before)
        self.EI, self.EJ, self.EC = [], [], []
        self.n_exact = 0
        self._made = []  # links of the refinement running, per chunk (see RefineChunk.links)
        self._batch = []  # the chunks being refined
        self.stats = {"rays": 0, "rounds": 0, "candidates": 0, "forced": 0, "split_visibility": 0,
                      "split_error": 0, "split_near": 0, "resplit": 0,
                      "polygon": 0, "small": 0}
        self.worst = 0.0
        self.progress = 0.0
        self.bytes = 0.0  # memory of the links made (``NODE_LINK_BYTES``)
        self.forcing = False  # the budget stopped the refinement
        self.h_ref = 0.0  # the mean radiosity of the refinement running
        self._chunk_span = (0.0, 0.0)  # progress range of the chunk being refined
        self._expected = 1.0  # candidates the refinement running is expected to take

    # -- node tables -------------------------------------------------------------------------
    def tables(self, lum):
        """Per node, the 7 channels of ``sum A_j B_j basis_j`` for a luminance ``lum`` (m,)."""
        t = self.t
        leaf = self.basis * np.asarray(lum, dtype=np.float64)[t.order][:, None]
        cs = np.concatenate([np.zeros((1, CHANNELS)), np.cumsum(leaf, axis=0)])
        return cs[t.end] - cs[t.start]

    def assess(self, table, pr):
        """Largest unoccluded irradiance either direction of the pairs ``pr`` brings, the
        separation ``(R_P + R_Q) / d``, which pairs reach across a plane node's plane
        (``strad``) and the estimated error (:meth:`link_error`)."""
        h, sep = self.irradiance(table, pr)
        strad = pr.straddles(self.plane_tol)
        return h, sep, strad, self.link_error(table, pr, h, sep, strad)

    def irradiance(self, table, pr):
        """Largest irradiance each direction of the pairs ``pr`` brings, unoccluded, and the
        separation ``(R_P + R_Q) / d``. A receiving plane node's patches take its cosine, a
        cluster's at most 1; a source sends its kernel-weighted power (the plane's cosine
        times its power, or the cluster's projected-area table)."""
        u = pr.u
        sep = (pr.rP + pr.rQ) / pr.d
        # (the centre kernel is good enough to decide; accepted links get the unscented one)
        g = 1.0 / (np.pi * np.maximum(pr.d2, (pr.rP + pr.rQ) ** 2))
        cP = np.maximum(np.einsum("lk,lk->l", pr.nP, u), 0.0)
        cQ = np.maximum(-np.einsum("lk,lk->l", pr.nQ, u), 0.0)
        TP, TQ = table[pr.P], table[pr.Q]
        pos, neg = np.maximum(u, 0.0), np.maximum(-u, 0.0)
        src_P = np.where(pr.plP, cP * TP[:, 0], np.einsum("lk,lk->l", pos, TP[:, 1::2])
                         + np.einsum("lk,lk->l", neg, TP[:, 2::2]))
        src_Q = np.where(pr.plQ, cQ * TQ[:, 0], np.einsum("lk,lk->l", neg, TQ[:, 1::2])
                         + np.einsum("lk,lk->l", pos, TQ[:, 2::2]))
        h_pq = g * np.where(pr.plP, cP, 1.0) * src_Q
        h_qp = g * np.where(pr.plQ, cQ, 1.0) * src_P
        return np.maximum(h_pq, h_qp), sep

    def _shown(self, nodes, w):
        """Projected area of nodes towards unit directions ``w`` (..., L, 3) per unit area:
        the plane's cosine, or a cluster's projected-area table."""
        t = self.t
        cos = np.maximum(np.einsum("lk,...lk->...l", self.nn[nodes], w), 0.0)
        P = t.proj[nodes] / np.maximum(t.area[nodes], TINY)[:, None, None]
        tab = (np.einsum("...lk,lk->...l", np.maximum(w, 0.0), P[:, :, 0])
               + np.einsum("...lk,lk->...l", np.maximum(-w, 0.0), P[:, :, 1]))
        return np.where(t.planar[nodes], cos, tab)

    def unscented(self, P, Q, u, d2):
        """Ratio of the kernel ``shown_P(w) shown_Q(-w) / r^2`` averaged over the 6 x 6 sigma
        point pairs of the two nodes to its value at their centres: the centre kernel misses
        the second-order (Jensen) term, which has one sign for every far link and would add
        up over a receiver's links; the average integrates quadratics exactly."""
        out = np.ones(len(P))
        t = self.t
        step = 65536
        for s0 in range(0, len(P), step):
            p, q = P[s0 : s0 + step], Q[s0 : s0 + step]
            a = t.sigma[p][:, :, None, :]
            b = t.sigma[q][:, None, :, :]
            v = (b - a).reshape(len(p), 36, 3).transpose(1, 0, 2)  # (36, L, 3)
            r2 = np.maximum(np.einsum("slk,slk->sl", v, v), TINY)
            w = v / np.sqrt(r2)[..., None]
            k = (self._shown(p, w) * self._shown(q, -w) / r2).mean(axis=0)
            uu = u[s0 : s0 + step]
            k0 = self._shown(p, uu) * self._shown(q, -uu) / d2[s0 : s0 + step]
            out[s0 : s0 + step] = np.divide(k, k0, out=np.ones_like(k), where=k0 > 0)
        return out

    def error(self, P, Q, h, sep):
        """Estimated irradiance error of links: the centre kernel's second-order term and
        what the clusters' tables may overstate of tilted normals."""
        return (KAPPA * sep**2 + self.xi[P] + self.xi[Q]) * h

    def link_error(self, table, pr, h, sep, strad):
        """:meth:`error`, or :meth:`_bound` where the centre kernel's error estimate does not
        hold: pairs reaching across a plane node's plane, whose kernel may be anything up to
        the bound, and near pairs (``sep > theta``). Both the kernel and the truth lie in
        ``[0, bound]``, so a pair whose bound meets the tolerance is a link however near it
        is (a dim moulding by a floor); the others are split."""
        err = self.error(pr.P, pr.Q, h, sep)
        bounded = strad | (sep > self.s.theta)
        if bounded.any():
            err[bounded] = self._bound(table, pr.take(bounded))
        return err

    def _bound(self, table, pr):
        """Upper bound of the irradiance either node of each pair brings to a patch of the
        other, while their bounding spheres are apart: a receiving plane's points see the
        source's points at a cosine of at most (their height over the plane) / (the nearest
        distance), ``(h + ext) / (d - R_P - R_Q)``; a cluster receiver at 1 (inf when the
        spheres meet)."""
        gap = pr.d - pr.rP - pr.rQ
        apart = gap > 1e-9 * pr.d
        gap = np.where(apart, gap, 1.0)
        cos_P = np.where(pr.plP, np.clip((pr.hPQ + pr.eQ) / gap, 0.0, 1.0), 1.0)
        cos_Q = np.where(pr.plQ, np.clip((pr.hQP + pr.eP) / gap, 0.0, 1.0), 1.0)
        # the largest kernel-weighted power of a source towards any direction
        TP, TQ = table[pr.P], table[pr.Q]
        max_P = np.where(pr.plP, TP[:, 0], TP[:, 1:].sum(axis=1))
        max_Q = np.where(pr.plQ, TQ[:, 0], TQ[:, 1:].sum(axis=1))
        return np.where(apart, np.maximum(max_Q * cos_P, max_P * cos_Q) / (np.pi * gap**2),
                        np.inf)

    # -- visibility --------------------------------------------------------------------------
    def _points(self, nodes, r, rng):
        """``r`` area-uniform points (and normals) per node: a patch by area, then a point."""
        t = self.t
        k = len(nodes)
        first = t.start[nodes]
        lo, hi = self.cw[first], self.cw[t.end[nodes]]
        strata = (np.arange(r)[None, :] + rng.random((k, r))) / r
        pos = np.repeat(first, r)
        # (a leaf is its one patch; the others search their patch by area, in leaf order)
        many = np.repeat(~t.is_leaf[nodes], r)
        if many.any():
            target = (lo[:, None] + strata * (hi - lo)[:, None]).ravel()[many]
            found = np.searchsorted(self.cw, target, side="right") - 1
            pos[many] = np.clip(found, pos[many], np.repeat(t.end[nodes] - 1, r)[many])
        a, b = rng.random((2, k * r))
        s = np.sqrt(a)
        W = np.stack([1.0 - s, s * (1.0 - b), s * b], axis=1)
        # (np.take and matmul: half the time of fancy indexing and einsum on these shapes)
        tri = np.take(self.corners_lo, pos, axis=0)
        return np.matmul(W[:, None, :], tri)[:, 0], np.take(self.normals_lo, pos, axis=0)

    def visibility(self, P, Q, r, ck):
        """(unblocked, valid) segment counts of ``r`` rays per pair; a segment is valid when it
        leaves the front of both ends (points drawn by, and rays counted in, chunk ``ck``)."""
        if self.tracer is None:  # unoccluded (tests of the kernel)
            return np.full(len(P), float(r)), np.full(len(P), float(r))
        unblocked = np.zeros(len(P))
        valid = np.zeros(len(P))
        step = max(1, TRACE_BLOCK // max(r, 1))
        for s0 in range(0, len(P), step):
            p, q = P[s0 : s0 + step], Q[s0 : s0 + step]
            a, na = self._points(p, r, ck.rng)
            b, nb = self._points(q, r, ck.rng)
            seg = b - a
            ok = (np.einsum("ij,ij->i", na, seg) > 0) & (np.einsum("ij,ij->i", nb, seg) < 0)
            blocked = np.ones(len(a), dtype=bool)
            if ok.any():
                blocked[ok] = self.tracer.segments_occluded(
                    a[ok] + na[ok] * self.offset, b[ok] + nb[ok] * self.offset, self.offset
                )
            ck.stats["rays"] += int(ok.sum())
            owner = np.repeat(np.arange(len(p)), r)
            valid[s0 : s0 + step] = np.bincount(owner, weights=ok, minlength=len(p))
            unblocked[s0 : s0 + step] = np.bincount(owner, weights=ok & ~blocked,
                                                    minlength=len(p))
        return unblocked, valid


    def _link_errors(self, table):
        """:meth:`link_error` of every accepted link, in blocks (the temporaries of 25M links
        at once took 6 GiB)."""
        err = np.empty(len(self.P))
        for b0 in range(0, len(self.P), REFINE_CHUNK):
            pr = Pairs(self, self.P[b0 : b0 + REFINE_CHUNK], self.Q[b0 : b0 + REFINE_CHUNK])
            err[b0 : b0 + REFINE_CHUNK] = self.assess(table, pr)[3]
        # polygon links: their own estimate (the centre kernel's does not hold so near)
        x = np.flatnonzero(self.X)
        for b0 in range(0, len(x), REFINE_CHUNK):
            k = x[b0 : b0 + REFINE_CHUNK]
            err[k] = self._polygon(self.P[k], self.Q[k], table)[2]
        return err

    def resplit(self, table, h_ref, check=None):
        """Second pass: links that fail the error test with the solved radiosity ``table``
        are removed and refined again; ``check(fraction)`` reports its progress."""
        if check is not None:
            self.check = check
        if len(self.P) == 0:
            return 0
        err = self._link_errors(table) / np.minimum(self.allow[self.P], self.allow[self.Q])
        final = self.terminal[self.P] & self.terminal[self.Q]
        bad = (err > self.s.eps * h_ref) & ~final
        n = int(bad.sum())
        if n:
            P, Q = self.P[bad], self.Q[bad]
            self.bytes -= float(self._link_bytes(P, Q, self.V[bad]).sum())
            self.P, self.Q, self.V, self.F, self.X, self.G = (
                a[~bad] for a in (self.P, self.Q, self.V, self.F, self.X, self.G))
            self.stats["resplit"] += n
            self.worst = 0.0
            # re-enter one level down: the larger node split
            t = self.t
            a, b = self._split_side(P, Q)
            self.refine(np.concatenate([t.left[a], t.right[a]]), np.concatenate([b, b]),
                        table, h_ref)
            final = self.terminal[self.P] & self.terminal[self.Q]
            err = self._link_errors(table) / np.minimum(self.allow[self.P], self.allow[self.Q])
            self.worst = float((err / h_ref)[~final & ~self.F].max(initial=0.0))
        return n

    def operator(self, area_eff, check=None) -> HierarchicalOperator:
        """The leaf operator of the links made; ``check(fraction)`` after every block of
        link kernels computed (the larger part of the time)."""
        t = self.t
        m = len(self.area)
        # the kernel of each visible link, once: it serves both directions (the unscented
        # average is symmetric in its two nodes) and both operators (the second, after the
        # re-split, computes only the new links). Built in blocks: full-length float64
        # temporaries of 25M links would pass the memory the links themselves take.
        live = np.flatnonzero(self.V > 0)
        need = live[np.isnan(self.G[live])]
        for b0 in range(0, len(need), STEP_BLOCK):
            k = need[b0 : b0 + STEP_BLOCK]
            p, q = self.P[k], self.Q[k]
            v = t.centre[q] - t.centre[p]
            d2 = np.maximum(np.einsum("lk,lk->l", v, v), TINY)
            u = v / np.sqrt(d2)[:, None]
            self.G[k] = self.V[k] * self.unscented(p, q, u, d2) / (
                np.pi * np.maximum(d2, (t.radius[p] + t.radius[q]) ** 2))
            if check is not None:
                check(min(b0 + STEP_BLOCK, len(need)) / len(need))
        # both directions in the operator's compact types: the terms of p towards u and of q
        # towards -u, swapped for the reverse copy
        n = len(live)
        P = np.empty(2 * n, np.int32)
        Q = np.empty(2 * n, np.int32)
        g = np.empty(2 * n)
        rch, sch = np.empty((2 * n, 3), np.int8), np.empty((2 * n, 3), np.int8)
        rco, sco = np.empty((2 * n, 3), np.float32), np.empty((2 * n, 3), np.float32)
        for b0 in range(0, n, STEP_BLOCK):
            k = live[b0 : b0 + STEP_BLOCK]
            fw, bw = slice(b0, b0 + len(k)), slice(n + b0, n + b0 + len(k))
            p, q = self.P[k], self.Q[k]
            P[fw], Q[fw], P[bw], Q[bw] = p, q, q, p
            g[fw] = g[bw] = self.G[k]
            v = t.centre[q] - t.centre[p]
            u = v / np.sqrt(np.maximum(np.einsum("lk,lk->l", v, v), TINY))[:, None]
            ch, co = _kernel_terms(t.planar[p], self.nn[p], u)
            rch[fw], rco[fw], sch[bw], sco[bw] = ch, co, ch, co
            ch, co = _kernel_terms(t.planar[q], self.nn[q], -u)
            sch[fw], sco[fw], rch[bw], rco[bw] = ch, co, ch, co
            # polygon links: the whole kernel is in g (channel 0 of both plane nodes)
            x = np.flatnonzero(self.X[k])
            if len(x):
                for rows in (b0 + x, n + b0 + x):
                    rch[rows], sch[rows] = 0, 0
                    rco[rows], sco[rows] = (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)
        if self.EI:
            i, j, c = (np.concatenate(a) for a in (self.EI, self.EJ, self.EC))
        else:
            i = j = np.zeros(0, np.int64)
            c = np.zeros(0)
        ex = coo_matrix((np.concatenate([c, c]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                        shape=(m, m)).tocsr()
        stats = dict(self.stats)
        stats.update(node_links=int(len(self.P)), exact_links=int(len(c)),
                     error_bound=float(self.worst), eps=float(self.s.eps),
                     forced_links=int(self.F.sum()), polygon_links=int(self.X.sum()),
                     min_area=float(self.s.min_area),
                     link_bytes_estimate=int(self.bytes),
                     budget_bytes=int(self.s.budget_bytes))
        op = HierarchicalOperator(
            tree=t, area=np.asarray(area_eff, dtype=np.float64), basis=self.basis,
            rec=P, src=Q, g=g, rch=rch, rco=rco, sch=sch, sco=sco, exact=ex, stats=stats,
        )
        # (the sparse link matrix is built at the first product, which frees the per-link
        # arrays; ``stats["bytes"]`` is filled then)
        return op


def build_operator(tree, corners, normals, area, lum, tracer, offset, rng,
                   settings: LinkSettings | None = None, check=None, allowance=None):
    """Links for a first radiosity estimate ``lum`` (m,) (luminance per patch); returns the
    builder (call ``.operator(area)``; ``.resplit(...)`` after a solve).

    ``allowance`` (m,) float, optional: per patch, how many times ``settings.eps`` an error
    of the light it receives may be (:func:`link_allowance`); a link between two nodes is
    held to the smaller of theirs, each node's from its patches' (:func:`node_allowance`).
    None: 1."""
    settings = settings or LinkSettings()
    b = _Builder(tree, corners, normals, area, tracer, offset, rng, settings, check,
                 allowance)
    table = b.tables(lum)
    h_ref = h_reference(area, lum)
    b.refine(np.array([0]), np.array([0]), table, h_ref)
    return b


def node_allowance(tree: Tree, area, allowance) -> np.ndarray:
    """(K,) per node, the allowance (m,) of its patches as one: the inverse of their
    area-weighted mean inverse. A link gives every patch of its receiver the same irradiance
    error, which comes back from each in proportion to its inverse allowance (the bounces of
    :func:`link_allowance`), so the node's patches share the error as their mean says; the
    least of them would hold every large node near the root to its darkest corner's bound
    (truck_town's top links to 0.02: more node links than without any allowance)."""
    w = np.asarray(area, dtype=np.float64)[tree.order]
    inv = w / np.asarray(allowance, dtype=np.float64).ravel()[tree.order]
    cw = np.concatenate([[0.0], np.cumsum(w)])
    ci = np.concatenate([[0.0], np.cumsum(inv)])
    num = cw[tree.end] - cw[tree.start]
    den = ci[tree.end] - ci[tree.start]
    return np.divide(num, den, out=np.ones(len(num)), where=den > 0)


def link_allowance(albedo, closure, lo: float = ALLOW_MIN, hi: float = ALLOW_MAX):
    """Per patch, the share of ``eps`` an error of its received light may be, relative to a
    closed room of albedo 0.5: ``1 / a`` clipped to ``[lo, hi]``, with ``a = rho c / (1 - rho
    c)`` the light its errors come back with (``rho`` the patch's albedo, the mean of its
    channels as the links' luminance takes it; ``c`` the share of its hemisphere that other
    surfaces cover, ``closure``).

    A link's error reaches the texels only through the radiosity of its receiver: the texels
    that see the receiver take ``rho`` of it at once, and the bounces after take it around the
    room again, about ``a`` in all where the surfaces around are alike (the furnace: ``c = 1``,
    ``a = rho / (1 - rho)``). Where the sky covers most of a patch's hemisphere (open
    ground), the surfaces seeing it are few and its errors hardly come back; in a bright
    closed room they add up over the bounces. ``lo``: the tightest allowance (albedo near 1);
    ``hi``: the loosest, measured where it stops making a difference."""
    rho = np.clip(np.asarray(albedo, dtype=np.float64), 0.0, 1.0)
    rho = rho.mean(axis=1) if rho.ndim > 1 else rho
    rc = rho * np.clip(np.asarray(closure, dtype=np.float64).ravel(), 0.0, 1.0)
    a = rc / np.maximum(1.0 - rc, TINY)
    return np.clip(np.divide(1.0, a, out=np.full_like(a, np.inf), where=a > 0), lo, hi)


def h_reference(area, lum) -> float:
    area = np.asarray(area, dtype=np.float64)
    return max(float((area * lum).sum() / max(area.sum(), TINY)), TINY)
