"""Per-texel gather of irradiance from patches: analytic unoccluded term x ray-traced visibility."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from ..geometry.patches import THREE_POINT_RULE
from ..geometry.shaft import (
    CANDIDATE_RAYS,
    SHAFT_WORK,
    clear_matrix,
    facing_pairs,
    make_clusters,
    plane_groups,
)
from ..model.chunks import PAIR_BLOCK, STEP_BLOCK
from ..model.numeric import TINY
from ..model.parallel import single_blas
from .contour import point_triangle_factor
from .gather_visibility import gather_chunk
from .source_cut import WHOLE_MIN_SOURCES, whole_triangles

BEHIND_TOLERANCE = 1e-5  # unoccluded_factors: behind a source by this share of the sizes
FAR_RADIUS_CLASS = 2.0  # far_from_sources: the sources' radii within a class differ by at most this
# unoccluded_factors: sources farther than this many of their sizes take the centroid kernel,
# nearer ones (beyond ``near``) a 3-point rule; the direct gathers' whole emitter triangles
# (core.transport.source_cut) sum their light over fewer, larger sources than their patches did (the
# 100-panel hall's floor: at most 0.097 % off the closed form per point at 6, 0.039 % at 8,
# 0.041 % with the patches)
MID_ZONE = 8.0

# the direct gathers: emitters closer than this many of their sizes get the exact contour
# integral
DIRECT_NEAR = 3.0


def unoccluded_factors(x, n, src, near, origin, mid=MID_ZONE):
    """Point-to-patch form factors for every (point, source) pair of a chunk.

    Three zones by the distance to the source's centroid, in units of the source's longest
    edge: closer than ``near``, the exact contour integral; up to ``mid``, a 3-point rule on
    the source (error ~ (size / r)^4); beyond, the centroid kernel ``A cos cos / (pi r^2)``
    evaluated with matrix products in float32 (measured in a closed cube: the factors of a
    point sum to 1 within 2.4e-4 on average, 1e-3 at worst). ``near=None``
    evaluates every pair exactly.

    Returns
    -------
    (c, e) float
    """
    corners, centroid, normal, area, size, rule_points = src
    c, e = len(x), len(corners)
    if near is None:
        return point_triangle_factor(
            np.repeat(x, e, axis=0), np.repeat(n, e, axis=0), np.tile(corners, (c, 1, 1))
        ).reshape(c, e)
    # sources that every point of the chunk lies behind give it nothing: their columns stay 0
    # (a chunk of nearby points faces the fronts or the backs of two-sided emitters, not both)
    lo, hi = x.min(axis=0), x.max(axis=0)
    ahead = (np.einsum("ej,ej->e", normal, 0.5 * (lo + hi) - centroid)
             + np.abs(normal) @ (0.5 * (hi - lo)))  # the largest n_j . (x - c_j) over the box
    live = ahead > -BEHIND_TOLERANCE * (size + float(np.linalg.norm(hi - lo)))
    if not live.all():
        F = np.zeros((c, e))
        if live.any():
            F[:, live] = unoccluded_factors(x, n, tuple(a[live] for a in src), near, origin,
                                             mid)
        return F
    X = (x - origin).astype(np.float32)
    C = (centroid - origin).astype(np.float32)
    n32 = n.astype(np.float32)
    nj32 = normal.astype(np.float32)
    # far field in float32, in place: F = A max(cos_x, 0) max(cos_j, 0) / (pi r^4)
    cos_x = n32 @ C.T
    cos_x -= np.einsum("ij,ij->i", n32, X)[:, None]  # n_x . (c_j - x)
    cos_j = X @ nj32.T
    cos_j -= np.einsum("ij,ij->i", nj32, C)[None, :]  # n_j . (x - c_j)
    r2 = X @ C.T
    r2 *= -2.0
    r2 += np.einsum("ij,ij->i", X, X)[:, None]
    r2 += np.einsum("ij,ij->i", C, C)[None, :]
    # pairs closer than ``near`` sizes are recomputed exactly below: a floor keeps the far-field
    # kernel finite (no float32 overflow at r -> 0)
    np.maximum(r2, ((0.5 * size) ** 2).astype(np.float32)[None, :], out=r2)
    F = np.maximum(cos_x, 0.0, out=cos_x)
    F *= np.maximum(cos_j, 0.0)
    F /= r2
    F /= r2
    F *= (area / np.pi).astype(np.float32)[None, :]
    F = F.astype(np.float64)
    size2 = size[None, :] ** 2
    # near and mid pairs that can exchange light at all: x in front of j's plane (exact from the
    # centroid, j is planar) and j not wholly below x's tangent plane. This drops the many
    # coplanar neighbours on the same surface before any per-pair work.
    tol_j = (1e-6 * size)[None, :]
    # (float32 thresholds: the (c, e) comparisons stay in float32, 10 % of this function)
    pair = r2 < ((mid * mid) * size2).astype(np.float32)
    pair &= cos_j > tol_j.astype(np.float32)
    ii, jj = np.nonzero(pair)
    if len(ii):
        unsure = np.flatnonzero(F[ii, jj] <= 0)  # centroid below the horizon: check corners
        if len(unsure):
            iu, ju = ii[unsure], jj[unsure]
            rel = corners[ju] - x[iu][:, None, :]
            above = np.einsum("pk,pvk->pv", n[iu], rel).max(axis=1) > 1e-9 * size[ju]
            drop = unsure[~above]
            F[ii[drop], jj[drop]] = 0.0
            keep = np.ones(len(ii), dtype=bool)
            keep[drop] = False
            ii, jj = ii[keep], jj[keep]
        is_near = r2[ii, jj] < (near * near) * size2[0, jj]
        ni, nj = ii[is_near], jj[is_near]
        F[ni, nj] = point_triangle_factor(x[ni], n[ni], corners[nj])
        mi, mj = ii[~is_near], jj[~is_near]
        d = rule_points[mj] - x[mi][:, None, :]  # (p, 3 rule points, 3)
        r2m = np.maximum(np.einsum("pqk,pqk->pq", d, d), TINY)
        cx = np.maximum(np.einsum("pk,pqk->pq", n[mi], d), 0.0)
        cy = np.maximum(-np.einsum("pk,pqk->pq", normal[mj], d), 0.0)
        F[mi, mj] = (cx * cy / (r2m * r2m)).sum(axis=1) * (area[mj] / (3.0 * np.pi))
    return F


class _Channels:
    """Source radiosity ``(e, c)`` for the products a gather needs.

    When every source feeds at most one channel (the direct gather: one channel per emitter
    group, so ``c`` grows with the emitters) the products go through the one channel index of
    each source and cost ``O(pairs + rays)`` instead of ``O((pairs + rays) c)``; the values
    are the same sums, added in another order."""

    def __init__(self, W: np.ndarray):
        self.W = W
        self.e, self.c = W.shape
        nz = W > 0
        self.one_hot = self.c > 4 and bool((nz.sum(axis=1) <= 1).all())
        if self.one_hot:
            self.ch = np.argmax(nz, axis=1)
            self.val = W[np.arange(self.e), self.ch]
            self.S = csr_matrix((self.val, (np.arange(self.e), self.ch)), shape=W.shape)
            self.I = csr_matrix((np.ones(self.e), (np.arange(self.e), self.ch)), shape=W.shape)

    def times(self, F: np.ndarray) -> np.ndarray:
        """``F @ W`` for (p, e) ``F``."""
        if not self.one_hot:
            return F @ self.W
        return np.asarray((self.S.T @ F.T).T)

    def group_sums(self, F: np.ndarray) -> np.ndarray:
        """(p, channels): the columns of (p, e) ``F`` summed by their source's channel."""
        return np.asarray((self.I.T @ F.T).T)

    def ray_sums(self, point_of, j, w, c: int) -> np.ndarray:
        """``out[i] = sum over rays r of point i of w_r W[j_r] / weight`` as (c, channels),
        for ray weights ``w`` that already include the division by the sampling weight."""
        if not self.one_hot:
            return row_sums(point_of, self.W[j] * w[:, None], c)
        return np.bincount(point_of * self.c + self.ch[j], weights=self.val[j] * w,
                           minlength=c * self.c).reshape(c, self.c)


