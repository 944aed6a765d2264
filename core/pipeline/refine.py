"""The patch refinement's probes: where a patch's direct light varies, it is split.

A shadow edge across a patch, a surface close over it: the probes find them (level by level,
the children of the patches split).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.hidden import HIDDEN_BACK_SHARE, hemisphere_shares
from ..geometry.patches import triangle_areas_normals
from ..geometry.rays import make_tracer
from ..geometry.sampling import point_in_triangles
from ..geometry.sequences import r_sequence
from ..model.numeric import TINY
from ..model.parallel import block_rngs, ordered_map
from ..model.scene import Scene
from ..sources.lights import light_irradiance
from ..transport.gather import DIRECT_NEAR, gather_irradiance

REFINE_PROBES = 12  # points per patch at which the refinement looks for varying direct light
# the refinement's probes first visit the patches whose emitter-light bound (emitter_bound)
# is within EMITTER_FIRST of the largest; afterwards a patch whose bound is below
# EMITTER_NEGLIGIBLE of the brightest probe so far takes the emitters' light unshadowed
# (half the split's 1 % of the brightest: its shadows cannot decide a split)
EMITTER_FIRST = 1e-2
EMITTER_NEGLIGIBLE = 5e-3
# sky rays per probe point: the probes look for a spread of ``refine_spread`` (50 %),
# which 16 stratified rays resolve (their pattern is the same at every point: smooth, not
# noisy); the sky of the patches themselves takes PATCH_SKY_RAYS, the texels' ``sky_rays``.
# The same rays are the hidden rule's hemisphere test at the probes (hemisphere_shares)
REFINE_SKY_RAYS = 16
# shadow rays per Blender light and probe point: one to the light's centre (a hard shadow
# finds a shadow edge as the soft ones do; a penumbra reads as spread, at worst a split more).
# truck_town: the refinement 17.3 s -> 10.1 s with the hemisphere-only hidden rule below,
# 2.07 % -> 2.08 % against Cycles
REFINE_LIGHT_RAYS = 1
# the first REFINE_FINE_LEVELS levels split patches down to a texel of their own lightmap (at
# most REFINE_MIN_TEXELS texels of the finest one); later levels only patches larger than
# REFINE_MIN_TEXELS texels of the finest lightmap (a receiver over a coarse ground, the
# underside of a track a metre above it, sees the ground's light at its own texels' scale)
REFINE_FINE_LEVELS = 2
REFINE_MIN_TEXELS = 16.0
# larger patches get a probe point per this many texels of their own lightmap, up to
# REFINE_PROBES_MAX points
REFINE_PROBE_TEXELS = 8.0
REFINE_PROBES_MAX = 1024
# look probes (:func:`look_probes`): where a patch's normal, from up to LOOK_RAYS of its
# points, meets another patch within LOOK_REACH of its sizes (sqrt of its area); at most
# LOOK_PROBES_MAX on any one patch
LOOK_REACH = 4.0
LOOK_PROBES_MAX = 256
LOOK_RAYS = 64  # look rays per patch at most
LOOK_LEVELS = 6  # refinement levels past the preset's for patches with look probes
# an emitting patch looked at from closer than this share of its size is split whatever its
# direct light: what it reflects back onto the surface over it gathers under that surface
# (a panel 0.24 m under an eave lit by it: one patch for the 1 m panel left the eave's light
# 6 % low against Cycles, 12 x 12 faces 1 %), and its probes see no light of its own
LOOK_EMITTER_SPLIT = 1.0
# patches a refinement level may split at least, whatever refine_budget allows (a small scene
# of a few large patches follows a shadow edge down like a large one)
REFINE_BUDGET_MIN = 256
PROBE_BLOCK = 2048  # patches probed per block (settings.threads blocks at once)


def triangle_texel_area(scene: Scene, valid: np.ndarray) -> np.ndarray:
    """Per triangle, the surface area one lightmap texel of its object covers (0 for objects
    not baked): the object's area over its texel count."""
    area, _ = triangle_areas_normals(np.where(valid[:, None, None], scene.triangles, 0.0))
    n_obj = len(scene.objects)
    obj_area = np.bincount(scene.object_index, weights=area, minlength=n_obj)
    texels = np.array([int(o.resolution[0]) * int(o.resolution[1]) if o.bake else 0
                       for o in scene.objects], dtype=np.float64)
    per = np.divide(obj_area, texels, out=np.zeros(n_obj), where=texels > 0)
    return per[scene.object_index]


