"""Unoccluded analytic form factors between triangle patches, and ray-traced visibility."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..model.errors import InputError
from ..model.parallel import single_blas
from .contour import clipped_kernel, contour_sum, front_tolerance, normal_frames

__all__ = [
    "patch_factor_matrix",
    "facing_mask",
    "triangle_rule",
]


# Symmetric (Dunavant) rules on the triangle: barycentric points and weights summing to 1.
_A6, _B6 = 0.445948490915965, 0.091576213509771
_A12, _B12 = 0.249286745170910, 0.063089014491502
_C12, _D12 = 0.053145049844817, 0.310352451033784
_RULES = {
    1: ([(1 / 3, 1 / 3, 1 / 3)], [1.0]),
    3: ([(2 / 3, 1 / 6, 1 / 6), (1 / 6, 2 / 3, 1 / 6), (1 / 6, 1 / 6, 2 / 3)], [1 / 3] * 3),
    6: (
        [
            (1 - 2 * _A6, _A6, _A6), (_A6, 1 - 2 * _A6, _A6), (_A6, _A6, 1 - 2 * _A6),
            (1 - 2 * _B6, _B6, _B6), (_B6, 1 - 2 * _B6, _B6), (_B6, _B6, 1 - 2 * _B6),
        ],
        [0.223381589678011] * 3 + [0.109951743655322] * 3,
    ),
    12: (
        [
            (1 - 2 * _A12, _A12, _A12), (_A12, 1 - 2 * _A12, _A12), (_A12, _A12, 1 - 2 * _A12),
            (1 - 2 * _B12, _B12, _B12), (_B12, 1 - 2 * _B12, _B12), (_B12, _B12, 1 - 2 * _B12),
            (_C12, _D12, 1 - _C12 - _D12), (_D12, _C12, 1 - _C12 - _D12),
            (_C12, 1 - _C12 - _D12, _D12), (_D12, 1 - _C12 - _D12, _C12),
            (1 - _C12 - _D12, _C12, _D12), (1 - _C12 - _D12, _D12, _C12),
        ],
        [0.116786275726379] * 3 + [0.050844906370207] * 3 + [0.082851075618374] * 6,
    ),
}


def triangle_rule(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric Dunavant quadrature rule on the triangle.

    Parameters
    ----------
    points : {1, 3, 6, 12}
        Number of points (exact for polynomials of degree 1, 2, 4, 6).

    Returns
    -------
    bary : (q, 3) float
        Barycentric coordinates of the points.
    weights : (q,) float
        Weights summing to 1 (multiply by the area to integrate).
    """
    if points not in _RULES:
        raise InputError(f"receiver_points must be one of {sorted(_RULES)}, got {points!r}")
    bary, w = _RULES[points]
    w = np.asarray(w, dtype=np.float64)
    return np.asarray(bary, dtype=np.float64), w / w.sum()


# --------------------------------------------------------------------------------------------
# Point-to-triangle kernel.  Internal layout: component-first arrays so every numpy operation
# runs on contiguous row blocks.  R (K vertices, 3 components, *rows) holds the polygon corners
# relative to the receiving point in the receiver's local frame, whose z axis is the unit
# receiver normal: the height above the tangent plane is R[:, 2] and n . (a x b) is the z
# component of the cross product.
# --------------------------------------------------------------------------------------------


# A near pair of ``pair_factors`` keeps its first receiver rule (no subdivision) where the
# rule's point values differ by at most NEAR_SPREAD x its tolerance, both patches lie wholly
# in front of each other and the larger is at least NEAR_KEEP_REACH of the smaller's diameter
# away: no peak of the integrand can hide between the points there. On 1.52M exact pairs of a
# game level (a zdm2 crop): 29 % of the subdivided pairs keep their rule, 12.8-13.9 s -> 10.5-
# 10.7 s of CPU, and against a 1e-9 reference the same errors (99.9th percentile 0.32 of the
# tolerance; the same 49 pairs over it, the subdivision's own misses, before and after).
NEAR_SPREAD = 2.0
NEAR_KEEP_REACH = 0.5
# Near pairs per part of the subdivision, which reports progress after each part (a fixed 8
# parts per call left the reports as far apart as an eighth of a long call)
NEAR_PART = 4096


# --------------------------------------------------------------------------------------------
# Patch-to-patch matrix
# --------------------------------------------------------------------------------------------