def gather_irradiance(
    points: np.ndarray,
    normals: np.ndarray,
    src_corners: np.ndarray,
    src_radiosity: np.ndarray,
    tracer,
    offset: float,
    rays: int,
    rng: np.random.Generator,
    near: float | None = 2.0,
    refine_factor: int = 4,
    chunk_pairs: int = PAIR_BLOCK,
    record: dict | None = None,
    shafts: tuple | None = None,
    check=None,
    phase: tuple | None = None,
    shared: tuple | None = None,
    parents: tuple | None = None,
    whole: bool | None = None,
    near_hit: float | None = None,
    kernel_shares: bool = False,
) -> tuple[np.ndarray, dict]:
    """Irradiance ``H(x) = sum_j F(x -> j) V(x, j) W_j`` at surface points, with shadows.

    The unoccluded factors ``F(x -> j)`` are analytic: the exact contour integral for sources
    within ``near`` source sizes (all sources when ``near`` is None), the centroid kernel
    further away. Visibility comes from ``rays`` shadow rays per point, distributed over the
    sources by systematic sampling proportional to ``F(x -> j) sum_c W_jc``, each to a uniform
    random point of its source; each channel is the unoccluded irradiance times the visible
    share of that channel's ray weights (a ratio estimator: exact and noise-free where the
    sources are all visible or all hidden). Points whose rays disagree (penumbrae, contact
    shadows) get ``refine_factor * rays`` more rays.

    Parameters
    ----------
    points : (s, 3) float
    normals : (s, 3) float
        Unit normals at the points.
    src_corners : (e, 3, 3) float
        Source patches.
    src_radiosity : (e, c) float
        Radiosity leaving each source (W / m^2), >= 0, per channel (any number of channels;
        every channel shares the same rays).
    tracer : Tracer or None
        None computes the unoccluded irradiance (no shadows, no rays).
    offset : float
        Absolute ray offset (scale-relative tolerance times scene size).
    rays : int
        Shadow rays per point in the first pass.
    rng : numpy.random.Generator
    near : float or None
        Near-field threshold in source sizes; None evaluates every pair exactly.
    refine_factor : int
    chunk_pairs : int
        Bound on point x source pairs held at once.
    record : dict, optional
        Keep what is needed to evaluate the same estimator for other source radiosities
        without tracing again (:func:`regather`): every source is kept (zero ones too, with a
        small defensive sampling weight), and the dict receives ``F`` (s, e) float32
        unoccluded factors, ``point``, ``source`` and ``visible`` per ray, and ``weight``
        (e,) the sampling weight of each source.
    near_hit : float, optional
        With ``record``: ``near`` (s,) int, the rays of each point whose end lies nearer
        than ``near_hit`` times the square root of their source's area (the points whose
        bounce light :func:`core.texels.final_gather.near_light` reads where it comes from).
    shafts : (Clusters, occluders, eps), optional
        Shaft culling (:mod:`core.geometry.shaft`): ``Clusters`` of the points (lifted by
        ``offset``),
        every triangle rays can hit, and the tolerance. Point-source pairs whose cluster pair
        is proven clear contribute their unoccluded irradiance exactly and get no rays; the
        rays go to the other sources only. Skipped when the test would exceed
        ``core.geometry.shaft.SHAFT_WORK``.
    check : callable, optional
        ``check(fraction)`` after every chunk of points, with the share of the points done
        (progress; it may raise to cancel the bake).
    phase : ((s,) int, K), optional
        The points are the K filter points of texels, point ``i`` at phase ``ph[i]`` of its
        texel: a texel's points share out their strata (:func:`visibility_pass`), so that
        ``rays`` per point give the texel K times as many.
    shared : ((s,) int, (t, 3) float, (t, 3) float), optional
        ``(index, centres, centre_normals)``: point ``i`` with ``index[i] >= 0`` takes the
        unoccluded factors of the point ``centres[index[i]]`` (normal
        ``centre_normals[index[i]]``) instead of its own, for sampling and for the unoccluded
        term alike; its rays still start at the point. The filter points of a texel far from
        every source (relative to the footprint) share its centre's factors: they vary by
        the footprint's second order there, and what the filter integrates is visibility.
    parents : ((e,) int, (t, 3, 3) float), optional
        Each source's triangle and the triangles: every triangle all of whose patches are
        sources of one radiosity may be taken whole (:mod:`core.transport.source_cut`): the same
        unoccluded factors, the shadow rays spread over the triangle instead of by its
        patches' factors. Not with ``record`` (whose sources are the patches).
    whole : bool, optional
        With ``parents``: take such triangles whole (True), or keep the patches (False);
        None: whole where there are :data:`core.transport.source_cut.WHOLE_MIN_SOURCES` sources or
        more.
    kernel_shares : bool
        Each source's visible share by its rays' kernel at their ends
        (:func:`core.transport.gather_visibility.kernel_weights`: the share of its
        irradiance, not of its area), for the direct light of large sources seen from near
        (lights and emitters at texels). The indirect gather keeps area shares: its near
        patches' kernels peak under the point, and the weights' noise outweighed the gain
        there (light_sun's floor 0.41 % -> 0.45 % against Cycles).

    Returns
    -------
    H : (s, c) float
    stats : dict
        ``rays`` cast, ``penumbra_points`` refined, and with ``shafts``: ``clear_points``
        (points all of whose light is proven unoccluded: no rays) and ``clear_share`` (the
        share of the sampling weight proven unoccluded).
    """
    s = len(points)
    H = np.zeros((s, src_radiosity.shape[1]))
    stats = {"rays": 0, "penumbra_points": 0, "clear_points": 0, "clear_weight": 0.0,
             "weight": 0.0}
    keep = np.flatnonzero((src_radiosity > 0).any(axis=1))
    if record is not None:
        keep = np.arange(len(src_radiosity))
        record.update(
            F=np.zeros((s, len(keep)), dtype=np.float32),
            point=[], source=[], visible=[], weight=np.zeros(len(keep)),
        )
        if near_hit is not None:
            record.update(near_hit=float(near_hit), near=np.zeros(s, dtype=np.int32))
    if s == 0 or len(keep) == 0:
        if record is not None:
            _finish_record(record)
        return H, stats
    corners = src_corners[keep]
    W_src = src_radiosity[keep]
    if whole is None:
        whole = len(keep) >= WHOLE_MIN_SOURCES
    if parents is not None and record is None and whole:
        taken = whole_triangles(np.asarray(parents[0])[keep], parents[1], corners, W_src)
        if taken is not None:
            corners, W_src = taken
    chan = _Channels(W_src)
    src = source_table(corners)
    origin = points.mean(axis=0)
    e = len(corners)
    weight_e = W_src.sum(axis=1)  # importance weight per unit factor
    if record is not None:
        # defensive: every source keeps a share, so other radiosities stay estimable
        weight_e = weight_e + 1e-3 * max(float(weight_e.mean()), TINY)
        record["weight"] = weight_e
    per_chunk = max(1, chunk_pairs // e)
    starts = list(range(0, s, per_chunk))
    shaft = None
    if shafts is not None and tracer is not None:
        shaft = source_shafts(shafts, corners, src[2], offset, s * rays)

    def factors(start):
        sl = slice(start, min(s, start + per_chunk))
        return _chunk_factors(points[sl], normals[sl], src, near, origin, shared, shaft, sl)

    # the factors of the next chunk are computed on a worker thread (numpy releases the GIL)
    # while this thread traces the current chunk's shadow rays
    with single_blas(), ThreadPoolExecutor(1) as pool:
        pending = pool.submit(factors, starts[0])
        for k, start in enumerate(starts):
            F, rid = pending.result()
            if k + 1 < len(starts):
                pending = pool.submit(factors, starts[k + 1])
            gather_chunk(F, rid, start, points, normals, src, chan, weight_e, tracer, offset,
                         rays, rng, refine_factor, stats, H, record, shaft, phase,
                         kernel=kernel_shares)
            if check is not None:
                check((k + 1) / len(starts))
    if record is not None:
        if shaft is not None:
            record["shaft"] = shaft
        _finish_record(record)
    if stats["weight"] > 0:
        stats["clear_share"] = stats["clear_weight"] / stats["weight"]
    return H, stats


def source_table(corners: np.ndarray) -> tuple:
    """What the factors of sources ``(e, 3, 3)`` read: their corners, centroids, unit
    normals, areas, longest edges and :data:`THREE_POINT_RULE` points ``(e, 3, 3)``."""
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    return (
        corners,
        corners.mean(axis=1),
        cross / np.maximum(norm, TINY)[:, None],
        0.5 * norm,
        np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1),
        np.einsum("qb,ebx->eqx", THREE_POINT_RULE, corners),
    )