def emitter_bound(patches, cand):
    """(len(cand),) an upper bound of the emitters' direct light (summed over the channels)
    anywhere on each candidate patch: their whole power over pi d^2, d the distance from
    the patch to the nearest emitter less both radii (inf where they may touch; 0 without
    emitters)."""
    emits = np.flatnonzero((patches.emission > 0).any(axis=1))
    if not len(emits) or not len(cand):
        return np.zeros(len(cand))
    power = float((patches.area[emits] * np.pi * patches.emission[emits].sum(axis=1)).sum())
    c_e = patches.centroid[emits]
    r_e = float(np.linalg.norm(patches.corners[emits] - c_e[:, None, :], axis=2).max())
    c = patches.centroid[cand]
    r_p = np.linalg.norm(patches.corners[cand] - c[:, None, :], axis=2).max(axis=1)
    d = cKDTree(c_e).query(c)[0] - r_e - r_p
    out = np.full(len(cand), np.inf)
    ok = d > 0
    out[ok] = power / (np.pi * d[ok] ** 2)
    return out


def probe_light(patches, cand, lights, world, tracer, offset, diag, settings, rng,
                 q=REFINE_PROBES, triangles=None, unshadowed=None):
    """Direct light (emitters, lights, world; hidden points unlit) at ``q`` stratified points
    of each of the patches ``cand``: ``(len(cand), q)``."""
    m = len(cand)
    uv = np.tile((r_sequence(q, 2) + 0.5) % 1.0, (m, 1))
    qp = point_in_triangles(np.repeat(patches.corners[cand], q, axis=0), uv)
    qn = np.repeat(patches.normal[cand], q, axis=0)
    return light_at(patches, qp, qn, lights, world, tracer, offset, diag, settings,
                     rng, triangles,
                     None if unshadowed is None else np.repeat(unshadowed, q)).reshape(m, q)


def light_at(patches, qp, qn, lights, world, tracer, offset, diag, settings, rng,
              triangles=None, unshadowed=None):
    """Direct light (summed over the channels) at points ``qp`` with normals ``qn``: what
    :func:`probe_light` evaluates at its probes. ``triangles``: the scene's (the patches'
    source triangles), so that emitters count as whole triangles, near as far: the same
    unoccluded light, its shadowed share by the triangle's area rather than by its patches'
    factors (what the probes compare is light within a patch; the sources per point no longer
    grow with the emitters' refinement). ``unshadowed``
    (len(qp),) bool: points that take the emitters' light unshadowed (no rays)."""
    H = np.zeros((len(qp), 3))
    total = np.zeros(len(qp))  # (what comes summed over the channels already)
    emitters = np.flatnonzero((patches.emission > 0).any(axis=1))
    if len(emitters):
        # the emitters' radiosity summed over the channels: one channel to gather (the same
        # estimate of the sum, its per-ray sums a third of the work)
        free = np.zeros(len(qp), dtype=bool) if unshadowed is None else unshadowed
        for sel, tr in ((~free, tracer), (free, None)):
            if not sel.any():
                continue
            h, _ = gather_irradiance(
                qp[sel],
                qn[sel],
                patches.corners[emitters],
                np.pi * patches.emission[emitters].sum(axis=1, keepdims=True),
                tr,
                offset,
                settings.patch_light_rays,
                rng,
                near=DIRECT_NEAR,
                refine_factor=1,
                parents=None if triangles is None else (patches.tri[emitters], triangles),
                whole=True,
            )
            total[sel] += h[:, 0]
    if len(lights):
        h, _ = light_irradiance(
            qp, qn, lights, tracer, offset, 4.0 * diag, REFINE_LIGHT_RAYS, rng
        )
        H += h
    sky = (world > 0).any()
    if sky or settings.fix_hidden:
        # the sky each point sees (any face blocks it) and the hidden rule's hemisphere test
        # (back faces), from the same stratified rays
        covered, back = hemisphere_shares(qp, qn, tracer, offset, REFINE_SKY_RAYS)
        if sky:
            H += np.pi * world[None, :] * (1.0 - covered)[:, None]
        if settings.fix_hidden:
            # (the hidden rule's hemisphere test alone: its horizontal rays, a third of a
            # probe's rays, changed no error on truck_town: 2.07 % with, 2.08 % without)
            H[back >= HIDDEN_BACK_SHARE] = 0.0
            total[back >= HIDDEN_BACK_SHARE] = 0.0
    return H.sum(axis=1) + total


