"""The patch stages of a bake, in order: patches and their refinement, the dense form factors
(the transports themselves: :mod:`core.pipeline.transports`), where each patch's light is
evaluated (its visible points), the lights' and emitters' first bounce on the patches and
the world they see."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.patches import THREE_POINT_RULE, make_patches, refine_patches
from ..geometry.sampling import point_in_triangles
from ..geometry.sequences import r_sequence
from ..model.progress import Remapped, Span
from ..model.progress_model import REFINE_GROWTH, VALIDATE_SHARE, hier_progress
from ..sources.lights import light_irradiance
from ..transport.formfactor import patch_factor_matrix
from ..transport.gather import row_sums
from ..transport.memory import check_memory, large_solver
from ..transport.visibility import visibility_matrix
from .context import Context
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
from .terms import emitter_groups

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
# the nominal fraction the large path's transport (links) starts from; its patch set-up
# (hidden patches, their lights, the ray scenes) reports between 0.05 and it (fourteenth
# session: the set-up took 40 % of the links' share on truck_town and zdm2, 4.2 s against
# 5.7 s and 8.7 s against 12.5 s; at 0.06 the fraction stood still through it)
HIER_LINKS_FROM = 0.2


@dataclass
class Patches:
    """The refined patches and what the transport is chosen by: ``large`` (past the dense
    path's memory budget: :func:`core.pipeline.transports.choose_transport`), ``texel_area``
    (each triangle's texel area in scene units) and ``finest`` (the least of those baked)."""

    patches: object
    large: bool
    texel_area: np.ndarray
    finest: float


@dataclass
class EvalPoints:
    """Where each patch's first-bounce light is evaluated: its 3 rule points, or the visible
    ones of a denser set for patches partly inside other geometry (``pts``, ``nrm``, ``owner``
    and ``weight`` per point), their centres likewise, and each patch's visible area."""

    pts: np.ndarray
    nrm: np.ndarray
    owner: np.ndarray
    weight: np.ndarray
    centre_pts: np.ndarray
    centre_nrm: np.ndarray
    centre_owner: np.ndarray
    area: np.ndarray


@dataclass
class Emitters:
    """Emitter groups (emitting triangles of one exitance), the direct gathers' channels:
    ``patches`` (emitting patch indices) and their ``group``, one triangle per group
    (``tri``), each group's luminance ``lum``, the gathers' source weights ``src`` and
    ``parents`` (emitting triangles whole where they are many, core.transport.source_cut)."""

    patches: np.ndarray
    group: np.ndarray
    n_groups: int
    tri: np.ndarray
    lum: np.ndarray
    src: np.ndarray
    parents: tuple


@dataclass
class Transport:
    """The patches' transport: ``F`` (dense factors or an operator), the hierarchical
    ``builder`` and ``tree``, the ray ``gatherer`` (the large path's final gather too), what
    each patch sees of the world (``open_share``) and the emitters' light on the patches as
    the texels get it, per emitter group at unit luminance (``emitter_unit``, the ray
    transport)."""

    F: object = None
    builder: object = None
    tree: object = None
    gatherer: object = None
    open_share: np.ndarray | None = None
    emitter_unit: np.ndarray | None = None
    allowance: np.ndarray | None = None  # (m,) the hierarchical links' error allowance


def make_initial_patches(ctx: Context):
    """The patches of the valid triangles; refuses a scene over the memory budget before its
    refinement. Returns ``(patches, large, patch_share)``."""
    scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
    with report.stage("patches"):
        size = settings.patch_size if settings.patch_size else settings.patch_size_rel * ctx.diag
        patches = make_patches(scene.triangles, ctx.albedo, ctx.emission, size, valid=ctx.valid)
        # refinement only adds patches: a scene already over the budget is refused before it
        large = check_memory(len(patches), settings, report)
        patch_share = None
        if large and isinstance(progress, Remapped):
            # (the patch stage's share of the progress by its expected time)
            patch_share = hier_progress(progress, int(REFINE_GROWTH * len(patches)), scene,
                                        large_solver(settings), refine=len(patches),
                                        spent=sum(report.timings.values()), settings=settings)
    return patches, large, patch_share


def refine_stage(ctx: Context, patches):
    """Split the patches whose direct light varies, level by level (the ``refine`` stage).

    Patches of at most a texel of their object (of REFINE_MIN_TEXELS finest texels after
    REFINE_FINE_LEVELS levels) are not split: the texel gather resolves their direct light
    itself (the refinement sharpens the indirect sources; in a large scene of small
    triangles it would cost more than the bake). Level 0 probes every other patch, each
    later level only the children of the patches it split (the others were found even), so
    a large patch across a shadow is followed down to that size in a few cheap levels.
    Returns ``(patches, texel_area)`` (each triangle's texel area)."""
    scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
    with report.stage("refine"):
        texel_area = triangle_texel_area(scene, ctx.valid)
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
            looks = look_probes(patches, candidates, ctx.offset, probe_area[patches.tri],
                                settings.threads, back=ctx.back_mask[patches.tri])
            looked[looks[1]] = True
            if level >= settings.refine_levels:
                candidates &= looked
                if not candidates.any():
                    break
            # level L's probes take half the remaining progress range (most work is level 0)
            lo = VALIDATE_SHARE + (0.05 - VALIDATE_SHARE) * (1 - 0.5**level)
            hi = VALIDATE_SHARE + (0.05 - VALIDATE_SHARE) * (1 - 0.5 ** (level + 1))
            split = varying_patches(
                patches, scene.lights, ctx.world, ctx.tracer, ctx.offset, ctx.diag, settings,
                ctx.rng, candidates=candidates, probe_area=probe_area[patches.tri],
                looks=looks, triangles=scene.triangles, check=Span(progress, "patches", lo, hi),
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
    return patches, texel_area


def patch_stage(ctx: Context) -> Patches:
    """The patches, refined, and the transport their count chooses."""
    scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
    patches, _, patch_share = make_initial_patches(ctx)
    patches, texel_area = refine_stage(ctx, patches)
    with report.stage("patches"):
        m = len(patches)
        report.patches = m
        large = check_memory(m, settings, report)
    if large and isinstance(progress, Remapped):
        hier_progress(progress, m, scene, large_solver(settings), first=patch_share,
                      settings=settings)
    progress.check("rays", 0.05)
    baked = texel_area[texel_area > 0]
    return Patches(patches=patches, large=large, texel_area=texel_area,
                   finest=float(baked.min()) if len(baked) else 0.0)


def dense_factors(ctx: Context, patches):
    """The dense path's form factors, times their visibility (``form_factors`` and
    ``visibility`` stages)."""
    settings, report, progress, tracer = ctx.settings, ctx.report, ctx.progress, ctx.tracer
    m = len(patches)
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
            patches.corners, mask, tracer, settings.visibility_rays, ctx.rng, ctx.offset,
            stats=vstats, check=lambda f: progress.check("visibility", 0.2 + 0.3 * f),
        )
        F *= V
        del V, mask
        report.rays["visibility"] = int(tracer.rays_cast - rays_before)
        report.skipped.update(
            pairs=m * (m - 1) // 2,
            pairs_facing_away=m * (m - 1) // 2 - vstats.get("pairs", 0),
            pairs_one_pass=vstats.get("pairs", 0) - vstats.get("mixed", 0),
        )
    progress.check("solve", 0.5)
    return F


def evaluation_points(ctx: Context, patches, large: bool, F=None) -> EvalPoints:
    """Where each patch's light is evaluated (the ``hidden_patches`` stage).

    A patch partly inside other geometry (a floor patch reaching under a block) should carry
    the radiosity of its visible part: its irradiance is averaged over that part only (rows
    of a dense ``F`` divided by ``f``, in place) and its visible area counted (A f), which
    keeps A F symmetric. Patches with a hidden rule point are probed at HIDDEN_PROBES points:
    3 points miss a visible sliver (f = 0) and would leave it black next to the contact."""
    report, progress = ctx.report, ctx.progress
    m = len(patches)
    q = len(THREE_POINT_RULE)
    qp = np.einsum("qb,mbx->mqx", THREE_POINT_RULE, patches.corners).reshape(-1, 3)
    qn = np.repeat(patches.normal, q, axis=0)
    ev = EvalPoints(pts=qp, nrm=qn, owner=np.repeat(np.arange(m), q),
                    weight=np.full(m * q, 1.0 / q), centre_pts=patches.centroid,
                    centre_nrm=patches.normal, centre_owner=np.arange(m), area=patches.area)
    with report.stage("hidden_patches"):
        if not ctx.settings.fix_hidden:
            return ev

        # (progress in the large path's patch set-up; the dense path reported its solve)
        def setup(lo, hi):
            return Span(progress, "rays", lo, hi) if large else (lambda f=None: None)

        seen = ~ctx.hidden_points(qp, qn, setup(0.05, 0.14)).reshape(m, q)
        f = seen.mean(axis=1)
        suspect = np.flatnonzero(~seen.all(axis=1))
        if len(suspect):
            k = HIDDEN_PROBES
            uv = np.tile((r_sequence(k, 2) + 0.5) % 1.0, (len(suspect), 1))
            probe = point_in_triangles(np.repeat(patches.corners[suspect], k, axis=0), uv)
            probe_n = np.repeat(patches.normal[suspect], k, axis=0)
            vis = ~ctx.hidden_points(probe, probe_n, setup(0.14, 0.15))
            f[suspect] = vis.reshape(-1, k).mean(axis=1)
            owner = np.repeat(suspect, k)
            # evaluation points: rule points of whole patches, visible probes of the rest
            whole = ~np.isin(np.arange(m), suspect)
            keep_rule = np.repeat(whole, q)
            ev.pts = np.concatenate([qp[keep_rule], probe[vis]])
            ev.nrm = np.concatenate([qn[keep_rule], probe_n[vis]])
            ev.owner = np.concatenate([ev.owner[keep_rule], owner[vis]])
            ev.centre_pts = np.concatenate([patches.centroid[whole], probe[vis]])
            ev.centre_nrm = np.concatenate([patches.normal[whole], probe_n[vis]])
            ev.centre_owner = np.concatenate([np.flatnonzero(whole), owner[vis]])
            ev.weight = 1.0 / np.maximum(np.bincount(ev.owner, minlength=m), 1)[ev.owner]
            report.patches_probed = int(len(suspect))
        partial = (f > 0) & (f < 1)
        if F is not None:
            # (the hierarchical operator keeps A F as it is: only the area changes)
            F[partial] /= f[partial, None]
        ev.area = np.where(partial, ev.area * f, ev.area)
        report.patches_partly_hidden = int(partial.sum())
    return ev


def lights_on_patches(ctx: Context, ev: EvalPoints, m: int) -> np.ndarray:
    """(lights, m): the first bounce of the Blender lights, each patch's mean irradiance over
    its visible evaluation points, per light at unit colour (``lights_patches`` stage)."""
    scene = ctx.scene
    with ctx.report.stage("lights_patches"):
        light_patch = np.zeros((len(scene.lights), m))
        if len(scene.lights):
            unit, st = light_irradiance(
                ev.pts, ev.nrm, scene.lights, ctx.tracer, ctx.offset, 4.0 * ctx.diag,
                ctx.settings.patch_light_rays, ctx.rng, per_light=True,
            )
            light_patch = row_sums(ev.owner, (unit * ev.weight[None, :]).T, m).T
            ctx.report.rays["lights_patches"] = st["rays"]
    return light_patch


def emitter_channels(ctx: Context, patches) -> Emitters:
    """The emitter groups, each weighted by its luminance for importance sampling."""
    groups = emitter_groups(ctx.emission, ctx.valid)
    emitters = np.flatnonzero(groups[patches.tri] >= 0)
    group = groups[patches.tri[emitters]]
    n_groups = int(groups.max(initial=-1)) + 1
    tri = np.array([np.flatnonzero(groups == g)[0] for g in range(n_groups)], dtype=np.int64)
    lum = np.pi * ctx.emission[tri].mean(axis=1) if n_groups else np.zeros(0)
    src = np.zeros((len(emitters), n_groups))
    src[np.arange(len(emitters)), group] = lum[group]
    return Emitters(patches=emitters, group=group, n_groups=n_groups, tri=tri, lum=lum,
                    src=src, parents=(patches.tri[emitters], ctx.scene.triangles))


def world_on_patches(ctx: Context, ev: EvalPoints, tr: Transport, m: int):
    """(m,) what each patch sees of the world, or None without one (``world_patches``)."""
    with ctx.report.stage("world_patches"):
        if ctx.world_on and tr.open_share is not None:
            return tr.open_share
        if ctx.world_on:
            # the world lights what each patch sees of it: the share of its stratified rays
            # that hit nothing (not ``1 - sum_j F_ij``: the links' row sums carry their own
            # error, and a cluster's projected-area table overstates tilted normals)
            return ctx.open_share(ev.centre_pts, ev.centre_nrm, ev.centre_owner, m,
                                  PATCH_SKY_RAYS)
    return None
