"""Dilation of baked texels into the empty texels around charts (padding against bleeding)."""

from __future__ import annotations

import numpy as np

from ..model.errors import InputError

# the 8 neighbour offsets (dy, dx)
_OFFSETS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def dilate(image, mask, iterations: int, labels=None) -> np.ndarray:
    """Grow the texels of ``mask`` outwards by one ring per iteration.

    Each iteration fills every not-yet-filled texel that has at least one filled 8-neighbour
    with the mean of its filled neighbours. With ``labels`` (the chart of every masked texel),
    a texel takes the lowest label among its filled neighbours and averages only the
    neighbours of that chart, so the gap between two charts never mixes their values
    (bilinear filtering at a chart's edge then reads only that chart). Texels in ``mask``
    never change; texels still unfilled after the last iteration keep their input value.

    Parameters
    ----------
    image : (h, w, c) or (h, w) float
    mask : (h, w) bool
        Texels that hold valid values.
    iterations : int
        Number of rings to add (0 returns a copy).
    labels : (h, w) int, optional
        Chart of each masked texel (values elsewhere are ignored).

    Returns
    -------
    (h, w, c) or (h, w) float
        The dilated image (a new array, same dtype as ``image`` when floating).
    """
    image = np.asarray(image)
    mask = np.asarray(mask, dtype=bool)
    flat = image.ndim == 2
    if flat:
        image = image[:, :, None]
    if image.ndim != 3 or mask.shape != image.shape[:2]:
        raise InputError(
            f"image (h, w, c) and mask (h, w) must agree, got {image.shape} and {mask.shape}"
        )
    if int(iterations) < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    dtype = image.dtype if np.issubdtype(image.dtype, np.floating) else np.float64
    h, w, c = image.shape
    out = image.astype(dtype, copy=True)
    filled = mask.copy()
    big = np.iinfo(np.int64).max
    lab = None if labels is None else np.where(mask, np.asarray(labels, dtype=np.int64), big)
    for _ in range(int(iterations)):
        # the ring: empty texels with a filled 8-neighbour (bool shifts, no value arrays)
        near = np.zeros((h, w), dtype=bool)
        for dy, dx in _OFFSETS:
            near[_window(dy, dx, h, w)] |= filled[_window(-dy, -dx, h, w)]
        ys, xs = np.nonzero(near & ~filled)
        if len(ys) == 0:
            break
        total = np.zeros((len(ys), c))
        count = np.zeros(len(ys))
        neighbours = []
        for dy, dx in _OFFSETS:
            ny, nx = ys + dy, xs + dx
            ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
            ok[ok] = filled[ny[ok], nx[ok]]
            neighbours.append((ny, nx, ok))
        if lab is not None:
            choice = np.full(len(ys), big)
            for ny, nx, ok in neighbours:
                choice[ok] = np.minimum(choice[ok], lab[ny[ok], nx[ok]])
        for ny, nx, ok in neighbours:
            if lab is not None:
                ok = ok.copy()
                ok[ok] = lab[ny[ok], nx[ok]] == choice[ok]
            total[ok] += out[ny[ok], nx[ok]]
            count += ok
        out[ys, xs] = total / count[:, None]
        filled[ys, xs] = True
        if lab is not None:
            lab[ys, xs] = choice
    return out[:, :, 0] if flat else out


def _window(dy: int, dx: int, h: int, w: int):
    """Slices selecting texels (y, x) whose neighbour (y + dy, x + dx) is inside the image."""
    return (slice(max(0, -dy), h - max(0, dy)), slice(max(0, -dx), w - max(0, dx)))
