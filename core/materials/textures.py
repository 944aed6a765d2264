"""Image textures on the diffuse colour: per-point sampling and per-triangle / per-patch means."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..model.chunks import STEP_BLOCK
from ..model.parallel import ordered_map

REPEAT, EXTEND, CLIP, MIRROR = 0, 1, 2, 3
"""Wrap modes (Blender's Image Texture ``extension``)."""
LINEAR, CLOSEST = 0, 1
"""Interpolation modes (Blender's ``Cubic`` and ``Smart`` are read as ``LINEAR``)."""

SAMPLE_BUDGET = 4_000_000
"""Most lookups one call of :func:`region_mean` makes (grids are coarsened to fit)."""


@dataclass
class Textures:
    """Image textures that give the diffuse albedo of some triangles.

    The albedo of a point of triangle ``t`` with ``tri_texture[t] >= 0`` is
    ``clip(tri_offset[t] + tri_scale[t] * image(tri_uv[t] at the point), 0, 1)``; triangles with
    ``tri_texture[t] == -1`` use ``Scene.albedo``.

    Attributes
    ----------
    images : list of (h, w, 3) float32
        Linear RGB, indexed ``[y, x]`` with y = 0 the bottom row (Blender's pixel order).
    tri_texture : (n,) int
        Index into ``images`` per triangle, -1 for none.
    tri_uv : (n, 3, 2) float
        Texture UV of each corner (the material's UV map, not the lightmap).
    wrap : (k,) int
        REPEAT, EXTEND, CLIP or MIRROR per image.
    interpolation : (k,) int
        LINEAR or CLOSEST per image.
    tri_scale : (n, 3) float, optional
        Colour the texture is multiplied by (a Multiply mix, a Mix Shader weight); default 1.
    tri_offset : (n, 3) float, optional
        Constant added to the scaled texture (the other side of a Mix); default 0.
    srgb : (k,) bool, optional
        Images that hold sRGB-encoded values (8-bit sRGB files): interpolated as stored and
        decoded after the lookup, as Cycles does with such images; default all False (linear).
    """

    images: list
    tri_texture: np.ndarray
    tri_uv: np.ndarray
    wrap: np.ndarray
    interpolation: np.ndarray
    tri_scale: np.ndarray | None = None
    tri_offset: np.ndarray | None = None
    srgb: np.ndarray | None = None
    # texture_box.box_table of each image, built on first use by texel_mean
    box_tables: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def fingerprint(self) -> str:
        """A hash of everything a texel's filtered albedo depends on here (the images'
        pixels, the triangles' texture, UVs, scale, offset, wrap, interpolation, encoding)."""
        h = hashlib.blake2b(digest_size=16)
        for a in (*self.images, self.tri_texture, self.tri_uv, self.wrap, self.interpolation,
                  self.tri_scale, self.tri_offset, self.srgb):
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def __post_init__(self) -> None:
        self.images = [
            np.ascontiguousarray(np.asarray(im, dtype=np.float32)[..., :3]) for im in self.images
        ]
        self.tri_texture = np.asarray(self.tri_texture, dtype=np.int64).reshape(-1)
        n = len(self.tri_texture)
        self.tri_uv = np.ascontiguousarray(self.tri_uv, dtype=np.float64).reshape(n, 3, 2)
        k = len(self.images)
        self.wrap = np.broadcast_to(np.asarray(self.wrap, dtype=np.int64), (k,)).copy()
        self.interpolation = np.broadcast_to(
            np.asarray(self.interpolation, dtype=np.int64), (k,)
        ).copy()
        self.tri_scale = (
            np.ones((n, 3)) if self.tri_scale is None
            else np.asarray(self.tri_scale, dtype=np.float64).reshape(n, 3)
        )
        self.tri_offset = (
            np.zeros((n, 3)) if self.tri_offset is None
            else np.asarray(self.tri_offset, dtype=np.float64).reshape(n, 3)
        )
        self.srgb = (np.zeros(k, dtype=bool) if self.srgb is None
                     else np.broadcast_to(np.asarray(self.srgb, dtype=bool), (k,)).copy())
        if ((self.tri_texture < -1) | (self.tri_texture >= k)).any():
            raise ValueError("tri_texture refers to an image that does not exist")

    def __len__(self) -> int:
        return len(self.tri_texture)

    @property
    def textured(self) -> np.ndarray:
        """(n,) bool: triangles whose albedo comes from an image."""
        return self.tri_texture >= 0


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB EOTF (IEC 61966-2-1), element-wise; values above 1 follow the power curve."""
    c = np.asarray(c, dtype=np.float64)
    a = np.abs(c)
    lin = np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)
    return np.sign(c) * lin


def _wrap_index(i: np.ndarray, n: int, mode: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Texel indices folded into ``[0, n)`` and the mask of texels that exist (CLIP only)."""
    if mode == REPEAT:
        return np.mod(i, n), None
    if mode == MIRROR:
        p = np.mod(i, 2 * n)
        return np.where(p < n, p, 2 * n - 1 - p), None
    inside = ((i >= 0) & (i < n)) if mode == CLIP else None
    return np.clip(i, 0, n - 1), inside


def _and(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return b
    return a if b is None else a & b


def sample_image(
    image: np.ndarray, uv: np.ndarray, wrap: int = REPEAT, interpolation: int = LINEAR,
    srgb: bool = False,
) -> np.ndarray:
    """Look up one image at texture coordinates, as Cycles' Image Texture node does.

    Texel ``(x, y)`` covers ``u in [x / w, (x + 1) / w]``, ``v in [y / h, (y + 1) / h]``; LINEAR
    interpolates bilinearly between texel centres, CLOSEST takes the texel under the point. With
    CLIP, texels outside the image are black (and so is every point outside [0, 1]^2). With
    ``srgb`` the image holds sRGB-encoded values: they are interpolated as they are and the
    result decoded (:func:`srgb_to_linear`), as Cycles looks up 8-bit sRGB images.

    Parameters
    ----------
    image : (h, w, c) float
    uv : (s, 2) float
    wrap : int
    interpolation : int

    Returns
    -------
    (s, c) float64
    """
    h, w = image.shape[:2]
    flat = image.reshape(h * w, -1)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    x = uv[:, 0] * w
    y = uv[:, 1] * h
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        x = np.where(bad, 0.0, x)
        y = np.where(bad, 0.0, y)

    def tex(yi, xi, ok):
        v = np.take(flat, yi * w + xi, axis=0).astype(np.float64)  # (faster than flat[i])
        if ok is not None:
            v *= ok[:, None]
        return v

    if interpolation == CLOSEST:
        xi, xo = _wrap_index(np.floor(x).astype(np.int64), w, wrap)
        yi, yo = _wrap_index(np.floor(y).astype(np.int64), h, wrap)
        out = tex(yi, xi, _and(xo, yo))
    else:
        x = x - 0.5
        y = y - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 = x0.astype(np.int64)
        y0 = y0.astype(np.int64)
        xa, xao = _wrap_index(x0, w, wrap)
        xb, xbo = _wrap_index(x0 + 1, w, wrap)
        ya, yao = _wrap_index(y0, h, wrap)
        yb, ybo = _wrap_index(y0 + 1, h, wrap)
        out = (1 - fy) * ((1 - fx) * tex(ya, xa, _and(yao, xao)) + fx * tex(ya, xb, _and(yao, xbo)))
        out += fy * ((1 - fx) * tex(yb, xa, _and(ybo, xao)) + fx * tex(yb, xb, _and(ybo, xbo)))
    if wrap == CLIP:
        outside = (uv[:, 0] < 0) | (uv[:, 0] > 1) | (uv[:, 1] < 0) | (uv[:, 1] > 1)
        out[outside] = 0.0
    out[bad] = 0.0
    if srgb:
        out = srgb_to_linear(out)
    return out


def sample_arrays(tri, bary, fallback):
    """``(tri, bary, out)``: the samples' triangles ``(s,)`` and barycentrics ``(s, 3)`` as
    arrays, and their values before any lookup, ``fallback[tri]`` (0 without one)."""
    tri = np.asarray(tri, dtype=np.int64).reshape(-1)
    bary = np.asarray(bary, dtype=np.float64).reshape(-1, 3)
    out = (np.zeros((len(tri), 3)) if fallback is None
           else np.asarray(fallback, dtype=np.float64)[tri].copy())
    return tri, bary, out


def sample(
    textures: Textures, tri: np.ndarray, bary: np.ndarray, fallback: np.ndarray | None = None
) -> np.ndarray:
    """Albedo at points given by triangle and barycentric coordinates.

    Parameters
    ----------
    textures : Textures
    tri : (s,) int
        Triangle of each point.
    bary : (s, 3) float
        Barycentric coordinates of each point w.r.t. its triangle's corners.
    fallback : (n, 3) float, optional
        Per-triangle albedo of the untextured triangles (usually ``Scene.albedo``); default 0.

    Returns
    -------
    (s, 3) float
        Linear RGB clamped to [0, 1] on textured triangles; ``fallback[tri]`` elsewhere.
    """
    tri, bary, out = sample_arrays(tri, bary, fallback)
    raw = _lookups(textures, tri, bary)
    sel = textures.tri_texture[tri] >= 0
    t = tri[sel]
    out[sel] = np.clip(textures.tri_offset[t] + textures.tri_scale[t] * raw[sel], 0.0, 1.0)
    return out


def _lookups(textures: Textures, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(s, 3) the images' linear values at the points (0 on untextured triangles), before
    each triangle's ``offset + scale x value``."""
    out = np.zeros((len(tri), 3))
    tex = textures.tri_texture[tri]
    for k in np.unique(tex[tex >= 0]):
        sel = np.flatnonzero(tex == k)
        uv = np.einsum("sb,sbx->sx", bary[sel], textures.tri_uv[tri[sel]])
        out[sel] = sample_image(
            textures.images[k], uv, int(textures.wrap[k]), int(textures.interpolation[k]),
            bool(textures.srgb[k]),
        )
    return out


def barycentric(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points in the plane of their triangles.

    Parameters
    ----------
    triangles : (m, 3, 3) float
    points : (m, p, 3) float

    Returns
    -------
    (m, p, 3) float
        Zero rows for degenerate triangles.
    """
    a = triangles[:, None, 0]
    e1 = (triangles[:, 1] - triangles[:, 0])[:, None]
    e2 = (triangles[:, 2] - triangles[:, 0])[:, None]
    d = points - a
    d11 = (e1 * e1).sum(-1)
    d12 = (e1 * e2).sum(-1)
    d22 = (e2 * e2).sum(-1)
    p1 = (d * e1).sum(-1)
    p2 = (d * e2).sum(-1)
    den = d11 * d22 - d12 * d12
    ok = den > 0
    safe = np.where(ok, den, 1.0)
    b1 = np.where(ok, (d22 * p1 - d12 * p2) / safe, 0.0)
    b2 = np.where(ok, (d11 * p2 - d12 * p1) / safe, 0.0)
    b0 = np.where(ok, 1.0 - b1 - b2, 0.0)
    return np.stack([b0, b1, b2], axis=-1)


def _grid_centroids(k: int) -> np.ndarray:
    """Barycentric centroids of the ``k**2`` equal sub-triangles of a ``k``-step grid: (k*k, 3)."""
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1
    down = (i + j) <= k - 2
    a = np.concatenate([i[up] + 1.0 / 3.0, i[down] + 2.0 / 3.0]) / k
    b = np.concatenate([j[up] + 1.0 / 3.0, j[down] + 2.0 / 3.0]) / k
    return np.stack([1.0 - a - b, a, b], axis=1)


def region_mean(
    textures: Textures,
    tri: np.ndarray,
    corner_bary: np.ndarray,
    fallback: np.ndarray | None = None,
    texel_density: float = 2.0,
    max_steps: int = 32,
    budget: int = SAMPLE_BUDGET,
    min_steps: int = 4,
    threads: int = 1,
    check=None,
    also=(),
):
    """Mean albedo over sub-triangles of textured triangles (area-weighted, stratified).

    Each region is split on a barycentric grid of ``k`` steps (``k**2`` equal-area cells, one
    sample at each cell centroid), with ``k`` chosen so that there are about ``texel_density``
    samples per texel along the region's longest texture-space edge, between ``min_steps`` and
    ``max_steps``; all grids are coarsened together when they would need more than ``budget``
    lookups.

    Parameters
    ----------
    textures : Textures
    tri : (m,) int
        Source triangle of each region.
    corner_bary : (m, 3, 3) float
        ``corner_bary[r, c]``: barycentric coordinates of region corner ``c`` in ``tri[r]``.
    fallback : (n, 3) float, optional
        Per-triangle albedo of untextured triangles; default 0.
    texel_density : float
    max_steps : int
    threads : int
        Chunks of lookups evaluated at once (:func:`core.model.parallel.ordered_map`).
    check : callable, optional
        ``check(fraction)`` after each chunk, with the share of the lookups done.
    also : sequence of (offset, scale, fallback), optional
        More per-triangle ``(n, 3)`` maps ``offset + scale x texture`` (and fallbacks, or
        None) whose means are wanted over the same regions: they share the lookups.

    Returns
    -------
    (m, 3) float, or a list of them (the textures' own map first, then ``also``'s) when
    ``also`` is given
    """
    tri = np.asarray(tri, dtype=np.int64).reshape(-1)
    corner_bary = np.asarray(corner_bary, dtype=np.float64).reshape(-1, 3, 3)
    maps = [(textures.tri_offset, textures.tri_scale, fallback)] + [tuple(a) for a in also]
    outs = [np.zeros((len(tri), 3)) if fb is None else np.asarray(fb, dtype=np.float64)[tri].copy()
            for _, _, fb in maps]

    def result():
        return outs if also else outs[0]

    tex = textures.tri_texture[tri]
    rows = np.flatnonzero(tex >= 0)
    if len(rows) == 0:
        return result()
    # texture-space corners of each region, in texels
    sizes = np.array([im.shape[1::-1] for im in textures.images], dtype=np.float64)  # (w, h)
    uv = np.einsum("rcb,rbx->rcx", corner_bary[rows], textures.tri_uv[tri[rows]])
    px = uv * sizes[tex[rows]][:, None, :]
    edge = np.linalg.norm(px - np.roll(px, -1, axis=1), axis=2).max(axis=1)
    steps = np.where(np.isfinite(edge), np.ceil(texel_density * edge), 1.0)
    steps = np.clip(steps, min(min_steps, max_steps), max_steps)
    total = float((steps**2).sum())
    if total > budget:
        steps = np.maximum(np.floor(steps * np.sqrt(budget / total)), 1.0)
    steps = steps.astype(np.int64)
    jobs = []  # (cell centroids, regions) of at most STEP_BLOCK lookups each
    for k in np.unique(steps):
        cells = _grid_centroids(int(k))  # (c, 3)
        group = rows[steps == k]
        per_chunk = max(1, STEP_BLOCK // len(cells))
        jobs += [(cells, group[a : a + per_chunk]) for a in range(0, len(group), per_chunk)]

    def mean_of(job):
        cells, g = job
        # (g, c, 3): cell centroids in the source triangle's barycentrics
        b = np.einsum("cq,gqb->gcb", cells, corner_bary[g])
        t = np.repeat(tri[g], len(cells))
        raw = _lookups(textures, t, b.reshape(-1, 3))
        return g, [np.clip(np.asarray(off)[t] + np.asarray(scl)[t] * raw, 0.0, 1.0)
                   .reshape(len(g), len(cells), 3).mean(axis=1) for off, scl, _ in maps]

    lookups = float(sum(len(cells) * len(g) for cells, g in jobs))
    done = 0.0
    for (cells, _), (g, vals) in zip(jobs, ordered_map(mean_of, jobs, threads), strict=True):
        for out, val in zip(outs, vals, strict=True):
            out[g] = val
        if check is not None:
            done += len(cells) * len(g)
            check(done / lookups)
    return result()


def triangle_mean(
    textures: Textures,
    triangles: np.ndarray | None = None,
    fallback: np.ndarray | None = None,
    texel_density: float = 2.0,
    max_steps: int = 64,
    threads: int = 1,
    check=None,
    also=(),
):
    """Mean albedo of whole triangles (see :func:`region_mean`; ``also``: more maps over
    the same lookups, as there).

    Parameters
    ----------
    textures : Textures
    triangles : (t,) int, optional
        Triangle indices; default all ``len(textures)`` triangles.
    fallback : (n, 3) float, optional
        Albedo of the untextured triangles; default 0.
    threads : int
        Chunks of lookups evaluated at once.
    check : callable, optional
        ``check(fraction)`` as the lookups go (:func:`region_mean`).

    Returns
    -------
    (t, 3) float
    """
    if triangles is None:
        triangles = np.arange(len(textures))
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1)
    eye = np.broadcast_to(np.eye(3), (len(triangles), 3, 3))
    return region_mean(textures, triangles, eye, fallback, texel_density, max_steps,
                       threads=threads, check=check, also=also)


def patch_mean(
    textures: Textures,
    patch_tri: np.ndarray,
    patch_corner_bary: np.ndarray,
    fallback: np.ndarray | None = None,
    texel_density: float = 2.0,
    max_steps: int = 16,
    threads: int = 1,
) -> np.ndarray:
    """Mean albedo of each patch (a sub-triangle of its source triangle).

    Parameters
    ----------
    textures : Textures
    patch_tri : (m,) int
    patch_corner_bary : (m, 3, 3) float
        Barycentric coordinates of each patch corner in its source triangle (for world-space
        patch corners: ``barycentric(scene.triangles[patch_tri], corners)``).
    fallback : (n, 3) float, optional
        Per-triangle albedo of the untextured triangles (``Scene.albedo``); default 0.
    threads : int
        Chunks of lookups evaluated at once (:func:`region_mean`).

    Returns
    -------
    (m, 3) float
    """
    return region_mean(textures, patch_tri, patch_corner_bary, fallback, texel_density, max_steps,
                       threads=threads)


"""Width in lightmap texels of the square over which Cycles' bake jitters the samples of a
texel (uniformly; measured in bpy 5.0.1: its film's pixel filter and width do not enter, and
the pixel differentials it jitters by are half a texel)."""
"""Most filter points per axis and lightmap texel (64 lookups per texel)."""
"""A filter point whose cell spans more than this many texture pixels (across) is boxed."""
"""Filter points per axis and lightmap texel where each point's share of the texel spans
more than a texture pixel and is integrated as a box (:func:`box_mean`) instead of sampled."""
"""Most memory the images' box tables (24 bytes a pixel) may hold together; the images
past it keep plain lookups."""
"""Most lookups one call of :func:`texel_mean` makes (the point counts are lowered to fit).
Measured on truck_town's skirt (250k texels of 4 m over a grass texture of 1.6 cm pixels,
repeated 128 times): 4M lookups (4 x 4 points a texel) 2.4 s and 7.2 % per texel against
Cycles' 256-sample DIFFUSE COLOR bake, 16M (the 8 x 8 cap) 7.1 s and 4.8 %, 64M with a
16 x 16 cap 27 s and 3.9 % (Cycles' own noise about 2 %)."""


