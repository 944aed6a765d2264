"""Where each texel is sampled on the surface, and the normal it is shaded with."""

from __future__ import annotations

import numpy as np

from ..model.numeric import TINY
from ..model.scene import Scene
from ..sources.lights import terminator_lift
from .footprint import FOOTPRINT_OFFSETS, footprint_bary

# border texels' samples (the closest point of the nearest triangle, on an edge) move this
# many texels inside their triangle (pull_inside): where Cycles' jittered samples of a
# texel centred on an edge fall on average (0.1 texel in, folded into the triangle;
# tests/support/cycles_ref.py; texels whose centre is inside sample that mean, fold_centres). A
# quarter texel sampled the wall top of truck_town_emissive's House02 next to a panel's plane
# at 0.72 of Cycles' direct light, 0.1 texel at 0.99; the emissive variant 8.42 % -> 5.74 %
PULL_DEPTH = 0.1


def _heights(t: np.ndarray) -> np.ndarray:
    """(s, 3) distance from each corner k of the (s, 3, 2) triangles to the edge facing it:
    a point's distance to that edge is its barycentric ``b_k`` times it."""
    e1 = t[:, 1] - t[:, 0]
    e2 = t[:, 2] - t[:, 0]
    twice_area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    opposite = np.linalg.norm(t[:, [2, 0, 1]] - t[:, [1, 2, 0]], axis=2)  # edge facing corner k
    return twice_area[:, None] / np.maximum(opposite, TINY)


def fold_centres(samples, uvs: np.ndarray, w: int, h: int) -> np.ndarray:
    """Barycentrics of the texel samples at the mean of their folded footprints.

    Cycles' bake jitters a texel's samples about its centre and folds those beyond the
    triangle's edges back into it (every edge, shared or not: a texel centred on the line
    where two triangles of a floor meet takes all its light from the one Blender's rasteriser
    gave it, the side a wall standing on that line shades or not). Where the filter's
    footprint (:data:`FOOTPRINT_OFFSETS` and the centre) crosses an edge, the sample moves to
    the mean of the folded points (a centre on an edge: 0.12 texel inside); elsewhere it is
    the centre. Border texels (the centre outside every triangle) are left as they are.

    Parameters
    ----------
    samples : TexelSamples
    uvs : (s, 3, 2) float
        UVs of each sample's triangle.
    w, h : int

    Returns
    -------
    (s, 3) float
    """
    b = samples.bary.copy()
    height = _heights(uvs * np.array([w, h], dtype=np.float64))
    reach = np.abs(FOOTPRINT_OFFSETS).sum(axis=1).max()  # L1 bound of the offsets
    near = np.flatnonzero(samples.inside & (b * height < reach).any(axis=1))
    if len(near):
        k = len(FOOTPRINT_OFFSETS)
        folded = footprint_bary(samples.xy[near], uvs[near], w, h).reshape(len(near), k, 3)
        b[near] = (folded.sum(axis=1) + b[near]) / (k + 1)
    return b


def shading_normals(scene: Scene, tri: np.ndarray, bary: np.ndarray,
                    geometric: np.ndarray) -> np.ndarray:
    """Unit shading normals (s, 3) at barycentrics ``bary`` of triangles ``tri``: the scene's
    corner normals interpolated (flat shading where it has none; the geometric normal
    ``geometric`` where they cancel out). A shading normal that turns away from the surface
    (more than 90 degrees from the geometric normal: a terrain's rim smoothed with its top)
    is kept, as Cycles keeps it: the texel's light comes from that normal's side, which is
    often inside the mesh (black in Cycles too; ``tests/addon/test_real_surfaces.py``)."""
    if scene.shading_normals is None:
        return geometric
    n = np.einsum("sb,sbx->sx", bary, scene.shading_normals[tri])
    length = np.linalg.norm(n, axis=1)
    n = n / np.maximum(length, TINY)[:, None]
    return np.where((length > 1e-12)[:, None], n, geometric)


def samples_lift(scene: Scene, tri: np.ndarray, bary: np.ndarray,
                 tri_normal: np.ndarray) -> np.ndarray | None:
    """(s, 3) :func:`core.sources.lights.terminator_lift` of texel samples (None: no shading
    normals,
    every triangle flat)."""
    if scene.shading_normals is None:
        return None
    return terminator_lift(scene.triangles[tri], scene.shading_normals[tri], bary,
                           tri_normal[tri])


def pull_inside(
    samples, uvs: np.ndarray, w: int, h: int, open_edge: np.ndarray, depth: float = PULL_DEPTH
) -> np.ndarray:
    """Barycentrics of the texel samples, moved at least ``depth`` texels inside their triangle.

    Border texels (sampled at the triangle's closest point, which lies on an edge) sit where
    the surface usually meets another one; rays from there graze the neighbour and see it as
    an occluder. Such samples move towards the triangle's centroid until they are ``depth``
    texels from every open edge (triangles thinner than that are sampled at the centroid).
    Texels whose centre is inside take the mean of their folded footprint instead
    (:func:`fold_centres`).

    Parameters
    ----------
    samples : TexelSamples
    uvs : (s, 3, 2) float
        UVs of each sample's triangle.
    w, h : int
    open_edge : (s, 3) bool
        Edges of each sample's triangle (opposite corner k) that are borders or creases; edges
        shared with a coplanar neighbour do not push samples away.

    Returns
    -------
    (s, 3) float
    """
    b = samples.bary.copy()
    height = _heights(uvs * np.array([w, h], dtype=np.float64))  # texel units
    need = np.minimum(depth / np.maximum(height, TINY), 1.0 / 3.0)  # smallest allowed b_k
    need = np.where(open_edge, need, 0.0)
    # move along b -> centroid by the least lambda that lifts every b_k to its bound
    gap = np.maximum(need - b, 0.0)
    room = np.maximum(1.0 / 3.0 - b, TINY)
    lam = np.clip(np.where(gap > 0, gap / room, 0.0).max(axis=1), 0.0, 1.0)[:, None]
    return (1.0 - lam) * b + lam / 3.0
