"""Direct light from Blender light objects (point, spot, sun, area) at surface points."""

from __future__ import annotations

import numpy as np

from ..geometry.hidden import tangent_frame
from ..geometry.shaft import CANDIDATE_RAYS, SHAFT_WORK, clear_pairs, make_clusters
from ..model.numeric import TINY
from ..model.scene import AREA, DISK, ELLIPSE, POINT, SPOT, SUN, TERMINATOR_OFFSET, Lights
from ..transport.gather import gather_irradiance

DISK_SEGMENTS = 48


def spot_mask(cos_angle: np.ndarray, spot_size: float, spot_blend: float) -> np.ndarray:
    """Cycles' spot cone: 1 inside, 0 outside, smoothstep over the blend band at the edge.

    Parameters
    ----------
    cos_angle : (s,) float
        Cosine of the angle between the spot axis and the direction to the point.
    spot_size : float
        Full cone angle (rad).
    spot_blend : float
        Blend fraction in [0, 1].

    Returns
    -------
    (s,) float
    """
    cos_half = np.cos(0.5 * spot_size)
    smooth = (1.0 - cos_half) * spot_blend
    t = cos_angle - cos_half
    if smooth <= 0:
        return (t > 0).astype(np.float64)
    u = np.clip(t / smooth, 0.0, 1.0)
    return np.where(t > 0, u * u * (3.0 - 2.0 * u), 0.0)


def area_light_triangles(lights: Lights, index: int) -> np.ndarray:
    """Triangles of an area light's shape (rectangle: 2; disk / ellipse: a fan).

    The winding makes the triangles' front face point along the light's ``direction``.

    Returns
    -------
    (t, 3, 3) float
    """
    p = lights.position[index]
    u = lights.axis_u[index] * 0.5 * lights.size[index, 0]
    v = lights.axis_v[index] * 0.5 * lights.size[index, 1]
    if lights.shape[index] in (DISK, ELLIPSE):
        a = np.linspace(0.0, 2.0 * np.pi, DISK_SEGMENTS + 1)
        ring = p + np.cos(a)[:, None] * u + np.sin(a)[:, None] * v
        # inscribed polygon -> scale radially so its area equals the ellipse's (pi a b)
        n = DISK_SEGMENTS
        scale = np.sqrt(np.pi / (0.5 * n * np.sin(2.0 * np.pi / n)))
        ring = p + (ring - p) * scale
        tris = np.stack([np.broadcast_to(p, (n, 3)), ring[:-1], ring[1:]], axis=1)
    else:
        c = [p - u - v, p + u - v, p + u + v, p - u + v]
        tris = np.array([[c[0], c[1], c[2]], [c[0], c[2], c[3]]])
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    if np.dot(normal.sum(axis=0), lights.direction[index]) < 0:
        tris = tris[:, ::-1]
    return tris


