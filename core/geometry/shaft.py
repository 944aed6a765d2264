"""Shaft culling: which cluster pairs certainly see each other, so their rays need not be cast.

A *cluster* is a small set of nearby points on one plane of one object (up to ``leaf`` items:
texels, or patches with their three corners), together with a padding radius for sources of
finite size (a sphere light). Every ray segment between a point of cluster ``a`` and a point of
cluster ``b`` lies in the convex hull of the two clusters (the *shaft*). A pair is *clear* when
no occluder triangle meets that hull; all its rays would be unblocked, so the callers skip them
and use the unoccluded value, exactly.

The test is conservative (Haines & Wallace, "Shaft culling for efficient ray-cast radiosity",
1994, in the separating-axis form): a triangle is proven outside the hull by an axis on which
their projections do not overlap; a triangle not proven outside counts as a blocker. Candidate
axes: the three coordinate axes (exact bounding boxes, also the broad phase), the triangle's
normal (exact cluster intervals), the clusters' own normals, and the cross products of the
shaft direction with the triangle's edges (clusters bounded by spheres there). Any axis is
sound, so approximations only cost culling, never correctness. Projections that merely touch
(within ``eps``, float rounding) count as separated: a segment meeting a triangle only on its
plane's boundary would graze it, which the tracer's end offsets ignore as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.chunks import SHAFT_BLOCK
from ..model.numeric import TINY

__all__ = ["Clusters", "make_clusters", "clear_pairs", "clear_matrix", "plane_groups",
           "facing_pairs", "SHAFT_WORK", "CANDIDATE_RAYS"]

SHAFT_WORK = 2e7  # cluster pairs x occluders of one culling pass's bounding-box phase
# the exact tests of one (pair, triangle) candidate cost about as much as this many rays
# (measured: ~1 us against ~0.12 us per Embree ray on 2 cores)
CANDIDATE_RAYS = 8.0


@dataclass
class Clusters:
    """Points grouped into clusters (sorted so cluster ``c`` owns ``points[start[c]:start[c+1]]``).

    Attributes
    ----------
    points : (n, 3) float
    start : (k + 1,) int
    pad : (k,) float
        Radius added around every point of the cluster (finite-size sources).
    lo, hi : (k, 3) float
        Bounding box, padding included.
    centre : (k, 3) float
    radius : (k,) float
        Bounding sphere, padding included.
    normal : (k, 3) float
        Mean unit normal (zero when the normals cancel).
    nlo, nhi : (k,) float
        Exact interval of the cluster's points on its own normal, padding included.
    member : (N,) int
        Cluster of each input item.
    """

    points: np.ndarray
    start: np.ndarray
    pad: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    nlo: np.ndarray
    nhi: np.ndarray
    member: np.ndarray

    def __len__(self) -> int:
        return len(self.pad)


def plane_groups(triangles: np.ndarray, normals: np.ndarray, key: np.ndarray, tol: float):
    """An id per triangle shared by the triangles of one plane and one ``key`` (object).

    Normals are compared to 1e-3 and plane offsets to ``tol``.
    """
    triangles = np.asarray(triangles, dtype=np.float64)
    d = np.einsum("tk,tk->t", normals, triangles[:, 0])
    q = np.column_stack([
        np.asarray(key, dtype=np.float64),
        np.round(normals * 1e3),
        np.round(d / max(float(tol), TINY)),
    ])
    _, ids = np.unique(q, axis=0, return_inverse=True)
    return ids.ravel()


def _morton(x: np.ndarray) -> np.ndarray:
    """63-bit Morton codes of points (n, 3) quantised over their bounding box."""
    lo, hi = x.min(axis=0), x.max(axis=0)
    q = ((x - lo) / np.maximum(hi - lo, TINY) * ((1 << 21) - 1)).astype(np.uint64)
    code = np.zeros(len(x), dtype=np.uint64)
    for bit in range(21):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return code


def make_clusters(points, normals, group, leaf: int = 32, pad=0.0) -> Clusters:
    """Cluster items of ``q`` points each by ``group`` and, inside a group, in Morton order.

    Parameters
    ----------
    points : (N, 3) or (N, q, 3) float
        The points each item's rays may start or end at (already lifted off the surface).
    normals : (N, 3) float
    group : (N,) int
        Items of different groups never share a cluster (use :func:`plane_groups`).
    leaf : int
        Items per cluster at most.
    pad : float or (N,) float
        Padding radius per item (a cluster takes the largest of its items).
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim == 2:
        P = P[:, None, :]
    N, q = P.shape[:2]
    group = np.asarray(group).ravel()
    pad = np.broadcast_to(np.asarray(pad, dtype=np.float64), (N,))
    if N == 0:
        z3, z = np.zeros((0, 3)), np.zeros(0)
        return Clusters(np.zeros((0, 3)), np.zeros(1, int), z, z3, z3, z3, z, z3, z, z,
                        np.zeros(0, int))
    order = np.lexsort((_morton(P.mean(axis=1)), group))
    g = group[order]
    first = np.r_[True, g[1:] != g[:-1]]
    gstart = np.maximum.accumulate(np.where(first, np.arange(N), 0))
    rank = np.arange(N) - gstart
    new = first | (rank % leaf == 0)
    cid_sorted = np.cumsum(new) - 1
    k = int(cid_sorted[-1]) + 1
    member = np.empty(N, dtype=np.int64)
    member[order] = cid_sorted
    counts = np.bincount(cid_sorted, minlength=k)
    item_start = np.r_[0, np.cumsum(counts)]
    pts = P[order].reshape(-1, 3)
    start = item_start * q
    cpad = np.maximum.reduceat(pad[order], item_start[:-1])
    lo = np.minimum.reduceat(pts, start[:-1], axis=0) - cpad[:, None]
    hi = np.maximum.reduceat(pts, start[:-1], axis=0) + cpad[:, None]
    centre = 0.5 * (lo + hi)
    owner = np.repeat(np.arange(k), counts * q)
    radius = np.sqrt(np.maximum.reduceat(
        ((pts - centre[owner]) ** 2).sum(axis=1), start[:-1]
    )) + cpad
    nrm = np.asarray(normals, dtype=np.float64)[order]
    nsum = np.add.reduceat(nrm, item_start[:-1], axis=0)
    nlen = np.linalg.norm(nsum, axis=1)
    unit = nsum / np.maximum(nlen, TINY)[:, None]
    normal = np.where(nlen[:, None] > 0.5 * counts[:, None], unit, 0.0)
    proj = np.einsum("ik,ik->i", pts, normal[owner])
    nlo = np.minimum.reduceat(proj, start[:-1]) - cpad
    nhi = np.maximum.reduceat(proj, start[:-1]) + cpad
    return Clusters(pts, start, cpad, lo, hi, centre, radius, normal, nlo, nhi, member)


