"""The bake pipeline: scene -> patches -> form factors -> solve -> texels -> images + report."""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.hidden import (
    HIDDEN_BACK_SHARE,
    HIDDEN_REACH,
    backface_fraction,
    hemisphere_shares,
    hidden_samples,
)
from ..geometry.patches import (
    THREE_POINT_RULE,
    make_patches,
    refine_patches,
    triangle_areas_normals,
)
from ..geometry.rays import make_tracer
from ..geometry.sequences import r_sequence
from ..geometry.shaft import SHAFT_WORK, make_clusters, plane_groups
from ..geometry.topology import open_edges, uv_islands
from ..materials.textures import barycentric, patch_mean, texel_mean
from ..model.parallel import block_rngs, ordered_map, progress_parts
from ..model.progress_model import REFINE_GROWTH, VALIDATE_SHARE, hier_progress, texel_layout
from ..model.types import (
    BakeReport,
    BakeResult,
    BakeSettings,
    Progress,
    Remapped,
    Scene,
    Span,
    saturating_share,
)
from ..sources.back_sides import back_emitter_mask, has_back_side, with_back_sides
from ..sources.lights import light_irradiance
from ..texels.adaptive import adaptive_evaluate, replay
from ..texels.batching import (
    CAST_BLOCK,
    batches,
    light_shaft_caps,
    object_clusters,
    source_clusters,
)
from ..texels.coincident import COINCIDENT_DISTANCE, coincident_samples
from ..texels.dilate import dilate
from ..texels.final_gather import NEAR_HIT, LocalRadiance, RayGatherer, near_correction, near_light
from ..texels.footprint import (
    FOOTPRINT_CENTRE,
    FOOTPRINT_OFFSETS,
    FOOTPRINT_RAY_SHARE,
    FOOTPRINT_SHARE_RATIO,
    FOOTPRINT_WEIGHTS,
    footprint_bary,
    indirect_footprint,
    varying_texels,
)
from ..texels.raster import rasterize
from ..texels.samples import fold_centres, pull_inside, samples_lift, shading_normals
from ..texels.seams import seam_edges, stitch
from ..transport.formfactor import patch_factor_matrix, visibility_matrix
from ..transport.gather import (
    far_from_sources,
    gather_irradiance,
    point_in_triangles,
    regather,
    row_sums,
)
from ..transport.hierarchy import build_tree
from ..transport.hr import LinkSettings, build_operator, h_reference, link_allowance
from ..transport.memory import HIER_BYTES_PER_PATCH, check_memory, large_solver, memory_budget
from ..transport.ray_transport import ray_operator
from ..transport.solve import energy_balance, solve
from .validate import check_inputs, coincident_faces

ALBEDO_MAX = 0.9999
# UV seams between triangles this close to coplanar are stitched, and the indirect light is
# interpolated across their edges (a terrain's facets)
SMOOTH_COS = 0.99
DIRECT_NEAR = 3.0  # emitters closer than this many sizes get the exact contour integral
REFINE_PROBES = 12  # points per patch at which the refinement looks for varying direct light
# the refinement's probes first visit the patches whose emitter-light bound (_emitter_bound)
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
# sky rays per centre point of a patch (its own open share; the texels take ``sky_rays``):
# 64 stratified rays are 2.4 % RMSE on truck_town, and a patch's light is averaged again by
# the texels that gather it
PATCH_SKY_RAYS = 64
# the ray transport (core.transport.ray_transport): rays per evaluation point of a patch (3
# points a whole patch)
PATCH_GATHER_RAYS = 32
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
# look probes (:func:`_look_probes`): where a patch's normal, from up to LOOK_RAYS of its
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
# hierarchical links: nodes of at most this many texels of the finest lightmap are not split
# (Hanrahan's A_eps; the texel gather takes every texel's light from the patches itself)
LINK_MIN_TEXELS = 1.0
HIDDEN_PROBES = 16  # probe points of patches with a hidden rule point
SHAFT_LEAF = 16  # texels per shaft-culling cluster
HIDDEN_FILL = 12  # extra dilation rings that fill hidden texels from visible neighbours
HIDDEN_BATCH = 1 << 15  # texel points per block of the hidden test (settings.threads at once)
# texel samples pulled inside their triangle (pull_inside) by at most this many texels are
# interpolated like those at their texel's centre (the indirect light hardly varies over it;
# truck_town's terrain, triangles of a texel or less with creases between, pulled most of its
# texels and evaluated them all exactly); those pulled farther (slivers, sampled at their
# centroid) and border texels are evaluated exactly
FILL_SHIFT = 0.5


