"""The hierarchical transport's leaf links: pairs of patches linked by their exact factor
(contour integrals), by the centre kernel of their parts in front of each other (clipped), or
a leaf and a small plane node by the point-to-polygon factor at the node's sigma points
(polygon links), each times its ray-traced visibility. A mixin of the link builder
(:class:`core.transport.hr._Builder`), whose state it reads."""

from __future__ import annotations

import numpy as np

from ..geometry.sequences import r_sequence
from ..model.chunks import TRACE_BLOCK
from ..model.numeric import TINY
from .contour import point_triangle_factor
from .formfactor import pair_factors
from .visibility import trace_pairs

# a link's estimated error is KAPPA ((R_p + R_q) / d)^2 times the irradiance it brings
# (core.transport.hr's error criterion)
KAPPA = 2.0
CLIP_THETA = 0.35  # largest separation of a leaf pair the clipped centre kernel may serve
# An exact leaf pair's factors are integrated (adaptive receiver refinement) to an error of at
# most this share of a link's tolerance in the irradiance either patch gets from the other,
# and to PAIR_TOL on F (the dense matrix's tolerance) where that is coarser
EXACT_SHARE = 0.25
PAIR_TOL = 1e-5
# A plane node this many of its diameters from a leaf polygon (or farther) is linked to it by
# the exact point-to-polygon factor at its sigma points (a polygon link): the receiver rule of
# ``formfactor.pair_factors`` for a pair that far apart, with the node in place of a patch
POLYGON_NEAR = 3.0


