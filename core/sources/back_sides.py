"""Back sides: the reversed copies of one-sided triangles that Cycles lights and sees.

Mesh emission and diffuse reflection are two-sided in Cycles, so the bake adds, as extra
triangles in an object of their own (:data:`BACK_EMITTERS`, no lightmap), the back sides that
can matter: every emitter's that is not enclosed, and of the reflecting triangles those that
see a front face or another object, are not enclosed (unless open to the outside or a
source is in view) and are not in contact with other geometry (:func:`back_sides_in_use`).
"""

from __future__ import annotations

import numpy as np

from ..geometry.hidden import HIDDEN_REACH, hidden_samples, tangent_frame
from ..geometry.patches import triangle_areas_normals
from ..geometry.rays import make_tracer, surface_origins
from ..materials.textures import Textures
from ..model.chunks import TRACE_BLOCK
from ..model.numeric import TINY
from ..model.parallel import ordered_map
from ..model.report import BakeReport
from ..model.scene import SUN, ObjectInfo, Scene
from ..model.settings import BakeSettings

BACK_EMITTERS = "<back sides>"
# barycentric probe points of a back side: the centre, the inner points and points near
# the corners (a large top face over a house, overhanging its walls: its inner points all
# lie over the house, enclosed, and only the corner points see the eave's open side)
BACK_PROBES = ((1 / 3, 1 / 3, 1 / 3), (2 / 3, 1 / 6, 1 / 6), (1 / 6, 2 / 3, 1 / 6),
               (1 / 6, 1 / 6, 2 / 3), (0.9, 0.05, 0.05), (0.05, 0.9, 0.05), (0.05, 0.05, 0.9))
BACK_RAYS = 16  # cosine-distributed rays per probe point
# a back side whose every ray ends this close is in contact: this share of the scene's
# diagonal, or of the triangle's longest edge where that is shorter (a plate on a floor; not a
# 3 m high eave of a town 3 km across, whose rays all end on the ground within 15 m)
BACK_CONTACT = 0.005
BACK_CONTACT_EDGE = 0.05