def normals_areas(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-hand normals (twice the area long), unit normals (zero for degenerate rows) and
    areas of triangles ``corners`` (n, 3, 3)."""
    N = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.sqrt((N * N).sum(axis=1))
    unit = np.zeros_like(N)
    np.divide(N, norm[:, None], out=unit, where=norm[:, None] > 0)
    return N, unit, 0.5 * norm


def facing_mask(centroids, normals, corners) -> np.ndarray:
    """Pairs of patches that can see each other at all.

    ``i`` and ``j`` face each other if some corner of ``j`` is strictly in front of ``i``'s plane
    and some corner of ``i`` strictly in front of ``j``'s plane.  Pairs that fail cost no rays
    and have a zero form factor (coplanar pairs included).

    Parameters
    ----------
    centroids : (m, 3) float
    normals : (m, 3) float
        Unit front normals (zero rows for degenerate patches, which face nothing).
    corners : (m, 3, 3) float

    Returns
    -------
    mask : (m, m) bool
        Symmetric, False on the diagonal.
    """
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    V = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    m = len(c)
    if m == 0:
        return np.zeros((0, 0), dtype=bool)
    pts = V.reshape(-1, 3)
    eps = 1e-9 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) or 1.0)
    offs = (nrm * c).sum(axis=1)
    front = np.zeros((m, m), dtype=bool)
    for k in range(3):
        front |= (nrm @ V[:, k].T - offs[:, None]) > eps
    mask = front & front.T
    np.fill_diagonal(mask, False)
    return mask


def _local_xy(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Local x, y (k, 2, q) of points ``X`` (k, q, 3) in frames ``M`` (k, 3, 3)."""
    Xt = X.transpose(2, 0, 1)
    out = np.empty((X.shape[0], 2, X.shape[1]))
    for a in range(2):
        out[:, a] = M[:, a, 0, None] * Xt[0] + M[:, a, 1, None] * Xt[1] + M[:, a, 2, None] * Xt[2]
    return out


def _pair_values(xl, zc, M, C, V, N) -> np.ndarray:
    """Point-to-triangle factors from points on planar receivers to emitters, per pair.

    The receiver is planar, so the height of each emitter corner above the tangent plane and the
    need to clip are the same for all of a pair's points: they are decided per pair, and only
    the pairs that straddle go through the clipping kernel.

    Parameters
    ----------
    xl : (k, 2, q) float
        Local x, y of the receiver points (frame ``M``).
    zc : (k,) float
        Local z of the receiver plane.
    M : (k, 3, 3) float
        Receiver frames (last row = unit normal).
    C : (k, 3, 3) float
        Receiver corners (world), to decide whether the receiver is in front of the emitter.
    V : (k, 3, 3) float
        Emitter corners (world).
    N : (k, 3) float
        Un-normalised emitter normals.

    Returns
    -------
    F : (k, q) float
    """
    k, _, q = xl.shape
    F = np.zeros((k, q))
    if k == 0:
        return F
    Vl = np.empty((3, 3, k))  # emitter corners in the local frame
    Nl = np.empty((3, k))
    for a in range(3):
        Nl[a] = M[:, a, 0] * N[:, 0] + M[:, a, 1] * N[:, 1] + M[:, a, 2] * N[:, 2]
        for v in range(3):
            Vl[v, a] = M[:, a, 0] * V[:, v, 0] + M[:, a, 1] * V[:, v, 1] + M[:, a, 2] * V[:, v, 2]
    d = Vl[:, 2] - zc  # (3, k) heights of the emitter corners above the receiver plane
    size = np.sqrt(np.sqrt((N * N).sum(axis=1)))
    full = (d >= -1e-12 * size).all(axis=0)
    part = ~full & (d > 0).any(axis=0)
    tol = front_tolerance(N)
    # receiver corners against the emitter plane: N . (c - v0)
    off = (N * V[:, 0]).sum(axis=1)
    cs = np.stack([N[:, 0] * C[:, v, 0] + N[:, 1] * C[:, v, 1] + N[:, 2] * C[:, v, 2] - off
                   for v in range(3)])
    all_front = (cs > tol).all(axis=0)
    any_front = (cs > tol).any(axis=0)

    def rows_front(sel):
        """Per-row front test for pairs ``sel`` whose receiver straddles the emitter plane."""
        side = Nl[0, sel, None] * (xl[sel, 0] - Vl[0, 0, sel, None])
        side += Nl[1, sel, None] * (xl[sel, 1] - Vl[0, 1, sel, None])
        side += (Nl[2, sel] * (zc[sel] - Vl[0, 2, sel]))[:, None]
        return side > tol[sel, None]

    sel = np.flatnonzero(full & any_front)
    if len(sel):
        whole = len(sel) == k
        x, y = (xl[:, 0], xl[:, 1]) if whole else (xl[sel, 0], xl[sel, 1])
        R = [(Vl[v, 0, sel, None] - x, Vl[v, 1, sel, None] - y, d[v, sel, None]) for v in range(3)]
        vals = contour_sum(R)
        some = ~all_front[sel]
        if some.any():
            vals[some] *= rows_front(sel[some])
        np.maximum(vals, 0.0, out=vals)
        if whole:
            F[:] = vals
        else:
            F[sel] = vals
    sel = np.flatnonzero(part & any_front)
    if len(sel):
        R = np.empty((3, 3, len(sel), q))
        for v in range(3):
            R[v, 0] = Vl[v, 0, sel, None] - xl[sel, 0]
            R[v, 1] = Vl[v, 1, sel, None] - xl[sel, 1]
            R[v, 2] = d[v, sel, None]
        F[sel] = clipped_kernel(R, rows_front(sel))
    return F


def _subdivide(S: np.ndarray) -> np.ndarray:
    """Midpoint split of triangles (k, 3, 3) into (k, 4, 3, 3), orientation kept."""
    a, b, c = S[:, 0], S[:, 1], S[:, 2]
    ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
    return np.stack(
        [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))],
        axis=1,
    )


