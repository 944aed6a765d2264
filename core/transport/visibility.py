"""Visibility between patches: stratified shadow rays between pairs of patches.

The dense path's V (a first pass for every facing pair, more rays for the partly hidden
ones) and the hierarchy's leaf links (:func:`trace_pairs`).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..geometry.sequences import r_sequence
from ..model.chunks import TRACE_BLOCK
from ..model.parallel import single_blas
from .formfactor import normals_areas

__all__ = ["trace_pairs", "visibility_matrix"]


def _sample(tri: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Area-uniform map of unit-square samples ``u, v`` (k, r) onto triangles (k, 3, 3).

    Returns (k, r, 3) points (the square's strata map to strata of the triangle).
    """
    s = np.sqrt(u)
    w2 = s * v
    w1 = s - w2  # s (1 - v)
    o, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.empty(u.shape + (3,))
    for c in range(3):
        out[..., c] = o[:, c, None] + w1 * e1[:, c, None] + w2 * e2[:, c, None]
    return out


def visibility_matrix(
    corners, mask, tracer, rays_per_pair: int, rng: np.random.Generator, offset: float,
    chunk_rays: int = TRACE_BLOCK, first_rays: int = 4, stats: dict | None = None, check=None,
) -> np.ndarray:
    """Fraction of unoccluded segments between patches, ray traced for masked pairs.

    For every pair ``i < j`` with ``mask[i, j]``, segments join stratified points of patch ``i``
    to stratified points of patch ``j`` (a 4-D low-discrepancy set with a seeded random shift
    per pair, mapped area-uniformly onto both triangles); all segments go through
    ``tracer.segments_occluded`` in big batches. Adaptive: every pair first gets the
    ``first_rays`` leading points of the set; only pairs whose segments disagree (partly
    occluded: shadow boundaries) get the remaining ``rays_per_pair - first_rays``.

    Parameters
    ----------
    corners : (m, 3, 3) float
    mask : (m, m) bool
        Pairs to trace (only the upper triangle is read).
    tracer : Tracer
        Counts the rays in ``tracer.rays_cast``.
    rays_per_pair : int
        Rays of a partly occluded pair.
    rng : numpy.random.Generator
    offset : float
        Absolute segment shortening at both ends (``Tolerances.ray_offset * diagonal``).
    chunk_rays : int
        Segments built and traced per chunk.
    first_rays : int
        Rays of every pair in the first pass (``>= rays_per_pair`` disables the second pass).
    stats : dict, optional
        Receives ``pairs`` (masked pairs) and ``mixed`` (partly occluded pairs given the
        second pass).
    check : callable, optional
        ``check(fraction)`` after every traced chunk (progress; it may raise to cancel).

    Returns
    -------
    V : (m, m) float32
        Symmetric; 1 where ``mask`` is False (and on the diagonal).
    """
    C = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
    m = len(C)
    Vis = np.ones((m, m), dtype=np.float32)
    mask = np.asarray(mask, dtype=bool).reshape(m, m)
    I, J = np.nonzero(np.triu(mask, 1))
    r = int(rays_per_pair)
    if len(I) == 0 or r <= 0:
        return Vis
    r0 = max(1, min(int(first_rays), r))
    base = r_sequence(r, 4, 0.5).T[:, None, :]  # (4, 1, r)
    shift = rng.random((len(I), 4))
    if stats is not None:
        stats.update(pairs=len(I), mixed=0)
    blocked0, valid0 = trace_pairs(C, I, J, shift, base[:, :, :r0], tracer, offset, chunk_rays,
                                    check and (lambda f: check(0.5 * f)))
    blocked, valid = blocked0, valid0
    if r > r0:
        # second pass: pairs whose rays disagree, and pairs reaching behind each other's
        # planes (some segments invalid: one patch straddles the other's plane)
        mixed = np.flatnonzero(((blocked0 > 0) & (blocked0 < valid0)) | (valid0 < r0))
        if stats is not None:
            stats["mixed"] = len(mixed)
        if len(mixed):
            blocked1, valid1 = trace_pairs(
                C, I[mixed], J[mixed], shift[mixed], base[:, :, r0:], tracer, offset, chunk_rays,
                check and (lambda f: check(0.5 + 0.5 * f)),
            )
            blocked, valid = blocked0.copy(), valid0.copy()
            blocked[mixed] += blocked1
            valid[mixed] += valid1
    # the share of the *valid* segments that is clear: a segment leaving the back of either
    # patch carries no light (the unoccluded factor already clips those parts), so it must
    # not count as blocked either (it would darken a floor patch reaching under a box for
    # the light of that box's own faces)
    vis = np.divide(valid - blocked, valid, out=np.ones_like(valid), where=valid > 0)
    Vis[I, J] = vis
    Vis[J, I] = vis
    return Vis


def trace_pairs(C, I, J, shift, base, tracer, offset, chunk_rays, check=None):
    """Blocked and valid segment counts per pair ``(I[k], J[k])`` for the point set
    ``base + shift``; a segment is valid when it leaves the front of both patches (only those
    are traced).

    Returns
    -------
    blocked, valid : (len(I),) float
    """
    r = base.shape[2]
    step = max(1, int(chunk_rays) // r)
    out = np.zeros(len(I))
    valid = np.zeros(len(I))

    def segments(s):
        i, j = I[s : s + step], J[s : s + step]
        Ci, Cj = C[i], C[j]
        u = base + shift[s : s + step].T[:, :, None]  # (4, k, r)
        u -= np.floor(u)
        a = _sample(Ci, u[0], u[1])
        b = _sample(Cj, u[2], u[3])
        seg = b - a
        # (the normals of this chunk's patches only: the hierarchical solver calls this for
        # small batches of a million-patch scene)
        ui, uj = normals_areas(Ci)[1], normals_areas(Cj)[1]
        ok = (np.einsum("kx,krx->kr", ui, seg) > 0) & (np.einsum("kx,krx->kr", uj, seg) < 0)
        # lift both ends off their patches along the normals: segments between patches that
        # meet at an edge would otherwise graze the neighbouring surfaces and count as occluded
        a = a + (ui * offset)[:, None, :]
        b = b + (uj * offset)[:, None, :]
        return a.reshape(-1, 3), b.reshape(-1, 3), ok.reshape(-1)

    # Build the next chunk's segments on a helper thread while the tracer runs this one.
    starts = list(range(0, len(I), step))
    with single_blas(), ThreadPoolExecutor(1) as pool:
        nxt = pool.submit(segments, 0)
        for n, s in enumerate(starts):
            a, b, ok = nxt.result()
            if n + 1 < len(starts):
                nxt = pool.submit(segments, starts[n + 1])
            k = min(step, len(I) - s)
            hit = np.zeros(len(ok), dtype=bool)
            if ok.any():
                hit[ok] = tracer.segments_occluded(a[ok], b[ok], offset)
            out[s : s + k] = hit.reshape(k, r).sum(axis=1)
            valid[s : s + k] = ok.reshape(k, r).sum(axis=1)
            if check is not None:
                check((n + 1) / len(starts))
    return out, valid
