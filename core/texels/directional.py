"""Directional lightmaps: per texel, the irradiance as a function of the normal, as L1
spherical harmonics (4 coefficients a colour), for normal-mapped surfaces.

An engine's L1 decode (Godot's directional lightmaps, Bakery's SH mode, the L1 part of
Ramamoorthi and Hanrahan's irradiance environment maps, with the clamped cosine's
coefficients pi and 2 pi / 3) gives, for a unit normal ``n`` in world space::

    E(n) / pi = Y00 L00 + (2 / 3) Y1 (L1x n_x + L1y n_y + L1z n_z)
    Y00 = 0.282095 (1 / (2 sqrt(pi))),  Y1 = 0.488603 (sqrt(3) / (2 sqrt(pi)))

``E / pi`` is in the units of the irradiance mode (the engine multiplies it by the albedo).
Projecting the incoming radiance onto L1 and decoding so is exact for light spread evenly
over the hemisphere but 25 % low at the surface normal for a small source overhead (its
decode is ``E (1/4 + cos / 2)`` instead of ``E cos``). So the coefficients here are fitted,
not projected: per texel the decode is made to equal the bake's irradiance at the shading
normal exactly and, by least squares, the irradiance at :data:`TILTS` (normals tilted by
30 and 60 degrees in six directions) elsewhere: ``E(n) = E(n0) + d . (n - n0)``. Where the
light at a tilted normal comes from behind the surface's own plane (the surface hides it)
or a source drops below the tilted plane, the truth bends and a linear law cannot follow:
that is the limit of four coefficients (``bench/directional_bound.py``: on a ring of normals
tilted 60 degrees from a Cornell wall no L1 decode comes within 7.7 % RMSE). Measured
(``tests/core/test_directional.py``, against a brute-force integral over the bake's own
radiance images or closed forms): under a square lamp, within 0.8 % at 30 degrees and 1.9 %
at 60 (Lambert's polygon formula); 2 cm under one, median 1.3 / 0.7 % (the lamp clipped to the
tilted planes); on the Cornell box walls 2.0-5.8 % at 30 degrees and 2.5-13 % at 60 (relative
RMSE per wall).

The irradiance at the tilted normals comes from the bake's own terms, light by light:

- Blender lights: each light's irradiance at the texel (its shadow rays, soft edges) times
  ``max(0, n . w) / (n0 . w)``, ``w`` towards the light (a sun: against its direction; an
  area light: its centre);
- emitting faces: each emitter group's irradiance times the ratio its patches' unoccluded
  factors give at ``n`` and at ``n0``: as point sources ``A cos_e max(0, n . w) / (pi d^2)``,
  the pieces near the texel (:data:`NEAR_SHAPE`) by their contour integral clipped to the
  tilted plane;
- the bounce and the world: the bake's indirect irradiance at ``n0`` times the ratio of
  ``settings.directional_rays`` uniform stratified rays' estimates at ``n`` and ``n0``
  (the rays' reads are light-independent terms, kept like the gather's, so a re-shade from
  the cache casts none): ``E(n) = 2 pi / N sum_i L_i max(0, n . w_i)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.hidden import tangent_frame
from ..geometry.rays import surface_origins
from ..model.chunks import STEP_BLOCK
from ..model.scene import AREA, SUN
from ..sources.lights import area_light_triangles
from ..transport.contour import point_triangle_factor

__all__ = ["DirectionalRays", "TILTS", "Y00", "Y1", "directional_rays", "group_shape",
           "light_directions", "light_shape", "sh_coefficients", "sh_irradiance",
           "tilted_irradiance", "uniform_pattern"]

Y00 = 0.5 / np.sqrt(np.pi)
Y1 = 0.5 * np.sqrt(3.0 / np.pi)
TILT_ANGLES = (30.0, 60.0)
"""The fit's tilted normals: these angles from the shading normal, in six directions each."""


