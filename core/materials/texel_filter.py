"""A texel's texture colour as Cycles' bake sees it: the mean over its jittered footprint,
mapped through the UVs into each image's pixels."""

from __future__ import annotations

import numpy as np

from ..model.chunks import STEP_BLOCK
from ..model.numeric import TINY
from ..model.parallel import ordered_map
from .texture_box import box_mean, box_table
from .textures import LINEAR, MIRROR, REPEAT, Textures, sample_arrays, sample_image, srgb_to_linear

TEXEL_JITTER = 0.5
TEXEL_MAX_STEPS = 8
BOX_PIXELS = 1.0
BOX_STEPS = 4
BOX_TABLE_BYTES = 2 << 30
TEXEL_BUDGET = 16_000_000


def filter_points(k: int, width: float = TEXEL_JITTER) -> np.ndarray:
    """``k`` equal-weight offsets (texels) that stratify Cycles' bake jitter along one axis:
    the centres of ``k`` equal parts of ``[-width / 2, width / 2]``."""
    return ((np.arange(k) + 0.5) / k - 0.5) * width


def _mirror_repeat(x: np.ndarray, size) -> np.ndarray:
    """``x`` folded into ``[0, size]`` by mirrored repetition (Cycles' bake sample fold)."""
    size = np.asarray(size, dtype=np.float64)
    safe = np.where(size > 0, size, 1.0)
    y = x / safe
    f = np.floor(y)
    y = y - f
    y = np.where(np.mod(f, 2.0) == 1.0, 1.0 - y, y)
    return np.where(size > 0, y * size, 0.0)


