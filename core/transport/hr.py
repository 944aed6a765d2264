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

from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np

from ..model.numeric import TINY
from ..model.parallel import single_blas
from ..model.progress import saturating_share
from .hierarchy import Tree, table_excess
from .hr_leaves import CLIP_THETA, KAPPA, LeafLinks
from .hr_operator import CHANNELS, HierarchicalOperator

__all__ = ["LinkSettings", "build_operator", "link_allowance",
           "BYTES_PER_LINK"]

REFINE_CHUNK = 1 << 18  # candidate pairs the refinement takes at a time
# chunks refined at once, on up to ``threads`` threads: a batch waits for its slowest chunk,
# so more chunks than threads keep both cores busy (truck_town's links, 2 threads, back to
# back: one at a time 149 s, batches of 2 129-135 s, 4 106-108 s, 8 99 s)
REFINE_LANES = 8
PROGRESS_POLL = 0.5  # seconds between progress reports while a batch of chunks runs
# candidate pairs a refinement takes per patch, for its progress (truck_town's default bake:
# 364-450 in four versions of the code, 415 now; the links then took 195 s of 60k patches)
LINK_CANDIDATES_PER_PATCH = 400.0
# link_allowance's range: a patch's received light may err by ALLOW_MIN .. ALLOW_MAX times
# the links' eps (1: a closed room of albedo 0.5)
ALLOW_MIN = 0.02
ALLOW_MAX = 10.0
# Memory of the links at the operator's peak, in bytes. Every accepted node link keeps its
# nodes, visibility, flag and kernel (4 + 4 + 8 + 1 + 8); a visible one adds its two directed
# copies in the operator's types (2 x (4 + 4 + 8 + 3 + 3 + 12 + 12)) and, per direction, one
# sparse entry per pair of kernel terms (1 for two plane nodes, up to 3 x 3 for two
# clusters): 16 bytes in the COO being built plus 12 in the CSR it becomes.
NODE_LINK_BYTES = 25
VISIBLE_LINK_BYTES = 92
ENTRY_BYTES = 2 * 28
# an exact link: patch pair and factor in the builder (3 x 8), concatenated once (24), both
# directions in a COO (2 x 24) and the CSR (2 x 12)
EXACT_LINK_BYTES = 120
# the most one link can take (two visible clusters)
BYTES_PER_LINK = NODE_LINK_BYTES + VISIBLE_LINK_BYTES + 9 * ENTRY_BYTES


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


class _Pairs:
    """Geometry of node pairs ``(P, Q)``, gathered once and shared by every test of them:
    centre offset ``u`` and distance ``d``, the nodes' normals, radii and plane flags, each
    centre's height over the other's plane (``hPQ``: Q's over P's) and each node's extent
    across the other's plane (``eQ``: Q's across P's; a plane node's disc tilted against the
    plane reaches ``R sin``, a cluster ``R``; meaningless where the other is a cluster)."""

    FIELDS = ("P", "Q", "plP", "plQ", "nP", "nQ", "rP", "rQ", "d2", "d", "u", "hPQ", "hQP",
              "eP", "eQ")

    def __init__(self, b, P, Q):
        if b is None:
            return
        t = b.t
        self.P, self.Q = P, Q
        self.plP, self.plQ = t.planar[P], t.planar[Q]
        self.nP, self.nQ = b.nn[P], b.nn[Q]
        self.rP, self.rQ = t.radius[P], t.radius[Q]
        v = t.centre[Q] - t.centre[P]
        self.d2 = np.maximum(np.einsum("lk,lk->l", v, v), TINY)
        self.d = np.sqrt(self.d2)
        self.u = v / self.d[:, None]
        self.hPQ = np.einsum("lk,lk->l", self.nP, v)
        self.hQP = -np.einsum("lk,lk->l", self.nQ, v)
        sin = np.sqrt(np.maximum(0.0, 1.0 - np.einsum("lk,lk->l", self.nP, self.nQ) ** 2))
        self.eQ = np.where(self.plQ, self.rQ * sin, self.rQ)
        self.eP = np.where(self.plP, self.rP * sin, self.rP)

    def take(self, idx):
        out = _Pairs(None, None, None)
        for f in self.FIELDS:
            setattr(out, f, getattr(self, f)[idx])
        return out

    def behind(self, tol):
        """One node lies wholly behind (or in) the plane of the other, a plane node."""
        return ((self.plP & (self.hPQ + self.eQ <= tol))
                | (self.plQ & (self.hQP + self.eP <= tol)))

    def straddles(self, tol):
        """One node reaches across the plane of the other, a plane node: the centre kernel
        cannot stand for the pair (part of it is behind the plane)."""
        return ((self.plP & (self.hPQ - self.eQ <= tol))
                | (self.plQ & (self.hQP - self.eP <= tol)))


