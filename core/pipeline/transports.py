"""The patches' transport, one class per kind: the dense form factors with their
visibility (:class:`DenseTransport`), the ray transport (:class:`RayTransport`) and the
hierarchical links (:class:`LinkTransport`). Each builds its transport, the patches'
evaluation points and the lights' and emitters' first bounce on them (:meth:`build`), and
solves (:meth:`solve`: the links refine again with the solved radiosity); the pipeline calls
these two whatever the kind (:func:`choose_transport`)."""

from __future__ import annotations

import numpy as np

from ..model.numeric import TINY
from ..model.progress import Span
from ..transport.gather import DIRECT_NEAR, gather_irradiance, row_sums
from ..transport.hierarchy import build_tree
from ..transport.hr import LinkSettings, build_operator, h_reference, link_allowance
from ..transport.memory import HIER_BYTES_PER_PATCH, large_solver, memory_budget
from ..transport.ray_transport import ray_operator
from .context import Context
from .patch_stages import (
    HIER_LINKS_FROM,
    LINK_MIN_TEXELS,
    PATCH_GATHER_RAYS,
    PATCH_SKY_RAYS,
    Emitters,
    EvalPoints,
    Patches,
    Transport,
    dense_factors,
    emitter_channels,
    evaluation_points,
    lights_on_patches,
)
from .shade import patch_albedo, solve_patches
from .terms import GeometryTerms


class DenseTransport:
    """Form factors between every pair of patches, with their visibility (small scenes)."""

    large = False  # (the texels gather per object, into every patch by analytic factors)
    solve_span = (0.5, 0.58)  # the solve's part of the progress

    def build(self, ctx: Context, pa: Patches):
        """``(tr, ev, light_patch, em)``: the transport, the patches' evaluation points, the
        lights' first bounce on them and the emitter groups."""
        tr = Transport(F=dense_factors(ctx, pa.patches))
        ev = evaluation_points(ctx, pa.patches, self.large, tr.F)
        light_patch = lights_on_patches(ctx, ev, len(pa.patches))
        return tr, ev, light_patch, emitter_channels(ctx, pa.patches)

    def solve(self, ctx: Context, pa: Patches, geo: GeometryTerms, ev: EvalPoints,
              tr: Transport):
        """The patch solve: ``(B, rho)``; sets ``geo.solved``."""
        scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
        lo, hi = self.solve_span
        progress.check("solve", lo)
        with report.stage("solve"):
            B, rho, _ = solve_patches(scene, settings, geo, ctx.albedo, ctx.emission, report,
                                      check=Span(progress, "solve", lo, hi))
        B = self.refine_solved(ctx, pa, geo, ev, tr, B)
        geo.solved = (B, rho)
        progress.check("texels", 0.6)
        return B, rho

    def refine_solved(self, ctx, pa, geo, ev, tr, B):
        """The radiosity after the transport's own refinement with the solved ``B``."""
        return B


class RayTransport(DenseTransport):
    """Stratified rays from each patch's evaluation points into the patches
    (:mod:`core.transport.ray_transport`): the large path's default."""

    large = True  # (the texels gather all objects at once, by rays into the patches)
    solve_span = (0.45, 0.5)

    def build(self, ctx: Context, pa: Patches):
        tr = self.tree(ctx, pa)
        patches = pa.patches
        ev = evaluation_points(ctx, patches, self.large, tr.F)
        # (the large path's transport starts at HIER_LINKS_FROM: its patch set-up moves the
        # fraction before it; seconds on a real scene)
        ctx.progress.check("rays", 0.15)
        light_patch = lights_on_patches(ctx, ev, len(patches))
        em = emitter_channels(ctx, patches)
        ctx.progress.check("rays", 0.18)
        tr.gatherer = ctx.ray_gatherer(patches)
        self.links(ctx, pa, ev, light_patch, em, tr)
        return tr, ev, light_patch, em

    def tree(self, ctx: Context, pa: Patches) -> Transport:
        return Transport()

    def links(self, ctx, pa, ev, light_patch, em, tr) -> None:
        ray_transport_stage(ctx, pa.patches, ev, em, tr)


class LinkTransport(RayTransport):
    """Hierarchical links between the nodes of a cluster tree of the patches, refined to
    each patch's error allowance (:mod:`core.transport.hr`), and again with the solved
    radiosity (Hanrahan's iteration)."""

    def tree(self, ctx: Context, pa: Patches) -> Transport:
        patches = pa.patches
        with ctx.report.stage("tree"):
            return Transport(tree=build_tree(patches.corners, patches.normal, patches.area,
                                             ctx.planes[patches.tri]))

    def links(self, ctx, pa, ev, light_patch, em, tr) -> None:
        hierarchical_links(ctx, pa, ev, light_patch, tr)

    def refine_solved(self, ctx, pa, geo, ev, tr, B):
        """Links whose error fails with the solved radiosity are refined, then the solve is
        repeated (sets ``geo.F`` anew)."""
        scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
        builder = tr.builder
        with report.stage("links"):
            rays_before = ctx.tracer.rays_cast
            lum_b = B.sum(axis=1)
            resplit = builder.resplit(builder.tables(lum_b),
                                      h_reference(pa.patches.area, lum_b),
                                      check=Span(progress, "links", 0.5, 0.56))
            report.rays["links"] += int(ctx.tracer.rays_cast - rays_before)
        if resplit:
            geo.F = builder.operator(ev.area, check=Span(progress, "links", 0.56, 0.58))
            progress.check("solve", 0.58)
            with report.stage("solve"):
                B = solve_patches(scene, settings, geo, ctx.albedo, ctx.emission, report, B,
                                  check=Span(progress, "solve", 0.58, 0.6))[0]
        report.hierarchy.update(geo.F.stats, nodes=len(tr.tree), resplit=int(resplit))
        report.memory["link_bytes"] = int(geo.F.nbytes)
        return B