@contextmanager
def _stage(report: BakeReport, name: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        report.timings[name] = report.timings.get(name, 0.0) + time.perf_counter() - t0


def _texel_area(scene: Scene, valid: np.ndarray) -> np.ndarray:
    """Per triangle, the surface area one lightmap texel of its object covers (0 for objects
    not baked): the object's area over its texel count."""
    area, _ = triangle_areas_normals(np.where(valid[:, None, None], scene.triangles, 0.0))
    n_obj = len(scene.objects)
    obj_area = np.bincount(scene.object_index, weights=area, minlength=n_obj)
    texels = np.array([int(o.resolution[0]) * int(o.resolution[1]) if o.bake else 0
                       for o in scene.objects], dtype=np.float64)
    per = np.divide(obj_area, texels, out=np.zeros(n_obj), where=texels > 0)
    return per[scene.object_index]


def _emitter_bound(patches, cand):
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


def _probe_light(patches, cand, lights, world, tracer, offset, diag, settings, rng,
                 q=REFINE_PROBES, triangles=None, unshadowed=None):
    """Direct light (emitters, lights, world; hidden points unlit) at ``q`` stratified points
    of each of the patches ``cand``: ``(len(cand), q)``."""
    m = len(cand)
    uv = np.tile((r_sequence(q, 2) + 0.5) % 1.0, (m, 1))
    qp = point_in_triangles(np.repeat(patches.corners[cand], q, axis=0), uv)
    qn = np.repeat(patches.normal[cand], q, axis=0)
    return _light_at(patches, qp, qn, lights, world, tracer, offset, diag, settings,
                     rng, triangles,
                     None if unshadowed is None else np.repeat(unshadowed, q)).reshape(m, q)


def _light_at(patches, qp, qn, lights, world, tracer, offset, diag, settings, rng,
              triangles=None, unshadowed=None):
    """Direct light (summed over the channels) at points ``qp`` with normals ``qn``: what
    :func:`_probe_light` evaluates at its probes. ``triangles``: the scene's (the patches'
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


def _look_probes(patches, candidates, offset, probe_area, threads=1, back=None):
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
    q = np.clip(np.ceil(patches.area / np.maximum(probe_area, 1e-300)), 1, LOOK_RAYS).astype(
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


def _probe_counts(area: np.ndarray, probe_area: np.ndarray) -> np.ndarray:
    """Probe points per patch: :data:`REFINE_PROBES`, or one per ``probe_area`` on larger
    patches (a power of two, at most :data:`REFINE_PROBES_MAX`)."""
    want = np.maximum(area / np.maximum(probe_area, 1e-300), 1.0)
    q = 2 ** np.ceil(np.log2(np.minimum(want, REFINE_PROBES_MAX))).astype(np.int64)
    return np.maximum(q, REFINE_PROBES)


def _hidden_points(points, normals, tracer, offset, length, threads, check) -> np.ndarray:
    """:func:`hidden_samples` of many points, HIDDEN_BATCH at a time, ``threads`` blocks at
    once, with ``check(share done)`` after each block (progress; it may raise)."""
    out = np.zeros(len(points), dtype=bool)

    def block(a):
        sl = slice(a, a + HIDDEN_BATCH)
        out[sl] = hidden_samples(points[sl], normals[sl], tracer, offset, length)
        return a

    for a in ordered_map(block, range(0, len(points), HIDDEN_BATCH), threads):
        check(min(1.0, (a + HIDDEN_BATCH) / len(points)))
    return out


def _ray_gatherer(scene: Scene, patches, back_mask, settings: BakeSettings) -> RayGatherer:
    """Rays into the patches (the final gather, the ray transport): the added back sides
    (``back_mask`` of the scene's triangles) apart, as they lie on their fronts."""
    two_sided = has_back_side(scene.triangles, scene.triangles[back_mask])
    return RayGatherer(
        patches.corners, back_mask[patches.tri],
        two_sided[patches.tri] if two_sided is not None else np.zeros(len(patches), bool),
        threads=settings.threads)


def _open_share(points, normals, owner, m, tracer, offset, rays):
    """(m,) share of each patch's hemisphere open to the world: the mean over its points
    ``points`` / ``normals`` (``owner`` gives each point's patch) of the stratified rays
    that hit nothing; 0 for a patch without points (wholly inside other geometry: it sees
    no sky, where 1 lit it by the whole world)."""
    covered = backface_fraction(points, normals, tracer, offset, rays, any_face=True)
    cnt = np.bincount(owner, minlength=m)
    open_ = 1.0 - np.bincount(owner, weights=covered, minlength=m) / np.maximum(cnt, 1)
    return np.where(cnt > 0, np.clip(open_, 0.0, 1.0), 0.0)


def _varying_patches(patches, lights, world, tracer, offset, diag, settings, rng,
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
    :func:`_look_probes`): more probes where other patches look at a candidate from close by;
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
         else _probe_counts(patches.area[cand], probe_area[cand]))
    spread, mean = np.zeros(m), np.zeros(m)
    grid_lo, grid_hi = np.zeros(m), np.zeros(m)
    total, done, brightest = float(q.sum()), 0.0, 0.0
    # Two passes: first the patches the emitters may light most (their bound within
    # EMITTER_FIRST of the largest finite one, or infinite: they may touch an emitter),
    # then the rest, where a patch whose emitter light is
    # bounded by less than EMITTER_NEGLIGIBLE of the brightest probe so far takes it
    # unshadowed (no rays: its shadows move the spread by less than half the split's 1 %)
    bound = _emitter_bound(patches, cand)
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
        return sel, qb, _probe_light(patches, cand[sel], lights, world, tracer, offset, diag,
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
            lum = _light_at(patches, pts, patches.normal[owner], lights, world, tracer,
                            offset, diag, settings, rng, triangles)
            lo = np.full(m, np.inf)
            hi = np.full(m, -np.inf)
            np.minimum.at(lo, r, lum)
            np.maximum.at(hi, r, lum)
            spread = np.maximum(hi, grid_hi) - np.minimum(lo, grid_lo)
            brightest = max(brightest, float(lum.max(initial=0.0)))
    score = spread / np.maximum(mean, 1e-300)
    split = (score > settings.refine_spread) & (spread > 0.01 * brightest)
    budget = max(int(settings.refine_budget * m_all), REFINE_BUDGET_MIN)
    if split.sum() > budget:
        order = np.argsort(-np.where(split, spread * patches.area[cand], -1.0))
        split = np.zeros(m, dtype=bool)
        split[order[:budget]] = True
    out = np.zeros(m_all, dtype=bool)
    out[cand] = split
    return out


@dataclass
class _ObjectTexels:
    """One object's texel samples while :func:`geometry` casts all objects' rays at once."""

    oi: int
    w: int
    h: int
    tris: np.ndarray
    samples: object
    tri: np.ndarray
    bary: np.ndarray
    pts: np.ndarray
    nrm: np.ndarray  # shading normal (the cosines of the light it gets)
    gnrm: np.ndarray  # geometric normal (hidden tests, plane tests of the interpolation)
    island: np.ndarray
    direct: np.ndarray | None = None
    hidden: np.ndarray | None = None
    lights: np.ndarray | None = None
    visible: np.ndarray | None = None
    exact: np.ndarray | None = None
    record: dict | None = None
    open_sky: np.ndarray | None = None
    plan: list | None = None
    sub_parent: np.ndarray | None = None
    sub_direct: np.ndarray | None = None
    sub_lights: np.ndarray | None = None


@dataclass
class _ObjectTerms:
    """What the texels of one object need besides the lights' values (all geometry)."""

    w: int
    h: int
    tris: np.ndarray  # the object's valid triangles
    samples: object  # TexelSamples
    tri: np.ndarray  # (s,) triangle of each sample
    bary: np.ndarray  # (s, 3) sample barycentrics (pulled inside)
    island: np.ndarray  # (s,) UV island
    hidden: np.ndarray  # (s,) inside other geometry
    direct: np.ndarray  # (s, G) irradiance per emitter group at unit luminance
    lights: np.ndarray  # (k, s) irradiance per light at unit colour
    visible: np.ndarray  # (v,) indices of the samples not hidden
    exact: np.ndarray  # (q,) indices into ``visible`` gathered exactly
    record: dict  # the indirect gather of the exact ones (gather.regather)
    open_sky: np.ndarray | None  # (q,) share of the hemisphere that sees the world
    plan: list  # the adaptive fills (adaptive.replay)
    seams: tuple | None  # (ua, ub) texel pairs to stitch
    sub_parent: np.ndarray  # (8 f,) texel of each footprint point (shadow edges, contacts)
    sub_direct: np.ndarray  # (8 f, G) their ``direct``
    sub_lights: np.ndarray  # (k, 8 f) their ``lights``


@dataclass
class GeometryTerms:
    """Everything a bake computes that depends on geometry only (cacheable).

    Re-shading these with other light colours or powers, emission values, albedos, world
    colours or mode casts no ray (:func:`shade`).
    """

    patches: object  # Patches (after refinement)
    F: np.ndarray  # (m, m) form factors with visibility, hidden parts corrected
    area: np.ndarray  # (m,) visible area
    light_patch: np.ndarray  # (k, m) patches' mean irradiance per light at unit colour
    escape: np.ndarray | None  # (m,) the patches' share of the hemisphere open to the world
    emitter_tri: np.ndarray  # (g,) a triangle of each emitter group (for its emission)
    emitter_patches: np.ndarray  # (e,) emitting patches
    emitter_group: np.ndarray  # (e,) their group
    objects: dict  # object index -> _ObjectTerms
    rays: dict = field(default_factory=dict)
    nbytes: int = 0
    reusable: bool = True  # False: shade() cannot re-light it (the hierarchical gather)
    # the patch radiosity solved for the scene's own lights while the terms were made (not
    # stored in the cache: a re-lit scene needs its own solve)
    solved: np.ndarray | None = None
    # (m, 3) the emitters' irradiance on the patches, where the transport does not carry
    # their emission (the ray transport); None: the emission is in the transport's source
    emitter_light: np.ndarray | None = None


def emitter_groups(emission: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Group id per triangle: triangles of equal emission share one, -1 for non-emitters."""
    group = np.full(len(emission), -1, dtype=np.int64)
    emits = np.flatnonzero(valid & (emission > 0).any(axis=1))
    if len(emits):
        _, inv = np.unique(emission[emits], axis=0, return_inverse=True)
        group[emits] = inv.ravel()
    return group


def bake(
    scene: Scene,
    settings: BakeSettings,
    progress: Progress | None = None,
    cache=None,
) -> BakeResult:
    """Bake lightmaps for every object of ``scene`` with ``ObjectInfo.bake`` set.

    Parameters
    ----------
    scene : Scene
    settings : BakeSettings
    progress : Progress, optional
        Receives ``update(stage, fraction)``; cancelling raises :class:`BakeCancelled`.
    cache : core.pipeline.cache.GeometryCache, optional
        Geometry terms of earlier bakes: a scene whose geometry (and light layout) is unchanged
        is re-shaded from them without casting a ray.

    Returns
    -------
    BakeResult
        ``images[object_index]`` is an (h, w, 4) float32 array indexed ``[y, x]``, y = 0 the
        bottom row; RGB in the units of ``settings.mode``, alpha = texel coverage.
    """
    # (the hierarchical path re-weights the stages' shares by their expected time)
    progress = Remapped(progress or Progress())
    report = BakeReport(triangles=int(len(scene.triangles)))
    report.warnings.extend(scene.warnings)
    t_total = time.perf_counter()
    with _stage(report, "validate"):
        # (seconds on a real level: the checks report the first VALIDATE_SHARE of the bake)
        valid = check_inputs(scene, settings, report)
        twins, contacts = coincident_faces(scene, valid, report)
        progress.check("patches", 0.3 * VALIDATE_SHARE)
        scene, valid = with_back_sides(
            scene, valid, settings, report,
            check=Span(progress, "patches", 0.3 * VALIDATE_SHARE, VALIDATE_SHARE))
    geo = None
    key = None
    solved = None
    if cache is not None:
        with _stage(report, "cache"):
            from .cache import geometry_key  # noqa: PLC0415 - cycle: cache imports bake

            key = geometry_key(scene, settings, valid)
            geo = cache.get(key)
        report.cache = {"key": key, "hit": geo is not None}
    if geo is None:
        geo = geometry(scene, settings, valid, report, progress, contacts)
        # (geometry() solved this scene already; report.solver and .energy hold that solve)
        solved, geo.solved = geo.solved, None
        if cache is not None:
            # the hierarchical gather holds values for this bake's radiosity, not re-usable
            # ray weights: such geometry is not cached
            stored = geo.reusable and cache.put(key, geo)
            report.cache["stored"] = bool(stored)
    else:
        report.rays.update({k: 0 for k in geo.rays})
        report.patches = len(geo.patches)
    result = shade(scene, settings, valid, geo, report, progress, solved=solved)
    with _stage(report, "validate"):
        for oi, ob in geo.objects.items():
            pts = np.einsum("sk,skx->sx", ob.bary, scene.triangles[ob.tri])
            flag = coincident_samples(pts, ob.tri, scene.triangles, twins)
            if flag.any():
                m = np.zeros(ob.h * ob.w, dtype=bool)
                m[ob.samples.pixel[flag]] = True
                result.coincident[oi] = m.reshape(ob.h, ob.w)
                report.coincident_texels[scene.objects[oi].name] = int(flag.sum())
    report.rays["total"] = int(sum(v for k, v in report.rays.items() if k != "total"))
    report.timings["total"] = time.perf_counter() - t_total
    return result


def geometry(
    scene: Scene, settings: BakeSettings, valid: np.ndarray, report: BakeReport, progress,
    contacts: tuple[np.ndarray, np.ndarray] | None = None,
) -> GeometryTerms:
    """All ray casting and form factors of a bake: patches, visibility, texel samples, and the
    light-independent parts of every light term (see :class:`GeometryTerms`). ``contacts``:
    pairs of touching triangles (:func:`core.texels.coincident.coplanar_pairs`), whose texel samples
    in the overlap are hidden."""
    rng = np.random.default_rng(settings.seed)
    diag = scene.diagonal
    offset = settings.tolerances.ray_offset * diag
    albedo = np.clip(np.nan_to_num(scene.albedo, nan=0.0), 0.0, ALBEDO_MAX)
    emission = np.where(np.isfinite(scene.emission), np.maximum(scene.emission, 0.0), 0.0)
    progress.check("patches", VALIDATE_SHARE)

    with _stage(report, "ray_setup"):
        # the back sides of emitters lie on their front sides: they emit, but the front
        # triangles already block every ray that would reach them
        back_mask = back_emitter_mask(scene)
        occluding = valid & ~back_mask
        tracer = make_tracer(scene.triangles[occluding], threads=settings.threads)
        tracer.two_sided = has_back_side(scene.triangles[occluding], scene.triangles[back_mask])
    world = np.clip(np.nan_to_num(scene.world_color), 0.0, None)
    world_on = bool((world > 0).any())

    with _stage(report, "patches"):
        size = settings.patch_size if settings.patch_size else settings.patch_size_rel * diag
        patches = make_patches(scene.triangles, albedo, emission, size, valid=valid)
        # refinement only adds patches: a scene already over the budget is refused before it
        hier = check_memory(len(patches), settings, report)
        patch_share = None
        if hier and isinstance(progress, Remapped):
            # (the patch stage's share of the progress by its expected time)
            patch_share = hier_progress(progress, int(REFINE_GROWTH * len(patches)), scene,
                                        large_solver(settings), refine=len(patches),
                                        spent=sum(report.timings.values()))
    with _stage(report, "refine"):
        # patches of at most a texel of their object (of REFINE_MIN_TEXELS finest texels after
        # REFINE_FINE_LEVELS levels) are not split: the texel gather resolves their direct
        # light itself (the refinement sharpens the indirect sources; in a large scene of
        # small triangles it would cost more than the bake).
        # Level 0 probes every other patch, each later level only the children of the patches
        # it split (the others were found even), so a large patch across a shadow is followed
        # down to that size in a few cheap levels.
        texel_area = _texel_area(scene, valid)
        baked = texel_area[texel_area > 0]
        finest = float(baked.min()) if len(baked) else 0.0
        deep_floor = REFINE_MIN_TEXELS * finest
        floor = np.minimum(texel_area, deep_floor)
        # probe points per REFINE_PROBE_TEXELS texels of the finest lightmap, whatever the
        # patch's own: what a patch sends matters at its receivers' scale (a level's skirt of
        # 4 m texels under a racetrack baked at 0.14 m: probed at its own density, it missed
        # the track's shadow, and the track's underside gathered the skirt's sunlit mean,
        # +13 %); objects without a lightmap reflect onto baked ones all the same
        probe_area = np.full(len(texel_area), REFINE_PROBE_TEXELS * finest)
        candidates = patches.area > floor[patches.tri]
        report.skipped["patches_below_texel"] = int((~candidates).sum())
        # (past the preset's levels, LOOK_LEVELS more for the patches other patches look at
        # from close by: a ground patch of 350 m under a racetrack needs 9 halvings to reach
        # the track's scale)
        levels = settings.refine_levels + (LOOK_LEVELS if settings.refine_levels > 0 else 0)
        looked = np.zeros(len(patches), dtype=bool)  # a look probe on it or an ancestor
        for level in range(levels):
            looks = _look_probes(patches, candidates, offset, probe_area[patches.tri],
                                 settings.threads, back=back_mask[patches.tri])
            looked[looks[1]] = True
            if level >= settings.refine_levels:
                candidates &= looked
                if not candidates.any():
                    break
            # level L's probes take half the remaining progress range (most work is level 0)
            split = _varying_patches(
                patches, scene.lights, world, tracer, offset, diag, settings, rng,
                candidates=candidates, probe_area=probe_area[patches.tri], looks=looks,
                triangles=scene.triangles,
                check=Span(progress, "patches",
                           VALIDATE_SHARE + (0.05 - VALIDATE_SHARE) * (1 - 0.5**level),
                           VALIDATE_SHARE + (0.05 - VALIDATE_SHARE) * (1 - 0.5 ** (level + 1))),
            )
            # emitting patches looked at from close by, whatever their direct light
            near = np.full(len(patches), np.inf)
            np.minimum.at(near, looks[1], looks[2])
            emits = (patches.emission > 0).any(axis=1)
            split |= candidates & emits & (np.sqrt(patches.area) > LOOK_EMITTER_SPLIT * near)
            if not split.any():
                break
            patches = refine_patches(patches, split)  # the children come last
            looked = np.concatenate([looked[~split], np.repeat(looked[split], 4)])
            n_split = int(split.sum())
            report.patches_refined = report.patches_refined + n_split
            candidates = np.zeros(len(patches), dtype=bool)
            candidates[len(patches) - 4 * n_split :] = True
            if level + 1 >= REFINE_FINE_LEVELS:
                floor = np.full_like(floor, deep_floor)
            candidates &= patches.area > floor[patches.tri]
    with _stage(report, "patches"):
        m = len(patches)
        report.patches = m
        hier = check_memory(m, settings, report)
    if hier and isinstance(progress, Remapped):
        hier_progress(progress, m, scene, large_solver(settings), first=patch_share)
    progress.check("rays", 0.05)
    _, tri_normal = triangle_areas_normals(np.where(valid[:, None, None], scene.triangles, 0.0))
    planes = plane_groups(
        np.where(valid[:, None, None], scene.triangles, 0.0), tri_normal, scene.object_index,
        1e-6 * diag,
    )
    F = None
    tree = builder = gatherer = None
    links = hier and large_solver(settings) == "hierarchical"
    if links:
        with _stage(report, "tree"):
            tree = build_tree(patches.corners, patches.normal, patches.area, planes[patches.tri])

    if not hier:
        with _stage(report, "form_factors"):
            F = patch_factor_matrix(
                patches.corners, receiver_points=settings.receiver_points,
                threads=settings.threads,
                check=lambda f: progress.check("rays", 0.05 + 0.15 * f),
            )
        progress.check("visibility", 0.2)

        with _stage(report, "visibility"):
            rays_before = tracer.rays_cast
            # (shaft culling is not used here: on the Cornell box it proves 28 % of the pairs
            # clear, but the proof costs 0.38 s against 0.07 s for their 4 first-pass rays)
            vstats = {}
            mask = F > 0
            V = visibility_matrix(
                patches.corners, mask, tracer, settings.visibility_rays, rng, offset,
                stats=vstats, check=lambda f: progress.check("visibility", 0.2 + 0.3 * f),
            )
            F *= V
            del V
            report.rays["visibility"] = int(tracer.rays_cast - rays_before)
            report.skipped.update(
                pairs=m * (m - 1) // 2,
                pairs_facing_away=m * (m - 1) // 2 - vstats.get("pairs", 0),
                pairs_one_pass=vstats.get("pairs", 0) - vstats.get("mixed", 0),
            )
            del mask
        progress.check("solve", 0.5)

    q = len(THREE_POINT_RULE)
    qp = np.einsum("qb,mbx->mqx", THREE_POINT_RULE, patches.corners).reshape(-1, 3)
    qn = np.repeat(patches.normal, q, axis=0)
    area = patches.area
    # where each patch's first-bounce light is evaluated: its 3 rule points; patches partly
    # inside other geometry use their visible points of a denser set instead (below)
    ev_pts, ev_nrm = qp, qn
    ev_owner = np.repeat(np.arange(m), q)
    ev_w = np.full(m * q, 1.0 / q)
    centre_pts, centre_nrm, centre_owner = patches.centroid, patches.normal, np.arange(m)
    with _stage(report, "hidden_patches"):
        if settings.fix_hidden:
            # a patch partly inside other geometry (a floor patch reaching under a block) should
            # carry the radiosity of its visible part: average its irradiance over that part
            # only (rows of F / f) and count its visible area (A f), which keeps A F symmetric.
            # Patches with a hidden rule point are probed at HIDDEN_PROBES points: 3 points
            # miss a visible sliver (f = 0) and would leave it black next to the contact.
            # (progress in the large path's patch set-up; the dense path reported its solve)
            def setup(lo, hi):
                return Span(progress, "rays", lo, hi) if hier else (lambda f=None: None)

            seen = ~_hidden_points(qp, qn, tracer, offset, HIDDEN_REACH * diag,
                                   settings.threads, setup(0.05, 0.14)).reshape(m, q)
            f = seen.mean(axis=1)
            suspect = np.flatnonzero(~seen.all(axis=1))
            if len(suspect):
                k = HIDDEN_PROBES
                uv = np.tile((r_sequence(k, 2) + 0.5) % 1.0, (len(suspect), 1))
                probe = point_in_triangles(np.repeat(patches.corners[suspect], k, axis=0), uv)
                probe_n = np.repeat(patches.normal[suspect], k, axis=0)
                vis = ~_hidden_points(probe, probe_n, tracer, offset, HIDDEN_REACH * diag,
                                      settings.threads, setup(0.14, 0.15))
                f[suspect] = vis.reshape(-1, k).mean(axis=1)
                owner = np.repeat(suspect, k)
                # evaluation points: rule points of whole patches, visible probes of the rest
                whole = ~np.isin(np.arange(m), suspect)
                keep_rule = np.repeat(whole, q)
                ev_pts = np.concatenate([qp[keep_rule], probe[vis]])
                ev_nrm = np.concatenate([qn[keep_rule], probe_n[vis]])
                ev_owner = np.concatenate([ev_owner[keep_rule], owner[vis]])
                centre_pts = np.concatenate([patches.centroid[whole], probe[vis]])
                centre_nrm = np.concatenate([patches.normal[whole], probe_n[vis]])
                centre_owner = np.concatenate([np.flatnonzero(whole), owner[vis]])
                ev_w = 1.0 / np.maximum(np.bincount(ev_owner, minlength=m), 1)[ev_owner]
                report.patches_probed = int(len(suspect))
            partial = (f > 0) & (f < 1)
            if F is not None:
                # (the hierarchical operator keeps A F as it is: only the area changes)
                F[partial] /= f[partial, None]
            area = np.where(partial, area * f, area)
            report.patches_partly_hidden = int(partial.sum())
    if hier:
        # (the large path's transport starts at HIER_LINKS_FROM: its patch set-up moves the
        # fraction before it; seconds on a real scene)
        progress.check("rays", 0.15)
    with _stage(report, "lights_patches"):
        # first bounce of the Blender lights: the patches' mean irradiance over their visible
        # evaluation points, per light at unit colour
        light_patch = np.zeros((len(scene.lights), m))
        if len(scene.lights):
            unit, st = light_irradiance(
                ev_pts, ev_nrm, scene.lights, tracer, offset, 4.0 * diag,
                settings.patch_light_rays, rng, per_light=True,
            )
            light_patch = row_sums(ev_owner, (unit * ev_w[None, :]).T, m).T
            report.rays["lights_patches"] = st["rays"]
    world_col = np.pi * world
    # emitter groups (emitting triangles of one exitance): the direct gathers' channels, each
    # weighted by its luminance for importance sampling
    groups = emitter_groups(emission, valid)
    emitters = np.flatnonzero(groups[patches.tri] >= 0)
    emitter_group = groups[patches.tri[emitters]]
    n_groups = int(groups.max(initial=-1)) + 1
    emitter_tri = np.array(
        [np.flatnonzero(groups == g)[0] for g in range(n_groups)], dtype=np.int64
    )
    lum = np.pi * emission[emitter_tri].mean(axis=1) if n_groups else np.zeros(0)
    src_direct = np.zeros((len(emitters), n_groups))
    src_direct[np.arange(len(emitters)), emitter_group] = lum[emitter_group]
    # the direct gathers take emitting triangles whole where they are many
    # (core.transport.source_cut)
    emitter_parents = (patches.tri[emitters], scene.triangles)
    open_share = emitter_light = None
    if hier:
        progress.check("rays", 0.18)
        gatherer = _ray_gatherer(scene, patches, back_mask, settings)
    if hier and not links:
        with _stage(report, "links"):
            # the patches' transport from stratified rays from their evaluation points
            rays_before = gatherer.rays_cast
            F, open_share = ray_operator(gatherer, ev_pts, ev_nrm, ev_owner, ev_w, area, offset,
                                         PATCH_GATHER_RAYS, rng,
                                         check=Span(progress, "links", HIER_LINKS_FROM, 0.35))
            report.rays["links"] = int(gatherer.rays_cast - rays_before)
            report.hierarchy.update(entries=int(F.K.nnz))
        if n_groups:
            with _stage(report, "emitters_patches"):
                # the emitters' light on the patches as the texels get it (shadow rays towards
                # sampled emitter points, contour integrals near them): a small lamp is met by
                # too few of the transport's rays (the Cornell box's ceiling light: 2.8 % off
                # Cycles through them, against 1.6 % for the dense bake)
                rays_before = tracer.rays_cast
                H, _ = gather_irradiance(ev_pts, ev_nrm, patches.corners[emitters], src_direct,
                                         tracer, offset, settings.patch_light_rays, rng,
                                         near=DIRECT_NEAR,
                                         check=Span(progress, "links", 0.35, 0.45),
                                         parents=emitter_parents)
                unit = row_sums(ev_owner, H / np.maximum(lum, 1e-300)[None, :] * ev_w[:, None], m)
                emitter_light = unit @ (np.pi * emission[emitter_tri])
                report.rays["emitters_patches"] = int(tracer.rays_cast - rays_before)
    if links:
        with _stage(report, "links"):
            rays_before = tracer.rays_cast
            rho_p = _patch_albedo(scene, patches, albedo, settings.threads)
            E_first = np.pi * patches.emission + rho_p * (light_patch.T @ scene.lights.color)
            if world_on:
                E_first = E_first + rho_p * world_col[None, :]  # an upper bound of the sky
            lum_e = E_first.sum(axis=1)
            # ambient: the furnace estimate of the reflected light, spread by the albedo
            rho_mean = float((patches.area * rho_p.mean(axis=1)).sum() / patches.area.sum())
            ambient = h_reference(patches.area, lum_e) * rho_mean / max(1.0 - rho_mean, 0.05)
            lum_hat = lum_e + rho_p.mean(axis=1) * ambient
            budget = memory_budget(settings) - HIER_BYTES_PER_PATCH * m
            # errors of the transport come back with the bounces: each patch's light may err
            # by what its albedo and the surfaces around it make of that (hr.link_allowance:
            # tighter in a bright closed room, looser on open ground). What each patch sees
            # of the world serves the world's light below as well.
            open_share = _open_share(centre_pts, centre_nrm, centre_owner, m, tracer, offset,
                                     PATCH_SKY_RAYS)
            allowance = link_allowance(rho_p, 1.0 - open_share)
            report.hierarchy["allowance"] = {
                "min": float(allowance.min(initial=1.0)), "max": float(allowance.max(initial=1.0)),
                "area_mean": float(np.average(allowance, weights=np.maximum(patches.area,
                                                                               1e-300)))}
            baked = texel_area[texel_area > 0]
            finest = float(baked.min()) if len(baked) else 0.0
            lset = LinkSettings(eps=settings.link_eps, budget_bytes=max(budget, 0),
                                vis_refine_rays=max(settings.visibility_rays - 4, 0),
                                min_area=LINK_MIN_TEXELS * finest, threads=settings.threads)
            builder = build_operator(
                tree, patches.corners, patches.normal, patches.area, lum_hat, tracer, offset,
                rng, lset, check=Span(progress, "links", HIER_LINKS_FROM, 0.4), allowance=allowance,
            )
            F = builder.operator(area, check=Span(progress, "links", 0.4, 0.45))
            report.rays["links"] = int(tracer.rays_cast - rays_before)
    escape = None
    with _stage(report, "world_patches"):
        if world_on and open_share is not None:
            escape = open_share
        elif world_on:
            # the world lights what each patch sees of it: the share of its stratified rays
            # that hit nothing (not ``1 - sum_j F_ij``: the links' row sums carry their own
            # error, and a cluster's projected-area table overstates tilted normals)
            escape = _open_share(centre_pts, centre_nrm, centre_owner, m, tracer, offset,
                                 PATCH_SKY_RAYS)

    geo = GeometryTerms(
        patches=patches, F=F, area=area, light_patch=light_patch, escape=escape,
        emitter_tri=emitter_tri, emitter_patches=emitters, emitter_group=emitter_group,
        objects={}, emitter_light=emitter_light,
    )
    progress.check("solve", 0.45 if hier else 0.5)
    with _stage(report, "solve"):
        B_first, rho_first, _ = _solve(scene, settings, geo, albedo, emission, report,
                                       check=Span(progress, "solve", 0.45 if hier else 0.5,
                                                  0.5 if hier else 0.58))
    if links:
        with _stage(report, "links"):
            # Hanrahan's iteration: links whose error fails with the solved radiosity are
            # refined, then the solve is repeated
            rays_before = tracer.rays_cast
            lum_b = B_first.sum(axis=1)
            resplit = builder.resplit(builder.tables(lum_b), h_reference(patches.area, lum_b),
                                      check=Span(progress, "links", 0.5, 0.56))
            report.rays["links"] += int(tracer.rays_cast - rays_before)
        if resplit:
            geo.F = builder.operator(area, check=Span(progress, "links", 0.56, 0.58))
            progress.check("solve", 0.58)
            with _stage(report, "solve"):
                B_first = _solve(scene, settings, geo, albedo, emission, report, B_first,
                                 check=Span(progress, "solve", 0.58, 0.6))[0]
        report.hierarchy.update(geo.F.stats, nodes=len(tree), resplit=int(resplit))
        report.memory["link_bytes"] = int(geo.F.nbytes)
    geo.solved = B_first
    reflected = B_first - np.pi * patches.emission
    progress.check("texels", 0.6)

    edge_open = open_edges(
        np.where(valid[:, None, None], scene.triangles, 0.0),
        tri_normal,
        settings.tolerances.weld * diag,
    )
    report.rays.update(direct=0, indirect=0, lights=0)
    occluders = scene.triangles[occluding]

    def shafts(points, normals, tri_index):
        """Shaft-culling clusters of texel points (lifted as the rays start)."""
        if not settings.shaft_culling:
            return None
        A = make_clusters(points + offset * normals, normals, planes[tri_index], leaf=SHAFT_LEAF)
        return A, occluders, settings.tolerances.weld * diag

    def cleared(stats, key):
        # the report's increment for the points shaft culling proved clear
        return ("skipped", key, int(stats.get("clear_points", stats.get("clear", 0))))

    baked = [i for i, o in enumerate(scene.objects) if o.bake]
    src = reflected

    def _open_sky(p, n):
        # the share of each texel's hemisphere that sees the world: stratified rays that hit
        # nothing. (Measured on truck_town's track and grass against 16,384 rays: 2.4 % RMSE
        # with 64 rays, 0.86 % with 256 and no bias; the earlier estimate, 1 minus the
        # gathered cover of a constant 4th channel minus back faces, was 18 % off with a
        # -4 % bias whatever its rays: the cut's cluster estimates are not made for a cover.)
        return 1.0 - backface_fraction(p, n, tracer, offset, settings.sky_rays, any_face=True)

    hier_in = []  # per object: what the hierarchical gather after the loop needs

    texel_span = {k: Span(progress, "texels", lo, hi) for k, (lo, hi) in texel_layout(hier)}

    # The texels' ray casting runs over all objects' texels at once, in a few large calls (a
    # scene of a thousand small objects would otherwise pay each call's fixed cost many
    # times); what needs an object's own lightmap (rasterising, islands, footprints, seams)
    # stays per object. (1) per object: texel samples on the surface
    objs = []
    with _stage(report, "raster"):
        for oi in baked:
            info = scene.objects[oi]
            w, h = (int(v) for v in info.resolution)
            tris = np.flatnonzero((scene.object_index == oi) & valid)
            samples = rasterize(scene.uvs[tris], w, h)
            tri = tris[samples.tri]
            # (texels whose centre lies inside a triangle sample the mean of their footprint
            # as Cycles folds it into that triangle; border texels move inside)
            bary = np.where(samples.inside[:, None],
                            fold_centres(samples, scene.uvs[tri], w, h),
                            pull_inside(samples, scene.uvs[tri], w, h, edge_open[tri]))
            gnrm = tri_normal[tri]
            objs.append(_ObjectTexels(
                oi=oi, w=w, h=h, tris=tris, samples=samples, tri=tri, bary=bary,
                pts=np.einsum("sb,sbx->sx", bary, scene.triangles[tri]),
                nrm=shading_normals(scene, tri, bary, gnrm), gnrm=gnrm,
                island=uv_islands(scene.uvs[tris])[samples.tri],
            ))
    progress.check("texels", 0.62)
    all_pts = np.concatenate([o.pts for o in objs]) if objs else np.zeros((0, 3))
    all_nrm = np.concatenate([o.nrm for o in objs]) if objs else np.zeros((0, 3))
    all_gnrm = np.concatenate([o.gnrm for o in objs]) if objs else np.zeros((0, 3))
    all_tri = np.concatenate([o.tri for o in objs]) if objs else np.zeros(0, np.int64)
    all_lift = samples_lift(
        scene, all_tri, np.concatenate([o.bary for o in objs]) if objs else np.zeros((0, 3)),
        tri_normal)
    tri_terminator = np.array([o.terminator for o in scene.objects])[scene.object_index]
    start = np.concatenate([[0], np.cumsum([len(o.pts) for o in objs])]).astype(np.int64)
    weld = settings.tolerances.weld * diag
    n_occ = max(len(occluders), 1)
    # the calls' batches: each object keeps the shaft culling it would have had alone
    direct_cap = light_caps = None
    if settings.shaft_culling:
        k_src = source_clusters(patches.corners[emitters][(src_direct > 0).any(axis=1)], weld)
        direct_cap = (SHAFT_WORK / (k_src * n_occ),) * 2 if k_src else None
        light_caps = light_shaft_caps(scene.lights, weld, n_occ)

    def cast(points, normals, tris, run_start, caps, span, call):
        """``call(sel, shafts, rng, check)`` for each block of the objects' ``points`` (object
        i owns ``points[run_start[i]:run_start[i + 1]]``), with the block's shaft clusters,
        its own random stream and its part of ``span``; settings.threads blocks at once.
        A call writes its own rows and returns the report's increments
        ``[(attribute, key, n)]``, added here in the blocks' order."""
        n_obj = len(run_start) - 1
        clusters = np.zeros(n_obj, dtype=np.int64)
        if caps is not None:
            owner = np.repeat(np.arange(n_obj), np.diff(run_start))
            clusters = object_clusters(planes[tris], owner, n_obj, SHAFT_LEAF)
        blocks = []
        # (a texel's footprint points stay in one block, which shares out their strata)
        size = CAST_BLOCK - CAST_BLOCK % len(FOOTPRINT_OFFSETS)
        for items, cull in batches(np.diff(run_start), clusters, caps):
            sel = np.concatenate([np.arange(run_start[i], run_start[i + 1]) for i in items])
            # (a part of a culled batch has at most its clusters: still culled)
            blocks += [(sel[b : b + size], cull) for b in range(0, len(sel), size)]
        parts = progress_parts(span, [len(b[0]) for b in blocks])

        def run(job):
            i, (sel, cull), block_rng = job
            sh = shafts(points[sel], normals[sel], tris[sel]) if cull else None
            return call(sel, sh, block_rng, parts[i])

        jobs = zip(range(len(blocks)), blocks, block_rngs(rng, len(blocks)), strict=True)
        for increments in ordered_map(run, jobs, settings.threads):
            for attr, key, n in increments:
                counts = getattr(report, attr)
                counts[key] = counts.get(key, 0) + int(n)

    # (2) the direct light, hidden texels and lights of every object's texels
    H_all = np.zeros((len(all_pts), n_groups))
    with _stage(report, "direct"):
        def direct_call(sel, sh, block_rng, check):
            H, stats = gather_irradiance(
                all_pts[sel], all_nrm[sel], patches.corners[emitters], src_direct, tracer,
                offset, settings.direct_rays, block_rng, near=DIRECT_NEAR, shafts=sh,
                check=check, parents=emitter_parents,
            )
            H_all[sel] = H / np.maximum(lum, 1e-300)[None, :]
            return [("rays", "direct", stats["rays"]), cleared(stats, "texels_emitters_clear")]

        cast(all_pts, all_nrm, all_tri, start, direct_cap, texel_span["direct"], direct_call)
    hidden_all = np.zeros(len(all_pts), dtype=bool)
    if settings.fix_hidden:
        with _stage(report, "hidden_texels"):
            # texels inside other geometry are never seen: they are filled from their
            # visible neighbours, so their indirect light is not gathered
            hidden_all = _hidden_points(all_pts, all_gnrm, tracer, offset, HIDDEN_REACH * diag,
                                        settings.threads, texel_span["hidden"])
            if contacts is not None:
                # (a partner touches the point if it lies on it, within the rays' own
                # precision, or up to the coplanar tolerance in front of it)
                touching = coincident_samples(
                    all_pts, all_tri, scene.triangles, contacts,
                    gap=(-offset, COINCIDENT_DISTANCE * diag))
                report.texels["touching"] = int(touching.sum())
                hidden_all |= touching
    unit_all = np.zeros((len(scene.lights), len(all_pts)))
    with _stage(report, "lights"):
        def lights_call(sel, sh, block_rng, check):
            unit, stats = light_irradiance(
                all_pts[sel], all_nrm[sel], scene.lights, tracer, offset, 4.0 * diag,
                settings.direct_rays, block_rng, per_light=True, shafts=sh,
                geometric=all_gnrm[sel], lift=None if all_lift is None else all_lift[sel],
                terminator=tri_terminator[all_tri[sel]],
            )
            unit_all[:, sel] = unit
            check(1.0)
            return [("rays", "lights", stats["rays"]), cleared(stats, "texel_lights_clear"),
                    ("skipped", "texel_lights_unreachable", stats["skipped"])]

        cast(all_pts, all_nrm, all_tri, start, light_caps, texel_span["lights"], lights_call)
    for i, o in enumerate(objs):
        sl = slice(start[i], start[i + 1])
        o.direct, o.hidden, o.lights = H_all[sl], hidden_all[sl], unit_all[:, sl].copy()

    def direct_lum(o):
        # (s,) the direct light of an object's samples from emitters and lights, summed over
        # the channels (the sources' luminance)
        out = np.zeros(len(o.pts))
        if n_groups:
            out += o.direct @ (np.pi * emission[emitter_tri]).sum(axis=1)
        if len(scene.lights):
            out += o.lights.T @ scene.lights.color.sum(axis=1)
        return out
    # per object: the indirect light of the dense solver (the hierarchical one gathers every
    # object's texels at once after this)
    near_gatherer = []

    def footprint_points(o, i):
        # the footprint points (FOOTPRINT_OFFSETS, folded into the triangle as Cycles folds
        # its jitter) of an object's samples ``i``: positions, shading normals, triangles and
        # barycentrics, ``len(i) * 8`` rows each (the direct filter's and the final gather's)
        sb = footprint_bary(o.samples.xy[i], scene.uvs[o.tri[i]], o.w, o.h)
        st_ = np.repeat(o.tri[i], len(FOOTPRINT_OFFSETS))
        return (np.einsum("sb,sbx->sx", sb, scene.triangles[st_]),
                shading_normals(scene, st_, sb, tri_normal[st_]), st_, sb)

    def local_rays():
        # (the dense path's rays into the patches for its near hits, made on first use)
        if not near_gatherer:
            near_gatherer.append(_ray_gatherer(scene, patches, back_mask, settings))
        return near_gatherer

    with _stage(report, "indirect"):
        n_all = max(len(all_pts), 1)
        for count, o in enumerate(objs):
            tcheck = texel_span["indirect"].part(start[count] / n_all, start[count + 1] / n_all)
            samples, pts, nrm, w, h = o.samples, o.pts, o.nrm, o.w, o.h
            o.visible = visible = np.flatnonzero(~o.hidden)
            # (border texels, sampled off their triangle, and samples pulled far inside it
            # are evaluated exactly; samples pulled a little way from a crease are filled
            # and filled from like the others)
            shift = np.einsum("sb,sbx->sx", o.bary - samples.bary, scene.uvs[o.tri]) * [w, h]
            moved = (np.linalg.norm(shift, axis=1) > FILL_SHIFT) | ~samples.inside
            o.plan = plan = []
            if hier:
                o.exact = o.record = o.open_sky = None
                hier_in.append((o.oi, pts[visible], nrm[visible], samples.xy[visible],
                                o.island[visible], moved[visible],
                                o.gnrm[visible], direct_lum(o)[visible],
                                samples.inside[visible],
                                lambda sel, o=o, rows=visible: footprint_points(o, rows[sel])))
                continue
            ind_seed = int(rng.integers(1 << 62))
            parts = []

            def indirect(idx, src=src, visible=visible, pts=pts, nrm=nrm, seed=ind_seed,
                         parts=parts, tcheck=tcheck):
                k = visible[idx]
                rec = {}
                # one sample pattern for every call: lattice and fill-in texels agree; where
                # rays end near a patch, the light there (final_gather.near_light)
                H, st = gather_irradiance(
                    pts[k], nrm[k], patches.corners, src, tracer, offset,
                    settings.indirect_rays, np.random.default_rng(seed), record=rec,
                    check=_share(tcheck, sum(len(q[0]) for q in parts), len(k),
                                 max(len(visible), 1)),
                    near_hit=NEAR_HIT if len(scene.lights) or world_on else None,
                )
                report.rays["indirect"] += st["rays"]
                if "near_hit" in rec and rec["near"].any():
                    before = tracer.rays_cast + local_rays()[0].rays_cast
                    near_light(rec, pts[k], nrm[k], local_rays()[0], scene.lights, tracer,
                               offset, 4.0 * diag, world_on,
                               np.random.default_rng((seed, int(k[0]))))
                    report.rays["indirect"] += int(tracer.rays_cast
                                                   + local_rays()[0].rays_cast - before)
                parts.append((np.asarray(idx), rec))
                if world_on:
                    rec["open"] = _open_sky(pts[k], nrm[k])
                    H = H + np.pi * world[None, :] * rec["open"][:, None]
                return H

            _, st = adaptive_evaluate(
                samples.xy[visible], o.island[visible], o.gnrm[visible], moved[visible],
                indirect, settings.interpolate_tolerance, settings.interpolate_levels,
                plan=plan, base=direct_lum(o)[visible], plane_cos=SMOOTH_COS,
            )
            for key, val in st.items():
                report.texels[key] = report.texels.get(key, 0) + val
            o.exact, o.record, o.open_sky = _merge_records(parts, m, world_on)
            tcheck(1.0)
    k_sub = len(FOOTPRINT_OFFSETS)
    for o in objs:
        o.sub_parent = np.zeros(0, dtype=np.int64)
        o.sub_direct = np.zeros((0, n_groups))
        o.sub_lights = np.zeros((len(scene.lights), 0))
    if settings.footprint_spread > 0:
        with _stage(report, "footprint"):
            # (3) texels on shadow edges and contacts filter their direct light over their
            # footprint (Cycles' pixel filter, 9 points); elsewhere the centre stands for the
            # texel
            sub = []
            for o in objs:
                samples, tri = o.samples, o.tri
                lum_now = direct_lum(o)
                # (border texels, sampled at the triangle's closest point to their centre,
                # keep that sample: their footprint lies mostly outside the triangle)
                flag = varying_texels(
                    samples.xy, o.island, lum_now, o.hidden, o.w, o.h, settings.footprint_spread
                ) & samples.inside
                o.sub_parent = sub_parent = np.repeat(np.flatnonzero(flag), k_sub)
                report.texels["footprint"] = report.texels.get("footprint", 0) + int(flag.sum())
                if not len(sub_parent):
                    sub.append((np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64),
                                np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))))
                    continue
                # (folded into the texel's triangle as Cycles folds its jitter: kept an eighth
                # of a texel from borders and creases as well, truck_town_sun 1.86 % -> 1.92 %,
                # zdm2 4.30 % -> 4.53 %, House02's wall top 0.56 -> 0.51 of Cycles' 0.82)
                sub.append((*footprint_points(o, np.flatnonzero(flag)), o.pts[flag],
                            o.nrm[flag]))
            # (4) their direct light and lights, all objects' footprint points at once
            sub_start = np.concatenate([[0], np.cumsum([len(s[0]) for s in sub])]).astype(
                np.int64)
            if sub_start[-1]:
                sp = np.concatenate([s[0] for s in sub])
                sn = np.concatenate([s[1] for s in sub])
                s_tri = np.concatenate([s[2] for s in sub])
                s_lift = samples_lift(scene, s_tri, np.concatenate([s[3] for s in sub]),
                                       tri_normal)
                sub_direct = np.zeros((len(sp), n_groups))
                footprint_rays = max(4, int(np.ceil(settings.direct_rays
                                                    * FOOTPRINT_RAY_SHARE)))
                # the filter points of texels far from every emitter (FOOTPRINT_SHARE_RATIO
                # footprints) take their centre's unoccluded factors: one row per texel
                centres = np.concatenate([s_[4] for s_ in sub])
                centre_n = np.concatenate([s_[5] for s_ in sub])
                reach = np.linalg.norm(sp.reshape(-1, k_sub, 3) - centres[:, None, :],
                                       axis=2).max(axis=1)
                far = far_from_sources(centres, reach, patches.corners[emitters],
                                       FOOTPRINT_SHARE_RATIO)
                share_index = np.repeat(np.where(far, np.arange(len(centres)), -1), k_sub)
                sub_lights = np.zeros((len(scene.lights), len(sp)))

                def sub_direct_call(sel, sh, block_rng, check):
                    # (a texel's filter points share out their strata: together they cast
                    # FOOTPRINT_RAY_SHARE x their count times the centre's rays)
                    H, st = gather_irradiance(
                        sp[sel], sn[sel], patches.corners[emitters], src_direct, tracer,
                        offset, footprint_rays, block_rng, near=DIRECT_NEAR, shafts=sh,
                        check=check, phase=(sel % k_sub, k_sub),
                        shared=(share_index[sel], centres, centre_n),
                        parents=emitter_parents,
                    )
                    sub_direct[sel] = H / np.maximum(lum, 1e-300)[None, :]
                    return [("rays", "direct", st["rays"]),
                            cleared(st, "texels_emitters_clear")]

                def sub_lights_call(sel, sh, block_rng, check):
                    unit, st = light_irradiance(
                        sp[sel], sn[sel], scene.lights, tracer, offset, 4.0 * diag,
                        settings.direct_rays, block_rng, per_light=True, shafts=sh,
                        geometric=tri_normal[s_tri[sel]],
                        lift=None if s_lift is None else s_lift[sel],
                        terminator=tri_terminator[s_tri[sel]],
                    )
                    sub_lights[:, sel] = unit
                    check(1.0)
                    return [("rays", "lights", st["rays"]), cleared(st, "texel_lights_clear")]

                cast(sp, sn, s_tri, sub_start, direct_cap, texel_span["footprint_direct"],
                     sub_direct_call)
                cast(sp, sn, s_tri, sub_start, light_caps, texel_span["footprint_lights"],
                     sub_lights_call)
                for i, o in enumerate(objs):
                    sl = slice(sub_start[i], sub_start[i + 1])
                    if sub_start[i + 1] > sub_start[i]:
                        o.sub_direct, o.sub_lights = sub_direct[sl], sub_lights[:, sl].copy()
    # (5) per object: seams and the object's terms
    for count, o in enumerate(objs):
        with _stage(report, "seams"):
            seams = None
            tris = o.tris
            if settings.stitch_seams:
                _, material = np.unique(
                    np.concatenate([albedo[tris], emission[tris]], axis=1),
                    axis=0,
                    return_inverse=True,
                )
                seams = seam_edges(
                    scene.triangles[tris],
                    scene.uvs[tris],
                    tri_normal[tris],
                    weld,
                    SMOOTH_COS,
                    group=material.ravel(),
                )
        geo.objects[o.oi] = _ObjectTerms(
            w=o.w, h=o.h, tris=tris, samples=o.samples, tri=o.tri, bary=o.bary,
            island=o.island, hidden=o.hidden, direct=o.direct, lights=o.lights,
            visible=o.visible, exact=o.exact, record=o.record, open_sky=o.open_sky,
            plan=o.plan, seams=seams, sub_parent=o.sub_parent, sub_direct=o.sub_direct,
            sub_lights=o.sub_lights,
        )
        texel_span["terms"]((count + 1) / max(1, len(objs)))
    del objs
    if hier_in:
        with _stage(report, "indirect"):
            # the final gather into the solved patches, for all objects' texels in one
            # adaptive evaluation: few, large calls (a scene of a thousand small objects
            # would otherwise pay each call's fixed cost many times)
            # (where the transport carries the emission, the emitters' part of a hit's light
            # is not apart from the rest: one gather ray a hit would then have to find the
            # emitters, too noisy, so such hits keep their patch's mean)
            carried = geo.emitter_light is None and bool((patches.emission > 0).any())
            local = None if carried else LocalRadiance(
                radiosity=src,
                albedo=rho_first,
                lights=scene.lights, tracer=tracer, far=4.0 * diag,
                world=world if world_on else None, emitter_light=geo.emitter_light,
                seed=settings.seed)
            per_object = _hier_indirect(hier_in, gatherer, src, offset, settings, report,
                                        texel_span["hier_indirect"], world_on, world, local)
            if local is not None:
                report.hierarchy.update(
                    {f"gather_{k}": v for k, v in gatherer.local_stats.items()})
            for oi, (exact, values, open_sky, plan) in per_object.items():
                ob = geo.objects[oi]
                ob.exact, ob.record, ob.open_sky, ob.plan = (exact, {"values": values},
                                                             open_sky, plan)
    # hidden-point probes, sky and back-face rays
    final_rays = gatherer.rays_cast if gatherer is not None else 0  # its own tracers'
    final_rays += near_gatherer[0].rays_cast if near_gatherer else 0
    report.rays["other"] = int(tracer.rays_cast + final_rays - sum(report.rays.values()))
    geo.rays = dict(report.rays)
    geo.nbytes = _nbytes(geo)
    geo.reusable = not hier
    return geo