def back_sides_in_use(scene: Scene, valid: np.ndarray, tris: np.ndarray, tracer,
                       offset: float, threads: int = 1, check=None) -> np.ndarray:
    """Which reflecting triangles' back sides can pass light on (``(len(tris),)`` bool).

    From points of the back side, cosine-distributed rays must hit a front face, or a face of
    another object (a back side that sees only the sky and its own object's back faces can
    light no front face). And the back side must not be enclosed in the one-sided sense of
    :func:`hidden_samples` (the inside of a closed or bottomless box: its floor stays hidden,
    so contact edges are not darkened), unless light can reach it: one of its rays leaves the
    scene (it is open to the outside: a roofless courtyard of outward-facing walls, enclosed
    to the hidden test's horizontal rays; zdm2's, 8-22 % of whose hemisphere fell on such
    back sides, read nothing there: 2.47 % -> 2.33 % off Cycles once they were kept) or a
    source is in direct view of it: an emitter, or a Blender light (a room whose walls'
    normals point outwards, lit from inside). Back
    sides in contact with other geometry (every ray ends within :data:`BACK_CONTACT` of the
    scene's diagonal or :data:`BACK_CONTACT_EDGE` of the triangle's longest edge, whichever is
    shorter: a plate lying on the floor) get no light and are left out too."""
    if len(tris) == 0:
        return np.zeros(0, dtype=bool)
    tri_obj = scene.object_index[np.flatnonzero(valid)]  # object of each tracer triangle
    tri_emits = (np.nan_to_num(scene.emission[valid]) > 0).any(axis=1)
    probes = np.array(BACK_PROBES)
    p = len(probes)
    corners = scene.triangles[tris][:, ::-1]  # the back side: corners reversed
    _, n = triangle_areas_normals(corners)
    pts = np.einsum("pb,tbx->tpx", probes, corners).reshape(-1, 3)
    nrm = np.repeat(n, p, axis=0)
    t, b = tangent_frame(nrm)
    k = np.arange(BACK_RAYS) + 0.5
    r = np.sqrt(k / BACK_RAYS)
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - r * r, 0.0))
    sees = np.zeros(len(tris), dtype=bool)
    lit = np.zeros(len(tris), dtype=bool)
    sealed = np.zeros(len(tris), dtype=bool)
    edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    contact = np.repeat(np.minimum(BACK_CONTACT * scene.diagonal, BACK_CONTACT_EDGE * edge), p)
    owner = np.repeat(scene.object_index[tris], p)
    step = max(p, (TRACE_BLOCK // BACK_RAYS) // p * p)

    def block(c):
        # (blocks of whole triangles, on the pool: their numpy work overlaps the rays)
        sl = slice(c, c + step)
        d = (x[None, :, None] * t[sl, None, :] + y[None, :, None] * b[sl, None, :]
             + z[None, :, None] * nrm[sl, None, :]).reshape(-1, 3)
        origins = surface_origins(pts[sl], nrm[sl], d, offset)
        hit, dist = tracer.intersect(origins, d)
        ok = hit >= 0
        front = np.zeros(len(hit), dtype=bool)
        h = tracer.triangles[hit[ok]]
        front[ok] = np.einsum("ij,ij->i", np.cross(h[:, 1] - h[:, 0], h[:, 2] - h[:, 0]),
                              d[ok]) < 0
        other = np.zeros(len(hit), dtype=bool)
        other[ok] = tri_obj[hit[ok]] != np.repeat(owner[sl], BACK_RAYS)[ok]
        emits = np.zeros(len(hit), dtype=bool)
        emits[ok] = tri_emits[hit[ok]]
        rows = ((front | other) & ok).reshape(-1, p * BACK_RAYS)
        near = (ok & (dist < np.repeat(contact[sl], BACK_RAYS))).reshape(-1, p * BACK_RAYS)
        # (a ray that leaves the scene: the back side is open to the outside, not sealed)
        out = (emits | ~ok).reshape(-1, p * BACK_RAYS).any(1)
        return c // p, rows.any(1), out, near.all(1)

    for first, s_, l_, n_ in ordered_map(block, range(0, len(pts), step), threads):
        sees[first:first + len(s_)] = s_
        lit[first:first + len(l_)] = l_
        sealed[first:first + len(n_)] = n_
        if check is not None:  # (the hidden test of the candidates: the last fifth)
            check(0.8 * (first + len(s_)) / len(tris))
    sees &= ~sealed
    if not sees.any():
        return sees
    cand = np.flatnonzero(sees)
    cp = np.repeat(cand * p, p) + np.tile(np.arange(p), len(cand))
    one_sided, tracer.two_sided = tracer.two_sided, None
    try:
        enclosed = hidden_samples(pts[cp], nrm[cp], tracer, offset,
                                  HIDDEN_REACH * scene.diagonal).reshape(-1, p).all(axis=1)
    finally:
        tracer.two_sided = one_sided
    check = cand[enclosed & ~lit[cand]]
    if len(check) and len(scene.lights):
        cp = np.repeat(check * p, p) + np.tile(np.arange(p), len(check))
        seen = lights_in_view(pts[cp], nrm[cp], scene.lights, tracer, offset,
                              4.0 * scene.diagonal)
        lit[check] |= seen.reshape(-1, p).any(axis=1)
    enclosed_all = np.zeros(len(tris), dtype=bool)
    enclosed_all[cand] = enclosed
    return sees & (~enclosed_all | lit)


def lights_in_view(points, normals, lights, tracer, offset: float, far: float) -> np.ndarray:
    """(n,) bool: the points (lifted by ``offset`` along ``normals``) in front of which some
    light's centre (a sun: ``far`` along its direction) is in view, unoccluded."""
    o = points + normals * offset
    seen = np.zeros(len(o), dtype=bool)
    for i in range(len(lights)):
        if lights.kind[i] == SUN:
            to = np.broadcast_to(-lights.direction[i], o.shape)
            dist = np.full(len(o), far)
        else:
            to = lights.position[i] - o
            dist = np.linalg.norm(to, axis=1)
            to = to / np.maximum(dist, TINY)[:, None]
        facing = (to * normals).sum(axis=1) > 0
        if facing.any():
            free = ~tracer.occluded(o[facing], to[facing], dist[facing] - offset)
            seen[np.flatnonzero(facing)[free]] = True
    return seen


def chosen_back_sides(scene: Scene, valid: np.ndarray, settings: BakeSettings,
                      report: BakeReport | None = None, check=None) -> np.ndarray:
    """The triangles whose back sides Cycles lights and sees (sorted indices), for
    :func:`add_back_sides`.

    Mesh emission is two-sided in Cycles, and so is diffuse reflection: every emitting
    triangle's back side emits (``two_sided_emission``), and the back side of a reflecting
    triangle reflects what reaches it (``two_sided_reflection``), so a single-sided plane lit
    from behind, or a room whose walls' normals point outwards, bounces light as in Cycles.
    Back sides enclosed by the scene's geometry (the inside of an emissive sphere, a lamp face
    on a closed fixture) see only back faces and light nothing: emitters' are left out; of
    the reflecting triangles only the back sides that see a front face or another object are
    added (:func:`back_sides_in_use`), so closed, consistently oriented scenes cost no extra
    patches."""
    emitting = valid & (np.nan_to_num(scene.emission) > 0).any(axis=1)
    em = np.flatnonzero(emitting) if settings.two_sided_emission else np.zeros(0, np.int64)
    refl = (np.flatnonzero(valid & ~emitting) if settings.two_sided_reflection
            else np.zeros(0, np.int64))
    if len(em) + len(refl) == 0:
        return np.zeros(0, np.int64)
    diag = scene.diagonal
    offset = settings.tolerances.ray_offset * diag
    tracer = make_tracer(scene.triangles[valid], threads=settings.threads)
    keep_em = em
    if len(em):
        back = scene.triangles[em][:, ::-1].copy()
        _, n = triangle_areas_normals(back)
        enclosed = hidden_samples(back.mean(axis=1) + offset * n, n, tracer, offset,
                                  HIDDEN_REACH * diag)
        keep_em = em[~enclosed]
    keep_refl = refl[back_sides_in_use(scene, valid, refl, tracer, offset,
                                        settings.threads, check)]
    if report is not None and len(refl):
        # back sides of reflecting triangles that see nothing they could light
        report.skipped["back_sides"] = int(len(refl) - len(keep_refl))
    return np.sort(np.concatenate([keep_em, keep_refl]))


def add_back_sides(scene: Scene, valid: np.ndarray, keep: np.ndarray):
    """``(scene, valid)`` with the back sides of the triangles ``keep``
    (:func:`chosen_back_sides`) as extra triangles: reversed copies with the same albedo,
    emission (and texture) in an extra object that gets no lightmap."""
    if len(keep) == 0:
        return scene, valid
    k = len(keep)
    textures = scene.textures
    if textures is not None:  # the back sides keep their front's texture (corners reversed)
        textures = Textures(
            images=textures.images,
            tri_texture=np.concatenate([textures.tri_texture, textures.tri_texture[keep]]),
            tri_uv=np.concatenate([textures.tri_uv, textures.tri_uv[keep][:, ::-1]]),
            wrap=textures.wrap,
            interpolation=textures.interpolation,
            tri_scale=np.concatenate([textures.tri_scale, textures.tri_scale[keep]]),
            tri_offset=np.concatenate([textures.tri_offset, textures.tri_offset[keep]]),
            srgb=textures.srgb,
        )
    out = Scene(
        triangles=np.concatenate([scene.triangles, scene.triangles[keep][:, ::-1]]),
        albedo=np.concatenate([scene.albedo, scene.albedo[keep]]),
        emission=np.concatenate([scene.emission, scene.emission[keep]]),
        object_index=np.concatenate([scene.object_index, np.full(k, len(scene.objects))]),
        uvs=np.concatenate([scene.uvs, np.zeros((k, 3, 2))]),
        objects=[*scene.objects, ObjectInfo(BACK_EMITTERS, False, (1, 1))],
        world_color=scene.world_color,
        lights=scene.lights,
        textures=textures,
        shading_normals=(None if scene.shading_normals is None else np.concatenate(
            [scene.shading_normals, -scene.shading_normals[keep][:, ::-1]])),
        passed_on=(None if scene.passed_on is None else np.concatenate(
            [scene.passed_on, scene.passed_on[keep]])),
    )
    return out, np.concatenate([valid, np.ones(k, dtype=bool)])


def has_back_side(triangles: np.ndarray, backs: np.ndarray) -> np.ndarray | None:
    """(n,) bool: which of ``triangles`` have one of ``backs`` (added back sides, corners
    reversed) as their back side; None if there are no back sides."""
    if len(backs) == 0:
        return None
    def rows(a):
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(len(a), 9)
        return a.view(np.dtype((np.void, 72))).ravel()
    return np.isin(rows(triangles), rows(backs[:, ::-1]))


def back_emitter_mask(scene: Scene) -> np.ndarray:
    """Triangles that are the added back sides (:func:`add_back_sides`)."""
    back = [i for i, o in enumerate(scene.objects) if o.name == BACK_EMITTERS and not o.bake]
    return np.isin(scene.object_index, back)