class LeafLinks:
    """Leaf links of :class:`core.transport.hr._Builder` (see the module docstring)."""

    def _front(self, tri, n, c):
        """Area and centroid of the part of triangles ``tri`` (k, 3, 3) in front of the planes
        through ``c`` with normals ``n``."""
        h = np.einsum("kvx,kx->kv", tri - c[:, None, :], n)
        front = h > 0
        k = front.sum(axis=1)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        A = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
        cen = tri.mean(axis=1)
        area = np.where(k == 3, A, 0.0)
        out_c = cen.copy()
        # one vertex in front: the triangle it cuts off; two: all but the one behind's corner
        odd = np.where(k == 1, np.argmax(front, axis=1), np.argmax(~front, axis=1))
        roll = (odd[:, None] + np.arange(3)[None, :]) % 3
        v = np.take_along_axis(tri, roll[:, :, None], axis=1)
        hv = np.take_along_axis(h, roll, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = np.clip(hv[:, 0] / (hv[:, 0] - hv[:, 1]), 0.0, 1.0)
            t2 = np.clip(hv[:, 0] / (hv[:, 0] - hv[:, 2]), 0.0, 1.0)
        a1 = v[:, 0] + t1[:, None] * (v[:, 1] - v[:, 0])
        a2 = v[:, 0] + t2[:, None] * (v[:, 2] - v[:, 0])
        corner_area = A * t1 * t2
        corner_c = (v[:, 0] + a1 + a2) / 3.0
        one, two = k == 1, k == 2
        area = np.where(one, corner_area, area)
        out_c = np.where(one[:, None], corner_c, out_c)
        rest = np.maximum(A - corner_area, TINY)
        area = np.where(two, A - corner_area, area)
        out_c = np.where(two[:, None],
                         (A[:, None] * cen - corner_area[:, None] * corner_c) / rest[:, None],
                         out_c)
        return area, out_c

    def _clipped(self, P, Q, table, eps_abs, ck):
        """Leaf pairs by the centre kernel of their parts in front of each other (links into
        chunk ``ck``); returns which were accepted (the rest need the exact factor)."""
        t = self.t
        i, j = t.order[t.start[P]], t.order[t.start[Q]]
        ni, nj = self.normals[i], self.normals[j]
        ci, cj = self.corners[i].mean(axis=1), self.corners[j].mean(axis=1)
        Ai, ca = self._front(self.corners[i], nj, cj)
        Aj, cb = self._front(self.corners[j], ni, ci)
        v = cb - ca
        d2 = np.maximum(np.einsum("kx,kx->k", v, v), TINY)
        u = v / np.sqrt(d2)[:, None]
        G = Ai * Aj * np.maximum(np.einsum("kx,kx->k", ni, u), 0.0) * np.maximum(
            -np.einsum("kx,kx->k", nj, u), 0.0) / (np.pi * d2)
        sep = (t.radius[P] + t.radius[Q]) / np.sqrt(d2)
        lum_i = table[P, 0] / np.maximum(self.area[i], TINY)
        lum_j = table[Q, 0] / np.maximum(self.area[j], TINY)
        h = G * np.maximum(lum_j / np.maximum(self.area[i], TINY),
                           lum_i / np.maximum(self.area[j], TINY))
        ok = (sep <= CLIP_THETA) & (KAPPA * sep**2 * h <= eps_abs)
        keep = np.flatnonzero(ok & (G > 0))
        if len(keep):
            self._store_exact(P[keep], Q[keep], i[keep], j[keep], G[keep], ck, h[keep])
        return ok

    def _polygon(self, P, Q, table):
        """Polygon links: pairs of a leaf (its triangle) and a plane node small against its
        distance, which the near-field rule would split into one exact leaf pair per patch of
        the node (a floor triangle and the small faces of a moulding near it). The node's
        points see the triangle by the exact point-to-polygon factor, averaged over its 6
        sigma points (quadratics exact), so the triangle's size does not matter; what does is
        the node's, against its reach (``POLYGON_NEAR`` diameters at least, as the receiver
        rule of ``formfactor.pair_factors``), and the kernel's variation over the node, which
        its patches share by area: half the range of the sigma points' factors relative to
        their mean, times the irradiance, is the link's estimated error.

        Returns ``(ok, G, err)``: which pairs the geometry lets through, ``A_N F_N->L`` per
        pair (0 where the two do not face each other) and the estimated error (inf where the
        geometry does not let the pair through)."""
        t = self.t
        L = np.where(t.is_leaf[P], P, Q)
        N = np.where(t.is_leaf[P], Q, P)
        tri = self.corners[t.order[t.start[L]]]
        nL = self.nn[L]
        nN = self.nn[N]
        cN, rN = t.centre[N], t.radius[N]
        # the node wholly in front of the triangle's plane (the factor clips the triangle at
        # each point's horizon: the horizon moves with the point, parallel to itself, where
        # the kernel is grazing, so it varies smoothly over a node this small)
        h = np.einsum("kx,kx->k", nL, cN - tri[:, 0])
        sin = np.sqrt(np.maximum(0.0, 1.0 - np.einsum("kx,kx->k", nL, nN) ** 2))
        ext = rN * sin
        dist = np.linalg.norm(cN - t.centre[L], axis=1)
        reach = np.maximum(h - ext, dist - t.radius[L] - rN)
        ok = (~t.is_leaf[N] & t.planar[N] & (t.radius[L] >= rN)
              & (h - ext > self.plane_tol)
              & (reach >= 2.0 * POLYGON_NEAR * rN))
        G = np.zeros(len(P))
        k = np.flatnonzero(ok)
        if len(k) == 0:
            return ok, G, np.full(len(P), np.inf)
        F6 = point_triangle_factor(t.sigma[N[k]].reshape(-1, 3), np.repeat(nN[k], 6, axis=0),
                                   np.repeat(tri[k], 6, axis=0)).reshape(-1, 6)
        F = F6.mean(axis=1)
        G[k] = t.area[N[k]] * F
        # the kernel's variation over the node, as its sigma points see it (half their range,
        # relative): what the node's patches, which share the link's power by area, may miss
        spread = np.divide(0.5 * (F6.max(axis=1) - F6.min(axis=1)), F,
                           out=np.zeros_like(F), where=F > 0)
        # the irradiance the node's patches get from the triangle (the triangle gets its
        # whole share exactly)
        H = G[k] * table[L[k], 0] / np.maximum(t.area[L[k]] * t.area[N[k]], TINY)
        err = np.full(len(P), np.inf)
        err[k] = spread * H
        return ok, G, err

    def _store_exact(self, pn, qn, i, j, G, ck, h=None):
        """Leaf links with their patch-pair visibility, into chunk ``ck``. ``h``: the
        irradiance each pair brings
        (the larger direction); a partly visible pair gets ``vis_refine_rays`` more only
        where it is above ``vis_eps`` of the mean radiosity, as a node link is split only
        there (a dim pair's visibility is worth its ``vis_rays``: 67 % of zdm2's exact pairs
        bring less than 1e-3 of their source's radiosity)."""
        # the dense path's pair tracer: stratified 4-D points, the next chunk built while
        # Embree traces this one
        r0, r1 = self.s.vis_rays, self.s.vis_refine_rays
        base = r_sequence(r0 + r1, 4, 0.5).T[:, None, :]
        shift = ck.rng.random((len(i), 4))
        if self.tracer is None:
            vis = np.ones(len(i))
        else:
            bl, va = trace_pairs(self.corners, i, j, shift, base[:, :, :r0], self.tracer,
                                  self.offset, TRACE_BLOCK)
            partial = ((bl > 0) & (bl < va)) | (va < r0)
            if h is not None:
                partial &= h > self.s.vis_eps * self.h_ref * np.minimum(self.allow[pn],
                                                                         self.allow[qn])
            partial = np.flatnonzero(partial)
            if len(partial) and r1 > 0:
                b2, v2 = trace_pairs(self.corners, i[partial], j[partial], shift[partial],
                                      base[:, :, r0:], self.tracer, self.offset, TRACE_BLOCK)
                bl[partial] += b2
                va[partial] += v2
            ck.stats["rays"] += int(va.sum())
            vis = np.divide(va - bl, va, out=np.ones_like(va), where=va > 0)
        ck.exact.append((i, j, G * vis))

    def _exact(self, P, Q, table, eps_abs, ck):
        """Exact links of leaf pairs (into chunk ``ck``): contour-integral factors integrated
        to ``EXACT_SHARE * eps_abs`` of irradiance (``F`` error times the brighter patch's
        radiosity from ``table``), times ray-traced visibility."""
        t = self.t
        i, j = t.order[t.start[P]], t.order[t.start[Q]]
        tol = PAIR_TOL
        # F either way is at most (1 - n_i . n_j) / 2 (the share of a hemisphere that faces
        # the front of the other's plane): a near-coplanar pair (a terrain's crease) whose
        # whole light is under the tolerance keeps the first receiver rule, clamped to it
        reach = 0.5 * np.maximum(1.0 - np.einsum("kx,kx->k", self.normals[i],
                                                 self.normals[j]), 0.0)
        coarse = None
        if table is not None and np.any(eps_abs > 0):
            lum = np.maximum(table[P, 0] / np.maximum(self.area[i], TINY),
                             table[Q, 0] / np.maximum(self.area[j], TINY))
            tol = np.maximum(PAIR_TOL, EXACT_SHARE * eps_abs / np.maximum(lum, TINY))
            coarse = lum * reach <= eps_abs
            ck.stats["bounded"] += int(coarse.sum())
        G = pair_factors(self.corners, i, j, tol=tol, threads=ck.threads, check=ck.inside,
                         coarse=coarse)
        G = np.minimum(G, np.minimum(self.area[i], self.area[j]) * reach)
        live = G > 0
        P, Q, i, j, G = P[live], Q[live], i[live], j[live], G[live]
        if len(i) == 0:
            return
        h = None
        if table is not None:  # (a leaf's table is its power, A B)
            h = G * np.maximum(table[Q, 0], table[P, 0]) / np.maximum(
                self.area[i] * self.area[j], TINY)
        self._store_exact(P, Q, i, j, G, ck, h)