def _tilts() -> np.ndarray:
    rows = [(0.0, 0.0, 1.0)]
    for deg in TILT_ANGLES:
        a = np.radians(deg)
        for k in range(6):
            phi = 2.0 * np.pi * k / 6.0 + (np.pi / 6.0 if deg == TILT_ANGLES[1] else 0.0)
            rows.append((np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), np.cos(a)))
    return np.array(rows)


TILTS = _tilts()
"""(K, 3) the fit's normals in the texel's frame (z: the shading normal), the normal first."""


def uniform_pattern(rays: int) -> np.ndarray:
    """(rays, 3) a stratified uniform pattern on the upper hemisphere (z up): a Fibonacci
    spiral in ``z`` (equal-area bands), the same in every texel's frame."""
    k = np.arange(rays) + 0.5
    z = 1.0 - k / rays
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass
class DirectionalRays:
    """What the uniform rays of the visible texel samples met (light-independent):
    ``points`` ``(v, 3)`` the samples, ``frame`` ``(v, 3, 3)`` rows (t, b, n) of each
    sample's frame, ``reads`` ``(v, N)`` the
    patch each ray reads (-1: none), ``miss`` ``(v, N)`` the rays that met nothing (the
    world), ``weights`` ``(N, K)`` ``2 max(0, n_k . w_i) / N`` in the frame (so that the
    irradiance at ``n_k`` is ``sum_i weights[i, k] * radiosity_i``, world ``pi W``)."""

    points: np.ndarray
    frame: np.ndarray
    reads: np.ndarray
    miss: np.ndarray
    weights: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.points.nbytes + self.frame.nbytes + self.reads.nbytes
                   + self.miss.nbytes + self.weights.nbytes)


