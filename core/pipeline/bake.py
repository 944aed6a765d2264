"""The bake pipeline: scene -> patches -> form factors -> solve -> texels -> images + report."""

from __future__ import annotations

import time

import numpy as np

from ..geometry.hidden import HIDDEN_REACH, backface_fraction, hidden_samples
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
from ..model.parallel import block_rngs, ordered_map, progress_parts
from ..model.progress_model import REFINE_GROWTH, VALIDATE_SHARE, hier_progress, texel_layout
from ..model.types import (
    ALBEDO_MAX,
    BakeReport,
    BakeResult,
    BakeSettings,
    Progress,
    Remapped,
    Scene,
    Span,
)
from ..sources.back_sides import back_emitter_mask, has_back_side, with_back_sides
from ..sources.lights import light_irradiance
from ..texels.adaptive import adaptive_evaluate
from ..texels.batching import (
    CAST_BLOCK,
    batches,
    light_shaft_caps,
    object_clusters,
    source_clusters,
)
from ..texels.coincident import COINCIDENT_DISTANCE, coincident_samples
from ..texels.final_gather import NEAR_HIT, LocalRadiance, RayGatherer, near_light
from ..texels.footprint import (
    FOOTPRINT_OFFSETS,
    FOOTPRINT_RAY_SHARE,
    FOOTPRINT_SHARE_RATIO,
    footprint_bary,
    varying_texels,
)
from ..texels.raster import rasterize
from ..texels.samples import fold_centres, pull_inside, samples_lift, shading_normals
from ..texels.seams import SMOOTH_COS, seam_edges
from ..transport.formfactor import patch_factor_matrix, visibility_matrix
from ..transport.gather import (
    DIRECT_NEAR,
    far_from_sources,
    gather_irradiance,
    point_in_triangles,
    row_sums,
)
from ..transport.hierarchy import build_tree
from ..transport.hr import LinkSettings, build_operator, h_reference, link_allowance
from ..transport.memory import HIER_BYTES_PER_PATCH, check_memory, large_solver, memory_budget
from ..transport.ray_transport import ray_operator
from .cache import geometry_key
from .refine import (
    LOOK_EMITTER_SPLIT,
    LOOK_LEVELS,
    REFINE_FINE_LEVELS,
    REFINE_MIN_TEXELS,
    REFINE_PROBE_TEXELS,
    look_probes,
    triangle_texel_area,
    varying_patches,
)
from .shade import patch_albedo, shade, solve_patches
from .terms import GeometryTerms, ObjectTerms, ObjectTexels, emitter_groups, terms_nbytes
from .texel_gather import hier_indirect, merge_records, share_of
from .validate import check_inputs, coincident_faces

