"""The hierarchical transport's link refinement: candidate node pairs taken in chunks, on
``threads`` threads, each pair linked where its estimated error passes or split on its larger
side, with the memory of the links counted as they are made. A mixin of the link builder
(:class:`core.transport.hr._Builder`), whose state and error estimates it uses."""

from __future__ import annotations

from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np

from ..model.numeric import TINY
from ..model.parallel import single_blas
from ..model.progress import saturating_share
from .hr_leaves import CLIP_THETA

REFINE_CHUNK = 1 << 18  # candidate pairs the refinement takes at a time
# chunks refined at once, on up to ``threads`` threads: a batch waits for its slowest chunk,
# so more chunks than threads keep both cores busy (truck_town's links, 2 threads, back to
# back: one at a time 149 s, batches of 2 129-135 s, 4 106-108 s, 8 99 s)
REFINE_LANES = 8
PROGRESS_POLL = 0.5  # seconds between progress reports while a batch of chunks runs
# candidate pairs a refinement takes per patch, for its progress (truck_town's default bake:
# 364-450 in four versions of the code, 415 now; the links then took 195 s of 60k patches)
LINK_CANDIDATES_PER_PATCH = 400.0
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


class Pairs:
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
        out = Pairs(None, None, None)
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


class RefineCancelled(Exception):
    """A chunk stopped because the refinement was cancelled."""


class RefineChunk:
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
            raise RefineCancelled
        self.fraction = float(fraction)
        if self.report is not None:
            self.report()


@dataclass
class _Waiting:
    """The refinement's candidate pairs waiting on its stack, the most bytes they could take
    as links, and the pairs taken so far (progress)."""

    pairs: int
    bytes: float
    taken: int = 0