def _normal_intervals(C: Clusters, tn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact interval of every cluster on every triangle normal: (k, T) min and max."""
    k, T = len(C), len(tn)
    lo = np.empty((k, T))
    hi = np.empty((k, T))
    step = max(1, SHAFT_BLOCK // max(len(C.points), 1))
    for s in range(0, T, step):
        proj = C.points @ tn[s : s + step].T
        lo[:, s : s + step] = np.minimum.reduceat(proj, C.start[:-1], axis=0)
        hi[:, s : s + step] = np.maximum.reduceat(proj, C.start[:-1], axis=0)
    lo -= C.pad[:, None]
    hi += C.pad[:, None]
    return lo, hi


def _interval(C: Clusters, i, u):
    """A sound interval of clusters ``i`` on axes ``u`` (p, 3): the tighter of the bounding
    sphere's and the bounding box's."""
    half = 0.5 * (C.hi[i] - C.lo[i])
    box_c = np.einsum("pk,pk->p", 0.5 * (C.hi[i] + C.lo[i]), u)
    box_r = np.einsum("pk,pk->p", half, np.abs(u))
    sph_c = np.einsum("pk,pk->p", C.centre[i], u)
    sph_r = C.radius[i] * np.linalg.norm(u, axis=1)
    return np.maximum(box_c - box_r, sph_c - sph_r), np.minimum(box_c + box_r, sph_c + sph_r)


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


def _box_corners(C: Clusters, i) -> np.ndarray:
    """(p, 8, 3) corners of the bounding boxes of clusters ``i``."""
    lo, hi = C.lo[i][:, None, :], C.hi[i][:, None, :]
    return lo + _CORNERS[None] * (hi - lo)


def _edge_planes_separate(tv, XA, XB, eps) -> np.ndarray:
    """Whether a plane through one of the edges of triangle ``tv[p]`` separates it from the
    hull of points ``XA[p] | XB[p]`` (p, 8, 3): per edge, the points' angles about the edge's
    line, measured from the triangle's side, must span an open wedge of at most pi."""
    X = np.concatenate([XA, XB], axis=1)  # (p, 16, 3)
    out = np.zeros(len(tv), dtype=bool)
    for e in range(3):
        v0, v1, w = tv[:, e], tv[:, (e + 1) % 3], tv[:, (e + 2) % 3]
        ed = v1 - v0
        ed /= np.maximum(np.linalg.norm(ed, axis=1), TINY)[:, None]
        pw = w - v0
        pw -= np.einsum("pk,pk->p", pw, ed)[:, None] * ed
        pw /= np.maximum(np.linalg.norm(pw, axis=1), TINY)[:, None]
        qw = np.cross(ed, pw)
        rel = X - v0[:, None, :]
        x = np.einsum("pnk,pk->pn", rel, pw)
        y = np.einsum("pnk,pk->pn", rel, qw)
        ang = np.mod(np.arctan2(y, x), 2.0 * np.pi)
        r = np.hypot(x, y)
        ok = (r > eps).all(axis=1)
        lo, hi = ang.min(axis=1), ang.max(axis=1)
        # a wedge clear of the triangle's direction (angle 0) by more than eps at every point
        margin = eps / np.maximum(r.min(axis=1), TINY)
        out |= ok & (lo > margin) & (hi < 2.0 * np.pi - margin) & (hi - lo < np.pi - margin)
    return out


def _separated(A, B, ap, bp, tv, te, eps) -> np.ndarray:
    """Whether triangle ``tv[i]`` (edges ``te[i]``) is proven outside the shaft of clusters
    ``A[ap[i]]`` and ``B[bp[i]]``, by the axes beyond the triangle's own plane."""
    sep = np.zeros(len(ap), dtype=bool)
    # each cluster's own plane: the other cluster bounded by its sphere / box
    for X, Y, xi, yi in ((A, B, ap, bp), (B, A, bp, ap)):
        u = X.normal[xi]
        ylo, yhi = _interval(Y, yi, u)
        lo = np.minimum(X.nlo[xi], ylo)
        hi = np.maximum(X.nhi[xi], yhi)
        tp = np.einsum("pvk,pk->pv", tv, u)
        ok = np.linalg.norm(u, axis=1) > 0
        sep |= ok & ((tp.min(axis=1) >= hi - eps) | (tp.max(axis=1) <= lo + eps))
    # the shaft's sides: the shaft direction crossed with each triangle edge
    dirn = B.centre[bp] - A.centre[ap]
    for e in range(3):
        u = np.cross(dirn, te[:, e])
        alo_, ahi_ = _interval(A, ap, u)
        blo_, bhi_ = _interval(B, bp, u)
        lo = np.minimum(alo_, blo_)
        hi = np.maximum(ahi_, bhi_)
        tp = np.einsum("pvk,pk->pv", tv, u)
        tol = eps * np.linalg.norm(u, axis=1)
        ok = tol > 0
        sep |= ok & ((tp.min(axis=1) >= hi - tol) | (tp.max(axis=1) <= lo + tol))
    # planes through each triangle edge: the hull (its clusters' box corners) seen from the
    # edge's line must fit in a wedge of at most pi that leaves out the triangle's side
    rest = ~sep
    if rest.any():
        sep[rest] = _edge_planes_separate(
            tv[rest], _box_corners(A, ap[rest]), _box_corners(B, bp[rest]), eps
        )
    return sep


def clear_pairs(A: Clusters, B: Clusters, pa, pb, occluders, eps: float,
                chunk: int = SHAFT_BLOCK, max_candidates: float | None = None):
    """Whether the shaft of each cluster pair ``(A[pa[i]], B[pb[i]])`` is free of occluders.

    Parameters
    ----------
    A, B : Clusters
    pa, pb : (p,) int
        Cluster pairs to test.
    occluders : (T, 3, 3) float
        Every triangle rays can hit.
    eps : float
        Absolute tolerance: projections overlapping less than this are separated.
    chunk : int
        Bound on pair x triangle tests held at once.
    max_candidates : float, optional
        Give up (return None) when more (pair, triangle) candidates than this survive the
        bounding-box phase: the exact tests would cost more than the rays they can save.

    Returns
    -------
    clear : (p,) bool, or None when over ``max_candidates``
    """
    pa = np.asarray(pa, dtype=np.int64)
    pb = np.asarray(pb, dtype=np.int64)
    clear = np.ones(len(pa), dtype=bool)
    tri = np.asarray(occluders, dtype=np.float64).reshape(-1, 3, 3)
    if len(pa) == 0 or len(tri) == 0:
        return clear
    T = len(tri)
    tlo, thi = tri.min(axis=1), tri.max(axis=1)

    def overlaps(a, b):
        plo = np.minimum(A.lo[a], B.lo[b]) - eps
        phi = np.maximum(A.hi[a], B.hi[b]) + eps
        over = np.ones((len(a), T), dtype=bool)
        for axis in range(3):
            over &= plo[:, axis, None] <= thi[None, :, axis]
            over &= tlo[None, :, axis] <= phi[:, axis, None]
        return over

    if max_candidates is not None and len(pa) > 32:
        # estimate the candidates from a sample of the pairs before paying for all of them
        probe = np.linspace(0, len(pa) - 1, 32).astype(np.int64)
        if overlaps(pa[probe], pb[probe]).sum() * len(pa) / 32 > max_candidates:
            return None
    # broad phase: bounding boxes of the shaft and of each triangle
    cand_p, cand_t = [], []
    total = 0
    step = max(1, chunk // T)
    for s in range(0, len(pa), step):
        p, t = np.nonzero(overlaps(pa[s : s + step], pb[s : s + step]))
        total += len(p)
        if max_candidates is not None and total > max_candidates:
            return None
        cand_p.append(p + s)
        cand_t.append(t)
    p = np.concatenate(cand_p)
    t = np.concatenate(cand_t)
    if len(p) == 0:
        return clear
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    tn = cross / np.maximum(np.linalg.norm(cross, axis=1), TINY)[:, None]
    td = np.einsum("tk,tk->t", tn, tri[:, 0])
    edges = tri - np.roll(tri, 1, axis=1)  # (T, 3, 3)
    used = np.unique(t)  # triangle planes: exact cluster intervals, only where needed
    (alo, ahi), (blo, bhi) = _normal_intervals(A, tn[used]), _normal_intervals(B, tn[used])
    col = np.searchsorted(used, t)
    ap, bp = pa[p], pb[p]
    hmin = np.minimum(alo[ap, col], blo[bp, col])
    hmax = np.maximum(ahi[ap, col], bhi[bp, col])
    keep = ~((hmin >= td[t] - eps) | (hmax <= td[t] + eps))
    p, t, ap, bp = p[keep], t[keep], ap[keep], bp[keep]
    # the remaining candidates in rounds: a pair is blocked by its first unseparated triangle,
    # so its other candidates need no test (round r tests the r-th candidate of every
    # undecided pair; after two rounds, all the rest at once)
    first = np.r_[True, p[1:] != p[:-1]]
    rank = np.arange(len(p)) - np.maximum.accumulate(np.where(first, np.arange(len(p)), 0))
    blocked = np.zeros(len(pa), dtype=bool)
    for r in (0, 1, None):
        sel = (rank == r) if r is not None else (rank > 1)
        sel &= ~blocked[p]
        for idx in np.array_split(np.flatnonzero(sel), max(1, int(sel.sum()) // 200_000 + 1)):
            if len(idx) == 0:
                continue
            sep = _separated(A, B, ap[idx], bp[idx], tri[t[idx]], edges[t[idx]], eps)
            blocked[p[idx[~sep]]] = True
    clear &= ~blocked
    return clear


def facing_pairs(A: Clusters, B: Clusters, eps: float) -> np.ndarray:
    """(len(A), len(B)) bool: cluster pairs that can exchange light at all, i.e. neither lies
    wholly behind the other's plane (planar clusters; clusters without a normal always can)."""
    out = np.ones((len(A), len(B)), dtype=bool)
    for X, Y, transpose in ((B, A, True), (A, B, False)):
        has = np.linalg.norm(X.normal, axis=1) > 0
        xi = np.flatnonzero(has)
        if len(xi) == 0:
            continue
        # Y's boxes on each X normal: centre . n +- half . |n|
        c = 0.5 * (Y.hi + Y.lo) @ X.normal[xi].T  # (kY, kx)
        r = 0.5 * (Y.hi - Y.lo) @ np.abs(X.normal[xi]).T
        ahead = (c + r) > X.nlo[xi][None, :] + eps  # some of Y in front of X's plane
        if transpose:
            out[:, xi] &= ahead
        else:
            out[xi, :] &= ahead.T
    return out


def clear_matrix(A: Clusters, B: Clusters, occluders, eps: float, need=None,
                 max_candidates: float | None = None):
    """(len(A), len(B)) bool: :func:`clear_pairs` for every cluster pair (or those ``need``ed);
    None when over ``max_candidates``."""
    out = np.zeros((len(A), len(B)), dtype=bool)
    if need is None:
        pa, pb = np.nonzero(np.ones_like(out))
    else:
        pa, pb = np.nonzero(need)
    ok = clear_pairs(A, B, pa, pb, occluders, eps, max_candidates=max_candidates)
    if ok is None:
        return None
    out[pa, pb] = ok
    return out