# the nominal fraction the large path's transport (links) starts from; its patch set-up
# (hidden patches, their lights, the ray scenes) reports between 0.05 and it (fourteenth
# session: the set-up took 40 % of the links' share on truck_town and zdm2, 4.2 s against
# 5.7 s and 8.7 s against 12.5 s; at 0.06 the fraction stood still through it)
HIER_LINKS_FROM = 0.2
# the gather's progress follows the adaptive evaluation's forecast of its exact count up to
# this share of it, then saturates (core.model.types.saturating_share)
GATHER_KNEE = 0.9


def _share(check, done: int, size: int, total: int):
    """``check`` of a whole job, for a call doing items ``done .. done + size`` of ``total``:
    the call's own fraction ``f`` becomes ``(done + f size) / total`` of the job."""
    return lambda f=None: check(None if f is None else (done + f * size) / total)


def _hier_indirect(objects, gatherer, src, offset, settings, report, check, with_sky,
                   world, local=None):
    """The hierarchical bake's texel gather (the final gather, :mod:`core.texels.final_gather`) of
    every object at once.

    ``objects``: ``(oi, points, normals, xy, island, moved, geometric normals, direct
    light)`` of each object's visible samples (the direct light from emitters and
    lights summed over the channels: the ``base`` the adaptive fill's tolerance is relative
    to). Their texels are laid side by side in one texel plane (islands numbered apart) for
    one :func:`adaptive_evaluate`, so each lattice level is one call over all objects. The
    same rays give the bounce light and, with ``with_sky``, the share of the world each
    sample sees; ``local`` (:class:`core.texels.final_gather.LocalRadiance`): near hits read the
    radiance at the hit. Returns per object ``(exact, values, open_sky, plan)`` in its own sample
    indices."""
    sizes = np.array([len(o[1]) for o in objects])
    start = np.concatenate([[0], np.cumsum(sizes)])
    pts = np.concatenate([o[1] for o in objects])
    nrm = np.concatenate([o[2] for o in objects])
    gnrm = np.concatenate([o[6] for o in objects])
    direct = np.concatenate([o[7] for o in objects])
    shift_x, shift_label, xy, label = 0, 0, [], []
    for o in objects:
        xy.append(o[3] + np.array([shift_x, 0]))
        label.append(o[4] + shift_label)
        shift_x += int(o[3][:, 0].max(initial=-1)) + 1 + 8
        shift_label += int(o[4].max(initial=-1)) + 1
    xy, label = np.concatenate(xy), np.concatenate(label)
    moved = np.concatenate([o[5] for o in objects])
    parts = []

    def indirect(idx):
        done = sum(len(q[0]) for q in parts)

        # (the adaptive evaluation gathers only part of the points exactly; it forecasts how
        # many before each call, round by round: the progress saturates on that count)
        def gather_check(f=None):
            if f is None:
                return check(None)
            return check(saturating_share(done + f * len(idx), forecast[0], GATHER_KNEE))

        cast0 = gatherer.rays_cast
        H, open_, se = gatherer.gather(
            pts[idx], nrm[idx], src, offset, settings.sky_rays, check=gather_check,
            local=local, error=np.pi * float(np.sum(world)) if with_sky else 0.0)
        sky = open_ if with_sky else None
        report.hierarchy["gather_points"] = report.hierarchy.get("gather_points", 0) + len(idx)
        report.rays["indirect"] += gatherer.rays_cast - cast0
        parts.append((np.asarray(idx), H, sky, se))
        if sky is not None:
            return H + np.pi * world[None, :] * sky[:, None]
        return H

    plan = []
    forecast = [float(len(pts))]

    def expect(n):
        forecast[0] = max(float(n), 1.0)

    field, st = adaptive_evaluate(xy, label, gnrm, moved, indirect,
                                  settings.interpolate_tolerance, settings.interpolate_levels,
                                  plan=plan, expect=expect, base=direct, plane_cos=SMOOTH_COS)
    for key, val in st.items():
        report.texels[key] = report.texels.get(key, 0) + val
    idx = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    values = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 3))
    sky = np.concatenate([p[2] for p in parts]) if parts and with_sky else None
    owner = np.searchsorted(start, idx, side="right") - 1
    if settings.footprint_spread > 0 and len(idx):
        se = np.concatenate([p[3] for p in parts])
        indirect_footprint(objects, start, idx, owner, xy, label, field, values, sky, se,
                            gatherer, src, offset, report, local)
    out = {}
    for i, o in enumerate(objects):
        mine = owner == i
        steps = []
        for step in plan:
            sel = (step[0] >= start[i]) & (step[0] < start[i + 1])
            if sel.any():  # (a fill's taps lie on its island, so in its object)
                steps.append((step[0][sel] - start[i], step[1][sel] - start[i],
                              step[2][sel]))
        out[o[0]] = (idx[mine] - start[i], values[mine],
                     sky[mine] if sky is not None else None, steps)
    return out