def _disk_offsets(count: int, rays: int, rng: np.random.Generator) -> np.ndarray:
    """Stratified points on the unit disk, ``rays`` per row with a random rotation per row.

    Returns
    -------
    (count, rays, 2) float
    """
    golden = np.pi * (3.0 - np.sqrt(5.0))
    k = np.arange(rays) + 0.5
    r = np.sqrt(k / rays)
    phi = k * golden + rng.random((count, 1)) * 2.0 * np.pi
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def terminator_lift(corners: np.ndarray, normals: np.ndarray, bary: np.ndarray,
                    geometric: np.ndarray) -> np.ndarray:
    """Where a smooth-shaded point's shadow rays start: the flat triangle's point lifted onto
    the round surface its corner normals describe (Hanika, "Hacking the Shadow Terminator",
    Ray Tracing Gems II, 2021, as Cycles' ``shadow_ray_smooth_surface_offset``).

    A coarse mesh with smooth normals is shaded as if it were round, but its shadow rays
    leave the flat facets: near the terminator the light is above the shading normal's
    horizon yet below the facet (or the next one), and the shadow follows the facets in
    blocks. The lift is the parabola through the corner normals, bounded by the corners'
    tangent planes (Cycles' local linear envelope), along the interpolated normal.

    Parameters
    ----------
    corners, normals : (s, 3, 3) float
        Each point's triangle corners and unit corner normals (world space).
    bary : (s, 3) float
        The points' barycentrics.
    geometric : (s, 3) float
        The triangles' unit geometric normals.

    Returns
    -------
    (s, 3) float
        The offset to add to the point (0 for flat-shaded triangles, whose corner normals
        are the geometric normal).
    """
    V0, V1, V2 = corners[:, 0], corners[:, 1], corners[:, 2]
    N0, N1, N2 = normals[:, 0], normals[:, 1], normals[:, 2]
    u, v = bary[:, 0], bary[:, 1]
    P = np.einsum("sb,sbx->sx", bary, corners)
    n = np.einsum("sb,sbx->sx", bary, normals)

    def dot(x, y):
        return np.einsum("sx,sx->s", x, y)

    a = dot(N2 - N0, V0 - V2)
    b = dot(N2 - N1, V1 - V2)
    c = dot(N1 - N0, V1 - V0)
    h = a * u * (u - 1.0) + (a + b + c) * u * v + b * v * (v - 1.0)
    front = dot(n, geometric) > 0
    # the envelope: above (front) or below the corners' tangent planes by at most the other
    # corners' heights over them
    sign = np.where(front, 1.0, -1.0)
    env = []
    for Vi, Ni, Vj, Vk in ((V0, N0, V1, V2), (V1, N1, V0, V2), (V2, N2, V0, V1)):
        reach = np.maximum(np.maximum(sign * dot(Vj - Vi, Ni), sign * dot(Vk - Vi, Ni)), 0.0)
        env.append(np.maximum(sign * dot(Vi - P, Ni) + reach, 0.0))
    env = np.minimum(np.minimum(env[0], env[1]), env[2])
    h = np.where(front, np.maximum(env, 0.5 * h), np.minimum(-env, 0.5 * h))
    return n * h[:, None]


def terminator_share(cos_n: np.ndarray, cos_g: np.ndarray, cutoff) -> np.ndarray:
    """How much of :func:`terminator_lift` a shadow ray takes (Cycles' ``shadow_ray_offset``):
    all of it where the light is below the geometric plane or within ``cutoff`` of either
    horizon, fading to none over the next ``cutoff`` of the geometric cosine.

    Parameters
    ----------
    cos_n, cos_g : (s,) float
        Cosine of the direction to the light with the shading and the geometric normal.
    cutoff : float or (s,) float
        The objects' Shadow Terminator Geometry Offset (0: no lift).

    Returns
    -------
    (s,) float in [0, 1]
    """
    cutoff = np.broadcast_to(np.asarray(cutoff, dtype=np.float64), np.shape(cos_n))
    on = cutoff > 0
    c = np.where(on, cutoff, 1.0)
    near = np.abs(cos_n) < c
    share = np.where(near, 2.0 - (cos_g + np.abs(cos_n)) / c, 1.0 - cos_g / c)
    return np.where(on, np.clip(share, 0.0, 1.0), 0.0)


def _light_clear(shafts, lights: Lights, li: int, far: float, offset: float, rays: int):
    """Per point cluster: whether its shaft to point, spot or sun light ``li`` is proven free
    of occluders (None when the test would cost more than half of the ``rays`` it could save,
    or exceed ``SHAFT_WORK``)."""
    A, occluders, eps = shafts
    k = len(A)
    if k * max(len(occluders), 1) > SHAFT_WORK:
        return None
    budget = 0.5 * rays / CANDIDATE_RAYS
    if lights.kind[li] == SUN:
        # the cluster moved ``far`` towards the sun, widened by the sun's angular radius
        lift = -lights.direction[li] * (far + offset)
        widen = far * np.tan(0.5 * lights.radius[li]) + offset
        moved = A.points + lift
        B = make_clusters(
            moved, np.zeros((len(moved), 3)), np.repeat(np.arange(k), np.diff(A.start)),
            leaf=int(np.diff(A.start).max()), pad=widen,
        )
        return clear_pairs(A, B, np.arange(k), B.member[A.start[:-1]], occluders, eps,
                           max_candidates=budget)
    B = make_clusters(lights.position[li][None], np.zeros((1, 3)), [0],
                      pad=max(float(lights.radius[li]), 0.0) + offset)
    return clear_pairs(A, B, np.arange(k), np.zeros(k, dtype=np.int64), occluders, eps,
                       max_candidates=budget)


