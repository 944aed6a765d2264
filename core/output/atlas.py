"""Packing whole per-object lightmaps into one atlas texture (skyline bottom-left packing).

Each object's lightmap (with its own chart padding) is one rectangle; rectangles are kept
``gap`` texels apart and packed into the smallest power-of-two (or multiple-of-4) atlas the
skyline packer fits them in. An object's UV ``(u, v)`` becomes, in the atlas,
``u' = (x0 + u w) / W``, ``v' = (y0 + v h) / H`` (:func:`remap_uvs`), so texel centres map to
texel centres and sampling the atlas there gives the object's own texels exactly.

Coordinates follow the add-on's image convention: ``y`` counts rows from the bottom (row 0 of
an ``(h, w, 4)`` array is ``v = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAP = 4
"""Default texels between two packed lightmaps (bilinear filtering plus two mip levels)."""
MAX_SIZE = 16384
"""Largest atlas width or height (what GPUs and Blender's images handle well)."""


@dataclass(frozen=True)
class Packing:
    """Where :func:`pack` put every rectangle.

    Attributes
    ----------
    offsets : (n, 2) int
        ``(x0, y0)`` of each rectangle's bottom-left texel, in input order.
    sizes : (n, 2) int
        ``(w, h)`` of each rectangle, as given.
    size : (int, int)
        ``(W, H)`` of the atlas.
    gap : int
    """

    offsets: np.ndarray
    sizes: np.ndarray
    size: tuple[int, int]
    gap: int

    def rects(self) -> np.ndarray:
        """``(n, 4)`` int: ``(x0, y0, w, h)`` per rectangle."""
        return np.concatenate([self.offsets, self.sizes], axis=1)


def _round_up(n: int, rule: str) -> int:
    if rule == "pow2":
        return 1 << max(0, int(n - 1).bit_length())
    return -(-int(n) // 4) * 4


def _skyline(sizes: np.ndarray, order: list, width: int, gap: int) -> tuple[np.ndarray, int]:
    """Bottom-left skyline packing of the rectangles ``sizes[order]`` (each grown by ``gap``
    to the right and top) into a strip ``width + gap`` wide. Returns the offsets (input order)
    and the height used (without the last gap)."""
    strip = width + gap
    # skyline: list of [x, y, length] segments covering [0, strip) left to right
    sky = [[0, 0, strip]]
    offsets = np.zeros((len(sizes), 2), dtype=np.int64)
    top = 0
    for i in order:
        w, h = int(sizes[i, 0]) + gap, int(sizes[i, 1]) + gap
        best = None  # (y + h, y, x, segment index)
        for s, (x, _y, _len) in enumerate(sky):
            if x + w > strip:
                break
            # the rectangle rests on the highest segment it spans
            y, reach, k = 0, x, s
            while reach < x + w:
                y = max(y, sky[k][1])
                reach = sky[k][0] + sky[k][2]
                k += 1
            cand = (y + h, y, x, s)
            if best is None or cand < best:
                best = cand
        if best is None:
            raise ValueError(f"a {w - gap} x {h - gap} rectangle does not fit {width} wide")
        _, y, x, s = best
        offsets[i] = (x, y)
        top = max(top, y + h - gap)
        # replace the covered part of the skyline by the rectangle's top
        new, end = [[x, y + h, w]], x + w
        for sx, sy, sl in sky:
            se = sx + sl
            if se <= x or sx >= end:
                new.append([sx, sy, sl])
                continue
            if sx < x:
                new.append([sx, sy, x - sx])
            if se > end:
                new.append([end, sy, se - end])
        new.sort(key=lambda seg: seg[0])
        merged = []
        for seg in new:
            if merged and merged[-1][1] == seg[1] and merged[-1][0] + merged[-1][2] == seg[0]:
                merged[-1][2] += seg[2]
            else:
                merged.append(list(seg))
        sky = merged
    return offsets, top


def pack(sizes, gap: int = GAP, rule: str = "pow2", max_size: int = MAX_SIZE) -> Packing:
    """Pack rectangles into the smallest atlas found.

    Every candidate atlas width (powers of two, or multiples of 4, from the widest rectangle
    up to one row of all of them) is packed with the skyline bottom-left rule (rectangles
    sorted by height, then width, then input index); the height is rounded up by ``rule``.
    The atlas of least area wins; ties go to the squarer, then the narrower one. The result
    depends on ``sizes`` only (deterministic).

    Parameters
    ----------
    sizes : (n, 2) int
        ``(w, h)`` of each rectangle, all >= 1.
    gap : int
        Empty texels between any two rectangles (not needed at the atlas border).
    rule : {"pow2", "mult4"}
        Atlas width and height are powers of two, or multiples of 4.
    max_size : int
        Largest allowed width and height; a larger atlas is a ``ValueError``.

    Returns
    -------
    Packing
    """
    s = np.asarray(sizes, dtype=np.int64).reshape(-1, 2)
    if len(s) == 0:
        raise ValueError("nothing to pack into an atlas")
    if (s < 1).any():
        raise ValueError("atlas rectangles need a width and height of at least 1 texel")
    if rule not in ("pow2", "mult4"):
        raise ValueError(f"unknown atlas size rule {rule!r} (pow2 or mult4)")
    gap = int(gap)
    if gap < 0:
        raise ValueError("the atlas gap cannot be negative")
    order = sorted(range(len(s)), key=lambda i: (-int(s[i, 1]), -int(s[i, 0]), i))
    lo = _round_up(int(s[:, 0].max()), rule)
    hi = _round_up(int(s[:, 0].sum()) + gap * (len(s) - 1), rule)
    if rule == "pow2":
        widths = []
        w = lo
        while w <= hi:
            widths.append(w)
            w *= 2
    else:
        widths = list(range(lo, hi + 1, 4))
        if len(widths) > 64:  # enough candidates to find a good shape, quickly
            pick = np.unique(np.geomspace(lo, hi, 64).astype(np.int64) // 4 * 4)
            widths = sorted({lo, hi, *[int(max(lo, p)) for p in pick]})
    best = None
    for width in widths:
        offsets, used = _skyline(s, order, width, gap)
        height = _round_up(used, rule)
        if max(width, height) > max_size:
            continue
        key = (width * height, max(width, height), width)
        if best is None or key < best[0]:
            best = (key, offsets, (width, height))
    if best is None:
        area = int((s + gap).prod(axis=1).sum())
        raise ValueError(
            f"the lightmaps ({len(s)} of them, {area} texels with gaps) do not fit an atlas "
            f"of {max_size} x {max_size}: lower the resolution or bake without the atlas"
        )
    _, offsets, size = best
    return Packing(offsets=offsets, sizes=s.copy(), size=size, gap=gap)


def compose(images, packing: Packing, fill: float = 0.0) -> np.ndarray:
    """The atlas image: each ``images[i]`` copied to its offset, ``fill`` elsewhere.

    Parameters
    ----------
    images : sequence of (h, w, c) float
        In the order given to :func:`pack`; ``(w, h)`` must match ``packing.sizes``.
    packing : Packing
    fill : float
        Value of the texels no image covers (RGBA 0: no colour, no coverage).

    Returns
    -------
    (H, W, c) float32
    """
    if len(images) != len(packing.sizes):
        raise ValueError(f"{len(images)} images for {len(packing.sizes)} packed rectangles")
    width, height = packing.size
    channels = np.asarray(images[0]).shape[2]
    out = np.full((height, width, channels), fill, dtype=np.float32)
    for img, (x, y), (w, h) in zip(images, packing.offsets, packing.sizes, strict=True):
        a = np.asarray(img)
        if a.shape[:2] != (h, w) or a.shape[2] != channels:
            raise ValueError(f"an image of shape {a.shape} was packed as {w} x {h}")
        out[y:y + h, x:x + w] = a
    return out


def remap_uvs(uvs, offset, size, atlas_size) -> np.ndarray:
    """Object UVs to atlas UVs: ``u' = (x0 + u w) / W``, ``v' = (y0 + v h) / H``.

    Parameters
    ----------
    uvs : (n, 2) float
    offset : (int, int)
        ``(x0, y0)`` from :attr:`Packing.offsets`.
    size : (int, int)
        ``(w, h)`` of the object's lightmap.
    atlas_size : (int, int)
        ``(W, H)``.

    Returns
    -------
    (n, 2) float32
    """
    uv = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
    o = np.asarray(offset, dtype=np.float64)
    s = np.asarray(size, dtype=np.float64)
    a = np.asarray(atlas_size, dtype=np.float64)
    return ((o + uv * s) / a).astype(np.float32)