def _merge_records(parts, m, world_on):
    """One record (gather.regather) for all exactly gathered samples of an object."""
    if not parts:
        empty = {"F": np.zeros((0, m), np.float32), "point": np.zeros(0, np.int32),
                 "source": np.zeros(0, np.int32), "visible": np.zeros(0, bool),
                 "weight": np.ones(m)}
        return np.zeros(0, np.int64), empty, (np.zeros(0) if world_on else None)
    exact = np.concatenate([idx for idx, _ in parts])
    open_sky = np.concatenate([rec["open"] for _, rec in parts]) if world_on else None
    if "values" in parts[0][1]:  # the hierarchical gather: values for this radiosity only
        return exact, {"values": np.concatenate([rec["values"] for _, rec in parts])}, open_sky
    offsets = np.cumsum([0] + [len(idx) for idx, _ in parts])
    weight = parts[0][1]["weight"]
    merged = {
        "F": np.concatenate([rec["F"] for _, rec in parts]),
        "point": np.concatenate(
            [rec["point"] + o for (_, rec), o in zip(parts, offsets[:-1], strict=True)]
        ).astype(np.int32),
        "source": np.concatenate([rec["source"] for _, rec in parts]),
        "visible": np.concatenate([rec["visible"] for _, rec in parts]),
        "weight": weight,
    }
    with_local = [rec for _, rec in parts if "local_rays" in rec]
    if with_local:  # the near hits' light (final_gather.near_light; not every part has it)
        none = np.zeros(0, np.int32)
        merged["local_rays"] = with_local[0]["local_rays"]
        merged["local_point"] = np.concatenate(
            [rec.get("local_point", none) + o
             for (_, rec), o in zip(parts, offsets[:-1], strict=True)]).astype(np.int32)
        merged["local_patch"] = np.concatenate([rec.get("local_patch", none)
                                                for _, rec in parts])
        n_lights = [rec["local_lights"].shape[0] for _, rec in parts if "local_lights" in rec]
        if n_lights:  # (a part with no near hit has no lights' array: zero columns)
            merged["local_lights"] = np.concatenate(
                [rec.get("local_lights", np.zeros((n_lights[0], len(rec.get("local_patch", ()))),
                                                  np.float32)) for _, rec in parts], axis=1)
        if any("local_open" in rec for _, rec in parts):
            merged["local_open"] = np.concatenate(
                [rec.get("local_open", np.zeros(len(rec.get("local_patch", ())), np.float32))
                 for _, rec in parts])
    return exact, merged, open_sky


