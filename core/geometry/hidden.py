"""Texel samples inside other geometry (the floor under a box standing on it)."""

from __future__ import annotations

import numpy as np

from ..model.chunks import POINT_BLOCK
from ..model.parallel import ordered_map
from .rays import surface_origins

# a point whose hemisphere (cosine-weighted) is at least this much back faces is enclosed
HIDDEN_BACK_SHARE = 0.5
HIDDEN_REACH = 0.05  # rays looking for enclosing back faces, relative to the scene diagonal


def _threads(tracer) -> int:
    """Chunks of points traced at once: the tracer's threads (numpy's work between the ray
    calls runs beside the other chunk's rays)."""
    return int(getattr(tracer, "threads", 1))


def tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit rows ``n`` and to each other.

    Parameters
    ----------
    n : (s, 3) float

    Returns
    -------
    t, b : (s, 3) float
        ``(t, b, n)`` is right-handed.
    """
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(n, helper)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(n, t)


def hemisphere_directions(n: np.ndarray, rays: int, rng=None) -> np.ndarray:
    """One stratified, cosine-distributed pattern of ``rays`` directions in each normal's frame.

    A Fibonacci spiral on the unit disk lifted to the hemisphere (Malley's method), in the
    frame of :func:`tangent_frame`: points with the same normal get the same directions, so
    estimates from them vary smoothly over a surface. With ``rng`` each point's spiral is
    turned by a random angle and shifted by a random fraction of a ray (still stratified),
    so the errors of many points average out instead (the patches' own transport: a wall's
    patches all sharing one pattern would all miss or all hit the same small lamp).

    Parameters
    ----------
    n : (s, 3) float
        Unit normals.
    rays : int
    rng : numpy.random.Generator, optional

    Returns
    -------
    (s, rays, 3) float
        Unit directions.
    """
    t, b = tangent_frame(n)
    if rng is None:
        k = (np.arange(rays) + 0.5)[None, :]
        turn = 0.0
    else:
        k = np.arange(rays)[None, :] + rng.random((len(n), 1))
        turn = 2.0 * np.pi * rng.random((len(n), 1))
    r = np.sqrt(k / rays)
    phi = k * np.pi * (3.0 - np.sqrt(5.0)) + turn
    # the pattern (1 or s, rays, 3) in each frame (s, 3, 3), one stacked product (2.3-4.6x
    # faster than three broadcast products and their sums, 40,000 points)
    pattern = np.stack(np.broadcast_arrays(r * np.cos(phi), r * np.sin(phi),
                                           np.sqrt(np.maximum(1.0 - r * r, 0.0))), axis=-1)
    return np.matmul(pattern, np.stack([t, b, n], axis=1))


def _back_hits(tracer, tri: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(r,) bool: rays that hit the back of a one-sided triangle (``tri`` -1 for a miss)."""
    hit = tri >= 0
    facing = np.zeros(len(tri))
    facing[hit] = np.einsum("ij,ij->i", tracer.face_normals[tri[hit]], d[hit])
    back = hit & (facing > 0)
    if tracer.two_sided is not None and back.any():
        back[back] = ~tracer.two_sided[tri[back]]
    return back


def hidden_samples(
    points: np.ndarray,
    normals: np.ndarray,
    tracer,
    offset: float,
    length: float,
    directions: int = 8,
    min_back: int = 5,
    hemisphere_rays: int = 16,
) -> np.ndarray:
    """Which surface points lie inside closed geometry (they see back faces around them).

    Two tests; either marks a point enclosed. From each point ``directions`` rays run just
    above the surface, evenly around the normal, up to ``length``: at least ``min_back`` of
    them hit the back of a triangle (a wall passing through another). And at least half of the
    point's hemisphere (cosine-weighted, ``hemisphere_rays`` stratified rays, any distance) is
    covered by back faces: the floor under a box, also far from the box's sides, where the
    short horizontal rays run out. An enclosed point's texel can never be seen, but bilinear
    filtering would blend its (black) value into the visible texels next to the contact edge;
    the caller fills such texels from their visible neighbours instead.

    Parameters
    ----------
    points, normals : (s, 3) float
    tracer : Tracer
    offset : float
        Absolute ray offset.
    length : float
        Ray length.
    directions : int
    min_back : int

    Returns
    -------
    (s,) bool
    """
    s = len(points)
    if s == 0 or len(tracer.triangles) == 0:
        return np.zeros(s, dtype=bool)
    if s > POINT_BLOCK:
        return np.concatenate(list(ordered_map(
            lambda c: hidden_samples(
                points[c : c + POINT_BLOCK], normals[c : c + POINT_BLOCK], tracer, offset,
                length, directions, min_back, hemisphere_rays),
            range(0, s, POINT_BLOCK), _threads(tracer))))
    n = normals
    t, b = tangent_frame(n)
    phi = 2.0 * np.pi * (np.arange(directions) + 0.5) / directions
    d = (
        np.cos(phi)[None, :, None] * t[:, None, :]
        + np.sin(phi)[None, :, None] * b[:, None, :]
        + 0.05 * n[:, None, :]
    )
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    d = d.reshape(-1, 3)
    origins = surface_origins(points, n, d, offset)
    tri, dist = tracer.intersect(origins, d)
    hit = (tri >= 0) & (dist < length)
    back = hit & _back_hits(tracer, tri, d)
    enclosed = back.reshape(s, directions).sum(axis=1) >= min_back
    if hemisphere_rays > 0:
        enclosed |= (backface_fraction(points, normals, tracer, offset, hemisphere_rays)
                     >= HIDDEN_BACK_SHARE)
    return enclosed


def backface_fraction(
    points: np.ndarray,
    normals: np.ndarray,
    tracer,
    offset: float,
    rays: int = 64,
    any_face: bool = False,
) -> np.ndarray:
    """Cosine-weighted share of each point's hemisphere covered by back faces.

    With ``any_face`` the share any geometry covers: the sky a point sees is 1 minus that
    (the bake's texels and patches; an occlusion query, which stops at the first hit). The
    rays follow one stratified pattern (a Fibonacci spiral on the disk, lifted to the
    hemisphere: cosine-distributed) in each point's normal frame, so the estimate varies
    smoothly over a surface; it is exactly 0 where nothing is in view (measured against
    16,384 rays at points of a real level: 2.4 % RMSE of the open share with 64 rays, 0.86 %
    with 256, no bias).

    Parameters
    ----------
    points, normals : (s, 3) float
    tracer : Tracer
    offset : float
    rays : int
    any_face : bool
        Count hits on front faces too (the share of the hemisphere any geometry covers).

    Returns
    -------
    (s,) float in [0, 1]
    """
    s = len(points)
    if s == 0 or len(tracer.triangles) == 0:
        return np.zeros(s)
    if s > POINT_BLOCK:
        return np.concatenate(list(ordered_map(
            lambda c: backface_fraction(points[c : c + POINT_BLOCK],
                                        normals[c : c + POINT_BLOCK], tracer, offset, rays,
                                        any_face),
            range(0, s, POINT_BLOCK), _threads(tracer))))
    if not any_face:
        return hemisphere_shares(points, normals, tracer, offset, rays)[1]
    n = normals
    d = hemisphere_directions(n, rays).reshape(-1, 3)
    origins = surface_origins(points, n, d, offset)
    # (any hit will do: the occlusion query stops at the first)
    return tracer.occluded(origins, d, np.inf).reshape(s, rays).mean(axis=1)


def hemisphere_shares(
    points: np.ndarray,
    normals: np.ndarray,
    tracer,
    offset: float,
    rays: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Both shares of :func:`backface_fraction` from one nearest-hit pass of its rays.

    Returns
    -------
    covered : (s,) float in [0, 1]
        The cosine-weighted share of the hemisphere any face covers (1 minus the sky seen).
    back : (s,) float in [0, 1]
        The share back faces cover (:func:`hidden_samples`' hemisphere test).
    """
    s = len(points)
    if s == 0 or len(tracer.triangles) == 0:
        return np.zeros(s), np.zeros(s)
    if s > POINT_BLOCK:
        parts = list(ordered_map(
            lambda c: hemisphere_shares(points[c : c + POINT_BLOCK],
                                        normals[c : c + POINT_BLOCK], tracer, offset, rays),
            range(0, s, POINT_BLOCK), _threads(tracer)))
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    n = normals
    d = hemisphere_directions(n, rays).reshape(-1, 3)
    origins = surface_origins(points, n, d, offset)
    tri, _ = tracer.intersect(origins, d)
    covered = (tri >= 0).reshape(s, rays).mean(axis=1)
    return covered, _back_hits(tracer, tri, d).reshape(s, rays).mean(axis=1)