def _refine(V, N, M, zc, I, J, coarse, bary, w, tol, max_level, rows):
    """Adaptive receiver subdivision for near pairs ``(I, J)`` starting from ``coarse``.

    Each work item is a sub-triangle of receiver ``I[p]`` (a fraction ``4 frac`` of its area)
    with its current estimate.  It is split in four; the children's sum is accepted when it
    differs from the parent's estimate by at most ``tol * 4 frac`` (or at ``max_level``),
    otherwise the children become work items.  ``tol`` is a scalar or one per pair.
    Returns the refined ``F_ij`` per pair.
    """
    tol = np.broadcast_to(np.asarray(tol, dtype=np.float64), (len(I),))
    out = np.zeros(len(I))
    pair = np.arange(len(I))
    S = V[I]
    est = np.asarray(coarse, dtype=np.float64).copy()
    if max_level < 1:  # (no subdivision asked for: the first rule stands)
        return est
    q = len(w)
    step = max(1, rows // (4 * q))
    for level in range(1, max_level + 1):
        frac = 0.25**level
        nxt_pair, nxt_S, nxt_est = [], [], []
        for s in range(0, len(pair), step):
            p = pair[s : s + step]
            ch = _subdivide(S[s : s + step])  # (k, 4, 3, 3)
            k = len(p)
            X = np.matmul(bary, ch).reshape(k, 4 * q, 3)  # (k, 4, q, 3) points
            i, j = I[p], J[p]
            xl = _local_xy(M[i], X)
            vals = _pair_values(xl, zc[i], M[i], V[i], V[j], N[j]).reshape(k, 4, q)
            child = frac * (vals @ w)  # (k, 4)
            ref = child.sum(axis=1)
            done = np.abs(ref - est[s : s + step]) <= tol[p] * 4 * frac
            if level == max_level:
                done[:] = True
            np.add.at(out, p[done], ref[done])
            keep = ~done
            if keep.any():
                nxt_pair.append(np.repeat(p[keep], 4))
                nxt_S.append(ch[keep].reshape(-1, 3, 3))
                nxt_est.append(child[keep].reshape(-1))
        if not nxt_pair:
            break
        pair = np.concatenate(nxt_pair)
        S = np.concatenate(nxt_S)
        est = np.concatenate(nxt_est)
    return out


def _clean_geometry(V: np.ndarray):
    """Non-finite patches zeroed; returns (V, N, unit, area, frames, centroids), degenerate and
    non-finite patches with zero area and normal."""
    bad = ~np.isfinite(V).all(axis=(1, 2))
    V = np.where(bad[:, None, None], 0.0, V)
    N, unit, area = normals_areas(V)
    area[bad] = 0.0
    unit[area <= 0] = 0.0
    return V, N, unit, area, normal_frames(unit), V.mean(axis=1)


def patch_factor_matrix(
    corners,
    receiver_points: int = 6,
    refine: bool = True,
    chunk_bytes: int = 16 * 1024**2,
    threads: int = 2,
    near: float = 3.0,
    tol: float = 1e-5,
    max_level: int = 6,
    check=None,
) -> np.ndarray:
    """Unoccluded form-factor matrix between triangle patches, reciprocity enforced.

    ``F_ij = (1/A_i) int_i F(x -> j) dA_x``: the inner integral is the exact contour integral
    (:func:`core.transport.contour.point_triangle_factor`), the outer one a symmetric
    triangle rule on the receiver.
    Far pairs are integrated once, over the smaller patch, and mirrored; near pairs (centroid
    distance below ``near`` times the larger patch diameter, e.g. patches sharing an edge) are
    integrated in both directions and refined adaptively by splitting the receiver into 4^k
    sub-triangles where needed.  Then ``G = A_i F_ij`` is symmetrised, ``G = (G + G.T) / 2``,
    and ``F = G / A_i``.  Pairs that do not face each other (:func:`facing_mask`) cost nothing.

    Parameters
    ----------
    corners : (m, 3, 3) float
        Patch triangles, front face counter-clockwise.
    receiver_points : {1, 3, 6, 12}
        Points of the receiver rule.
    refine : bool
        Refine near pairs adaptively (if False they get the plain rule, both directions).
    chunk_bytes : int
        Bound on the temporary memory of one chunk (per thread).
    threads : int
        Worker threads for the chunks (numpy releases the GIL).
    near : float
        Near-pair threshold, in larger-patch diameters.
    tol : float
        Absolute tolerance of the adaptive refinement, per unit receiver-area fraction.
    max_level : int
        Deepest receiver subdivision (4^max_level sub-triangles).
    check : callable, optional
        ``check(fraction)`` after every chunk, on the calling thread (progress; it may raise
        to cancel: queued chunks are then dropped).

    Returns
    -------
    F : (m, m) float64
        ``F[i, j]``: fraction of the energy leaving ``i`` that arrives at ``j`` (unoccluded);
        0 on the diagonal, for pairs that do not face each other and for degenerate or
        non-finite patches (their rows and columns are 0).
    """
    V = np.ascontiguousarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    m = len(V)
    G = np.zeros((m, m))
    if m == 0:
        return G
    V, N, unit, area, M, cent = _clean_geometry(V)
    iu, ju = np.nonzero(np.triu(facing_mask(cent, unit, V), 1))
    if len(iu) == 0:
        return G
    diam = np.sqrt(((V - np.roll(V, 1, axis=1)) ** 2).sum(axis=2)).max(axis=1)
    dist = np.sqrt(((cent[iu] - cent[ju]) ** 2).sum(axis=1))
    close = dist < near * np.maximum(diam[iu], diam[ju])
    # Far pairs: one direction, receiver = the smaller patch.  Near pairs: both directions.
    fi, fj = iu[~close], ju[~close]
    swap = area[fj] < area[fi]
    fi, fj = np.where(swap, fj, fi), np.where(swap, fi, fj)
    ni, nj = iu[close], ju[close]
    I = np.concatenate([fi, ni, nj]).astype(np.int64)
    J = np.concatenate([fj, nj, ni]).astype(np.int64)
    n_far = len(fi)

    bary, w = triangle_rule(receiver_points)
    q = len(w)
    pts = np.einsum("qa,max->mqx", bary, V)  # (m, q, 3)
    xl_all = _local_xy(M, pts)  # (m, 2, q) receiver points in their local frames
    zc = (M[:, 2] * V[:, 0]).sum(axis=1)  # local z of each receiver plane
    rows = max(1024, int(chunk_bytes) // (8 * 32))  # ~32 live float64 temporaries per row
    step = max(1, rows // q)
    vals = np.empty(len(I))

    def work(s):
        e = min(s + step, len(I))
        i, j = I[s:e], J[s:e]
        vals[s:e] = _pair_values(xl_all[i], zc[i], M[i], V[i], V[j], N[j]) @ w

    starts = range(0, len(I), step)
    _run(work, starts, threads, check and (lambda k: check(0.6 * k / len(starts))))

    if refine and len(I) > n_far:
        near_idx = np.arange(n_far, len(I))
        parts = _near_parts(near_idx, threads)

        def rwork(idx):
            vals[idx] = _refine(
                V, N, M, zc, I[idx], J[idx], vals[idx], bary, w, tol, max_level, rows
            )

        _run(rwork, parts, threads, check and (lambda k: check(0.6 + 0.4 * k / len(parts))))

    # Reciprocity: G = A_i F_ij, far pairs mirrored, near pairs averaged; F = G / A_i.
    G[I, J] = area[I] * vals
    G[J[:n_far], I[:n_far]] = G[I[:n_far], J[:n_far]]
    G += G.T.copy()
    G *= 0.5
    inv = np.zeros(m)
    np.divide(1.0, area, out=inv, where=area > 0)
    G *= inv[:, None]
    np.fill_diagonal(G, 0.0)
    return G


def _near_parts(idx: np.ndarray, threads: int) -> list[np.ndarray]:
    """The near pairs ``idx`` in parts for the threads: at least 4 per thread (the deep ones
    are not spread evenly), at most ``NEAR_PART`` pairs each (progress after every part)."""
    n = len(idx)
    k = max(1, min(4 * int(threads), n // 64), -(-n // NEAR_PART))
    return np.array_split(idx, k)


def _run(fn, items, threads: int, done=None) -> None:
    """``fn`` over ``items`` on a thread pool; ``done(k)`` after the k-th item on this thread
    (if it raises, the items not started yet are dropped and the exception propagates)."""
    items = list(items)
    if int(threads) <= 1 or len(items) <= 1:
        for k, it in enumerate(items):
            fn(it)
            if done is not None:
                done(k + 1)
        return
    with single_blas():
        pool = ThreadPoolExecutor(int(threads))
        try:
            for k, _ in enumerate(pool.map(fn, items)):
                if done is not None:
                    done(k + 1)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


# --------------------------------------------------------------------------------------------
# Visibility
# --------------------------------------------------------------------------------------------


def _facing(V, unit, cent, area, I, J) -> np.ndarray:
    """The pairs facing each other: some corner of each strictly in front of the other's
    plane, both of non-zero area."""
    pts = V.reshape(-1, 3)
    eps = 1e-9 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) or 1.0)
    offs = (unit * cent).sum(axis=1)
    fi = np.einsum("kx,kvx->kv", unit[I], V[J]).max(axis=1) - offs[I] > eps
    fj = np.einsum("kx,kvx->kv", unit[J], V[I]).max(axis=1) - offs[J] > eps
    return np.flatnonzero(fi & fj & (area[I] > 0) & (area[J] > 0))


def _near_pairs(V, unit, cent, area, I, J, near):
    """``(small, large, refined, smooth_ok)`` per pair: its smaller and larger patch, whether
    the receiver rule over the smaller one needs refining, and whether agreeing points of
    the rule may stand for a refined pair."""
    diam = np.sqrt(((V - np.roll(V, 1, axis=1)) ** 2).sum(axis=2)).max(axis=1)
    dist = np.sqrt(((cent[I] - cent[J]) ** 2).sum(axis=1))
    # The receiver rule (over the smaller patch; the larger is integrated exactly by its
    # contour) is accurate when the smaller patch is small against its distance to the other:
    # ``reach`` bounds that distance from below (the larger patch lies in its plane, within
    # ``rad`` of its centroid). Pairs of very different sizes (a floor patch and the small
    # patches of a box on it) stay cheap, unlike with the dense matrix's max-diameter test.
    small = np.where(area[I] <= area[J], I, J)
    large = np.where(area[I] <= area[J], J, I)
    rad = np.sqrt(((V - cent[:, None, :]) ** 2).sum(axis=2)).max(axis=1)
    height = np.abs(np.einsum("kx,kx->k", unit[large], cent[small] - cent[large]))
    reach = np.maximum(height, dist - rad[large])
    # (the larger patch crossing the smaller one's horizon makes the cosine there vary
    # faster than the rule resolves: such pairs are refined as well)
    below = (np.einsum("kx,kvx->kv", unit[small], V[large] - cent[small][:, None, :])
             < 0).any(axis=1)
    near_small = (reach < near * diam[small]) | below
    # like sizes: the dense matrix's test as well (within ``near`` diameters of the larger)
    uneven = np.maximum(area[I], area[J]) > 4.0 * np.minimum(area[I], area[J])
    refined = near_small | (~uneven & (dist < near * np.maximum(diam[I], diam[J])))
    # (both wholly in front of each other and apart: the rule's points cannot miss a peak or
    # the edge of a part the other's plane hides)
    beyond = (np.einsum("kx,kvx->kv", unit[large], V[small] - cent[large][:, None, :])
              <= 0).any(axis=1)
    smooth_ok = (reach >= NEAR_KEEP_REACH * diam[small]) & ~below & ~beyond
    return small, large, refined, smooth_ok


def pair_factors(
    corners,
    I,
    J,
    receiver_points: int = 6,
    near: float = 3.0,
    tol: float = 1e-5,
    max_level: int = 6,
    threads: int = 2,
    check=None,
    coarse=None,
) -> np.ndarray:
    """``A_i F_ij`` (unoccluded, reciprocity enforced) for listed patch pairs only.

    The pairwise form of :func:`patch_factor_matrix`, with its point rule and adaptive receiver
    refinement, but every pair integrated once, over its smaller patch (near pairs refined
    unless the rule's points agree where nothing can hide between them: ``NEAR_SPREAD``).
    Used by the hierarchical solver for the near-field leaf links, where a dense matrix is out
    of the question.

    Parameters
    ----------
    corners : (m, 3, 3) float
    I, J : (k,) int
        Pairs, ``I[p] != J[p]``.
    tol : float or (k,) float
        Absolute error allowed on ``F_ij`` and ``F_ji`` by the near pairs' adaptive
        refinement, for all pairs or per pair (a pair whose light matters little may be
        integrated coarsely).

    check : callable, optional
        ``check(fraction)`` after each block of pairs (progress; it may raise to cancel).
    coarse : (k,) bool, optional
        Pairs whose first receiver rule stands, near or not: the caller bounds their error
        otherwise (a near-coplanar pair's whole factor may be under its tolerance).

    Returns
    -------
    G : (k,) float
        ``A_i F_ij = A_j F_ji``; 0 for pairs that do not face each other.
    """
    I = np.asarray(I, dtype=np.int64).ravel()
    J = np.asarray(J, dtype=np.int64).ravel()
    out = np.zeros(len(I))
    if len(I) == 0:
        return out
    tol = np.broadcast_to(np.asarray(tol, dtype=np.float64), (len(I),))
    used, inv = np.unique(np.concatenate([I, J]), return_inverse=True)
    I, J = inv[: len(I)], inv[len(I):]
    V, N, unit, area, M, cent = _clean_geometry(
        np.ascontiguousarray(corners, dtype=np.float64).reshape(-1, 3, 3)[used])
    face = _facing(V, unit, cent, area, I, J)
    if len(face) == 0:
        return out
    I, J, tol = I[face], J[face], tol[face]
    coarse = (np.zeros(len(face), dtype=bool) if coarse is None
              else np.asarray(coarse, dtype=bool).ravel()[face])
    small, large, refined, smooth_ok = _near_pairs(V, unit, cent, area, I, J, near)
    # Every pair is integrated once, over its smaller patch (the larger one exactly by its
    # contour): F_small->large within ``tol`` makes G = A_small F within A_small tol, so the
    # other direction's F = G / A_large is within tol too. (Near pairs of like sizes were
    # integrated both ways and averaged: twice the work for an error already within tol.)
    RI, RJ = small, large
    bary, w = triangle_rule(receiver_points)
    q = len(w)
    zc = (M[:, 2] * V[:, 0]).sum(axis=1)
    rows = max(1024, int(16 * 1024**2) // (8 * 32))
    step = max(1, rows // q)
    vals = np.empty(len(RI))
    spread = np.empty(len(RI))

    def work(s):
        e = min(s + step, len(RI))
        i, j = RI[s:e], RJ[s:e]
        X = np.einsum("qa,kax->kqx", bary, V[i])
        pv = _pair_values(_local_xy(M[i], X), zc[i], M[i], V[i], V[j], N[j])
        vals[s:e] = pv @ w
        spread[s:e] = pv.max(axis=1) - pv.min(axis=1)

    blocks = range(0, len(RI), step)
    # (the refinement of the near pairs takes most of the time: the first pass 20 %)
    _run(work, blocks, threads,
         done=None if check is None else lambda k: check(0.2 * k / max(len(blocks), 1)))
    # (a near pair whose points agree, with no peak that could hide between them, keeps them)
    near_idx = np.flatnonzero(refined & ~coarse
                              & ~(smooth_ok & (spread <= NEAR_SPREAD * tol)))
    if len(near_idx):
        parts = _near_parts(near_idx, threads)

        def rwork(idx):
            vals[idx] = _refine(V, N, M, zc, RI[idx], RJ[idx], vals[idx], bary, w,
                                tol[idx], max_level, rows)

        _run(rwork, parts, threads, done=None if check is None
             else lambda k: check(0.2 + 0.8 * k / max(len(parts), 1)))
    res = area[RI] * vals
    out[face] = res
    return out
