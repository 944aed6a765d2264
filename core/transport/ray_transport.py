"""Patch-to-patch transport from stratified rays: a sparse, symmetric operator for the solve.

Each patch casts ``rays`` stratified, cosine-distributed rays from each of its evaluation
points (the pattern of :func:`core.geometry.hidden.hemisphere_directions`, turned at random per
point) into the patches
(:class:`core.texels.final_gather.RayGatherer`). The share of patch ``i``'s rays that meet patch
``j``, ``M_ij``, is an unbiased estimate of the form factor ``F_ij`` (visibility included);
the share that meets nothing is the patch's view of the world. The rays of both patches
estimate the same ``A_i F_ij = A_j F_ji``; weighted by their variances (``var(M_ij)`` about
``F_ij / R``, and ``A_j / A_i`` times that for ``j``'s estimate scaled to ``i``) the best
combination is

    K_ij = A_i A_j (M_ij + M_ji) / (A_i + A_j),

symmetric, so the solve stays conjugate gradients on ``(diag(A / rho) - K) B = A E / rho``
(:func:`core.transport.solve.solve`). Every ray lands somewhere in a closed room, so there the rows
of
``M`` sum to 1 exactly and those of ``K / A`` to 1 in expectation.

What the cluster hierarchy (:mod:`core.transport.hr`) computes with its links and their error
bounds,
this estimates with a fixed number of rays per patch: its cost is the rays (``m x points x
rays``), whatever the scene's near fields, and its noise averages out in the texels' final
gather, which meets many patches per texel.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from ..model.chunks import POINT_BLOCK
from ..model.parallel import block_rngs, ordered_map

__all__ = ["RayOperator", "ray_operator"]

RAYS_SHARE = 0.8  # of ray_operator's progress: its rays (the rest, the sparse assembly)
# the symmetric estimate's rows are scaled to each patch's own share of rays that land, to
# this relative error, in at most so many sweeps (a closed cube of 96 patches: 12 sweeps)
BALANCE_TOL = 1e-9
BALANCE_ITERATIONS = 200
BALANCE_RANGE = 2.0  # most a patch's symmetric estimate is scaled by (either way)
BALANCE_WINDOW = 10  # sweeps in which the worst row must halve, or the sweeps stop


class RayOperator:
    """``A F`` as a symmetric sparse matrix ``K`` (``power``), ``F @ X`` and row sums, the
    interface :func:`core.transport.solve.solve` and :func:`core.transport.solve.energy_balance`
    take."""

    def __init__(self, K: sparse.csr_matrix, area: np.ndarray):
        self.K = K
        self.area = np.asarray(area, dtype=np.float64)
        self._inv = np.divide(1.0, self.area, out=np.zeros_like(self.area),
                              where=self.area > 0)

    @property
    def shape(self):
        return self.K.shape

    @property
    def nbytes(self) -> int:
        return int(self.K.data.nbytes + self.K.indices.nbytes + self.K.indptr.nbytes)

    def power(self, X):
        return self.K @ X

    def __matmul__(self, X):
        X = np.asarray(X, dtype=np.float64)
        return (self.K @ X) * (self._inv[:, None] if X.ndim == 2 else self._inv)

    def sum(self, axis=1):
        if axis != 1:
            raise ValueError("only row sums")
        return np.asarray(self.K.sum(axis=1)).ravel() * self._inv


def ray_operator(gatherer, points, normals, owner, weight, area, offset: float, rays: int,
                 rng: np.random.Generator, check=None):
    """``(F, open)``: the transport between the patches of ``gatherer`` and each patch's
    share of its hemisphere that sees nothing.

    Parameters
    ----------
    gatherer : core.texels.final_gather.RayGatherer
        Over the same ``m`` patches (its ``hits``).
    points, normals : (q, 3) float
        The patches' evaluation points (the visible ones of patches partly inside geometry).
    owner : (q,) int
        Each point's patch.
    weight : (q,) float
        Each point's share of its patch (summing to 1 per patch with points).
    area : (m,) float
        The patches' (visible) areas.
    rays : int
        Rays per point.
    rng : numpy.random.Generator
        Turns each point's pattern (its errors then average out over the patches).

    Returns
    -------
    F : RayOperator
    open : (m,) float
        0 for a patch without points (wholly inside other geometry: it sees no sky).
    """
    m = len(area)
    owner = np.asarray(owner, dtype=np.int64)
    weight = np.asarray(weight, dtype=np.float64)
    rows, cols, vals = [], [], []
    open_ = np.zeros(m)
    q = len(points)
    starts = range(0, q, POINT_BLOCK)

    def chunk(job):
        # (each chunk its own random stream: the same operator whatever the threads)
        a, chunk_rng = job
        sl = slice(a, a + POINT_BLOCK)
        patch, miss = gatherer.hits(points[sl], normals[sl], offset, rays, chunk_rng)
        w = np.repeat(weight[sl] / rays, rays)
        own = np.repeat(owner[sl], rays)
        hit = patch.ravel() >= 0
        return a, own[hit], patch.ravel()[hit], w[hit], np.bincount(
            own, weights=w * miss.ravel(), minlength=m)

    jobs = zip(starts, block_rngs(rng, len(starts)), strict=True)
    for a, r_, c_, v_, o_ in ordered_map(chunk, jobs, gatherer.threads):
        rows.append(r_)
        cols.append(c_)
        vals.append(v_)
        open_ += o_
        if check is not None:
            check(RAYS_SHARE * min(1.0, (a + POINT_BLOCK) / max(q, 1)))

    def assembled(f):
        # (the sparse assembly after the rays: seconds on a 170k-patch level)
        if check is not None:
            check(RAYS_SHARE + (1.0 - RAYS_SHARE) * f)

    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    v = np.concatenate(vals) if vals else np.zeros(0)
    del rows, cols, vals
    # M_ij (duplicates summed), then K = A_i A_j (M_ij + M_ji) / (A_i + A_j) over both
    # directions' entries, in place on the CSR arrays (no coordinate copies)
    M = sparse.csr_matrix((v, (r, c)), shape=(m, m))
    del r, c, v
    a_ = np.asarray(area, dtype=np.float64)
    target = a_ * np.asarray(M.sum(axis=1)).ravel()
    assembled(0.3)
    K = (M + M.T).tocsr()
    del M
    K.sum_duplicates()
    assembled(0.5)
    row = np.repeat(np.arange(m), np.diff(K.indptr))
    a_r, a_c = a_[row], a_[K.indices]
    denom = a_r + a_c
    K.data = np.divide(a_r * a_c * K.data, denom, out=np.zeros_like(K.data), where=denom > 0)
    del a_r, a_c, denom
    assembled(0.6)
    d = balance_rows(K, target, lambda f: assembled(0.6 + 0.4 * f))
    K.data *= d[row] * d[K.indices]
    assembled(1.0)
    return RayOperator(K, a_), np.clip(open_, 0.0, 1.0)


def balance_rows(K: sparse.csr_matrix, target: np.ndarray, check=None) -> np.ndarray:
    """``d`` such that ``D K D`` (``D = diag(d)``, so still symmetric) has row sums ``target``.

    Each patch's own rays say what share of them lands on some patch, and the symmetric
    estimate keeps that share: in a closed room every row of ``F`` is then 1, and a uniform
    room reaches ``E / (1 - rho)`` exactly. Symmetric Sinkhorn scaling, ``d <- sqrt(d t /
    (K d))``, until every row is within BALANCE_TOL.

    Where a patch's target cannot be met (a large patch whose few rays missed the many small
    patches that see it: their reciprocity asks more than its own rays say), the scaling
    would grow without bound (measured: 1e22 after 200 sweeps on a 170k-patch level, its
    neighbours 1e-22). So each scale stays within [1 / BALANCE_RANGE, BALANCE_RANGE], and
    the sweeps stop once the worst row of the patches inside that range no longer halves
    in BALANCE_WINDOW sweeps (the closed rooms, whose targets all hold, converge
    geometrically and reach BALANCE_TOL first).
    """
    d = np.ones(K.shape[0])
    live = target > 0
    history = []
    for sweep in range(BALANCE_ITERATIONS):
        s = K @ d
        ok = live & (s > 0)
        ratio = np.ones_like(d)
        ratio[ok] = target[ok] / (d[ok] * s[ok])
        new = np.clip(d * np.sqrt(ratio), 1.0 / BALANCE_RANGE, BALANCE_RANGE)
        free = ok & (new > 1.0 / BALANCE_RANGE) & (new < BALANCE_RANGE)
        worst = float(np.abs(ratio[free] - 1.0).max(initial=0.0))
        if worst < BALANCE_TOL:
            break
        history.append(worst)
        if len(history) > BALANCE_WINDOW and worst > 0.5 * history[-1 - BALANCE_WINDOW]:
            break
        d = new
        if check is not None:
            check(min(1.0, sweep / BALANCE_ITERATIONS))
    return d
