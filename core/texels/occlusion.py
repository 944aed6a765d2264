"""Ambient occlusion: per texel, the share of its cosine-weighted hemisphere that no surface
closes within a distance (what engines that light dynamically multiply their ambient light
by, for contact shadows).

The definition of Cycles' AO bake (``bpy.ops.object.bake(type="AO")``, distance the world's
``light_settings.distance``): rays cosine-distributed about the shading normal, a ray that
meets any surface (either side) nearer than ``distance`` is occluded; the value is the
unoccluded share, 1 in the open. ``rays`` stratified directions (one pattern in every
texel's normal frame, :func:`core.geometry.hidden.hemisphere_directions`, so the map is
smooth) against the bake's occluders. Light-independent: a geometry term.
"""

from __future__ import annotations

import numpy as np

from ..geometry.hidden import hemisphere_directions
from ..geometry.rays import surface_origins
from ..model.chunks import STEP_BLOCK

__all__ = ["ambient_occlusion"]


def ambient_occlusion(tracer, points, normals, offset: float, rays: int,
                      distance: float) -> np.ndarray:
    """(s,) float32: each point's unoccluded share within ``distance`` (see the module)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    s = len(points)
    out = np.ones(s, dtype=np.float32)
    per = max(1, STEP_BLOCK // max(rays, 1))
    for a in range(0, s, per):
        n = normals[a:a + per]
        d = hemisphere_directions(n, rays).reshape(-1, 3)
        o = surface_origins(points[a:a + per], n, d, offset)
        hit, t = tracer.intersect(o, d)
        closed = (hit >= 0) & (t < distance)
        out[a:a + per] = 1.0 - closed.reshape(-1, rays).mean(axis=1)
    return out