def texel_jacobian(
    textures: Textures, tri: np.ndarray, lightmap_uv: np.ndarray, resolution: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Texture pixels per lightmap texel of textured samples' triangles.

    Parameters
    ----------
    tri : (r,) int
        Textured triangles.
    lightmap_uv : (r, 3, 2) float
    resolution : (int, int)

    Returns
    -------
    M : (r, 2, 2) float
        ``M[:, i, j]``: texture pixels along axis ``i`` per lightmap texel along axis ``j``.
    ok : (r,) bool
        False where the lightmap UV triangle is degenerate (``M`` is then meaningless).
    """
    w, h = (float(v) for v in resolution)
    lm = np.asarray(lightmap_uv, dtype=np.float64).reshape(-1, 3, 2) * [w, h]
    sizes = np.array([im.shape[1::-1] for im in textures.images], dtype=np.float64)
    tx = textures.tri_uv[tri] * sizes[textures.tri_texture[tri]][:, None, :]
    Jl = np.stack([lm[:, 1] - lm[:, 0], lm[:, 2] - lm[:, 0]], axis=2)  # texels / bary
    Jt = np.stack([tx[:, 1] - tx[:, 0], tx[:, 2] - tx[:, 0]], axis=2)  # pixels / bary
    det = Jl[:, 0, 0] * Jl[:, 1, 1] - Jl[:, 0, 1] * Jl[:, 1, 0]
    ok = np.abs(det) > TINY
    inv = np.stack([np.stack([Jl[:, 1, 1], -Jl[:, 0, 1]], 1),
                    np.stack([-Jl[:, 1, 0], Jl[:, 0, 0]], 1)], 1) / np.where(ok, det, 1.0)[
        :, None, None]
    return np.einsum("rij,rjk->rik", Jt, inv), ok


def texel_steps(
    textures: Textures, tri: np.ndarray, lightmap_uv: np.ndarray, resolution: tuple[int, int]
) -> np.ndarray:
    """Filter points per axis for each sample: enough that neighbouring points lie about half
    a texture pixel apart (``(s,)`` int, 1 for untextured rows and
    degenerate UVs, at most :data:`TEXEL_MAX_STEPS`)."""
    tri = np.asarray(tri, dtype=np.int64).reshape(-1)
    steps = np.ones(len(tri), dtype=np.int64)
    tex = textures.tri_texture[tri]
    rows = np.flatnonzero(tex >= 0)
    if len(rows) == 0:
        return steps
    M, ok = texel_jacobian(textures, tri[rows],
                           np.asarray(lightmap_uv, dtype=np.float64).reshape(-1, 3, 2)[rows],
                           resolution)
    ratio = np.sqrt((M**2).sum(axis=(1, 2)))  # Frobenius: >= the largest stretch
    # k points lie width / k texels apart: about half a texture pixel for k = 2 ratio width
    # (a texture of random pixels: 3.0 % off a Monte Carlo reference at one pixel, 1.5 % at
    # half a pixel, the reference's own noise 1.0 %)
    k = np.ceil(2.0 * ratio * TEXEL_JITTER)
    k = np.where(ok & np.isfinite(k), k, 1.0)
    steps[rows] = np.clip(k, 2, TEXEL_MAX_STEPS).astype(np.int64)
    return steps


def texel_mean(
    textures: Textures,
    tri: np.ndarray,
    bary: np.ndarray,
    lightmap_uv: np.ndarray,
    resolution: tuple[int, int],
    fallback: np.ndarray | None = None,
    n: int | None = None,
    budget: int = TEXEL_BUDGET,
    threads: int = 1,
    check=None,
) -> np.ndarray:
    """Albedo filtered over the footprint of one lightmap texel around each point, as Cycles'
    bake sees it.

    Cycles bakes a texel with samples jittered uniformly over a square :data:`TEXEL_JITTER`
    texels wide around its centre, so a texel that spans many texture pixels holds their
    mean over that square. Here the square is stratified (:func:`filter_points`) by a
    ``k x k`` grid in lightmap space,
    mapped into the triangle's barycentrics through its lightmap UVs (linearly extended past
    its edges); ``k`` follows the texture's density on the lightmap (:func:`texel_steps`), so
    fine textures are integrated instead of aliased by a few regular points (which showed a
    moire of the stone joints on a floor whose texture repeats ten times). Triangles with a
    degenerate lightmap UV triangle are sampled at the point.

    Parameters
    ----------
    textures : Textures
    tri : (s,) int
    bary : (s, 3) float
        Point of each sample (the texel's sample point).
    lightmap_uv : (s, 3, 2) float
        Lightmap UVs of each sample's triangle (``scene.uvs[tri]``).
    resolution : (int, int)
        Lightmap ``(w, h)``.
    fallback : (n, 3) float, optional
    n : int, optional
        Points per axis for every sample instead of :func:`texel_steps`.
    budget : int
        Most lookups; the point counts are lowered together to fit.
    threads : int
        Chunks of lookups evaluated at once (:func:`core.model.parallel.ordered_map`).
    check : callable, optional
        ``check(fraction)`` after every chunk, with the share of the lookups done (progress;
        it may raise to cancel).

    Returns
    -------
    (s, 3) float
    """
    tri, bary, out = sample_arrays(tri, bary, fallback)
    rows = np.flatnonzero(textures.tri_texture[tri] >= 0)
    if len(rows) == 0:
        return out
    w, h = (float(v) for v in resolution)
    lmuv = np.asarray(lightmap_uv, dtype=np.float64).reshape(-1, 3, 2)
    if n is None:
        steps = texel_steps(textures, tri[rows], lmuv[rows], resolution)
    else:
        steps = np.full(len(rows), int(n), dtype=np.int64)
    total = float((steps**2).sum())
    if total > budget:
        steps = np.maximum(np.floor(steps * np.sqrt(budget / total)), 1).astype(np.int64)
    uv = lmuv[rows]
    inv, ok = _uv_inverse(uv)
    t_rows = tri[rows]
    tuv = textures.tri_uv[t_rows]  # (r, 3, 2) texture UVs of the corners
    tex = textures.tri_texture[t_rows]
    off = textures.tri_offset[t_rows]
    scl = textures.tri_scale[t_rows]
    boxed, reach = _boxed(textures, t_rows, uv, resolution, tex, ok, steps, threads)
    steps = np.where(boxed, np.minimum(steps, BOX_STEPS), steps)
    jobs = _jobs(steps, tex, boxed, w, h)

    def mean_of(job):
        k, du, img, box, part = job
        q = len(du)
        m = inv[part]  # d (b1, b2) / d lightmap uv
        b0 = bary[rows[part]]
        b1 = (b0[:, None, 1] + m[:, None, 0, 0] * du[None, :, 0]
              + m[:, None, 0, 1] * du[None, :, 1])  # (r, q)
        b2 = (b0[:, None, 2] + m[:, None, 1, 0] * du[None, :, 0]
              + m[:, None, 1, 1] * du[None, :, 1])
        # points past an edge are folded back into the triangle as Cycles folds its
        # jittered bake samples (mirrored repeat of its barycentrics u, v)
        u = _mirror_repeat(1.0 - b1 - b2, 1.0)
        v = _mirror_repeat(b1, 1.0 - u)
        w2 = 1.0 - u - v
        t = tuv[part]
        uvq = (u[..., None] * t[:, None, 0] + v[..., None] * t[:, None, 1]
               + w2[..., None] * t[:, None, 2])  # (r, q, 2)
        if box:
            ih, iw = textures.images[img].shape[:2]
            half = np.repeat(reach[part] * (TEXEL_JITTER / k), q, axis=0)
            val = box_mean(*textures.box_tables[img], (iw, ih), uvq.reshape(-1, 2), half)
        else:
            val = sample_image(textures.images[img], uvq.reshape(-1, 2),
                               int(textures.wrap[img]), int(textures.interpolation[img]),
                               bool(textures.srgb[img]))
        val = off[part, None, :] + scl[part, None, :] * val.reshape(len(part), q, 3)
        return part, np.clip(val, 0.0, 1.0).mean(axis=1)

    total = max(sum(len(j[1]) * len(j[4]) for j in jobs), 1)
    done = 0
    for (part, val), job in zip(ordered_map(mean_of, jobs, threads), jobs, strict=True):
        out[rows[part]] = val
        done += len(job[1]) * len(part)
        if check is not None:
            check(done / total)
    return out


def _uv_inverse(uv):
    """``(inv, ok)``: per triangle the inverse of its lightmap UVs' Jacobian, d (b1, b2) /
    d uv ``(r, 2, 2)`` (0 where the UV triangle is degenerate, ``ok`` False)."""
    J = np.stack([uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], axis=2)  # d uv / d (b1, b2)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    ok = np.abs(det) > TINY
    safe = np.where(ok, det, 1.0)
    inv = np.stack(
        [np.stack([J[:, 1, 1], -J[:, 0, 1]], 1), np.stack([-J[:, 1, 0], J[:, 0, 0]], 1)], 1
    ) / safe[:, None, None]
    inv[~ok] = 0.0
    return inv, ok


def _boxed(textures, t_rows, uv, resolution, tex, ok, steps, threads):
    """``(boxed, reach)``: the rows whose filter points take the mean of a box of the texture
    (their summed-area tables made here, within BOX_TABLE_BYTES) and each row's box
    half-size per texel ``(r, 2)`` in pixels.

    Where one filter point's share of the texel (a cell TEXEL_JITTER / k texels wide) spans
    more than a texture pixel, a few points cannot integrate the texture (a 4 m texel over
    1.6 cm grass pixels: 8 x 8 points were 3.0 % off the texel's mean, the whole error of
    that ground against Cycles): such points take the exact mean of the box of their cell's
    area (a repeating texture's summed-area table, box_mean) and the texel a few of them
    (BOX_STEPS per axis, for the fold at triangle edges)."""
    M, _ = texel_jacobian(textures, t_rows, uv, resolution)  # pixels / texel
    reach = 0.5 * (np.abs(M[:, :, 0]) + np.abs(M[:, :, 1]))  # (r, 2) bbox half-size / texel
    area = np.abs(M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0])
    reach *= np.sqrt(area / np.maximum(4.0 * reach[:, 0] * reach[:, 1], TINY))[:, None]
    boxed = (np.isin(textures.wrap[tex], (REPEAT, MIRROR)) & ok & np.isfinite(reach).all(1)
             & (np.sqrt(area) * TEXEL_JITTER / steps > BOX_PIXELS))
    for img in np.unique(tex[boxed]):
        if img not in textures.box_tables:
            im = textures.images[img]
            reps = 4 if textures.wrap[img] == MIRROR else 1
            need = reps * (im.shape[0] + 1) * (im.shape[1] + 1) * 24
            held = sum(t[0].nbytes for t in textures.box_tables.values())
            if held + need > BOX_TABLE_BYTES:
                boxed &= tex != img  # (its points stay plain lookups)
                continue
            textures.box_tables[img] = box_table(
                im, mirror=textures.wrap[img] == MIRROR,
                bilinear=textures.interpolation[img] == LINEAR,
                decode=srgb_to_linear if textures.srgb[img] else None, threads=threads)
    return boxed, reach


def _jobs(steps, tex, boxed, w, h) -> list:
    """The lookups in jobs of at most STEP_BLOCK each: ``(points per axis, filter offsets
    (q, 2) in lightmap UV, texture, boxed, the rows)``."""
    jobs = []
    for k in np.unique(steps):
        g = filter_points(int(k)) if k > 1 else np.zeros(1)
        du = np.stack(np.meshgrid(g / w, g / h, indexing="ij"), -1).reshape(-1, 2)  # (q, 2)
        per_chunk = max(1, STEP_BLOCK // len(du))
        at_k = steps == k
        for img, box in sorted({(int(a), bool(b))
                                for a, b in zip(tex[at_k], boxed[at_k], strict=True)}):
            sel = np.flatnonzero(at_k & (tex == img) & (boxed == box))
            jobs += [(int(k), du, img, box, sel[a : a + per_chunk])
                     for a in range(0, len(sel), per_chunk)]
    return jobs