def _nbytes(geo: GeometryTerms) -> int:
    total = geo.F.nbytes + geo.light_patch.nbytes
    for ob in geo.objects.values():
        total += ob.direct.nbytes + ob.lights.nbytes
        total += sum(v.nbytes for v in ob.record.values() if isinstance(v, np.ndarray))
    return int(total)


def _patch_albedo(scene: Scene, patches, albedo: np.ndarray, threads: int = 1) -> np.ndarray:
    """The albedo each patch passes light on with: its mean texture colour (or its
    triangle's albedo), plus what ``Scene.passed_on`` adds to its triangle's albedo."""
    if scene.textures is None:
        rho = albedo[patches.tri]
    else:
        # bounces see each patch's mean texture colour
        patch_bary = barycentric(scene.triangles[patches.tri], patches.corners)
        rho = patch_mean(scene.textures, patches.tri, patch_bary, fallback=albedo,
                         threads=threads)
    if scene.passed_on is not None:
        extra = np.nan_to_num(scene.passed_on) - albedo
        rho = rho + extra[patches.tri]
    return np.clip(rho, 0.0, ALBEDO_MAX)


def _solve(scene, settings, geo, albedo, emission, report, x0=None, check=None):
    """The patch radiosity for this scene's lights, emission and albedo; returns (B, rho, E).
    ``x0``: a starting radiosity (the solution before the links were refined again);
    ``check``: progress inside the solve (:func:`core.transport.solve.solve`)."""
    patches = geo.patches
    rho = _patch_albedo(scene, patches, albedo, settings.threads)
    E = np.pi * emission[patches.tri]
    # the ray transport takes the emitters' light on the patches from their own gather
    # (geo.emitter_light) and solves for the reflected radiosity alone
    E_total = E.copy() if geo.emitter_light is None else rho * geo.emitter_light
    if len(scene.lights):
        E_total += rho * (geo.light_patch.T @ scene.lights.color)
    world = np.clip(np.nan_to_num(scene.world_color), 0.0, None)
    if geo.escape is not None:
        E_total += rho * (np.pi * world)[None, :] * geo.escape[:, None]
    # A patch cannot gather more than its hemisphere, but its row of F can say so: a link
    # gives all of its receiver the same irradiance, so a patch at the edge of its receiver
    # nodes is credited with more (row sums up to 1.14 measured on the hall), and a partly
    # hidden patch's row is divided by its visible share (dense and hierarchical). Reflecting
    # more than it receives would make the system indefinite (CG would not converge): such
    # patches reflect at most 0.999 of what their rows allow.
    rows = geo.F.sum(axis=1)
    cap = np.divide(0.999, rows, out=np.ones_like(rows), where=rows > 0)
    rho_solve = np.minimum(rho, cap[:, None])
    capped = int((rho_solve < rho).any(axis=1).sum())
    sol = solve(geo.F, geo.area, rho_solve, E_total, settings.tolerance, settings.max_iterations,
                x0=x0, check=check)
    report.solver = {
        "albedo_capped": capped,
        "method": sol.method,
        "iterations": sol.iterations,
        "residual": sol.residual,
        "tolerance": settings.tolerance,
        "converged": sol.converged,
    }
    if not sol.converged:
        report.warnings.append(
            f"solver stopped at {sol.iterations} iterations with residual {sol.residual:.2e}"
        )
    report.energy = energy_balance(geo.F, geo.area, rho_solve, E_total, sol.radiosity)
    if geo.emitter_light is not None:
        return sol.radiosity + E, rho, E
    return sol.radiosity, rho, E