def _chunk_factors(points, normals, src, near, origin, shared, shaft, sl):
    """A chunk's unoccluded factors as rows ``(r, e)`` and the row of each point (None: one
    row per point). Points sharing a centre's factors (``shared``, and with shaft culling a
    cluster: its proven-clear sources) share a row, and with it every per-source array of
    the chunk: the sampling tables, the unoccluded and proven-clear sums. ``sl``: the
    chunk's slice of the gather's points (``points``, ``normals`` already sliced)."""
    if shared is None:
        return unoccluded_factors(points, normals, src, near, origin), None
    index = np.asarray(shared[0][sl], dtype=np.int64)
    own = np.flatnonzero(index < 0)
    rest = np.flatnonzero(index >= 0)
    key = index[rest]
    if shaft is not None:
        key = key * (int(shaft[0].max(initial=0)) + 1) + shaft[0][sl.start + rest]
    u, first, inv = np.unique(key, return_index=True, return_inverse=True)
    rid = np.empty(len(index), dtype=np.int64)
    rid[own] = np.arange(len(own))
    rid[rest] = len(own) + inv.ravel()
    F = np.empty((len(own) + len(u), len(src[0])))
    if len(own):
        F[: len(own)] = unoccluded_factors(points[own], normals[own], src, near, origin)
    if len(u):
        c_ = index[rest[first]]
        F[len(own):] = unoccluded_factors(shared[1][c_], shared[2][c_], src, near, origin)
    return F, rid


