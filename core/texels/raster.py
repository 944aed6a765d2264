"""Texel sampling of UV triangles: one sample (triangle, barycentrics) per covered texel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.planar import bbox_cells, pair_chunks
from ..model.chunks import STEP_BLOCK
from ..model.errors import InputError
from ..model.numeric import TINY

# Texel-unit tolerances: a centre this close outside an edge still counts as inside a
# triangle, and a triangle this close to a texel square still covers it.
_INSIDE_EPS = 1e-9
_COVER_EPS = 1e-7
#: Where in its texel a texel's centre is tested, in texels from the texel's corner:
#: Blender's bake rasteriser tests texel (x, y) at (x + 0.501, y + 0.502) (its
#: ZSPAN_X_EPSILON / ZSPAN_Y_EPSILON, "workaround for pixel aligned UVs"), so a centre that
#: lies exactly on an edge of a pixel-aligned chart (xatlas puts chart corners on texel
#: centres) belongs to the triangle up and to the right of it, and a centre on a chart's
#: lower or left edge is inside. The sample itself is the centre (on that triangle).
CENTRE_TEST_AT = (0.501, 0.502)


@dataclass
class TexelSamples:
    """The texels a set of UV triangles covers, with one sample point per texel.

    Attributes
    ----------
    pixel : (s,) int64
        Flat texel index ``y * width + x`` (sorted ascending, unique); ``y = 0`` is the bottom row.
    tri : (s,) int64
        Triangle sampled by each texel.
    bary : (s, 3) float64
        Barycentric coordinates of the sample point in triangle ``tri``.
    inside : (s,) bool
        True where the texel centre lies inside ``tri`` (the sample is the centre); False for
        texels only overlapped by triangles (the sample is the closest point of the nearest one).
    coverage : (height, width) bool
        True on every sampled texel.
    width, height : int
    """

    pixel: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    inside: np.ndarray
    coverage: np.ndarray
    width: int
    height: int

    @property
    def xy(self) -> np.ndarray:
        """(s, 2) int64 texel coordinates ``(x, y)`` of the samples."""
        return np.stack([self.pixel % self.width, self.pixel // self.width], axis=1)


def _check(uvs, width, height) -> tuple[np.ndarray, int, int]:
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.ndim != 3 or uvs.shape[1:] != (3, 2):
        raise InputError(f"uvs must have shape (t, 3, 2), got {uvs.shape}")
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise InputError(f"image size must be positive, got {width} x {height}")
    return uvs, width, height


def _chunk_pairs(pts: np.ndarray, width: int, height: int, chunk: int):
    """Yield candidate ``(tri, x, y)`` arrays of texels inside triangle bounding boxes."""
    x0, y0, bw, count = bbox_cells(pts, width, height)
    for tri, off in pair_chunks(count, chunk):
        yield tri, x0[tri] + off % bw[tri], y0[tri] + off // bw[tri]


def _barycentric(ax, ay, bx, by, cx, cy, px, py):
    """Barycentrics of points ``p`` in triangles ``(a, b, c)`` (component arrays) and 2 x area."""
    area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    safe = np.where(area2 == 0, 1.0, area2)
    w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / safe
    w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / safe
    return np.stack([w0, w1, 1.0 - w0 - w1], axis=1), area2


def _closest_on_edges(xs, ys, px, py):
    """Closest boundary point of triangles (corner components ``xs, ys``) to points ``p``.

    Returns clamped barycentrics ``(n, 3)`` and the distance ``(n,)``.
    """
    best_d = np.full(len(px), np.inf)
    best_bary = np.zeros((len(px), 3))
    rows = np.arange(len(px))
    for i in range(3):
        j = (i + 1) % 3
        ex, ey = xs[j] - xs[i], ys[j] - ys[i]
        ee = ex * ex + ey * ey
        s = ((px - xs[i]) * ex + (py - ys[i]) * ey) / np.where(ee > 0, ee, 1.0)
        s = np.clip(np.where(ee > 0, s, 0.0), 0.0, 1.0)
        dx, dy = px - xs[i] - s * ex, py - ys[i] - s * ey
        d = dx * dx + dy * dy
        better = np.flatnonzero(d < best_d)
        best_d[better] = d[better]
        best_bary[better] = 0.0
        best_bary[rows[better], i] = 1.0 - s[better]
        best_bary[rows[better], j] = s[better]
    return best_bary, np.sqrt(best_d)


def _covers(xs, ys, px, py, area2):
    """Whether each triangle overlaps the unit texel square centred on ``p`` (SAT, edge axes).

    The bounding-box axes are already satisfied by the candidate enumeration; collinear
    triangles have edges of both orientations, so both sides of their line are tested.
    """
    sign = np.where(area2 < 0, -1.0, 1.0)
    ok = np.ones(len(px), dtype=bool)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        # outward normal of edge (i, j) for a counter-clockwise triangle
        nx, ny = (ys[j] - ys[i]) * sign, (xs[i] - xs[j]) * sign
        nn = np.sqrt(nx * nx + ny * ny)
        nn = np.where(nn > 0, nn, 1.0)
        nx, ny = nx / nn, ny / nn
        tri_max = np.maximum(nx * xs[i] + ny * ys[i], nx * xs[k] + ny * ys[k])
        sq_min = nx * px + ny * py - 0.5 * (np.abs(nx) + np.abs(ny))
        ok &= sq_min <= tri_max + _COVER_EPS
    return ok


_NONE = np.iinfo(np.int64).max
_Q_SCALE = 2.0**18  # distance quantum of the per-texel ranking, in texels


def _rank(tri, inside, dist):
    """Per-candidate ranking key: inside first, then by quantised distance, then by index."""
    q = np.where(inside, 0, 1 + np.minimum(np.round(dist * _Q_SCALE), 2**21 - 2))
    return (q.astype(np.int64) << 32) | tri


def _corners(pts, tri):
    return [pts[tri, i, 0] for i in range(3)], [pts[tri, i, 1] for i in range(3)]


def rasterize(uvs, width: int, height: int, chunk: int = STEP_BLOCK) -> TexelSamples:
    """One sample per texel covered by UV triangles.

    A texel whose centre lies inside a triangle (tested at :data:`CENTRE_TEST_AT`, as
    Blender's bake rasteriser tests it, so that a centre on an edge belongs to one triangle)
    samples that triangle at the centre (ties go to the lowest triangle index); a texel only
    overlapped by triangles (triangles smaller than a texel, chart borders) samples the
    closest point of the nearest overlapping triangle, so thin and small triangles get the
    texels they overlap unless another triangle holds the texel centre.

    Parameters
    ----------
    uvs : (t, 3, 2) float
        UV corners in [0, 1]; UV (0, 0) is the bottom-left image corner and texel ``(x, y)``
        covers ``[x / W, (x + 1) / W) x [y / H, (y + 1) / H)``. Rows with NaN are skipped.
    width, height : int
        Image size in texels.
    chunk : int
        Candidate (triangle, texel) pairs processed at once (bounds the temporaries).

    Returns
    -------
    TexelSamples
    """
    uvs, width, height = _check(uvs, width, height)
    if len(uvs) >= 2**31:
        raise InputError(f"too many triangles to rasterize at once ({len(uvs)})")
    pts = uvs * np.array([width, height], dtype=np.float64)
    best = np.full(width * height, _NONE, dtype=np.int64)
    for tri, x, y in _chunk_pairs(pts, width, height, int(chunk)):
        xs, ys = _corners(pts, tri)
        px, py = x + CENTRE_TEST_AT[0], y + CENTRE_TEST_AT[1]
        bary, area2 = _barycentric(xs[0], ys[0], xs[1], ys[1], xs[2], ys[2], px, py)
        inside = (area2 != 0) & (bary >= -_INSIDE_EPS).all(axis=1)
        pixel = y * width + x
        np.minimum.at(best, pixel[inside], tri[inside])  # rank of inside candidates = index
        out = np.flatnonzero(~inside)
        if len(out):
            xo, yo = [v[out] for v in xs], [v[out] for v in ys]
            cx, cy = x[out] + 0.5, y[out] + 0.5
            cov = _covers(xo, yo, cx, cy, area2[out])
            out = out[cov]
            xo, yo = [v[cov] for v in xo], [v[cov] for v in yo]
            _, dist = _closest_on_edges(xo, yo, cx[cov], cy[cov])
            np.minimum.at(best, pixel[out], _rank(tri[out], np.zeros(len(out), bool), dist))
    pixel = np.flatnonzero(best != _NONE)
    rank = best[pixel]
    del best
    inside = (rank >> 32) == 0
    rank &= 0xFFFFFFFF
    tri = rank
    bary = np.empty((len(pixel), 3))
    for s in range(0, len(pixel), int(chunk)):
        sl = slice(s, s + int(chunk))
        xs, ys = _corners(pts, tri[sl])
        px = (pixel[sl] % width) + 0.5
        py = (pixel[sl] // width) + 0.5
        b_in, _ = _barycentric(xs[0], ys[0], xs[1], ys[1], xs[2], ys[2], px, py)
        b_out, _ = _closest_on_edges(xs, ys, px, py)
        bary[sl] = np.where(inside[sl, None], b_in, b_out)
    # (an inside texel samples its true centre, on its triangle's edge at worst: the test
    # point only decides which triangle holds a centre on an edge)
    np.clip(bary, 0.0, 1.0, out=bary)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), TINY)
    coverage = np.zeros(width * height, dtype=bool)
    coverage[pixel] = True
    return TexelSamples(
        pixel=pixel.astype(np.int64, copy=False),
        tri=tri,
        bary=bary,
        inside=inside,
        coverage=coverage.reshape(height, width),
        width=width,
        height=height,
    )


def inside_pairs(uvs, width: int, height: int, chunk: int = STEP_BLOCK):
    """Every (triangle, texel) pair whose texel centre lies inside the triangle.

    Unlike :func:`rasterize` a texel may appear several times (overlapping triangles); use it
    to detect overlaps.

    Parameters
    ----------
    uvs : (t, 3, 2) float
        UV corners, as for :func:`rasterize`.
    width, height : int

    Returns
    -------
    tri : (p,) int64
    pixel : (p,) int64
        Flat texel index ``y * width + x``.
    """
    uvs, width, height = _check(uvs, width, height)
    pts = uvs * np.array([width, height], dtype=np.float64)
    tris, pixels = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for tri, x, y in _chunk_pairs(pts, width, height, int(chunk)):
        p = [pts[tri, i // 2, i % 2] for i in range(6)]
        bary, area2 = _barycentric(*p, x + CENTRE_TEST_AT[0], y + CENTRE_TEST_AT[1])
        inside = (area2 != 0) & (bary >= -_INSIDE_EPS).all(axis=1)
        tris.append(tri[inside])
        pixels.append(y[inside] * width + x[inside])
    return np.concatenate(tris), np.concatenate(pixels)
