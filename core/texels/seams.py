"""Seam stitching: make bilinear lookups agree on both sides of every smooth UV seam."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, diags
from scipy.sparse.linalg import cg

from ..model.numeric import TINY

SEAM_JUMP = 0.2
"""A seam point whose two sides' lookups differ by more than this share of the brighter one
is left unstitched: the light itself changes there within a texel (a shadow finer than the
texels running along the seam, each side's texels folded into their own side), and a stitch
would move the texels by that much. Measured on zdm2 (a railing's shadow along its floor
seams): 56 texels moved by more than 20 % held 10 % of the bake's squared error against
Cycles (2.75 % -> 2.61 % unstitched)."""
SEAM_FLOOR = 1e-3
"""Lookups darker than this share of the covered texels' mean count as that level when
their mismatch is compared (:data:`SEAM_JUMP`)."""

# UV seams between triangles this close to coplanar are stitched, and the indirect light is
# interpolated across their edges (a terrain's facets)
SMOOTH_COS = 0.99


def seam_edges(
    triangles: np.ndarray,
    uvs: np.ndarray,
    normals: np.ndarray,
    weld: float,
    smooth_cos: float,
    group: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of triangle edges that meet in 3D on a smooth surface but not in UV space.

    Parameters
    ----------
    triangles : (t, 3, 3) float
    uvs : (t, 3, 2) float
    normals : (t, 3) float
        Unit triangle normals.
    weld : float
        Positions closer than this are the same point.
    smooth_cos : float
        Edges between triangles whose normals differ by more (creases) are not stitched: the
        radiance is allowed to jump there.
    group : (t,) int, optional
        Material group of each triangle: edges between different groups (an emitter next to
        a wall, two albedos) are not stitched either.

    Returns
    -------
    uv_a, uv_b : (k, 2, 2) float
        UV endpoints of each seam on its two sides, in matching order (endpoint 0 of side a
        is the same 3D point as endpoint 0 of side b).
    """
    t = len(triangles)
    if t == 0:
        return np.zeros((0, 2, 2)), np.zeros((0, 2, 2))
    q = np.floor(triangles / max(weld, TINY) + 0.5).astype(np.int64)
    i0 = np.array([0, 1, 2])
    i1 = np.array([1, 2, 0])
    a = q[:, i0].reshape(-1, 3)
    b = q[:, i1].reshape(-1, 3)
    flip = (a[:, 0] > b[:, 0]) | (
        (a[:, 0] == b[:, 0]) & ((a[:, 1] > b[:, 1]) | ((a[:, 1] == b[:, 1]) & (a[:, 2] > b[:, 2])))
    )
    lo = np.where(flip[:, None], b, a)
    hi = np.where(flip[:, None], a, b)
    _, edge = np.unique(np.concatenate([lo, hi], axis=1), axis=0, return_inverse=True)
    edge = edge.ravel()
    order = np.argsort(edge, kind="stable")
    se = edge[order]
    pair = np.flatnonzero(se[1:] == se[:-1])
    ea, eb = order[pair], order[pair + 1]  # flat edge ids (tri * 3 + k)
    ta, tb = ea // 3, eb // 3
    keep = np.einsum("ij,ij->i", normals[ta], normals[tb]) >= smooth_cos
    if group is not None:
        keep &= group[ta] == group[tb]
    ea, eb, ta, tb = ea[keep], eb[keep], ta[keep], tb[keep]
    ka, kb = ea % 3, eb % 3
    uv_a = np.stack([uvs[ta, i0[ka]], uvs[ta, i1[ka]]], axis=1)
    uv_b = np.stack([uvs[tb, i0[kb]], uvs[tb, i1[kb]]], axis=1)
    # orient side b like side a: its endpoints may run the other way
    reverse = flip[eb] != flip[ea]
    uv_b = np.where(reverse[:, None, None], uv_b[:, ::-1], uv_b)
    seam = np.abs(uv_a - uv_b).max(axis=(1, 2)) > 1e-7
    return uv_a[seam], uv_b[seam]


def seam_bilinear(uv: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel indices (flat) and weights of bilinear lookups at ``uv`` (texel centres at +0.5).

    Returns
    -------
    index : (p, 4) int
    weight : (p, 4) float
    """
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    xs = np.clip(np.stack([x0, x0 + 1, x0, x0 + 1], axis=1), 0, w - 1).astype(np.int64)
    ys = np.clip(np.stack([y0, y0, y0 + 1, y0 + 1], axis=1), 0, h - 1).astype(np.int64)
    wt = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return ys * w + xs, wt


def stitch(
    image: np.ndarray,
    coverage: np.ndarray,
    uv_a: np.ndarray,
    uv_b: np.ndarray,
    samples_per_texel: float = 2.0,
    strength: float = 1000.0,
    free_weight: float = 0.05,
    jump: float = SEAM_JUMP,
) -> tuple[np.ndarray, dict]:
    """Least-squares seam stitching of a lightmap.

    Along every seam, points are sampled (``samples_per_texel`` per texel of the longer
    side); the bilinear lookups of the two sides at each point should be equal. The texels
    these lookups touch are adjusted to minimise ``strength * sum(mismatch^2) +
    sum_i mu_i (x_i - x0_i)^2`` with ``mu = 1`` on covered texels and ``free_weight`` on
    padding texels (which only exist for filtering and may move freely). Other texels do not
    change. Points where the two sides differ by more than ``jump`` of the brighter side's
    lookup (luminance; :data:`SEAM_JUMP`) are left out: the light changes there.

    Parameters
    ----------
    image : (h, w, c) float
    coverage : (h, w) bool
    uv_a, uv_b : (k, 2, 2) float
        From :func:`seam_edges`.

    Returns
    -------
    image : (h, w, c) float
    stats : dict
        ``seams``, ``constraints``, ``texels`` adjusted, RMS ``mismatch_before`` / ``after``
        (over the constraints kept), ``jumps`` (seam points left out).
    """
    h, w, c = image.shape
    stats = {"seams": int(len(uv_a)), "constraints": 0, "texels": 0}
    if len(uv_a) == 0:
        return image, stats
    scale = np.array([w, h], dtype=np.float64)
    length = np.maximum(
        np.linalg.norm((uv_a[:, 1] - uv_a[:, 0]) * scale, axis=1),
        np.linalg.norm((uv_b[:, 1] - uv_b[:, 0]) * scale, axis=1),
    )
    n = np.maximum(2, np.ceil(length * samples_per_texel).astype(np.int64))
    seam_of = np.repeat(np.arange(len(uv_a)), n)
    first = np.cumsum(n) - n
    s = (np.arange(n.sum()) - np.repeat(first, n) + 0.5) / np.repeat(n, n)
    pa = uv_a[seam_of, 0] + s[:, None] * (uv_a[seam_of, 1] - uv_a[seam_of, 0])
    pb = uv_b[seam_of, 0] + s[:, None] * (uv_b[seam_of, 1] - uv_b[seam_of, 0])
    ia, wa = seam_bilinear(pa, w, h)
    ib, wb = seam_bilinear(pb, w, h)
    flat = image.reshape(-1, c).astype(np.float64)
    lum = flat.mean(axis=1)
    look_a = (lum[ia] * wa).sum(axis=1)
    look_b = (lum[ib] * wb).sum(axis=1)
    covered = coverage.ravel()
    level = SEAM_FLOOR * (float(np.abs(lum[covered]).mean()) if covered.any() else 0.0)
    scale = np.maximum(np.maximum(np.abs(look_a), np.abs(look_b)), max(level, TINY))
    keep = np.abs(look_a - look_b) <= jump * scale
    stats["jumps"] = int((~keep).sum())
    ia, wa, ib, wb, pa = ia[keep], wa[keep], ib[keep], wb[keep], pa[keep]
    if len(pa) == 0:
        return image, stats
    rows = np.repeat(np.arange(len(pa)), 8)
    cols = np.concatenate([ia, ib], axis=1).ravel()
    vals = np.concatenate([wa, -wb], axis=1).ravel()
    touched, local = np.unique(cols, return_inverse=True)
    A = coo_matrix((vals, (rows, local.ravel())), shape=(len(pa), len(touched))).tocsr()
    mu = np.where(coverage.ravel()[touched], 1.0, free_weight)
    M = (strength * (A.T @ A) + diags(mu)).tocsr()
    x0 = flat[touched]
    before = A @ x0
    x = np.empty_like(x0)
    for ch in range(c):
        x[:, ch], _ = cg(M, mu * x0[:, ch], x0=x0[:, ch], rtol=1e-10, maxiter=2000)
    after = A @ x
    out = flat.copy()
    out[touched] = x
    stats.update(
        constraints=int(len(pa)),
        texels=int(len(touched)),
        mismatch_before=float(np.sqrt(np.mean(before**2))),
        mismatch_after=float(np.sqrt(np.mean(after**2))),
    )
    return out.reshape(h, w, c).astype(image.dtype), stats