class _Cancelled(Exception):
    """A chunk stopped because the refinement was cancelled."""


class _Chunk:
    """The candidate pairs ``(P, Q)`` one step of the refinement takes at a time, with what
    that step makes: links, exact links, counts and the pairs to refine next. Chunks of a
    batch run on threads of their own and are merged in order (:meth:`_Builder._merge`)."""

    def __init__(self, P, Q, force: bool, rng: np.random.Generator):
        self.P, self.Q = P, Q
        self.force = force  # link every pair where it is (the memory budget)
        self.rng = rng
        self.threads = 1  # for its exact pairs' factors
        self.stats = defaultdict(int)
        self.links = []  # (P, Q, V, F, X, G) arrays of node links, as _Builder's
        self.exact = []  # (i, j, A_i F_ij V_ij) arrays of exact links
        self.bytes = 0.0  # memory of its node links (``NODE_LINK_BYTES``)
        self.worst = 0.0
        self.children = None
        self.fraction = 0.0  # of its work done (its exact pairs' factors)
        self.cancelled = False
        self.report = None  # progress callback when it runs on the builder's own thread

    def inside(self, fraction: float) -> None:
        """Progress inside the chunk (``pair_factors``' check)."""
        if self.cancelled:
            raise _Cancelled
        self.fraction = float(fraction)
        if self.report is not None:
            self.report()


