"""Ambient occlusion: per texel, the share of its cosine-weighted hemisphere that no surface
closes within a distance (what engines that light dynamically multiply their ambient light
by, for contact shadows).

The definition of Cycles' AO bake (``bpy.ops.object.bake(type="AO")``, distance the world's
``light_settings.distance``): rays cosine-distributed about the shading normal, a ray that
meets any surface (either side) nearer than ``distance`` is occluded; the value is the
unoccluded share, 1 in the open. ``rays`` stratified directions (one pattern in every
texel's normal frame, :func:`core.geometry.hidden.hemisphere_directions`, so the map is
smooth) against the bake's occluders, from the texel's centre and its footprint's eight
points (:func:`footprint_occlusion`: the occlusion bends steeply at contacts, and Cycles
averages it over its jittered samples). Light-independent: a geometry term.
"""

from __future__ import annotations

import numpy as np

from ..geometry.hidden import hemisphere_directions
from ..geometry.rays import surface_origins
from ..model.chunks import STEP_BLOCK

__all__ = ["ambient_occlusion", "footprint_occlusion"]


def ambient_occlusion(tracer, points, normals, offset: float, rays: int, distance: float,
                      share: tuple[int, int] = (0, 1), check=None) -> np.ndarray:
    """(s,) float32: each point's unoccluded share within ``distance`` (see the module).
    ``share`` ``(j, k)``: the point takes the directions ``j, j + k, j + 2 k, ...`` of one
    stratified pattern of ``rays * k`` (k points of a texel's footprint then cover that whole
    pattern between them)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    j, k = share
    s = len(points)
    out = np.ones(s, dtype=np.float32)
    per = max(1, STEP_BLOCK // max(rays * k, 1))
    for a in range(0, s, per):
        n = normals[a:a + per]
        d = hemisphere_directions(n, rays * k)[:, j::k].reshape(-1, 3)
        o = surface_origins(points[a:a + per], n, d, offset)
        hit, t = tracer.intersect(o, d)
        closed = (hit >= 0) & (t < distance)
        out[a:a + per] = 1.0 - closed.reshape(-1, rays).mean(axis=1)
        if check is not None:
            check(min(1.0, (a + per) / max(s, 1)))
    return out


def footprint_occlusion(tracer, centre, footprint, offset: float, rays: int,
                        distance: float, check=None) -> np.ndarray:
    """(s,) float32: the ambient occlusion averaged over each texel's footprint, as Cycles'
    bake jitters its samples over the texel (the lightmap's footprint rule): the centre
    ``(points, normals)`` and its eight footprint points (``footprint``, ``(8 s, 3)`` each,
    sample by sample) weigh alike, each with a ninth of one stratified pattern of ``rays``
    (interleaved: between them the texel casts the whole pattern once). ``check(fraction)``
    as the points are done."""
    (pc, nc), (pf, nf) = centre, footprint
    s = len(pc)
    k = len(pf) // max(s, 1)
    per_point = max(1, rays // (k + 1))
    def part(j):
        return None if check is None else (lambda f: check((j + f) / (k + 1)))

    total = ambient_occlusion(tracer, pc, nc, offset, per_point, distance, (0, k + 1),
                              part(0))
    pf, nf = pf.reshape(s, k, 3), nf.reshape(s, k, 3)
    for j in range(k):
        total = total + ambient_occlusion(tracer, pf[:, j], nf[:, j], offset, per_point,
                                          distance, (j + 1, k + 1), part(j + 1))
    return (total / (k + 1)).astype(np.float32)
