"""Whole emitter triangles standing for their patches in the direct gathers.

The direct gathers' sources are patches: an emitting triangle split by the refinement into
many, all of the triangle's one emission. The unoccluded light of such a triangle is the
same taken whole: the exact contour integral near it (``gather.unoccluded_factors``'
``near`` zone, exact for a triangle as for a patch), the 3-point rule in the mid zone and the
centroid kernel beyond, each as accurate at the triangle's size as at the patches'. Only the
shadow rays spread differently, uniformly over the triangle instead of by its patches'
factors. So where the sources are many (:data:`WHOLE_MIN_SOURCES`) every point takes every
such triangle whole, and a point's work (its factor row and its sampling table) grows with
the emitting triangles rather than with their patches.

Measured (twenty-first session): the 100-panel hall (``bench/many_lights.py``, 8 texels/m,
1,912 emitter patches on 200 panel triangles) baked in 14.1 s against 18.6 s with patches
near the points and triangles whole beyond 6 of their sizes from a chunk of 1,024 points
(the rule before: 1,008 sources a point); against the same bake with 16x the direct rays,
0.553 % against 0.548 % (4 panels: 0.515 % against 0.514 %); ``truck_town_emissive`` 2.97 %
against 2.98 % off Cycles.
"""

from __future__ import annotations

import numpy as np

#: Patches cover their triangle when their areas sum to the triangle's within this share.
COVER_TOLERANCE = 1e-6
#: Fewer source patches than this keep their patches in the texels' direct gathers: the
#: shadow rays then spread by the patches' factors, finer strata over a large light, at
#: little cost (the Cornell box's floor, its ceiling light refined into patches: 1.69 % off
#: Cycles with them, 2.06 % with the light's two triangles whole; the 4-panel hall's 76
#: patches were gathered so before). The refinement's probes take every such triangle
#: whole whatever the count (``core.pipeline.refine.light_at``: what they compare is light
#: within a patch).
WHOLE_MIN_SOURCES = 256


def whole_triangles(parent: np.ndarray, triangles: np.ndarray, corners: np.ndarray,
                    W: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The sources with every triangle that may stand for its patches taken whole, or None
    when no triangle may: those with more than one patch, all of one radiosity, whose
    patches cover them (areas within :data:`COVER_TOLERANCE`).

    Parameters
    ----------
    parent : (e,) int
        Each source patch's triangle (a row of ``triangles``).
    triangles : (t, 3, 3) float
    corners : (e, 3, 3) float
        The patches.
    W : (e, c) float
        Their radiosity.

    Returns
    -------
    corners : (e', 3, 3) float
        The patches that stay (their triangle not whole), then the whole triangles.
    W : (e', c) float
    """
    e = len(corners)
    tri, inv, count = np.unique(parent, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    leaf_area = 0.5 * np.linalg.norm(cross, axis=1)
    tc = np.asarray(triangles, dtype=np.float64)[tri]
    t_area = 0.5 * np.linalg.norm(np.cross(tc[:, 1] - tc[:, 0], tc[:, 2] - tc[:, 0]), axis=1)
    covered = np.abs(np.bincount(inv, weights=leaf_area, minlength=len(tri)) - t_area) \
        <= COVER_TOLERANCE * t_area
    first = np.zeros(len(tri), dtype=np.int64)
    first[inv[::-1]] = np.arange(e)[::-1]
    uniform = np.ones(len(tri), dtype=bool)
    np.logical_and.at(uniform, inv, (W == W[first[inv]]).all(axis=1))
    ok = (count > 1) & covered & uniform
    if not ok.any():
        return None
    lone = np.flatnonzero(~ok[inv])
    return (np.concatenate([corners[lone], tc[ok]]),
            np.concatenate([W[lone], W[first[ok]]]))