class _Builder(LeafLinks):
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
        self._made = []  # links of the refinement running, per chunk (see _Chunk.links)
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
        step = max(1, (1 << 18) // max(r, 1))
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

    # -- the refinement ----------------------------------------------------------------------
    def _link_bytes(self, P, Q, vis):
        """Memory of node links ``(P, Q)`` with visibility ``vis`` (``NODE_LINK_BYTES``)."""
        t = self.t
        e = np.where(t.planar[P], 1, 3) * np.where(t.planar[Q], 1, 3)
        return NODE_LINK_BYTES + (vis > 0) * (VISIBLE_LINK_BYTES + ENTRY_BYTES * e)

    def _expected_candidates(self, P, Q) -> float:
        """The candidate pairs a refinement from the pairs ``(P, Q)`` is expected to take:
        ``LINK_CANDIDATES_PER_PATCH`` per patch the pairs span (each pair its two nodes'
        patches, halved; the whole scene at most)."""
        t = self.t
        n = (t.end[P] - t.start[P]) + (t.end[Q] - t.start[Q])
        return max(LINK_CANDIDATES_PER_PATCH * min(float(n.sum()) / 2.0, len(t.order)), 1.0)

    def _taken_share(self, taken: float) -> float:
        """Progress of the refinement running after ``taken`` candidates (moves with every
        chunk, below 1 however far the expected count is passed)."""
        return saturating_share(taken, self._expected)

    def _inside_chunk(self, fraction: float | None = None) -> None:
        """``check`` at ``fraction`` of the work inside the batch being refined (None: the
        mean of its chunks' own fractions)."""
        if fraction is None:
            fraction = sum(ck.fraction for ck in self._batch) / max(len(self._batch), 1)
        lo, hi = self._chunk_span
        # (kept in ``progress``, which only grows: the next chunk starts from there)
        self.progress = max(self.progress,
                            min(0.99, lo + (hi - lo) * min(max(float(fraction), 0.0), 1.0)))
        self.check(min(0.99, self.progress))

    def _split_side(self, P, Q):
        """``(a, b)`` of failing pairs: ``a`` the node to split (the larger one that is not
        terminal; of two terminal nodes, which are split in the near field, the larger one
        that is not a leaf), ``b`` the other."""
        t, term = self.t, self.terminal
        sP, sQ = ~term[P], ~term[Q]
        both = term[P] & term[Q]
        sP = np.where(both, ~t.is_leaf[P], sP)
        sQ = np.where(both, ~t.is_leaf[Q], sQ)
        first = sP & (~sQ | (t.radius[P] >= t.radius[Q]))
        return np.where(first, P, Q), np.where(first, Q, P)

    def _worst_bytes(self, P, Q):
        """The most pairs ``(P, Q)`` could take as links where they are (visible, or an exact
        link if both are leaves, which takes less)."""
        return self._link_bytes(P, Q, np.ones(len(P)))

    def refine(self, P, Q, table, h_ref):
        s = self.s
        self.h_ref = h_ref
        # the candidate pairs wait on a stack and are taken REFINE_CHUNK at a time, children
        # first (depth first): the temporaries of one chunk and the waiting pairs stay small
        # where a breadth-first round of a 1M-patch scene held 10M pairs at once.
        # REFINE_LANES chunks are refined at once (numpy and Embree release the GIL: two
        # single-threaded builders of truck_town's links on two threads kept 1.87 cores
        # busy) and merged in the order they were taken, each with its own random stream:
        # the links do not depend on the threads or on which chunk finishes first.
        stack = [(np.asarray(P, dtype=np.int32), np.asarray(Q, dtype=np.int32))]
        waiting = len(stack[0][0])
        # progress: the candidates taken against the count expected (_taken_share). The
        # work goes with the candidates (truck_town: 125k a second from start to end); the
        # share of the interaction mass linked, the measure before, was 99 % after 5 % of the
        # time (the far field holds the mass, the near field the work) and stood for 200 s
        self._expected = self._expected_candidates(*stack[0])
        self.progress = 0.0
        # the most the waiting pairs could take as links, each where it is
        waiting_bytes = float(self._worst_bytes(*stack[0]).sum())
        taken = 0
        lanes = min(max(int(s.threads), 1), REFINE_LANES)
        pool = ThreadPoolExecutor(lanes) if lanes > 1 else None
        blas = single_blas()  # (the lanes' array work: one BLAS thread each)
        blas.__enter__()
        try:
            while stack:
                batch = []
                # links of the chunks of this batch at most (their worst and their children's)
                flight = 0.0
                while stack and len(batch) < REFINE_LANES:
                    P, Q = stack.pop()
                    if len(P) > REFINE_CHUNK:
                        stack.append((P[REFINE_CHUNK:], Q[REFINE_CHUNK:]))
                        P, Q = P[:REFINE_CHUNK], Q[:REFINE_CHUNK]
                    chunk_bytes = float(self._worst_bytes(P, Q).sum())
                    # Stop refining for good when the links could pass the budget: the links
                    # made so far, this batch's pairs each linked where it is, their children
                    # (at most 3 per pair) and every waiting pair linked where it is. Linking
                    # everything from then on keeps the links inside the budget. (A chunk
                    # that would pass it only with the others of its batch waits for the
                    # next batch instead.)
                    reach = chunk_bytes + 3 * len(P) * BYTES_PER_LINK
                    over = self.bytes + flight + reach + waiting_bytes - chunk_bytes \
                        > s.budget_bytes
                    if over and batch:
                        stack.append((P, Q))
                        break
                    if over and not self.forcing:
                        self.forcing = True
                    flight += reach
                    waiting -= len(P)
                    waiting_bytes -= chunk_bytes
                    taken += len(P)
                    batch.append(_Chunk(P, Q, self.forcing,
                                        np.random.default_rng(self.rng.integers(1 << 62))))
                    self.stats["rounds"] += 1
                    self.stats["candidates"] += len(P)
                # progress inside the batch (its exact pairs may take minutes): from where it
                # stands towards the share done once its pairs are decided
                self._chunk_span = (self.progress, self._taken_share(taken))
                self._batch = batch
                self.check(min(0.99, self.progress))
                if pool is None or len(batch) == 1:
                    for k, ck in enumerate(batch):
                        ck.report = lambda ck=ck: self._inside_chunk(ck.fraction)
                        self._chunk_span = (self.progress, self._taken_share(
                            taken - sum(len(c.P) for c in batch[k + 1:])))
                        self._refine_chunk(ck, table, h_ref, lanes)
                else:
                    # (one thread each for its exact pairs: two each, 4 chunks at a time,
                    # took 132 s against 106-108 s, the threads competing for the cores)
                    futures = [pool.submit(self._refine_chunk, ck, table, h_ref, 1)
                               for ck in batch]
                    self._wait(futures)
                for ck in batch:
                    self._merge(ck)
                # (the first chunk's children on top: depth first)
                for ck in reversed(batch):
                    if len(ck.children[0]):
                        stack.append(ck.children)
                        waiting += len(ck.children[0])
                        waiting_bytes += float(self._worst_bytes(*ck.children).sum())
                self.progress = max(self.progress, self._taken_share(taken))
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            blas.__exit__(None, None, None)
        self._batch = []
        if self._made:
            self.P, self.Q, self.V, self.F, self.X, self.G = (
                np.concatenate([old, *new]) for old, new in zip(
                    (self.P, self.Q, self.V, self.F, self.X, self.G),
                    zip(*self._made, strict=True), strict=True))
            self._made = []

    def _wait(self, futures):
        """Wait for a batch's chunks, reporting the progress inside them (``check`` may raise
        to cancel: the chunks running then stop at their next step)."""
        try:
            while True:
                done, running = wait(futures, timeout=PROGRESS_POLL)
                for f in done:
                    f.result()  # (a chunk's error, raised here)
                if not running:
                    return
                self._inside_chunk(None)
        except BaseException:
            for ck in self._batch:
                ck.cancelled = True
            wait(futures)
            raise

    def _merge(self, ck):
        """Add chunk ``ck``'s links, exact links and counts to the builder's."""
        for k, v in ck.stats.items():
            self.stats[k] = self.stats.get(k, 0) + v
        self.worst = max(self.worst, ck.worst)
        self.bytes += ck.bytes
        self._made.extend(ck.links)
        for i, j, c in ck.exact:
            self.EI.append(i)
            self.EJ.append(j)
            self.EC.append(c)
            self.n_exact += len(i)
            self.bytes += EXACT_LINK_BYTES * len(i)

    def _refine_chunk(self, ck, table, h_ref, threads):
        """One step of the refinement for the pairs of chunk ``ck``: their links (into
        ``ck``) and the pairs to refine next (``ck.children``); ``threads`` for its exact
        pairs' factors."""
        t = self.t
        s = self.s
        eps_abs = s.eps * h_ref
        vis_abs = s.vis_eps * h_ref
        P, Q, force = ck.P, ck.Q, ck.force
        ck.threads = threads
        leafP, leafQ = t.is_leaf[P], t.is_leaf[Q]
        # a node with itself: its children's pairs (a plane node sees nothing of itself)
        same = P == Q
        sp = P[same & ~leafP & ~t.planar[P]]
        nxtP = [t.left[sp], t.right[sp], t.left[sp]]
        nxtQ = [t.left[sp], t.right[sp], t.right[sp]]
        # the pairs' geometry, gathered once for every test below
        pr = _Pairs(self, P, Q)
        h, sep = self.irradiance(table, pr)
        strad = pr.straddles(self.plane_tol)
        # (nothing moves between them: the centre kernel is zero and trustworthy)
        keep = ~same & ~pr.behind(self.plane_tol) & ((h > 0) | strad | (sep > s.theta))
        pr = pr.take(keep)
        P, Q, leafP, leafQ, h, sep, strad = (
            a[keep] for a in (P, Q, leafP, leafQ, h, sep, strad))
        err = self.link_error(table, pr, h, sep, strad)
        del pr
        # each pair's own tolerance: the smaller allowance of its two nodes
        allow = np.minimum(self.allow[P], self.allow[Q])
        eps_pair = eps_abs * allow
        ok = err <= eps_pair
        both = leafP & leafQ
        forced = np.zeros(len(P), dtype=bool)
        if force:
            # over the budget: link everything where it is
            forced = ~ok & ~both
            ck.stats["forced"] += int(forced.sum())
            ok = ok | ~both
        # (the bound reached where the budget let the refinement decide; forced links are
        # counted apart)
        decided = ok & ~both & ~forced
        reached = err[decided] / (allow[decided] * h_ref)
        ck.worst = max(ck.worst, float(reached.max(initial=0.0)))
        # exact links: leaf pairs that fail
        ex = ~ok & both
        clip = ex & strad & (sep <= CLIP_THETA)
        if clip.any():
            # leaf pairs across each other's planes but well apart: the kernel of their
            # parts in front of each other (most near-field pairs of a large scene)
            done = self._clipped(P[clip], Q[clip], table, eps_pair[clip], ck)
            ex[np.flatnonzero(clip)[done]] = False
            ck.stats["clipped"] += int(done.sum())
        if ex.any():
            self._exact(P[ex], Q[ex], table, eps_pair[ex], ck)
        # polygon links: a leaf and a plane node the near-field rule would split to leaves
        poly = np.zeros(len(P), dtype=bool)
        G_poly = np.zeros(len(P))
        cand = np.flatnonzero(~ok & ~both & (leafP | leafQ))
        if len(cand):
            geo_ok, g_c, err_c = self._polygon(P[cand], Q[cand], table)
            good = geo_ok & (err_c <= eps_pair[cand])
            poly[cand[good]] = True
            G_poly[cand] = g_c
            ck.stats["polygon"] += int(good.sum())
            ck.worst = max(ck.worst, float((err_c / allow[cand])[good].max(initial=0.0))
                           / h_ref)
        # (a polygon link that does not face its node carries nothing: dropped)
        ok |= poly & (G_poly > 0)
        # two nodes of at most ``min_area`` (not both leaves) that fail by their error,
        # not by the near field: linked where they are (the centre kernel of two such
        # nodes touching along a corner misses much of their exchange: still split)
        final = self.terminal[P] & self.terminal[Q]
        small = ~ok & ~both & ~poly & final & (sep <= s.theta)
        ck.stats["small"] += int(small.sum())
        ok |= small
        # node links: visibility, and splits of partly visible bright ones
        acc = np.flatnonzero(ok)
        split = ~ok & ~both & ~poly
        if len(acc):
            un, va = self.visibility(P[acc], Q[acc], s.vis_rays, ck)
            partial = ((un > 0) & (un < va)) | (va == 0)
            bright = partial & (h[acc] > vis_abs * allow[acc]) & ~final[acc] & (not force)
            ck.stats["split_visibility"] += int(bright.sum())
            split[acc[bright]] = True
            keep_acc = ~bright
            acc, un, va, partial = acc[keep_acc], un[keep_acc], va[keep_acc], partial[keep_acc]
            more = np.flatnonzero(partial & (va > 0))
            if len(more) and s.vis_refine_rays > 0:
                u2, v2 = self.visibility(P[acc[more]], Q[acc[more]], s.vis_refine_rays,
                                         ck)
                un[more] += u2
                va[more] += v2
            vis = np.divide(un, va, out=np.zeros_like(un), where=va > 0)
            # (nodes, visibility, forced, polygon, kernel): a polygon link's kernel is known
            # (rco = sco = 1 on channel 0: the leaf takes G / A_N of the node's power, each
            # patch of the node A_j / A_N of G B_L); the others' is computed by the operator
            ck.links.append((P[acc], Q[acc], vis, forced[acc], poly[acc],
                             np.where(poly[acc], vis * G_poly[acc] / np.maximum(
                                 t.area[P[acc]] * t.area[Q[acc]], TINY), np.nan)))
            ck.bytes += float(self._link_bytes(P[acc], Q[acc], vis).sum())
        ck.stats["split_error"] += int((split & (sep <= s.theta)).sum())
        ck.stats["split_near"] += int((split & (sep > s.theta)).sum())
        # split the larger node of each failing pair (a terminal node is not split)
        sp_idx = np.flatnonzero(split)
        a, b = self._split_side(P[sp_idx], Q[sp_idx])
        nxtP += [t.left[a], t.right[a]]
        nxtQ += [b, b]
        ck.children = (np.concatenate(nxtP).astype(np.int32),
                       np.concatenate(nxtQ).astype(np.int32))
        ck.fraction = 1.0

    def _link_errors(self, table):
        """:meth:`link_error` of every accepted link, in blocks (the temporaries of 25M links
        at once took 6 GiB)."""
        err = np.empty(len(self.P))
        for b0 in range(0, len(self.P), REFINE_CHUNK):
            pr = _Pairs(self, self.P[b0 : b0 + REFINE_CHUNK], self.Q[b0 : b0 + REFINE_CHUNK])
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
        from scipy.sparse import coo_matrix

        t = self.t
        m = len(self.area)
        # the kernel of each visible link, once: it serves both directions (the unscented
        # average is symmetric in its two nodes) and both operators (the second, after the
        # re-split, computes only the new links). Built in blocks: full-length float64
        # temporaries of 25M links would pass the memory the links themselves take.
        live = np.flatnonzero(self.V > 0)
        need = live[np.isnan(self.G[live])]
        for b0 in range(0, len(need), 1 << 20):
            k = need[b0 : b0 + (1 << 20)]
            p, q = self.P[k], self.Q[k]
            v = t.centre[q] - t.centre[p]
            d2 = np.maximum(np.einsum("lk,lk->l", v, v), TINY)
            u = v / np.sqrt(d2)[:, None]
            self.G[k] = self.V[k] * self.unscented(p, q, u, d2) / (
                np.pi * np.maximum(d2, (t.radius[p] + t.radius[q]) ** 2))
            if check is not None:
                check(min(b0 + (1 << 20), len(need)) / len(need))
        # both directions in the operator's compact types: the terms of p towards u and of q
        # towards -u, swapped for the reverse copy
        n = len(live)
        P = np.empty(2 * n, np.int32)
        Q = np.empty(2 * n, np.int32)
        g = np.empty(2 * n)
        rch, sch = np.empty((2 * n, 3), np.int8), np.empty((2 * n, 3), np.int8)
        rco, sco = np.empty((2 * n, 3), np.float32), np.empty((2 * n, 3), np.float32)
        for b0 in range(0, n, 1 << 20):
            k = live[b0 : b0 + (1 << 20)]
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