def light_irradiance(
    points: np.ndarray,
    normals: np.ndarray,
    lights: Lights,
    tracer,
    offset: float,
    far: float,
    rays: int,
    rng: np.random.Generator,
    per_light: bool = False,
    shafts: tuple | None = None,
    geometric: np.ndarray | None = None,
    lift: np.ndarray | None = None,
    terminator=TERMINATOR_OFFSET,
    area_rays: int | None = None,
) -> tuple[np.ndarray, dict]:
    """Irradiance from every light at surface points, with (soft) shadows.

    Units as Cycles (docs/units.md): a point or spot light of power P has intensity P / (4 pi)
    W/sr (the spot cone masks it); a sun of strength S gives irradiance S on a facing surface;
    an area light of power P and area A is a one-sided Lambertian emitter of radiance
    P / (pi A). The unoccluded term is analytic (the contour integral for area lights). Lights
    of zero size cast one shadow ray per point; spheres (point / spot radius), suns with an
    angle and area lights cast ``rays`` rays to stratified points of the source. Points the
    light cannot reach (behind the surface, outside the cone) cast no rays.

    Parameters
    ----------
    points, normals : (s, 3) float
    lights : Lights
    tracer : Tracer
    offset : float
        Absolute ray offset.
    far : float
        A distance beyond the whole scene (sun shadow rays).
    rays : int
        Shadow rays per point for soft lights.
    rng : numpy.random.Generator
    per_light : bool
        Return each light's irradiance for a unit colour instead, ``(k, s)``: the shadows
        are geometry, the colour and power a factor (``H = sum_k unit[k] * color[k]``).
    shafts : (Clusters, occluders, eps), optional
        Shaft culling (:mod:`core.geometry.shaft`) with clusters of the points lifted by ``offset``:
        points whose cluster's shaft to the light (its sphere, its rectangle, or for a sun
        the cluster moved ``far`` towards it, widened by the sun's angle) is proven free of
        occluders cast no shadow rays.
    geometric : (s, 3) float, optional
        The surfaces' geometric normals where ``normals`` are shading normals (smooth
        shading): the cosine follows ``normals`` alone, also for light below the geometric
        plane (as Cycles' diffuse BSDF, which lets the light leak "around the shadow
        terminator"), and the rays leave along the geometric normal.
    lift : (s, 3) float, optional
        :func:`terminator_lift` of the points: a point, spot or sun light's shadow rays
        start that much higher, by :func:`terminator_share` of it (with ``geometric``).
        Light below the geometric plane then reaches the point only where the lifted ray
        clears the facet and its neighbours (a convex smooth surface), as in Cycles.
    terminator : float or (s,) float
        Shadow Terminator Geometry Offset of the points' objects (see ``lift``).
    area_rays : int, optional
        Shadow rays per point for area lights, where they differ from ``rays``.

    Returns
    -------
    H : (s, 3) float, or (k, s) with ``per_light``
    stats : dict
        ``rays`` cast, ``skipped`` point-light pairs the light cannot reach (no ray) and
        ``clear`` point-light pairs proven unoccluded by shaft culling (no ray).
    """
    s = len(points)
    unit = np.zeros((len(lights), s))
    stats = {"rays": 0, "skipped": 0, "clear": 0}
    if s == 0 or len(lights) == 0:
        return (unit if per_light else np.zeros((s, 3))), stats
    gn = normals if geometric is None else np.asarray(geometric, dtype=np.float64).reshape(-1, 3)
    base = points + gn * offset
    lifted = lift is not None and geometric is not None
    for li in range(len(lights)):
        if lights.kind[li] == AREA:
            h, st = _area_light(points, normals, lights, li, tracer, offset,
                                rays if area_rays is None else area_rays, rng, shafts)
            unit[li] = h[:, 0]
            stats["rays"] += st["rays"]
            stats["clear"] += st["clear_points"]
            continue
        to_light, dist, scalar, spread = _unoccluded(points, normals, lights, li, far, rays)
        lit = np.flatnonzero(scalar > 0)
        stats["skipped"] += s - len(lit)
        if len(lit) == 0:
            continue
        origin = base
        raised = np.zeros(s, dtype=bool)
        if lifted:
            share = terminator_share(np.einsum("ij,ij->i", normals, to_light),
                                     np.einsum("ij,ij->i", gn, to_light), terminator)
            raised = (share > 0) & (np.abs(lift) > 0).any(axis=1)
            origin = base + share[:, None] * lift
        vis = np.ones(len(lit))
        soft = (lights.radius[li] > 0) and rays > 1
        if (lights.cast_shadow[li] and tracer is not None) or (lights.kind[li] == SPOT and soft):
            vis = _visible_share(origin[lit], to_light[lit], lights, li, tracer, offset, far,
                                 rays if soft else 1, soft, spread, rng, shafts, lit,
                                 raised[lit], stats)
        unit[li, lit] = scalar[lit] * vis
    if per_light:
        return unit, stats
    return unit.T @ lights.color, stats