def directional_rays(gatherer, points, normals, offset: float, rays: int,
                     check=None) -> DirectionalRays:
    """Cast ``rays`` uniform stratified rays from each of the points into the patches
    (``gatherer``: :class:`core.texels.final_gather.RayGatherer`); ``check(fraction)`` after
    every chunk (progress, cancel)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    s = len(points)
    t, b = tangent_frame(normals) if s else (np.zeros((0, 3)), np.zeros((0, 3)))
    frame = np.stack([t, b, normals], axis=1)
    pattern = uniform_pattern(rays)
    weights = 2.0 * np.maximum(0.0, pattern @ TILTS.T) / rays
    reads = np.full((s, rays), -1, dtype=np.int32)
    miss = np.zeros((s, rays), dtype=bool)
    per = max(1, STEP_BLOCK // max(rays, 1))
    for a in range(0, s, per):
        f = frame[a:a + per]
        d = np.einsum("ij,sjk->sik", pattern, f).reshape(-1, 3)
        o = surface_origins(points[a:a + per], normals[a:a + per], d, offset)
        patch, m = gatherer.meet(o, d)
        reads[a:a + per] = patch.reshape(-1, rays)
        miss[a:a + per] = m.reshape(-1, rays)
        if check is not None:
            check(min(1.0, (a + per) / max(s, 1)))
    return DirectionalRays(points=points, frame=frame.astype(np.float32), reads=reads,
                           miss=miss, weights=weights)


def _ratio(num, den):
    return np.divide(num, den, out=np.zeros_like(num), where=den > 1e-30)


def tilted_irradiance(dr: DirectionalRays, parts: dict, check=None) -> np.ndarray:
    """``(v, K, c)`` the irradiance at the :data:`TILTS` normals of the visible samples.

    ``parts`` (all for the same samples): ``indirect`` ``(v, c)`` the bake's bounce and world
    irradiance at the shading normal and ``reflected`` ``(m, c)`` the patches' reflected
    radiosity, ``world`` ``(c,)`` or None; ``lights`` ``(k, v)`` the Blender lights'
    irradiance at unit colour, ``light_colors`` ``(k, c)``, ``light_shape`` ``(k, v, K)``
    their irradiance at the tilted normals over the one at the normal (:func:`light_shape`);
    ``groups`` ``(v, G, c)`` the emitter groups' irradiance and ``group_shape``
    ``(v, G, K)`` their unoccluded factors at the tilted normals over the one at the normal.
    ``check(fraction)`` after every chunk of the rays' reads."""
    v = len(dr.reads)
    c = parts["indirect"].shape[1]
    K = len(TILTS)
    out = np.zeros((v, K, c))
    read = np.concatenate([np.maximum(parts["reflected"], 0.0), np.zeros((1, c))])
    world = parts.get("world")
    per = max(1, STEP_BLOCK // max(dr.reads.shape[1], 1))
    for a in range(0, v, per):
        vals = read[dr.reads[a:a + per]]  # (p, N, c)
        est = np.einsum("pnc,nk->pkc", vals, dr.weights)
        if world is not None:
            est += np.pi * (dr.miss[a:a + per].astype(np.float64) @ dr.weights)[:, :, None] \
                * world[None, None, :c]
        out[a:a + per] = parts["indirect"][a:a + per, None, :] * _ratio(est, est[:, :1, :])
        if check is not None:
            check(min(1.0, (a + per) / max(v, 1)))
    lights = parts.get("lights")
    if lights is not None and len(lights):
        out += np.einsum("kv,kvq,kc->vqc", lights, parts["light_shape"],
                         parts["light_colors"][:, :c])
    groups = parts.get("groups")
    if groups is not None and groups.shape[1]:
        out += np.einsum("vgc,vgk->vkc", groups, parts["group_shape"])
    return out


NEAR_SHAPE = 6.0
"""A texel nearer a cut emitter piece than this many times the piece's size (the square root
of its area) takes that piece's factors at the tilted normals exactly (Lambert's contour
integral, clipped to each tilted plane) instead of as a point source: at 1 cm under a
0.5 m lamp the point sources' ratios were 2x off."""


def _exact_factors(points, n_k, tris, two_sided: bool) -> np.ndarray:
    """(q, K) the form factors of the triangles ``tris`` (q, 3, 3) at ``points`` (q, 3) for
    the normals ``n_k`` (q, K, 3), each clipped to its normal's half space."""
    q, K = n_k.shape[:2]
    x = np.repeat(points, K, axis=0)
    n = n_k.reshape(-1, 3)
    t = np.repeat(tris, K, axis=0)
    f = point_triangle_factor(x, n, t)
    if two_sided:
        f = f + point_triangle_factor(x, n, t[:, ::-1])
    return f.reshape(q, K)


def light_directions(lights, points) -> np.ndarray:
    """(k, v, 3) unit directions from the points towards each light (a sun: against its
    direction of travel; an area light: its centre)."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.zeros((len(lights.kind), len(pts), 3))
    for li in range(len(lights.kind)):
        if lights.kind[li] == SUN:
            out[li] = -np.asarray(lights.direction[li], dtype=np.float64)[None, :]
        else:
            d = lights.position[li][None, :] - pts
            out[li] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
    return out


def light_shape(lights, points, frame) -> np.ndarray:
    """(k, v, K) each Blender light's irradiance at the :data:`TILTS` normals of the points
    over the one at their normal (``frame`` ``(v, 3, 3)`` rows t, b, n), unoccluded:
    ``max(0, n . w) / (n0 . w)`` towards the light; an area light nearer a point than
    :data:`NEAR_SHAPE` times the square root of its area by the contour integral of its
    triangles clipped to each tilted plane."""
    pts = np.asarray(points, dtype=np.float64)
    frame = np.asarray(frame, dtype=np.float64)
    n_k = np.einsum("kj,vjl->vkl", TILTS, frame)  # (v, K, 3)
    dirs = light_directions(lights, pts)
    out = np.zeros((len(lights.kind), len(pts), len(TILTS)))
    for li in range(len(lights.kind)):
        cos0 = np.maximum(np.einsum("vj,vj->v", frame[:, 2], dirs[li]), 0.0)
        cosk = np.maximum(0.0, np.einsum("vkj,vj->vk", n_k, dirs[li]))
        out[li] = _ratio(cosk, np.broadcast_to(cos0[:, None], cosk.shape))
        if lights.kind[li] != AREA:
            continue
        tris = area_light_triangles(lights, li)
        area = 0.5 * np.linalg.norm(
            np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum()
        dist2 = ((pts - lights.position[li][None, :]) ** 2).sum(axis=1)
        near = np.flatnonzero(dist2 < NEAR_SHAPE ** 2 * area)
        per = max(1, STEP_BLOCK // max(len(tris) * len(TILTS), 1))
        for a in range(0, len(near), per):
            idx = near[a:a + per]
            f = sum(_exact_factors(pts[idx], n_k[idx], np.broadcast_to(t, (len(idx), 3, 3)),
                                   False) for t in tris)
            out[li, idx] = _ratio(f, np.broadcast_to(f[:, :1], f.shape))
    return out


SHAPE_POINTS = 256
"""The emitting faces enter the tilted normals' shape as at most this many point sources:
the emitting patches cut into 4 or 16 where they are few (a lamp's two triangles), merged
into area-weighted clusters where they are many (a hall's panels)."""


def _subdivided(corners: np.ndarray) -> np.ndarray:
    """(4 e, 3, 3) each triangle cut into four at its edges' midpoints."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    return np.concatenate([np.stack(t, axis=1) for t in
                           ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])


def _clusters(cen, area, nrm, group, n_points: int):
    """Area-weighted clusters of points per group, about ``n_points`` in all: each group's
    points halved along their longest extent until its share of clusters is reached."""
    out = []
    total = max(float(area.sum()), 1e-30)
    for g in np.unique(group):
        idx = np.flatnonzero(group == g)
        want = max(1, int(round(n_points * area[idx].sum() / total)))
        parts = [idx]
        while len(parts) < want:
            parts.sort(key=len)
            big = parts.pop()
            if len(big) < 2:
                parts.append(big)
                break
            ext = cen[big].max(axis=0) - cen[big].min(axis=0)
            order = big[np.argsort(cen[big, int(np.argmax(ext))])]
            parts += [order[: len(order) // 2], order[len(order) // 2:]]
        for part in parts:
            w = area[part]
            out.append(((cen[part] * w[:, None]).sum(0) / max(w.sum(), 1e-30), w.sum(),
                        (nrm[part] * w[:, None]).sum(0), g))
    c, a, n, gr = (np.array(x) for x in zip(*out, strict=True))
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return c, a, n, gr


def _shape_points(corners, group):
    """(centre, area, unit normal, group, triangles) of at most :data:`SHAPE_POINTS` point
    sources; ``triangles`` ``(e, 3, 3)`` the pieces themselves where they are cut patches,
    None where they are clusters."""
    for _ in range(2):
        if 4 * len(corners) > SHAPE_POINTS:
            break
        corners, group = _subdivided(corners), np.tile(group, 4)
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    nrm = cross / np.maximum(2.0 * area[:, None], 1e-30)
    cen = corners.mean(axis=1)
    if len(cen) > SHAPE_POINTS:
        return (*_clusters(cen, area, nrm, group, SHAPE_POINTS), None)
    return cen, area, nrm, group, corners


def group_shape(points, frame, corners, group, n_groups: int, two_sided: bool) -> np.ndarray:
    """(v, G, K) per emitter group the ratio of its unoccluded point factors
    ``A cos_e max(0, n_k . w) / (pi d^2)`` at the tilted normals to that at the normal
    (``corners`` ``(e, 3, 3)`` the emitting patches, ``group`` ``(e,)`` their group, as
    :func:`_shape_points`' point sources)."""
    pts = np.asarray(points, dtype=np.float64)
    v = len(pts)
    K = len(TILTS)
    out = np.zeros((v, n_groups, K))
    if v == 0 or len(corners) == 0:
        return out
    cen, area, en, grp, tris = _shape_points(np.asarray(corners, dtype=np.float64),
                                             np.asarray(group))
    frame = np.asarray(frame, dtype=np.float64)
    n_k = np.einsum("kj,vjl->vkl", TILTS, frame)
    per = max(1, STEP_BLOCK // max(len(cen) * K, 1))
    onehot = np.zeros((len(cen), n_groups))
    onehot[np.arange(len(cen)), grp] = 1.0
    reach2 = NEAR_SHAPE ** 2 * area
    for a in range(0, v, per):
        d = cen[None, :, :] - pts[a:a + per, None, :]  # (p, e, 3)
        dist2 = np.maximum((d * d).sum(axis=2), 1e-30)
        w = d / np.sqrt(dist2)[:, :, None]
        cos_e = -np.einsum("pej,ej->pe", w, en)
        cos_e = np.abs(cos_e) if two_sided else np.maximum(cos_e, 0.0)
        base = area[None, :] * cos_e / (np.pi * dist2)  # (p, e)
        cosk = np.maximum(0.0, np.einsum("pkj,pej->pek", n_k[a:a + per], w))
        f = base[:, :, None] * cosk  # (p, e, K)
        if tris is not None:
            near_p, near_e = np.nonzero(dist2 < reach2[None, :])
            if len(near_p):
                f[near_p, near_e] = _exact_factors(pts[a + near_p], n_k[a + near_p],
                                                   tris[near_e], two_sided)
        f = np.einsum("pek,eg->pgk", f, onehot)
        out[a:a + per] = _ratio(f, f[:, :, :1])
    return out


RING_WEIGHTS = (1.0, 1.0)
"""Least-squares weights of the 30 and 60 degree rings in the fit."""


def _fit_matrix(weights=RING_WEIGHTS) -> np.ndarray:
    """(3, K - 1): the local gradient d from E_k - E_0 (weighted least squares)."""
    w = np.repeat(np.asarray(weights, dtype=np.float64), 6)
    A = TILTS[1:] - TILTS[0]
    return np.linalg.pinv(A * w[:, None]) * w[None, :]


_FIT = _fit_matrix()


def sh_coefficients(E_k: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """``(4, v, c)`` L1 coefficients ``(L00, L1x, L1y, L1z)`` (world axes) of the irradiance
    ``E_k`` ``(v, K, c)`` at the tilted normals: their decode (the module's docstring,
    ``E / pi``) is ``E_k[:, 0] / pi`` at the shading normal and the least-squares fit of
    ``E_k / pi`` at the others."""
    E0 = E_k[:, 0, :]
    d_local = np.einsum("jk,vkc->vjc", _FIT, E_k[:, 1:, :] - E0[:, None, :])  # (v, 3, c)
    d = np.einsum("vjl,vjc->vlc", np.asarray(frame, dtype=np.float64), d_local)  # world
    e = E0 - np.einsum("vl,vlc->vc", np.asarray(frame[:, 2], dtype=np.float64), d)
    l00 = e / (np.pi * Y00)
    l1 = d / (2.0 * np.pi / 3.0 * Y1)  # (v, 3, c)
    return np.stack([l00, l1[:, 0], l1[:, 1], l1[:, 2]])


def sh_irradiance(coeffs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(..., c)`` E(n) / pi decoded from ``(4, ..., c)`` coefficients at unit ``normals``
    ``(..., 3)`` (world axes): ``Y00 L00 + (2/3) Y1 L1 . n``."""
    n = np.asarray(normals, dtype=np.float64)
    lin = (coeffs[1] * n[..., 0:1] + coeffs[2] * n[..., 1:2] + coeffs[3] * n[..., 2:3])
    return Y00 * coeffs[0] + (2.0 / 3.0) * Y1 * lin
