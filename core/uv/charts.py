"""Chart geometry: signed areas, connected components, unfolding a triangle into a chart's
plane, overlap search, polygons made whole again, lost triangles restored."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..geometry.planar import bbox_cells, pair_chunks, triangles_overlap
from ..model.chunks import STEP_BLOCK


def signed_area(p):
    """Signed areas of 2D triangles ``p : (t, 3, 2)`` (counter-clockwise positive)."""
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def components(rows, cols, n_rows, n_cols):
    """Connected components of rows linked through shared columns (bipartite graph)."""
    n = n_rows + n_cols
    g = coo_matrix((np.ones(len(rows)), (rows, n_rows + cols)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    _, labels = np.unique(labels[:n_rows], return_inverse=True)
    return labels


def unfold(pa, pb, pc, ua, ub, orient):
    """Place the third corner of triangles in UV by unfolding them across edge ``(a, b)``.

    Parameters
    ----------
    pa, pb, pc : (k, 3) float
        3D corners; ``(a, b, c)`` is in the triangle's corner order (a cyclic rotation).
    ua, ub : (k, 2) float
        UVs of ``a`` and ``b``.
    orient : (k,) float
        +1 or -1: the sign of the UV area the triangle must get (its chart's winding).

    Returns
    -------
    (k, 2) float
        UV of ``c``: the 3D triangle isometric up to the edge's scale ``|ub - ua| / |pb - pa|``.
    """
    e = pb - pa
    length = np.linalg.norm(e, axis=1)
    safe = np.where(length > 0, length, 1.0)
    d = pc - pa
    x = (d * e).sum(axis=1) / safe
    y = np.linalg.norm(np.cross(e, d), axis=1) / safe
    f = ub - ua
    lu = np.linalg.norm(f, axis=1)
    direction = np.where(lu[:, None] > 0, f / np.where(lu > 0, lu, 1.0)[:, None], [1.0, 0.0])
    scale = np.where((lu > 0) & (length > 0), lu / safe, 1.0)
    perp = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    out = ua + scale[:, None] * (x[:, None] * direction + (y * orient)[:, None] * perp)
    return np.where((length > 0)[:, None], out, ua)


def overlapping(tri_uv, movers, others, eps):
    """Pairs ``(mover, other)`` of UV triangles that overlap, found through a uniform grid.

    Parameters
    ----------
    tri_uv : (t, 3, 2) float
    movers, others : (m,) int, (o,) int
        Triangle indices to test against each other.
    eps : float
        Overlap tolerance in UV units.

    Returns
    -------
    (q,) int, (q,) int
    """
    empty = np.zeros(0, np.int64)
    if len(movers) == 0 or len(others) == 0:
        return empty, empty
    lo = tri_uv.min(axis=1)
    hi = tri_uv.max(axis=1)
    ext = (hi - lo).max(axis=1)
    box_area = np.prod(hi[others] - lo[others], axis=1).sum()
    cell = max(2.0 * float(np.median(ext[movers])), math.sqrt(box_area / len(others)), 1e-12)
    origin = lo[np.concatenate([movers, others])].min(axis=0) - cell
    top = hi[np.concatenate([movers, others])].max(axis=0) + cell
    gw, gh = (np.ceil((top - origin) / cell).astype(np.int64) + 1).tolist()

    def cells(idx):
        x0, y0, bw, count = bbox_cells((tri_uv[idx] - origin) / cell, gw, gh)
        for tri, off in pair_chunks(count, STEP_BLOCK):
            yield idx[tri], (y0[tri] + off // bw[tri]) * gw + x0[tri] + off % bw[tri]

    m_tri, m_key = (np.concatenate(v) for v in zip(*cells(movers), strict=True))
    order = np.argsort(m_key, kind="stable")
    m_tri, m_key = m_tri[order], m_key[order]
    pairs_m, pairs_o = [empty], [empty]
    for o_tri, o_key in cells(others):
        first = np.searchsorted(m_key, o_key, side="left")
        n = np.searchsorted(m_key, o_key, side="right") - first
        hit = n > 0
        o_tri, first, n = o_tri[hit], first[hit], n[hit]
        rep = np.repeat(np.arange(len(n)), n)
        idx = first[rep] + np.arange(len(rep)) - np.repeat(np.cumsum(n) - n, n)
        pm, po = m_tri[idx], o_tri[rep]
        keep = (pm != po) & (lo[pm] < hi[po]).all(axis=1) & (lo[po] < hi[pm]).all(axis=1)
        pairs_m.append(pm[keep])
        pairs_o.append(po[keep])
    pm, po = np.concatenate(pairs_m), np.concatenate(pairs_o)
    if len(pm) == 0:
        return empty, empty
    key = np.unique(pm * len(tri_uv) + po)
    pm, po = key // len(tri_uv), key % len(tri_uv)
    hit = np.zeros(len(pm), dtype=bool)
    for s in range(0, len(pm), STEP_BLOCK):
        sl = slice(s, s + STEP_BLOCK)
        hit[sl] = triangles_overlap(tri_uv[pm[sl]], tri_uv[po[sl]], eps)
    return pm[hit], po[hit]


def loop_conflicts(corner_uv, loops, n_loops, tol):
    """Loops whose triangle corners carry different UVs.

    Parameters
    ----------
    corner_uv : (t, 3, 2) float
    loops : (t, 3) int
    tol : float

    Returns
    -------
    (n_loops,) bool
    """
    flat = loops.reshape(-1)
    uv = corner_uv.reshape(-1, 2)
    lo = np.full((n_loops, 2), np.inf)
    hi = np.full((n_loops, 2), -np.inf)
    np.minimum.at(lo, flat, uv)
    np.maximum.at(hi, flat, uv)
    spread = np.where(np.isfinite(lo) & np.isfinite(hi), hi - lo, 0.0)
    return spread.max(axis=1) > tol


def chart_islands(tri_uv, material):
    """Island of every triangle: components of triangles sharing a UV position (and material)."""
    t = len(tri_uv)
    key = np.concatenate([np.repeat(material, 3)[:, None], tri_uv.reshape(-1, 2)], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return components(np.repeat(np.arange(t), 3), inv.reshape(-1), t, int(inv.max()) + 1)


def restore_lost(pre, post, tri_loops, ok):
    """Place loops xatlas did not pack (corners of zero-area UV triangles), in place.

    Each such loop is mapped from its pre-packing UV ``pre`` by the similarity that takes an
    edge of two packed loops of the same triangle from ``pre`` to ``post``, or sits on the one
    packed loop of its triangle. ``ok`` marks the loops already placed in ``post``.

    Returns
    -------
    int
        Loops that could not be placed (left at the origin).
    """
    ok = ok.copy()
    post[~ok] = 0.0
    for _ in range(3):
        tri = np.flatnonzero(ok[tri_loops].any(axis=1) & ~ok[tri_loops].all(axis=1))
        if len(tri) == 0:
            break
        good = ok[tri_loops[tri]]
        # reference corners: a good corner, and the next good one if any
        a = np.argmax(good, axis=1)
        rows = np.arange(len(tri))
        b = (a + 1) % 3
        b = np.where(good[rows, b], b, (a + 2) % 3)
        has_b = good[rows, b] & (b != a)
        la, lb = tri_loops[tri, a], tri_loops[tri, b]
        za = pre[la, 0] + 1j * pre[la, 1]
        zb = pre[lb, 0] + 1j * pre[lb, 1]
        wa = post[la, 0] + 1j * post[la, 1]
        wb = post[lb, 0] + 1j * post[lb, 1]
        span = zb - za
        sim = np.where(has_b & (span != 0), (wb - wa) / np.where(span != 0, span, 1.0), 0.0)
        for c in range(3):
            lc = tri_loops[tri, c]
            todo = ~ok[lc]
            zc = pre[lc, 0] + 1j * pre[lc, 1]
            wc = wa + sim * (zc - za)
            post[lc[todo]] = np.stack([wc.real, wc.imag], axis=1)[todo]
        ok[tri_loops[tri].reshape(-1)] = True
    used = np.zeros(len(ok), dtype=bool)
    used[tri_loops.reshape(-1)] = True
    return int((used & ~ok).sum())
