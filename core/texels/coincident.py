"""Faces lying on other faces: facing the same way (z-fighting) or the other way (touching).

Real scenes have them: a ramp built from two wedges whose bottoms and sides coincide, a decal
or a second floor modelled into the first. A ray leaving such a face meets its twin at a
distance of about zero, so what a renderer returns there depends on its tie-break: Cycles'
bake gives about half of those texels the light seen from inside the solid (black), the other
half the light from outside (measured on truck_town's ramps: 0.008-0.08 against 0.18). The
baker bakes them as lit from outside (its rays start a ray offset away, past the twin), warns,
and reports the texels, so that comparisons can leave them out like hidden texels.

Faces facing opposite ways in one plane touch (:func:`coplanar_pairs`): a box resting on a
floor, a detail brush set flush against a wall (the game level zdm2 has 5,553 such pairs). A
ray leaving either face meets the other at once, so Cycles bakes both black where they
overlap; behind a one-sided wall there is often nothing, so the hidden-texel test, which looks
for back faces around a point, sees open sky there. The baker treats the overlapped part of
both faces as hidden.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..geometry.hidden import tangent_frame
from ..geometry.patches import triangle_areas_normals
from ..geometry.planar import triangles_overlap
from ..model.chunks import STEP_BLOCK
from ..model.numeric import TINY

# faces within this distance of each other's plane (relative to the scene diagonal) ...
COINCIDENT_DISTANCE = 1e-6
# ... and with normals within this angle (radians) are coplanar
COINCIDENT_ANGLE = 1e-3
SMALL_GROUP = 32  # plane groups up to this size test all their pairs at once


def _plane_groups(n: np.ndarray, d: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """Group id per triangle: oriented planes within ``distance`` and ``angle`` of each other
    are joined (through chains of such planes)."""
    f = np.column_stack([n * (distance / angle), d])  # L-inf distance <= distance: coplanar
    key = np.floor(f / distance).astype(np.int64)
    _, cell, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    cell = cell.reshape(-1)
    rep = np.zeros((len(counts), 4))
    np.add.at(rep, cell, f)
    rep /= counts[:, None]
    pairs = cKDTree(rep).query_pairs(2.0 * distance, p=np.inf, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(counts), len(counts)))
    _, comp = connected_components(graph, directed=False)
    return comp[cell]


def coincident_pairs(triangles: np.ndarray, distance: float,
                     angle: float = COINCIDENT_ANGLE) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of triangles that lie in one plane, face the same way and overlap.

    Parameters
    ----------
    triangles : (t, 3, 3) float
        Degenerate rows (zero area, NaN) are never paired.
    distance : float
        Plane distance below which faces coincide (scene units); also the overlap tolerance.
    angle : float
        Normal angle (radians) below which faces are parallel.

    Returns
    -------
    a, b : (q,) int64
        Each unordered pair once, ``a < b``.
    """
    empty = np.zeros(0, np.int64)
    tri = np.asarray(triangles, dtype=np.float64)
    area, n = triangle_areas_normals(np.nan_to_num(tri))
    ok = np.flatnonzero((area > 0) & np.isfinite(tri).all(axis=(1, 2)))
    if len(ok) < 2:
        return empty, empty
    c = tri[ok].mean(axis=1)
    group = _plane_groups(n[ok], np.einsum("ij,ij->i", n[ok], c), distance, angle)
    order = np.argsort(group, kind="stable")
    g_sorted = group[order]
    starts = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]])
    sizes = np.diff(np.r_[starts, len(order)])
    # 2D coordinates in each group's plane (the frame of its mean normal)
    gn = np.zeros((sizes.size, 3))
    np.add.at(gn, np.repeat(np.arange(sizes.size), sizes), n[ok][order])
    gn /= np.maximum(np.linalg.norm(gn, axis=1, keepdims=True), TINY)
    t, b = tangent_frame(gn)
    member_group = np.repeat(np.arange(sizes.size), sizes)
    pts = tri[ok][order]
    uv = np.stack([np.einsum("ikx,ix->ik", pts, t[member_group]),
                   np.einsum("ikx,ix->ik", pts, b[member_group])], axis=-1)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    out_a, out_b = [empty], [empty]
    small = np.flatnonzero((sizes >= 2) & (sizes <= SMALL_GROUP))
    for gap in range(1, SMALL_GROUP):
        # the pairs (i, i + gap) of every small group at once
        sel = small[sizes[small] > gap]
        if len(sel) == 0:
            break
        cnt = sizes[sel] - gap
        pa = np.repeat(starts[sel], cnt) + np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt,
                                                                             cnt)
        pb = pa + gap
        box = (lo[pa] < hi[pb] - distance).all(axis=1) & (lo[pb] < hi[pa] - distance).all(axis=1)
        pa, pb = pa[box], pb[box]
        hit = triangles_overlap(uv[pa], uv[pb], distance)
        out_a.append(pa[hit])
        out_b.append(pb[hit])
    for s in np.flatnonzero(sizes > SMALL_GROUP):
        idx = np.arange(starts[s], starts[s] + sizes[s])
        pa, pb = _group_candidates(lo[idx], hi[idx], distance)
        pa, pb = idx[pa], idx[pb]
        hit = triangles_overlap(uv[pa], uv[pb], distance)
        out_a.append(pa[hit])
        out_b.append(pb[hit])
    a = ok[order[np.concatenate(out_a)]]
    b = ok[order[np.concatenate(out_b)]]
    return np.minimum(a, b), np.maximum(a, b)