def look_probes(patches, candidates, offset, probe_area, threads=1, back=None):
    """Points of the candidate patches that other patches look at from close by: rays along
    each patch's normal from up to ``LOOK_RAYS`` stratified points of it (one per
    ``probe_area``), kept where they meet a candidate within ``LOOK_REACH`` times the looking
    patch's size. The ground right under a racetrack is such a place: a stratified grid on a
    ground patch hundreds of metres wide misses the track's shadow there, and the track's
    underside takes its light from it. At most ``LOOK_PROBES_MAX`` per patch.

    ``back`` (``(m,)`` bool): the patches of added back sides, which lie on their fronts: a
    ray that meets a front from behind and its back side at the same distance looks at the
    back side (an emitter's back side under an eave is what the eave sees).

    Returns ``(points (k, 3), owner (k,), distance (k,))``, the distance from the looking
    patch."""
    empty = (np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0))
    if not candidates.any():
        return empty
    m = len(patches)
    q = np.clip(np.ceil(patches.area / np.maximum(probe_area, TINY)), 1, LOOK_RAYS).astype(
        np.int64)
    src = np.repeat(np.arange(m), q)
    first = np.repeat(np.cumsum(q) - q, q)
    uv = (r_sequence(int(q.max()), 2)[np.arange(len(src)) - first] + 0.5) % 1.0
    o = point_in_triangles(patches.corners[src], uv) + patches.normal[src] * offset
    d = patches.normal[src]
    if back is None or not back.any():
        hit, t = make_tracer(patches.corners, threads=threads).intersect(o, d)
    else:
        ids = [np.flatnonzero(~back), np.flatnonzero(back)]
        (hf, tf), (hb, tb) = (make_tracer(patches.corners[i], threads=threads).intersect(o, d)
                              for i in ids)
        hf = np.where(hf >= 0, ids[0][np.maximum(hf, 0)], -1)
        hb = np.where(hb >= 0, ids[1][np.maximum(hb, 0)], -1)
        # (a back side facing the ray, no farther than the front it lies on)
        take = (hb >= 0) & ((hf < 0) | (tb <= tf + offset))
        take[take] &= np.einsum("ij,ij->i", patches.normal[hb[take]], d[take]) < 0
        hit, t = np.where(take, hb, hf), np.where(take, tb, tf)
    reach = LOOK_REACH * np.sqrt(np.maximum(patches.area[src], 0.0))
    keep = (hit >= 0) & (t <= reach)
    keep[keep] &= candidates[hit[keep]]
    k = np.flatnonzero(keep)
    if not len(k):
        return empty
    owner = hit[k]
    # (a patch looked at by many: the first LOOK_PROBES_MAX of them, in patch order)
    order = np.argsort(owner, kind="stable")
    owner, k = owner[order], k[order]
    rank = np.arange(len(owner)) - np.searchsorted(owner, owner, side="left")
    sel = rank < LOOK_PROBES_MAX
    owner, k = owner[sel], k[sel]
    return o[k] + patches.normal[src[k]] * t[k][:, None], owner, t[k]


def probe_counts(area: np.ndarray, probe_area: np.ndarray) -> np.ndarray:
    """Probe points per patch: :data:`REFINE_PROBES`, or one per ``probe_area`` on larger
    patches (a power of two, at most :data:`REFINE_PROBES_MAX`)."""
    want = np.maximum(area / np.maximum(probe_area, TINY), 1.0)
    q = 2 ** np.ceil(np.log2(np.minimum(want, REFINE_PROBES_MAX))).astype(np.int64)
    return np.maximum(q, REFINE_PROBES)