def far_from_sources(points: np.ndarray, reach: np.ndarray, corners: np.ndarray,
                     ratio: float) -> np.ndarray:
    """(s,) bool: the points farther than ``ratio`` times their ``reach`` from every point of
    every source (each source's centroid farther than that plus the source's radius about
    it); True for all when there is no source.

    Parameters
    ----------
    points : (s, 3) float
    reach : (s,) float
    corners : (e, 3, 3) float
        The sources.
    ratio : float
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.ones(len(points), dtype=bool)
    if len(corners) == 0 or len(points) == 0:
        return out
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    centroid = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centroid[:, None, :], axis=2).max(axis=1)  # (e,)
    bound = ratio * np.asarray(reach, dtype=np.float64).reshape(-1)
    # the sources in classes of radius within a factor FAR_RADIUS_CLASS. In each, a k-d tree
    # of the centroids: a point whose nearest centroid is within the bound plus the class's
    # smallest radius is near; beyond the bound plus its largest radius, far from the class;
    # the points in between take the exact test against the candidates' own radii
    order = np.argsort(radius)
    r_sorted = radius[order]
    lo = 0
    while lo < len(order) and out.any():
        hi = max(lo + 1, int(np.searchsorted(
            r_sorted, FAR_RADIUS_CLASS * max(r_sorted[lo], TINY), side="right")))
        members, r_min, r_max = order[lo:hi], r_sorted[lo], r_sorted[hi - 1]
        lo = hi
        live = np.flatnonzero(out)
        tree = cKDTree(centroid[members])
        d1, _ = tree.query(points[live])
        out[live[d1 <= bound[live] + r_min]] = False
        open_ = live[(d1 > bound[live] + r_min) & (d1 <= bound[live] + r_max)]
        step = max(1, STEP_BLOCK // len(members))
        for a in range(0, len(open_), step):
            c = open_[a : a + step]
            lists = tree.query_ball_point(points[c], bound[c] + r_max)
            counts = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
            pi = np.repeat(c, counts)
            ei = members[np.concatenate(lists).astype(np.int64)]
            d = np.linalg.norm(points[pi] - centroid[ei], axis=1) - radius[ei]
            out[pi[d <= bound[pi]]] = False
    return out


def source_shafts(shafts, corners, normals, offset, rays: int, leaf: int = 8):
    """Shaft culling of points against source triangles: ``(point cluster (s,), source
    cluster (e,), clear (kA, kB) bool)``, or None when the test would cost more than half of
    the ``rays`` it could save, or exceed ``SHAFT_WORK``."""
    A, occluders, eps = shafts
    groups = plane_groups(corners, normals, np.zeros(len(corners)), max(eps, TINY) * 10.0)
    B = make_clusters(corners + offset * normals[:, None, :], normals, groups, leaf=leaf)
    if len(A) * len(B) * max(len(occluders), 1) > SHAFT_WORK:
        return None
    # pairs that cannot exchange light need no proof (their factors are 0 anyway)
    need = facing_pairs(A, B, eps)
    M = clear_matrix(A, B, occluders, eps, need=need, max_candidates=0.5 * rays / CANDIDATE_RAYS)
    return None if M is None else (A.member, B.member, M)


def _finish_record(record: dict) -> None:
    # int32 indices: the cache keeps millions of rays
    for key, dtype in (("point", np.int32), ("source", np.int32), ("visible", bool),
                       ("kernel", np.float32)):
        if key == "kernel" and key not in record:
            continue
        parts = record[key]
        record[key] = np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def regather(record: dict, src_radiosity: np.ndarray) -> np.ndarray:
    """The estimator of a recorded :func:`gather_irradiance` call for other source radiosities.

    The same rays (their visibility is geometry), re-weighted by the new radiosity over the
    sampling weights they were drawn with: a ratio estimator of the same kind, exact where a
    point's sources were all visible or all hidden.

    Parameters
    ----------
    record : dict
        Filled by ``gather_irradiance(..., record=record)``.
    src_radiosity : (e, c) float

    Returns
    -------
    (s, c) float
    """
    F = record["F"]
    W = np.asarray(src_radiosity, dtype=np.float64)
    H = (F @ W.astype(np.float32)).astype(np.float64)
    if "shaft" in record:  # the proven-clear part is exact; the ratio applies to the rest
        pc, sc, M = record["shaft"]
        Fc = np.where(M[pc][:, sc], F, 0.0).astype(np.float32)
        Hc = (Fc @ W.astype(np.float32)).astype(np.float64)
        H -= Hc
    else:
        Hc = 0.0
    if len(record["point"]):
        j = record["source"]
        w_ray = W[j] / record["weight"][j][:, None]
        if "kernel" in record:
            w_ray = w_ray * record["kernel"][:, None]
        tot = row_sums(record["point"], w_ray, len(F))
        vis = row_sums(record["point"], w_ray * record["visible"][:, None], len(F))
        frac = np.divide(vis, tot, out=np.ones_like(vis), where=tot > 0)
        H *= frac
    return H + Hc


def row_sums(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``out[i] = values[index == i].sum(0)`` for (k, c) values, by bincount per column."""
    return np.stack(
        [np.bincount(index, weights=values[:, ch], minlength=n) for ch in range(values.shape[1])],
        axis=1,
    )