def choose_transport(pa: Patches, settings):
    """The transport of the patches ``pa`` (the dense path while its factors fit the memory
    budget, :func:`core.transport.memory.check_memory`; past it the settings' large solver)."""
    if not pa.large:
        return DenseTransport()
    return LinkTransport() if large_solver(settings) == "hierarchical" else RayTransport()


def ray_transport_stage(ctx: Context, patches, ev: EvalPoints, em: Emitters,
                        tr: Transport) -> None:
    """The patches' transport from stratified rays from their evaluation points (``links``),
    and the emitters' light on the patches as the texels get it (``emitters_patches``:
    shadow rays towards sampled emitter points, contour integrals near them; a small lamp is
    met by too few of the transport's rays: the Cornell box's ceiling light 2.8 % off Cycles
    through them, against 1.6 % for the dense bake). Fills ``tr``."""
    report, progress, settings = ctx.report, ctx.progress, ctx.settings
    m = len(patches)
    with report.stage("links"):
        rays_before = tr.gatherer.rays_cast
        tr.F, tr.open_share = ray_operator(
            tr.gatherer, ev.pts, ev.nrm, ev.owner, ev.weight, ev.area, ctx.offset,
            PATCH_GATHER_RAYS, ctx.rng, check=Span(progress, "links", HIER_LINKS_FROM, 0.35))
        report.rays["links"] = int(tr.gatherer.rays_cast - rays_before)
        report.hierarchy.update(entries=int(tr.F.K.nnz))
    if not em.n_groups:
        return
    with report.stage("emitters_patches"):
        rays_before = ctx.tracer.rays_cast
        H, _ = gather_irradiance(ev.pts, ev.nrm, patches.corners[em.patches], em.src,
                                 ctx.tracer, ctx.offset, settings.patch_light_rays, ctx.rng,
                                 near=DIRECT_NEAR, check=Span(progress, "links", 0.35, 0.45),
                                 parents=em.parents)
        tr.emitter_unit = row_sums(
            ev.owner, H / np.maximum(em.lum, TINY)[None, :] * ev.weight[:, None], m)
        report.rays["emitters_patches"] = int(ctx.tracer.rays_cast - rays_before)


def hierarchical_links(ctx: Context, pa: Patches, ev: EvalPoints, light_patch: np.ndarray,
                       tr: Transport) -> None:
    """The hierarchical transport's links (``links`` stage), refined to each patch's error
    allowance: errors of the transport come back with the bounces, so each patch's light may
    err by what its albedo and the surfaces around it make of that (hr.link_allowance:
    tighter in a bright closed room, looser on open ground). What each patch sees of the
    world serves the world's light as well. Fills ``tr``."""
    scene, settings, report, progress = ctx.scene, ctx.settings, ctx.report, ctx.progress
    patches, m = pa.patches, len(pa.patches)
    with report.stage("links"):
        rays_before = ctx.tracer.rays_cast
        rho_p = patch_albedo(scene, patches, ctx.albedo, settings.threads)
        E_first = np.pi * patches.emission + rho_p * (light_patch.T @ scene.lights.color)
        if ctx.world_on:
            E_first = E_first + rho_p * (np.pi * ctx.world)[None, :]  # an upper bound of the sky
        lum_e = E_first.sum(axis=1)
        # ambient: the furnace estimate of the reflected light, spread by the albedo
        rho_mean = float((patches.area * rho_p.mean(axis=1)).sum() / patches.area.sum())
        ambient = h_reference(patches.area, lum_e) * rho_mean / max(1.0 - rho_mean, 0.05)
        lum_hat = lum_e + rho_p.mean(axis=1) * ambient
        budget = memory_budget(settings) - HIER_BYTES_PER_PATCH * m
        tr.open_share = ctx.open_share(ev.centre_pts, ev.centre_nrm, ev.centre_owner, m,
                                       PATCH_SKY_RAYS)
        tr.allowance = allowance = link_allowance(rho_p, 1.0 - tr.open_share)
        report.hierarchy["allowance"] = {
            "min": float(allowance.min(initial=1.0)), "max": float(allowance.max(initial=1.0)),
            "area_mean": float(np.average(allowance, weights=np.maximum(patches.area, TINY)))}
        lset = LinkSettings(eps=settings.link_eps, budget_bytes=max(budget, 0),
                            vis_refine_rays=max(settings.visibility_rays - 4, 0),
                            min_area=LINK_MIN_TEXELS * pa.finest, threads=settings.threads)
        tr.builder = build_operator(
            tr.tree, patches.corners, patches.normal, patches.area, lum_hat, ctx.tracer,
            ctx.offset, ctx.rng, lset, check=Span(progress, "links", HIER_LINKS_FROM, 0.4),
            allowance=allowance,
        )
        tr.F = tr.builder.operator(ev.area, check=Span(progress, "links", 0.4, 0.45))
        report.rays["links"] = int(ctx.tracer.rays_cast - rays_before)


