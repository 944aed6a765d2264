"""Triangles in the plane (UV or texel space): bounding-box cells, pair enumeration, overlap."""

from __future__ import annotations

import numpy as np

__all__ = ["bbox_cells", "pair_chunks", "triangles_overlap"]


def bbox_cells(pts: np.ndarray, width: int, height: int):
    """Texel ranges of triangle bounding boxes.

    Parameters
    ----------
    pts : (t, 3, 2) float
        Corners in texel units.

    Returns
    -------
    x0, y0 : (t,) int64
        First texel of each box.
    bw, count : (t,) int64
        Box width in texels and number of texels (0 for boxes outside the image or NaN rows).
    """
    lo = pts.min(axis=1)
    hi = pts.max(axis=1)
    finite = np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1)
    lo = np.where(finite[:, None], lo, 0.0)
    hi = np.where(finite[:, None], hi, -1.0)
    size = np.array([width, height])
    first = np.floor(lo).astype(np.int64)
    last = np.maximum(first, np.ceil(hi).astype(np.int64) - 1)
    first = np.clip(first, 0, size)
    last = np.clip(last, -1, size - 1)
    ext = np.maximum(last - first + 1, 0)
    ext[~finite] = 0
    return first[:, 0], first[:, 1], ext[:, 0], ext[:, 0] * ext[:, 1]


def pair_chunks(count: np.ndarray, chunk: int):
    """Yield ``(row, offset)`` arrays enumerating ``count[i]`` items per row, ``chunk`` at once."""
    ends = np.cumsum(count)
    total = int(ends[-1]) if len(ends) else 0
    starts = ends - count
    for k0 in range(0, total, chunk):
        k = np.arange(k0, min(k0 + chunk, total), dtype=np.int64)
        tri = np.searchsorted(ends, k, side="right")
        yield tri, k - starts[tri]


def triangles_overlap(a, b, eps):
    """Whether 2D triangles ``a[i]`` and ``b[i]`` (``(p, 3, 2)``) overlap by more than ``eps``.

    Separating-axis test on the six edge normals; touching triangles do not overlap.
    """
    separated = np.zeros(len(a), dtype=bool)
    for tri in (a, b):
        for i in range(3):
            e = tri[:, (i + 1) % 3] - tri[:, i]
            n = np.stack([-e[:, 1], e[:, 0]], axis=1)
            nn = np.linalg.norm(n, axis=1)
            n = n / np.where(nn > 0, nn, 1.0)[:, None]
            pa = np.einsum("pkd,pd->pk", a, n)
            pb = np.einsum("pkd,pd->pk", b, n)
            gap = np.maximum(pa.min(axis=1) - pb.max(axis=1), pb.min(axis=1) - pa.max(axis=1))
            separated |= (nn > 0) & (gap >= -eps)
    return ~separated