AREA_REFINE = 4
"""Where an area light's shadow rays at a point disagree (a penumbra) the point casts this
many times as many again (``core.transport.gather``'s refinement, as for emitting faces).
``sample_blends/light_area`` against Cycles 2 x 1024, with the kernel-weighted shares and the
dense near hits' 8 shadow rays, 1 -> 4: floor 1.13 -> 0.57 %, back wall 0.44 -> 0.29 %, box
0.83 -> 0.72 % (the three changes together: 1.14 -> 0.59 % pooled, 36 % more rays)."""


def _area_light(points, normals, lights, li, tracer, offset, rays, rng, shafts):
    """An area light's irradiance at unit colour ``(s, 1)`` and the gather's stats: the
    contour integral of its triangles with ``rays`` shadow rays to stratified points."""
    tris = area_light_triangles(lights, li)
    area = 0.5 * np.linalg.norm(
        np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum()
    radiosity = np.full((len(tris), 1), 1.0 / max(area, TINY))  # pi L, unit colour
    return gather_irradiance(
        points, normals, tris, radiosity, tracer if lights.cast_shadow[li] else None,
        offset, rays, rng, near=None, refine_factor=AREA_REFINE, shafts=shafts,
        kernel_shares=True)


def _unoccluded(points, normals, lights, li, far, rays):
    """A point, spot or sun light's unoccluded irradiance at unit colour ``scalar`` (s,) with
    the unit directions ``to_light`` (s, 3) and distances ``dist`` (s,) to it, and for a sun
    the radius of its disk at unit distance ``spread`` (None otherwise)."""
    s, kind = len(points), lights.kind[li]
    if kind == SUN:
        to_light = np.broadcast_to(-lights.direction[li], (s, 3))
        dist = np.full(s, far)
        scalar = np.maximum(np.einsum("ij,ij->i", normals, to_light), 0.0)
        spread = np.tan(0.5 * lights.radius[li])  # disk radius at unit distance
    else:
        d = lights.position[li] - points
        dist = np.linalg.norm(d, axis=1)
        to_light = d / np.maximum(dist, TINY)[:, None]
        cos_x = np.maximum(np.einsum("ij,ij->i", normals, to_light), 0.0)
        R = lights.radius[li]
        # a sphere above the horizon acts as a point; Soft Falloff's disk facing the
        # receiver subtends sin^2 = r^2 / (d^2 + r^2) instead of r^2 / d^2
        d2 = dist**2 + (R * R if lights.soft_falloff[li] else 0.0)
        scalar = cos_x / np.maximum(d2, TINY) / (4.0 * np.pi)
        if kind == SPOT and not (R > 0 and rays > 1):
            cos_axis = -np.einsum("ij,j->i", to_light, lights.direction[li])
            scalar = scalar * spot_mask(cos_axis, lights.spot_size[li], lights.spot_blend[li])
        spread = None
    if kind == SPOT and lights.radius[li] > 0 and rays > 1:
        # soft spot: skip points farther outside the cone than the light's angular radius
        cos_axis = -np.einsum("ij,j->i", to_light, lights.direction[li])
        reach = 0.5 * lights.spot_size[li] + np.arctan2(lights.radius[li], dist)
        scalar = np.where(cos_axis >= np.cos(np.minimum(reach, np.pi)), scalar, 0.0)
    return to_light, dist, scalar, spread


def _shadow_ends(origin, dl, lights, li, far, r, soft, spread, rng):
    """(p, r, 3) where the shadow rays from ``origin`` (p, 3) towards the light end: ``r``
    stratified points of its disk (a sphere facing the point, a sun's disk ``far`` away)
    when ``soft``, else its centre (a sun: ``far`` along ``dl``)."""
    kind = lights.kind[li]
    if not soft:
        if kind == SUN:
            return (origin + dl * far)[:, None, :]
        return np.broadcast_to(lights.position[li], (len(dl), 1, 3))
    a, b = tangent_frame(dl)
    disk = _disk_offsets(len(dl), r, rng)  # (p, r, 2)
    offsets = disk[..., :1] * a[:, None, :] + disk[..., 1:] * b[:, None, :]
    if kind == SUN:
        target_dir = dl[:, None, :] + np.full(len(dl), spread)[:, None, None] * offsets
        target_dir /= np.linalg.norm(target_dir, axis=2, keepdims=True)
        return origin[:, None, :] + target_dir * far
    return lights.position[li] + lights.radius[li] * offsets


def _visible_share(origin, dl, lights, li, tracer, offset, far, r, soft, spread, rng, shafts,
                   lit, raised, stats):
    """(p,) the share of each lit point's ``r`` shadow rays (from ``origin`` along ``dl``)
    that reach the light, each weighted by a soft spot's cone as Cycles masks it by the
    ray's own direction; points whose shaft to the light is proven free (``shafts``; not
    the ``raised`` ones, whose rays leave their cluster) cast none. ``stats`` counts."""
    ends = _shadow_ends(origin, dl, lights, li, far, r, soft, spread, rng)
    starts = np.broadcast_to(origin[:, None, :], ends.shape)
    weight = np.ones((len(dl), r))
    if lights.kind[li] == SPOT and soft:
        # Cycles masks each ray by its own direction: the spot's edge softens with r
        ray_dir = starts - ends
        ray_dir /= np.linalg.norm(ray_dir, axis=2, keepdims=True)
        cos_axis = np.einsum("prk,k->pr", ray_dir, lights.direction[li])
        weight = spot_mask(cos_axis, lights.spot_size[li], lights.spot_blend[li])
    if lights.cast_shadow[li] and tracer is not None:
        # points whose shaft to the light is proven free cast no rays
        trace = np.ones(len(dl), dtype=bool)
        if shafts is not None:
            clear = _light_clear(shafts, lights, li, far, offset, len(dl) * r)
            if clear is not None:
                # (a lifted ray leaves its cluster's volume: it is traced)
                trace = ~clear[shafts[0].member[lit]] | raised
                stats["clear"] += int((~trace).sum())
        blocked = np.zeros((len(dl), r), dtype=bool)
        if trace.any():
            # rays to sphere points below the tangent plane stay valid: the sphere is lit
            blocked[trace] = tracer.segments_occluded(
                np.ascontiguousarray(starts[trace]).reshape(-1, 3),
                np.ascontiguousarray(ends[trace]).reshape(-1, 3), offset,
            ).reshape(-1, r)
            stats["rays"] += int(trace.sum()) * r
        weight = weight * ~blocked
    return weight.mean(axis=1)


__all__ = ["light_irradiance", "spot_mask", "area_light_triangles", "terminator_lift",
           "terminator_share", "TERMINATOR_OFFSET", "POINT", "SPOT", "SUN", "AREA"]