class LinkRefinement:
    """The refinement of :class:`core.transport.hr._Builder` (see the module docstring)."""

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
        # progress: the candidates taken against the count expected (_taken_share). The
        # work goes with the candidates (truck_town: 125k a second from start to end); the
        # share of the interaction mass linked, the measure before, was 99 % after 5 % of the
        # time (the far field holds the mass, the near field the work) and stood for 200 s
        self._expected = self._expected_candidates(*stack[0])
        self.progress = 0.0
        # the waiting pairs, and the most they could take as links, each where it is
        wait = _Waiting(pairs=len(stack[0][0]), bytes=float(self._worst_bytes(*stack[0]).sum()))
        lanes = min(max(int(s.threads), 1), REFINE_LANES)
        pool = ThreadPoolExecutor(lanes) if lanes > 1 else None
        blas = single_blas()  # (the lanes' array work: one BLAS thread each)
        blas.__enter__()
        try:
            while stack:
                batch = self._take_batch(stack, wait)
                # progress inside the batch (its exact pairs may take minutes): from where it
                # stands towards the share done once its pairs are decided
                self._chunk_span = (self.progress, self._taken_share(wait.taken))
                self._batch = batch
                self.check(min(0.99, self.progress))
                if pool is None or len(batch) == 1:
                    for k, ck in enumerate(batch):
                        ck.report = lambda ck=ck: self._inside_chunk(ck.fraction)
                        self._chunk_span = (self.progress, self._taken_share(
                            wait.taken - sum(len(c.P) for c in batch[k + 1:])))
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
                        wait.pairs += len(ck.children[0])
                        wait.bytes += float(self._worst_bytes(*ck.children).sum())
                self.progress = max(self.progress, self._taken_share(wait.taken))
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

    def _take_batch(self, stack: list, wait: _Waiting) -> list:
        """Up to REFINE_LANES chunks of REFINE_CHUNK pairs off the ``stack``, each with its
        own random stream; sets ``forcing`` once the links could pass the budget."""
        s = self.s
        batch = []
        # links of the chunks of this batch at most (their worst and their children's)
        flight = 0.0
        while stack and len(batch) < REFINE_LANES:
            P, Q = stack.pop()
            if len(P) > REFINE_CHUNK:
                stack.append((P[REFINE_CHUNK:], Q[REFINE_CHUNK:]))
                P, Q = P[:REFINE_CHUNK], Q[:REFINE_CHUNK]
            chunk_bytes = float(self._worst_bytes(P, Q).sum())
            # Stop refining for good when the links could pass the budget: the links made so
            # far, this batch's pairs each linked where it is, their children (at most 3 per
            # pair) and every waiting pair linked where it is. Linking everything from then
            # on keeps the links inside the budget. (A chunk that would pass it only with the
            # others of its batch waits for the next batch instead.)
            reach = chunk_bytes + 3 * len(P) * BYTES_PER_LINK
            over = self.bytes + flight + reach + wait.bytes - chunk_bytes > s.budget_bytes
            if over and batch:
                stack.append((P, Q))
                break
            if over and not self.forcing:
                self.forcing = True
            flight += reach
            wait.pairs -= len(P)
            wait.bytes -= chunk_bytes
            wait.taken += len(P)
            batch.append(RefineChunk(P, Q, self.forcing,
                                     np.random.default_rng(self.rng.integers(1 << 62))))
            self.stats["rounds"] += 1
            self.stats["candidates"] += len(P)
        return batch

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

    def _leaf_links(self, ck, P, Q, table, ex, clip, eps_pair) -> None:
        """The exact links of the failing leaf pairs ``ex``: those across each other's
        planes but well apart (``clip``) by the kernel of their parts in front of each other
        (most near-field pairs of a large scene) where that holds, the rest exactly."""
        ex = ex.copy()
        clip = ex & clip
        if clip.any():
            done = self._clipped(P[clip], Q[clip], table, eps_pair[clip], ck)
            ex[np.flatnonzero(clip)[done]] = False
            ck.stats["clipped"] += int(done.sum())
        if ex.any():
            self._exact(P[ex], Q[ex], table, eps_pair[ex], ck)

    def _polygon_links(self, ck, P, Q, table, cand, eps_pair, allow, h_ref):
        """``(poly, G)``: which candidate pairs (a leaf and a node) become polygon links, and
        every candidate's factor."""
        poly = np.zeros(len(P), dtype=bool)
        G_poly = np.zeros(len(P))
        cand = np.flatnonzero(cand)
        if len(cand):
            geo_ok, g_c, err_c = self._polygon(P[cand], Q[cand], table)
            good = geo_ok & (err_c <= eps_pair[cand])
            poly[cand[good]] = True
            G_poly[cand] = g_c
            ck.stats["polygon"] += int(good.sum())
            ck.worst = max(ck.worst, float((err_c / allow[cand])[good].max(initial=0.0))
                           / h_ref)
        return poly, G_poly

    def _node_links(self, ck, P, Q, acc, bright, forced, poly, G_poly) -> np.ndarray:
        """Link the accepted pairs ``acc`` with their visibility into ``ck``; returns those
        to split instead: partly visible and ``bright``."""
        s, t = self.s, self.t
        un, va = self.visibility(P[acc], Q[acc], s.vis_rays, ck)
        partial = ((un > 0) & (un < va)) | (va == 0)
        bright = partial & bright
        ck.stats["split_visibility"] += int(bright.sum())
        split_of = acc[bright]
        keep_acc = ~bright
        acc, un, va, partial = acc[keep_acc], un[keep_acc], va[keep_acc], partial[keep_acc]
        more = np.flatnonzero(partial & (va > 0))
        if len(more) and s.vis_refine_rays > 0:
            u2, v2 = self.visibility(P[acc[more]], Q[acc[more]], s.vis_refine_rays, ck)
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
        return split_of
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
        pr = Pairs(self, P, Q)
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
        self._leaf_links(ck, P, Q, table, ~ok & both, strad & (sep <= CLIP_THETA), eps_pair)
        # polygon links: a leaf and a plane node the near-field rule would split to leaves
        poly, G_poly = self._polygon_links(ck, P, Q, table, ~ok & ~both & (leafP | leafQ),
                                           eps_pair, allow, h_ref)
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
        split = ~ok & ~both & ~poly
        acc = np.flatnonzero(ok)
        if len(acc):
            bright = (h[acc] > vis_abs * allow[acc]) & ~final[acc] & (not force)
            split[self._node_links(ck, P, Q, acc, bright, forced, poly, G_poly)] = True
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