def varying_patches(patches, lights, world, tracer, offset, diag, settings, rng,
                     candidates=None, check=None, probe_area=None, looks=None,
                     triangles=None) -> np.ndarray:
    """Patches whose direct light changes strongly across them (shadow edges, contacts).

    The direct irradiance from emitters, lights and the world is evaluated at
    ``REFINE_PROBES`` stratified points of every patch (enough to catch the thin shadow strip
    along a contact, which 3 points miss), more on patches larger than ``REFINE_PROBES``
    times ``probe_area`` (``(m,)``, one point per that area: the thin shadow of a racetrack
    on a ground patch hundreds of metres wide), and hidden points count as unlit; a patch whose
    values spread by more than
    ``settings.refine_spread`` of their mean (and by more than 1 % of the brightest patch) is
    split. At most ``settings.refine_budget`` times the patch count (or
    :data:`REFINE_BUDGET_MIN`) are split per level, those
    whose light varies by the most power first (spread times area: a large patch half in shadow
    misplaces more light than a small one). The probes run in blocks of :data:`PROBE_BLOCK`
    patches, each followed by ``check(fraction done)``. ``looks`` (``(points, owner, _)``,
    :func:`look_probes`): more probes where other patches look at a candidate from close by;
    they widen its spread (their light is not an even sample, so the mean stays the grid's).

    Returns
    -------
    (m,) bool
    """
    m_all = len(patches)
    cand = np.arange(m_all) if candidates is None else np.flatnonzero(candidates)
    m = len(cand)
    if m == 0:
        return np.zeros(m_all, dtype=bool)
    q = (np.full(m, REFINE_PROBES) if probe_area is None
         else probe_counts(patches.area[cand], probe_area[cand]))
    spread, mean = np.zeros(m), np.zeros(m)
    grid_lo, grid_hi = np.zeros(m), np.zeros(m)
    total, done, brightest = float(q.sum()), 0.0, 0.0
    # Two passes: first the patches the emitters may light most (their bound within
    # EMITTER_FIRST of the largest finite one, or infinite: they may touch an emitter),
    # then the rest, where a patch whose emitter light is
    # bounded by less than EMITTER_NEGLIGIBLE of the brightest probe so far takes it
    # unshadowed (no rays: its shadows move the spread by less than half the split's 1 %)
    bound = emitter_bound(patches, cand)
    top = float(bound[np.isfinite(bound)].max(initial=0.0))
    first = bound >= EMITTER_FIRST * top
    unshadowed = np.zeros(m, dtype=bool)

    def blocks_of(rows_all):
        # patches probed at ``qb`` points, in blocks of about PROBE_BLOCK x REFINE_PROBES
        # points, each with its own random stream, settings.threads blocks at a time
        out = []
        for qb in np.unique(q[rows_all]):
            rows = rows_all[q[rows_all] == qb]
            step = max(PROBE_BLOCK * REFINE_PROBES // int(qb), 1)
            out += [(int(qb), rows[b0 : b0 + step]) for b0 in range(0, len(rows), step)]
        return out

    def probe(job):
        (qb, sel), block_rng = job
        return sel, qb, probe_light(patches, cand[sel], lights, world, tracer, offset, diag,
                                     settings, block_rng, q=qb, triangles=triangles,
                                     unshadowed=unshadowed[sel])

    for phase_rows in (np.flatnonzero(first), np.flatnonzero(~first)):
        if not len(phase_rows):
            continue
        if brightest > 0:
            unshadowed[phase_rows] = bound[phase_rows] < EMITTER_NEGLIGIBLE * brightest
        blocks = blocks_of(phase_rows)
        jobs = zip(blocks, block_rngs(rng, len(blocks)), strict=True)
        for sel, qb, lum in ordered_map(probe, jobs, settings.threads):
            spread[sel] = lum.max(axis=1) - lum.min(axis=1)
            grid_lo[sel], grid_hi[sel] = lum.min(axis=1), lum.max(axis=1)
            mean[sel] = lum.mean(axis=1)
            brightest = max(brightest, float(lum.max(initial=0.0)))
            done += len(sel) * float(qb)
            if check is not None:
                check(done / total)
    if looks is not None and len(looks[1]):
        pts, owner = looks[0], looks[1]
        row = np.full(m_all, -1, dtype=np.int64)
        row[cand] = np.arange(m)
        r = row[owner]
        pts, owner, r = pts[r >= 0], owner[r >= 0], r[r >= 0]
        if len(r):
            lum = light_at(patches, pts, patches.normal[owner], lights, world, tracer,
                            offset, diag, settings, rng, triangles)
            lo = np.full(m, np.inf)
            hi = np.full(m, -np.inf)
            np.minimum.at(lo, r, lum)
            np.maximum.at(hi, r, lum)
            spread = np.maximum(hi, grid_hi) - np.minimum(lo, grid_lo)
            brightest = max(brightest, float(lum.max(initial=0.0)))
    score = spread / np.maximum(mean, TINY)
    split = (score > settings.refine_spread) & (spread > 0.01 * brightest)
    budget = max(int(settings.refine_budget * m_all), REFINE_BUDGET_MIN)
    if split.sum() > budget:
        order = np.argsort(-np.where(split, spread * patches.area[cand], -1.0))
        split = np.zeros(m, dtype=bool)
        split[order[:budget]] = True
    out = np.zeros(m_all, dtype=bool)
    out[cand] = split
    return out
