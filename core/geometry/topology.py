"""Mesh topology: open edges (no welded neighbour) and UV islands."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..model.numeric import TINY

#: an edge is soft (not open) where the triangles sharing it have normals this close (within
#: 0.8 degrees): a crease of more is a border of its own (texel samples keep off it)
COPLANAR_COS = 0.9999


def open_edges(triangles: np.ndarray, normals: np.ndarray, weld: float) -> np.ndarray:
    """Which triangle edges are borders or creases (not shared with a coplanar neighbour).

    Parameters
    ----------
    triangles : (n, 3, 3) float
    normals : (n, 3) float
    weld : float
        Positions closer than this are the same point.

    Returns
    -------
    (n, 3) bool
        ``out[t, k]`` for the edge opposite corner ``k`` (from corner k+1 to corner k+2).
    """
    n = len(triangles)
    if n == 0:
        return np.zeros((0, 3), dtype=bool)
    q = np.floor(triangles / max(weld, TINY) + 0.5).astype(np.int64)  # (n, 3, 3)
    a = q[:, [1, 2, 0]].reshape(-1, 3)
    b = q[:, [2, 0, 1]].reshape(-1, 3)
    less = _lex_less(a, b)[:, None]
    key = np.concatenate([np.where(less, a, b), np.where(less, b, a)], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    edge_tri = np.repeat(np.arange(n), 3)
    # an edge is soft if another triangle shares it with (nearly) the same normal
    order = np.argsort(inv, kind="stable")
    si = inv[order]
    same_next = si[1:] == si[:-1]
    t0 = edge_tri[order[:-1]][same_next]
    t1 = edge_tri[order[1:]][same_next]
    coplanar = np.einsum("ij,ij->i", normals[t0], normals[t1]) > COPLANAR_COS
    soft = np.zeros(3 * n, dtype=bool)
    soft[order[:-1][same_next][coplanar]] = True
    soft[order[1:][same_next][coplanar]] = True
    return ~soft.reshape(n, 3)


def uv_islands(uvs: np.ndarray) -> np.ndarray:
    """Chart of every triangle: connected components of triangles sharing a UV corner.

    Parameters
    ----------
    uvs : (t, 3, 2) float

    Returns
    -------
    (t,) int
    """
    t = len(uvs)
    if t == 0:
        return np.zeros(0, dtype=np.int64)
    key = np.round(uvs.reshape(-1, 2) * 2**24).astype(np.int64)
    _, corner = np.unique(key, axis=0, return_inverse=True)
    corner = corner.ravel()
    tri = np.repeat(np.arange(t), 3)
    graph = coo_matrix((np.ones(3 * t), (tri, t + corner)), shape=(t + corner.max() + 1,) * 2)
    _, comp = connected_components(graph, directed=False)
    return comp[:t].astype(np.int64)


def _lex_less(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise lexicographic ``a < b`` for (n, 3) integer arrays."""
    return (a[:, 0] < b[:, 0]) | (
        (a[:, 0] == b[:, 0]) & ((a[:, 1] < b[:, 1]) | ((a[:, 1] == b[:, 1]) & (a[:, 2] < b[:, 2])))
    )