def coplanar_pairs(triangles: np.ndarray, distance: float, angle: float = COINCIDENT_ANGLE):
    """Overlapping pairs of triangles in one plane: those facing the same way (as
    :func:`coincident_pairs`) and those facing opposite ways (in contact), from one search in
    which each triangle's reversed copy stands in for the faces that touch it back to back.

    Parameters as :func:`coincident_pairs`.

    Returns
    -------
    same, opposite : tuple of two (q,) int64 arrays each
        Each unordered pair once, ``a < b``; a triangle is never paired with itself.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    t = len(tri)
    a, b = coincident_pairs(np.concatenate([tri, tri[:, ::-1]]), distance, angle)
    same = b < t
    back = (a < t) & (b >= t) & (a != b - t)
    if back.any():
        pairs = np.unique(np.sort(np.stack([a[back], b[back] - t], axis=1), axis=1), axis=0)
    else:
        pairs = np.zeros((0, 2), np.int64)
    return (a[same], b[same]), (pairs[:, 0], pairs[:, 1])


def _group_candidates(lo: np.ndarray, hi: np.ndarray, eps: float):
    """Pairs (i < j) of 2D boxes overlapping by more than ``eps`` on both axes: sweep along x
    in blocks (a large planar floor of touching triangles gives a few candidates each)."""
    order = np.argsort(lo[:, 0], kind="stable")
    x0 = lo[order, 0]
    ends = np.searchsorted(x0, hi[order, 0] - eps, side="left")
    count = np.maximum(ends - np.arange(len(order)) - 1, 0)
    out_a, out_b = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    block = STEP_BLOCK
    first = 0
    while first < len(order):
        # as many sweep rows as give about ``block`` candidates
        csum = np.cumsum(count[first:])
        last = first + max(int(np.searchsorted(csum, block)), 1)
        rows = np.arange(first, min(last, len(order)))
        c = count[rows]
        ia = np.repeat(rows, c)
        ib = ia + 1 + np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        a, b = order[ia], order[ib]
        keep = (lo[a, 1] < hi[b, 1] - eps) & (lo[b, 1] < hi[a, 1] - eps)
        out_a.append(a[keep])
        out_b.append(b[keep])
        first = rows[-1] + 1
    return np.concatenate(out_a), np.concatenate(out_b)


def coincident_samples(points: np.ndarray, tri: np.ndarray, triangles: np.ndarray,
                       pairs: tuple[np.ndarray, np.ndarray],
                       gap: tuple[float, float] | None = None) -> np.ndarray:
    """Sample points of a triangle that lie inside one of its partners (the pairs of
    :func:`coincident_pairs` or :func:`coplanar_pairs`).

    Parameters
    ----------
    points : (s, 3) float
        Sample points, each on its triangle ``tri``.
    tri : (s,) int
    triangles : (t, 3, 3) float
    pairs : output of :func:`coincident_pairs` (or the second of :func:`coplanar_pairs`)
    gap : (lo, hi), optional
        Only partners whose plane lies between ``lo`` and ``hi`` in front of the point
        (towards its partner's front side; scene units). For touching faces: a partner a
        little behind the point (the two faces of a thin slab, which see their own half
        spaces) does not touch it; one on it or just in front of it (a crevice) does.

    Returns
    -------
    (s,) bool
    """
    a, b = pairs
    out = np.zeros(len(tri), dtype=bool)
    if len(a) == 0 or len(tri) == 0:
        return out
    own = np.concatenate([a, b])
    partner = np.concatenate([b, a])
    order = np.argsort(own, kind="stable")
    own, partner = own[order], partner[order]
    first = np.searchsorted(own, tri, side="left")
    count = np.searchsorted(own, tri, side="right") - first
    s = np.repeat(np.arange(len(tri)), count)
    q = partner[first[s] + np.arange(len(s)) - np.repeat(np.cumsum(count) - count, count)]
    # barycentrics of the point in the partner's plane (the partner's own frame)
    v0, v1, v2 = (triangles[q, k] for k in range(3))
    e1, e2, w = v1 - v0, v2 - v0, points[s] - v0
    d11, d12, d22 = (np.einsum("ij,ij->i", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    w1, w2 = np.einsum("ij,ij->i", w, e1), np.einsum("ij,ij->i", w, e2)
    den = d11 * d22 - d12 * d12
    safe = np.where(den > 0, den, 1.0)
    u = (d22 * w1 - d12 * w2) / safe
    v = (d11 * w2 - d12 * w1) / safe
    inside = (den > 0) & (u > 0) & (v > 0) & (u + v < 1)
    if gap is not None:
        n = np.cross(e1, e2)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), TINY)
        front = np.einsum("ij,ij->i", w, n)  # the point's distance in front of the partner
        inside &= (front >= gap[0]) & (front <= gap[1])
    np.logical_or.at(out, s[inside], True)
    return out