# sky rays per centre point of a patch (its own open share; the texels take ``sky_rays``):
# 64 stratified rays are 2.4 % RMSE on truck_town, and a patch's light is averaged again by
# the texels that gather it
PATCH_SKY_RAYS = 64
# the ray transport (core.transport.ray_transport): rays per evaluation point of a patch (3
# points a whole patch)
PATCH_GATHER_RAYS = 32
# hierarchical links: nodes of at most this many texels of the finest lightmap are not split
# (Hanrahan's A_eps; the texel gather takes every texel's light from the patches itself)
LINK_MIN_TEXELS = 1.0
HIDDEN_PROBES = 16  # probe points of patches with a hidden rule point
SHAFT_LEAF = 16  # texels per shaft-culling cluster
HIDDEN_BATCH = 1 << 15  # texel points per block of the hidden test (settings.threads at once)
# texel samples pulled inside their triangle (pull_inside) by at most this many texels are
# interpolated like those at their texel's centre (the indirect light hardly varies over it;
# truck_town's terrain, triangles of a texel or less with creases between, pulled most of its
# texels and evaluated them all exactly); those pulled farther (slivers, sampled at their
# centroid) and border texels are evaluated exactly
FILL_SHIFT = 0.5
# the nominal fraction the large path's transport (links) starts from; its patch set-up
# (hidden patches, their lights, the ray scenes) reports between 0.05 and it (fourteenth
# session: the set-up took 40 % of the links' share on truck_town and zdm2, 4.2 s against
# 5.7 s and 8.7 s against 12.5 s; at 0.06 the fraction stood still through it)
HIER_LINKS_FROM = 0.2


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
    with report.stage("validate"):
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
        with report.stage("cache"):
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
    with report.stage("validate"):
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

    with report.stage("ray_setup"):
        # the back sides of emitters lie on their front sides: they emit, but the front
        # triangles already block every ray that would reach them
        back_mask = back_emitter_mask(scene)
        occluding = valid & ~back_mask
        tracer = make_tracer(scene.triangles[occluding], threads=settings.threads)
        tracer.two_sided = has_back_side(scene.triangles[occluding], scene.triangles[back_mask])
    world = np.clip(np.nan_to_num(scene.world_color), 0.0, None)
    world_on = bool((world > 0).any())

    with report.stage("patches"):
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
    with report.stage("refine"):
        # patches of at most a texel of their object (of REFINE_MIN_TEXELS finest texels after
        # REFINE_FINE_LEVELS levels) are not split: the texel gather resolves their direct
        # light itself (the refinement sharpens the indirect sources; in a large scene of
        # small triangles it would cost more than the bake).
        # Level 0 probes every other patch, each later level only the children of the patches
        # it split (the others were found even), so a large patch across a shadow is followed
        # down to that size in a few cheap levels.
        texel_area = triangle_texel_area(scene, valid)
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
            looks = look_probes(patches, candidates, offset, probe_area[patches.tri],
                                 settings.threads, back=back_mask[patches.tri])
            looked[looks[1]] = True
            if level >= settings.refine_levels:
                candidates &= looked
                if not candidates.any():
                    break
            # level L's probes take half the remaining progress range (most work is level 0)
            split = varying_patches(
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
    with report.stage("patches"):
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
        with report.stage("tree"):
            tree = build_tree(patches.corners, patches.normal, patches.area, planes[patches.tri])

    if not hier:
        with report.stage("form_factors"):
            F = patch_factor_matrix(
                patches.corners, receiver_points=settings.receiver_points,
                threads=settings.threads,
                check=lambda f: progress.check("rays", 0.05 + 0.15 * f),
            )
        progress.check("visibility", 0.2)

        with report.stage("visibility"):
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
    with report.stage("hidden_patches"):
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
    with report.stage("lights_patches"):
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
        with report.stage("links"):
            # the patches' transport from stratified rays from their evaluation points
            rays_before = gatherer.rays_cast
            F, open_share = ray_operator(gatherer, ev_pts, ev_nrm, ev_owner, ev_w, area, offset,
                                         PATCH_GATHER_RAYS, rng,
                                         check=Span(progress, "links", HIER_LINKS_FROM, 0.35))
            report.rays["links"] = int(gatherer.rays_cast - rays_before)
            report.hierarchy.update(entries=int(F.K.nnz))
        if n_groups:
            with report.stage("emitters_patches"):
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
        with report.stage("links"):
            rays_before = tracer.rays_cast
            rho_p = patch_albedo(scene, patches, albedo, settings.threads)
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
    with report.stage("world_patches"):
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
    with report.stage("solve"):
        B_first, rho_first, _ = solve_patches(scene, settings, geo, albedo, emission, report,
                                       check=Span(progress, "solve", 0.45 if hier else 0.5,
                                                  0.5 if hier else 0.58))
    if links:
        with report.stage("links"):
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
            with report.stage("solve"):
                B_first = solve_patches(scene, settings, geo, albedo, emission, report, B_first,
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
    with report.stage("raster"):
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
            objs.append(ObjectTexels(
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
    with report.stage("direct"):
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
        with report.stage("hidden_texels"):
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
    with report.stage("lights"):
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

    with report.stage("indirect"):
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
                    check=share_of(tcheck, sum(len(q[0]) for q in parts), len(k),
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
            o.exact, o.record, o.open_sky = merge_records(parts, m, world_on)
            tcheck(1.0)
    k_sub = len(FOOTPRINT_OFFSETS)
    for o in objs:
        o.sub_parent = np.zeros(0, dtype=np.int64)
        o.sub_direct = np.zeros((0, n_groups))
        o.sub_lights = np.zeros((len(scene.lights), 0))
    if settings.footprint_spread > 0:
        with report.stage("footprint"):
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
        with report.stage("seams"):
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
        geo.objects[o.oi] = ObjectTerms(
            w=o.w, h=o.h, tris=tris, samples=o.samples, tri=o.tri, bary=o.bary,
            island=o.island, hidden=o.hidden, direct=o.direct, lights=o.lights,
            visible=o.visible, exact=o.exact, record=o.record, open_sky=o.open_sky,
            plan=o.plan, seams=seams, sub_parent=o.sub_parent, sub_direct=o.sub_direct,
            sub_lights=o.sub_lights,
        )
        texel_span["terms"]((count + 1) / max(1, len(objs)))
    del objs
    if hier_in:
        with report.stage("indirect"):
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
            per_object = hier_indirect(hier_in, gatherer, src, offset, settings, report,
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
    geo.nbytes = terms_nbytes(geo)
    geo.reusable = not hier
    return geo