def shade(
    scene: Scene,
    settings: BakeSettings,
    valid: np.ndarray,
    geo: GeometryTerms,
    report: BakeReport,
    progress=None,
    solved: np.ndarray | None = None,
) -> BakeResult:
    """Images from geometry terms and this scene's light values: no ray is cast.

    ``solved``: the patch radiosity :func:`geometry` already solved for these very lights
    (``report.solver`` and ``report.energy`` hold that solve); otherwise solved here."""
    progress = progress or Progress()
    albedo = np.clip(np.nan_to_num(scene.albedo, nan=0.0), 0.0, ALBEDO_MAX)
    emission = np.where(np.isfinite(scene.emission), np.maximum(scene.emission, 0.0), 0.0)
    world = np.clip(np.nan_to_num(scene.world_color), 0.0, None)
    if solved is None:
        with _stage(report, "solve"):
            B, rho, E = _solve(scene, settings, geo, albedo, emission, report)
    else:
        B, E, rho = solved, np.pi * emission[geo.patches.tri], None
    reflected = B - E  # radiosity from reflection alone; the texel gather adds emission exactly
    group_exitance = np.pi * emission[geo.emitter_tri]  # (G, 3)
    images: dict[int, np.ndarray] = {}
    hidden_maps: dict[int, np.ndarray] = {}
    emitting_maps: dict[int, np.ndarray] = {}
    # (each object's part of the stage's progress by its texels; its albedo filter reports
    # inside it)
    order = sorted(geo.objects.items())
    sizes = np.array([ob.w * ob.h for _, ob in order], dtype=np.float64)
    ends = np.cumsum(sizes) / max(float(sizes.sum()), 1.0)
    for count, (oi, ob) in enumerate(order):
        info = scene.objects[oi]
        w, h, samples, tri = ob.w, ob.h, ob.samples, ob.tri
        span = Span(progress, "texels", 0.9 + 0.1 * (ends[count] - sizes[count] / max(
            float(sizes.sum()), 1.0)), 0.9 + 0.1 * ends[count])
        with _stage(report, "texels"):
            direct, lights_unit = ob.direct, ob.lights
            if len(ob.sub_parent):
                # footprint-filtered direct light on shadow-edge and contact texels
                k = len(FOOTPRINT_OFFSETS)
                flagged = ob.sub_parent[::k]
                direct = direct.copy()
                direct[flagged] = FOOTPRINT_CENTRE * direct[flagged] + np.einsum(
                    "k,fkg->fg", FOOTPRINT_WEIGHTS, ob.sub_direct.reshape(len(flagged), k, -1)
                )
                lights_unit = lights_unit.copy()
                lights_unit[:, flagged] = FOOTPRINT_CENTRE * lights_unit[:, flagged] + np.einsum(
                    "k,lfk->lf", FOOTPRINT_WEIGHTS,
                    ob.sub_lights.reshape(len(lights_unit), len(flagged), k),
                )
            H_dir = direct @ group_exitance if len(group_exitance) else 0.0
            H_light = lights_unit.T @ scene.lights.color if len(scene.lights) else 0.0
            vals = np.zeros((len(ob.visible), 3))
            if len(ob.exact):
                if "values" in ob.record:  # hierarchical: gathered for this radiosity
                    exact_vals = ob.record["values"]
                else:
                    exact_vals = regather(ob.record, reflected)
                    if len(ob.record.get("local_patch", ())):
                        if rho is None:
                            rho = _patch_albedo(scene, geo.patches, albedo, settings.threads)
                        exact_vals = np.maximum(exact_vals + near_correction(
                            ob.record, rho, geo.light_patch,
                            scene.lights.color if len(scene.lights) else None, geo.escape,
                            world), 0.0)
                if ob.open_sky is not None:
                    exact_vals = exact_vals + np.pi * world[None, :] * ob.open_sky[:, None]
                vals[ob.exact] = exact_vals
            replay(ob.plan, vals)
            H_ind = np.zeros((len(tri), 3))
            H_ind[ob.visible] = vals
            H = H_dir + H_light + H_ind
            if settings.mode == "radiance":
                alb = albedo[tri]
                if scene.textures is not None:
                    # the texture's mean over each lightmap texel's footprint, around the
                    # texel's centre as in Cycles (not the sample pulled inside for the light)
                    alb = np.clip(
                        texel_mean(scene.textures, tri, samples.bary, scene.uvs[tri], (w, h),
                                   albedo, threads=settings.threads,
                                   check=span.part(0.0, 0.8)),
                        0.0,
                        ALBEDO_MAX,
                    )
                rgb = emission[tri] + alb * H / np.pi
            else:
                rgb = H / np.pi
            img = np.zeros((h, w, 4), dtype=np.float64)
            flat = img.reshape(-1, 4)
            flat[samples.pixel, :3] = rgb
            flat[samples.pixel, 3] = 1.0
            emitting = np.zeros(h * w, dtype=bool)
            emitting[samples.pixel] = (emission[tri] > 0).any(axis=1)
            emitting_maps[oi] = emitting.reshape(h, w)
            labels = np.full(h * w, -1, dtype=np.int64)
            labels[samples.pixel] = ob.island
            known = samples.coverage
            if settings.fix_hidden:
                # texels inside other geometry take their visible neighbours' values; a
                # chart with none (a box's bottom on a floor, a face flush against a wall)
                # stays black, as Cycles bakes it, padding and all
                if ob.hidden.any():
                    seen = np.unique(ob.island[~ob.hidden])
                    unseen = ob.hidden & ~np.isin(ob.island, seen)
                    flat[samples.pixel[unseen], :3] = 0.0
                    known = known.copy().reshape(-1)
                    known[samples.pixel[ob.hidden & ~unseen]] = False
                    known = known.reshape(h, w)
                report.hidden_texels[info.name] = int(ob.hidden.sum())
                hidden_map = np.zeros(h * w, dtype=bool)
                hidden_map[samples.pixel[ob.hidden]] = True
                hidden_maps[oi] = hidden_map.reshape(h, w)
            img[..., :3] = dilate(
                img[..., :3], known, settings.padding + HIDDEN_FILL, labels.reshape(h, w)
            )
        with _stage(report, "seams"):
            if ob.seams is not None:
                img[..., :3], st = stitch(img[..., :3], samples.coverage, *ob.seams)
                report.seams[info.name] = st
            images[oi] = img.astype(np.float32)
        span(1.0)
    return BakeResult(
        images=images,
        report=report,
        hidden=hidden_maps,
        emitting=emitting_maps,
        object_names=[o.name for o in scene.objects],
    )
