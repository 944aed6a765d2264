"""Batches of texel points for the ray-casting calls.

Whole objects go together into few large calls, each object keeping the shaft culling it would
have had alone.
"""

from __future__ import annotations

import numpy as np

from ..geometry.shaft import SHAFT_WORK, plane_groups
from ..model.numeric import TINY
from ..model.scene import AREA
from ..sources.lights import area_light_triangles

TEXEL_BATCH = 1 << 17  # texel points per batched ray-casting call at most (its temporaries)


def object_clusters(group: np.ndarray, owner: np.ndarray, n: int, leaf: int) -> np.ndarray:
    """Per owner (object), how many clusters :func:`core.geometry.shaft.make_clusters` forms of its
    items alone: ``ceil(count / leaf)`` per ``group`` (plane groups never span objects).

    Parameters
    ----------
    group, owner : (s,) int
    n : int
        Owners.
    leaf : int

    Returns
    -------
    (n,) int
    """
    if not len(group):
        return np.zeros(n, dtype=np.int64)
    _, first, counts = np.unique(group, return_index=True, return_counts=True)
    return np.bincount(owner[first], weights=-(-counts // leaf), minlength=n).astype(np.int64)


def source_clusters(corners: np.ndarray, eps: float, leaf: int = 8) -> int:
    """How many clusters :func:`core.transport.gather.source_shafts` forms of these source triangles
    (``(e, 3, 3)``): its culling gives up on a call whose point clusters times these times
    the occluders exceed ``SHAFT_WORK``."""
    if not len(corners):
        return 0
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = cross / np.maximum(np.linalg.norm(cross, axis=1), TINY)[:, None]
    groups = plane_groups(corners, normals, np.zeros(len(corners)), max(eps, TINY) * 10.0)
    return int((-(-np.bincount(groups) // leaf)).sum())


def light_shaft_caps(lights, eps: float, occluders: int):
    """``(strict, loose)``: the most point clusters one :func:`light_irradiance` call may hold
    and still be shaft-culled for its strictest and its most lenient shadow-casting light
    (None: no light casts shadows)."""
    caps = []
    for li in range(len(lights)):
        if not lights.cast_shadow[li]:
            continue
        k = 1  # a point, spot or sun light: one source cluster
        if lights.kind[li] == AREA:  # gather_irradiance over the light's triangles
            k = source_clusters(area_light_triangles(lights, li), eps)
        caps.append(SHAFT_WORK / (max(k, 1) * occluders))
    return (min(caps), max(caps)) if caps else None


def batches(sizes, clusters, caps, limit: int = TEXEL_BATCH) -> list:
    """Batches of objects for one ray-casting call each: ``[(objects, cull)]``.

    Shaft culling gives up on a call whose point clusters exceed its work bound, so batching
    must not turn off the culling objects would have alone. With ``caps = (strict, loose)``,
    the bounds on one call's clusters for the strictest and the most lenient source: objects
    within ``strict`` share culled batches of at most ``strict`` clusters, objects within
    ``loose`` are culled alone, and the rest (culled by no source alone) share batches without
    culling. ``caps`` None: no culling. A batch holds at most ``limit`` points, unless one
    object alone has more.

    Parameters
    ----------
    sizes, clusters : (n,) int
        Points and shaft clusters per object.
    caps : (float, float) or None
    limit : int

    Returns
    -------
    list of (list of int, bool)
    """
    strict, loose = caps if caps is not None else (-1.0, -1.0)
    out, current = [], {}
    for i, (s, c) in enumerate(zip(sizes, clusters, strict=True)):
        if strict < c <= loose:
            out.append(([i], True))
            continue
        cull = bool(c <= strict)
        cur = current.get(cull)
        if (cur is None or cur[1] + s > limit
                or (cull and cur[2] + c > strict)):
            cur = current[cull] = [[], 0, 0]
            out.append((cur[0], cull))
        cur[0].append(i)
        cur[1] += int(s)
        cur[2] += int(c)
    return out
