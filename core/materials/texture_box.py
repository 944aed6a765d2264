"""Exact box means of repeating textures: summed-area tables of what a lookup returns.

:func:`core.materials.texel_filter.texel_mean` integrates a texture over a lightmap texel's
footprint;
where one of its filter points stands for a cell wider than a texture pixel, a few point
lookups alias (a 4 m texel over 1.6 cm grass pixels), and the point takes the exact mean of
a box instead.
"""

from __future__ import annotations

import numpy as np

from ..model.parallel import ordered_map

__all__ = ["box_table", "box_mean"]

# Gauss-Legendre nodes and weights on [0, 1] (3 points: exact for polynomials to degree 5)
_GL_X = 0.5 + 0.5 * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_GL_W = np.array([5.0, 8.0, 5.0]) / 18.0


def box_table(image: np.ndarray, mirror: bool = False, bilinear: bool = True,
              decode=None, threads: int = 1) -> tuple[np.ndarray, float]:
    """Summed-area table for exact box means of a repeating texture as Cycles looks it up.

    Cell ``(j, i)`` of the table's image holds the mean of the looked-up value over one
    cell of the lookup's own grid: for ``bilinear`` lookups the square between four pixel
    centres, ``mean of f(bilinear(p00, p10, p01, p11))`` (3 x 3 Gauss points; ``f`` is
    ``decode``, e.g. the sRGB decode Cycles applies after interpolating, else the
    identity), for closest-pixel lookups the pixel ``f(p)``. The box mean of any region
    many pixels wide is then exact up to the quadrature (:func:`box_mean`). A ``mirror``
    texture is the repeat of its mirrored 2 x 2 tile. ``threads``: Gauss points evaluated
    at once.

    Returns
    -------
    table : (H + 1, W + 1, 3) float64
        ``table[j, i]`` = sum of the cells ``[:j, :i]``; ``(H, W)`` is the image's size (twice
        it for MIRROR).
    shift : float
        Where the cell grid starts, in pixels (0.5 for LINEAR: between pixel centres).
    """
    im = np.asarray(image, dtype=np.float64)[..., :3]
    if mirror:
        im = np.concatenate([im, im[:, ::-1]], axis=1)
        im = np.concatenate([im, im[::-1]], axis=0)
    if decode is None:
        def decode(x):
            return x
    if not bilinear:
        cells, shift = decode(im), 0.0
    else:
        p00 = im
        p10 = np.roll(im, -1, axis=1)
        p01 = np.roll(im, -1, axis=0)
        p11 = np.roll(p10, -1, axis=0)
        def at(node):
            (fx, wx), (fy, wy) = node
            v = (1 - fy) * ((1 - fx) * p00 + fx * p10) + fy * ((1 - fx) * p01 + fx * p11)
            return (wx * wy) * decode(v)

        cells = np.zeros_like(im)
        nodes = list(zip(_GL_X, _GL_W, strict=True))
        for part in ordered_map(at, [(a, b) for a in nodes for b in nodes], threads):
            cells += part
        shift = 0.5
    h, w = cells.shape[:2]
    table = np.zeros((h + 1, w + 1, 3))
    table[1:, 1:] = cells.cumsum(axis=0).cumsum(axis=1)
    return table, shift


def _table_at(table: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The integral of a :func:`box_table`'s repeating cells from (0, 0) to cell coordinates
    ``(a, b)`` (any real values): whole periods by count, the rest by bilinear
    interpolation of the table (exact for cells of constant value)."""
    H, W = table.shape[0] - 1, table.shape[1] - 1
    qa, qb = np.floor(a / W), np.floor(b / H)
    ra, rb = a - qa * W, b - qb * H
    x0 = np.clip(np.floor(ra).astype(np.int64), 0, W - 1)
    y0 = np.clip(np.floor(rb).astype(np.int64), 0, H - 1)
    fx, fy = (ra - x0)[:, None], (rb - y0)[:, None]
    flat = table.reshape(-1, 3)
    i00 = y0 * (W + 1) + x0
    t00, t10 = np.take(flat, i00, axis=0), np.take(flat, i00 + 1, axis=0)
    t01, t11 = np.take(flat, i00 + W + 1, axis=0), np.take(flat, i00 + W + 2, axis=0)
    inner = (1 - fy) * ((1 - fx) * t00 + fx * t10) + fy * ((1 - fx) * t01 + fx * t11)
    # whole periods: the table's last row (all rows to b = H) and last column (a = W)
    row = np.take(flat, H * (W + 1) + x0, axis=0)
    row = row + fx * (np.take(flat, H * (W + 1) + x0 + 1, axis=0) - row)
    col = np.take(flat, y0 * (W + 1) + W, axis=0)
    col = col + fy * (np.take(flat, (y0 + 1) * (W + 1) + W, axis=0) - col)
    return ((qa * qb)[:, None] * table[H, W] + qa[:, None] * col + qb[:, None] * row + inner)


def box_mean(table: np.ndarray, shift: float, size: tuple[int, int], uv: np.ndarray,
             half: np.ndarray) -> np.ndarray:
    """Mean of a repeating texture over axis-aligned boxes (:func:`box_table`).

    Parameters
    ----------
    table, shift
        From :func:`box_table`.
    size : (int, int)
        The image's ``(w, h)`` in pixels (the texture's UV period; a mirror table spans two).
    uv : (s, 2) float
        Box centres (texture UV).
    half : (s, 2) float
        Box half-widths in pixels (positive).

    Returns
    -------
    (s, 3) float64
    """
    w, h = size
    x = uv[:, 0] * w - shift
    y = uv[:, 1] * h - shift
    x0, x1 = x - half[:, 0], x + half[:, 0]
    y0, y1 = y - half[:, 1], y + half[:, 1]
    total = (_table_at(table, x1, y1) - _table_at(table, x0, y1)
             - _table_at(table, x1, y0) + _table_at(table, x0, y0))
    return total / (4.0 * half[:, 0] * half[:, 1])[:, None]
