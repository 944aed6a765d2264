"""A deliberately simple reference for the directional lightmaps: the irradiance at a point for
a tilted normal ``n``, by brute force over the baked radiance.

``E(n) / pi`` is the mean, over cosine-distributed rays about ``n``, of the radiance each ray
meets, where rays below the surface's own plane (``n0 . w <= 0``: what a normal map cannot
see) count zero: the radiance of a baked object is its baked image (the bake's outgoing
radiance, bilinear at the hit's UV), an emitter that is not baked shows its emission, a ray
that leaves the scene meets nothing (no world). No part of the directional lightmaps' code
is used: not their rays, light terms, fit or decode.
"""

from __future__ import annotations

import numpy as np
from radiosity_baker.core.geometry.rays import make_tracer


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(n, 3)`` the image (rows from the bottom, clamped at the edges) at ``uv``."""
    h, w = img.shape[:2]
    x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1)
    y = np.clip(uv[:, 1] * h - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(int), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(int), h - 2 if h > 1 else 0)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    rgb = img[..., :3]
    return ((1 - fx) * (1 - fy) * rgb[y0, x0] + fx * (1 - fy) * rgb[y0, x1]
            + (1 - fx) * fy * rgb[y1, x0] + fx * fy * rgb[y1, x1])


def _radiance(scene, images: dict, tracer, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``(n, 3)`` the baked radiance each ray ``o + t d`` meets (zero where it meets nothing)."""
    tri, dist = tracer.intersect(o, d)
    L = np.zeros((len(d), 3))
    hit = np.flatnonzero(tri >= 0)
    y = o[hit] + dist[hit, None] * d[hit]
    T = scene.triangles[tri[hit]]
    # barycentrics of the hit points
    e1, e2, p = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0], y - T[:, 0]
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d20, d21 = (p * e1).sum(1), (p * e2).sum(1)
    den = d00 * d11 - d01 * d01
    bv, bw = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - bv - bw, bv, bw], axis=1)
    owner = scene.object_index[tri[hit]]
    for oi in np.unique(owner):
        sel = owner == oi
        if oi in images:
            uv = np.einsum("nk,nkj->nj", bary[sel], scene.uvs[tri[hit][sel]])
            L[hit[sel]] = _bilinear(images[oi], uv)
        else:
            L[hit[sel]] = scene.emission[tri[hit][sel]]
    return L


def _frame(n: np.ndarray):
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t = np.cross(helper, n)
    t /= np.linalg.norm(t)
    return t, np.cross(n, t)


def tilted_irradiance_reference(scene, images: dict, point, n0, normal, rays: int,
                                seed: int) -> np.ndarray:
    """``(3,)`` E(normal) / pi at ``point`` on a surface of normal ``n0`` (``images``: object
    index -> its baked radiance image, ``scene``: the core Scene baked)."""
    rng = np.random.default_rng(seed)
    n = np.asarray(normal, dtype=np.float64)
    t, b = _frame(n)
    u1, u2 = rng.random(rays), rng.random(rays)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    d = ((r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b
         + np.sqrt(1 - u1)[:, None] * n)
    ok = d @ np.asarray(n0, dtype=np.float64) > 0
    d = d[ok]
    o = np.asarray(point, dtype=np.float64)[None, :] + 1e-5 * np.asarray(n0)[None, :]
    L = _radiance(scene, images, make_tracer(scene.triangles), np.repeat(o, len(d), axis=0), d)
    return L.sum(axis=0) / rays  # rays below the surface count zero


def hemisphere_radiance(scene, images: dict, tracer, point, n0, rays: int, seed: int):
    """``(w, L)``: ``rays`` uniform random directions over the hemisphere of ``n0`` at
    ``point`` and the baked radiance each meets (as :func:`tilted_irradiance_reference`), for
    :func:`irradiance_at`; ``tracer``: ``make_tracer(scene.triangles)``."""
    rng = np.random.default_rng(seed)
    n0 = np.asarray(n0, dtype=np.float64)
    t, b = _frame(n0)
    z, phi = rng.random(rays), 2 * np.pi * rng.random(rays)
    r = np.sqrt(1 - z * z)
    w = (r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b + z[:, None] * n0
    o = np.repeat(np.asarray(point, dtype=np.float64)[None, :] + 1e-5 * n0[None, :], rays, 0)
    return w, _radiance(scene, images, tracer, o, w)


def irradiance_at(w: np.ndarray, L: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(m, 3)`` E(n) / pi at each of ``normals`` ``(m, 3)`` from
    :func:`hemisphere_radiance`'s rays: ``2 / N sum_i L_i max(0, n . w_i)`` (the rays below
    the surface's plane were never cast: they count zero)."""
    return 2.0 / len(w) * np.maximum(0.0, np.asarray(normals) @ w.T) @ L
