"""The texel stages of a bake, in order: texel samples on the surface, their direct light from
the emitters, the hidden ones, the Blender lights, the indirect light (the dense path per
object; the large path's one gather of all objects after the terms), the footprint filter of
the texels on shadow edges and contacts, and the seams.

The texels' ray casting runs over all objects' texels at once, in a few large calls (a scene
of a thousand small objects would otherwise pay each call's fixed cost many times); what
needs an object's own lightmap (rasterising, islands, footprints, seams) stays per object.
"""

from __future__ import annotations

import numpy as np

from ..geometry.hidden import backface_fraction
from ..geometry.shaft import SHAFT_WORK, make_clusters
from ..geometry.topology import open_edges, uv_islands
from ..model.chunks import TEXEL_BLOCK
from ..model.numeric import TINY
from ..model.parallel import block_rngs, ordered_map, progress_parts
from ..model.progress import Span
from ..model.progress_model import texel_layout
from ..sources.lights import light_irradiance
from ..texels.adaptive import adaptive_evaluate
from ..texels.batching import batches, light_shaft_caps, object_clusters, source_clusters
from ..texels.coincident import COINCIDENT_DISTANCE, coincident_samples
from ..texels.directional import directional_rays
from ..texels.final_gather import NEAR_HIT, LocalRadiance, near_light
from ..texels.footprint import (
    FOOTPRINT_OFFSETS,
    FOOTPRINT_RAY_SHARE,
    FOOTPRINT_SHARE_RATIO,
    INDIRECT_FOOTPRINT_SPREAD,
    footprint_bary,
    varying_texels,
)
from ..texels.gather_terms import DenseFootprint, DenseGather
from ..texels.occlusion import footprint_occlusion
from ..texels.raster import rasterize
from ..texels.samples import fold_centres, pull_inside, samples_lift, shading_normals
from ..texels.seams import SMOOTH_COS, seam_edges
from ..transport.gather import DIRECT_NEAR, far_from_sources, gather_irradiance
from ..transport.memory import memory_budget
from .context import Context
from .patch_stages import Emitters
from .terms import GeometryTerms, ObjectTerms, ObjectTexels
from .texel_gather import RECORD_SHARE, large_indirect, merge_records, share_of

SHAFT_LEAF = 16  # texels per shaft-culling cluster
# texel samples pulled inside their triangle (pull_inside) by at most this many texels are
# interpolated like those at their texel's centre (the indirect light hardly varies over it;
# truck_town's terrain, triangles of a texel or less with creases between, pulled most of its
# texels and evaluated them all exactly); those pulled farther (slivers, sampled at their
# centroid) and border texels are evaluated exactly
FILL_SHIFT = 0.5


def _cleared(stats, key):
    """The report's increment for the points shaft culling proved clear."""
    return ("skipped", key, int(stats.get("clear_points", stats.get("clear", 0))))


class TexelStages:
    """The texel stages of one bake (see the module docstring), over the texels of every
    baked object; each stage method fills the objects' :class:`ObjectTexels`."""

    def __init__(self, ctx: Context, patches, em: Emitters, large: bool):
        self.ctx, self.patches, self.em, self.large = ctx, patches, em, large
        scene, settings = ctx.scene, ctx.settings
        self.edge_open = open_edges(
            np.where(ctx.valid[:, None, None], scene.triangles, 0.0), ctx.tri_normal, ctx.weld)
        ctx.report.rays.update(direct=0, indirect=0, lights=0)
        self.occluders = scene.triangles[ctx.occluding]
        self.span = {k: Span(ctx.progress, "texels", lo, hi)
                     for k, (lo, hi) in texel_layout(large)}
        self.large_in = []  # per object: what the large path's gather after the terms needs
        self.near_gatherer = None  # the dense path's rays into the patches, made on first use
        self.objs = self._raster()
        ctx.progress.check("texels", 0.62)
        objs = self.objs
        self.pts = np.concatenate([o.pts for o in objs]) if objs else np.zeros((0, 3))
        self.nrm = np.concatenate([o.nrm for o in objs]) if objs else np.zeros((0, 3))
        self.gnrm = np.concatenate([o.gnrm for o in objs]) if objs else np.zeros((0, 3))
        self.tri = np.concatenate([o.tri for o in objs]) if objs else np.zeros(0, np.int64)
        self.lift = samples_lift(
            scene, self.tri, np.concatenate([o.bary for o in objs]) if objs else
            np.zeros((0, 3)), ctx.tri_normal)
        self.tri_terminator = np.array([o.terminator for o in scene.objects])[scene.object_index]
        self.start = np.concatenate([[0], np.cumsum([len(o.pts) for o in objs])]).astype(
            np.int64)
        n_occ = max(len(self.occluders), 1)
        # the calls' batches: each object keeps the shaft culling it would have had alone
        self.direct_cap = self.light_caps = None
        if settings.shaft_culling:
            k_src = source_clusters(patches.corners[em.patches][(em.src > 0).any(axis=1)],
                                    ctx.weld)
            self.direct_cap = (SHAFT_WORK / (k_src * n_occ),) * 2 if k_src else None
            self.light_caps = light_shaft_caps(scene.lights, ctx.weld, n_occ)

    def _raster(self) -> list:
        """(1) per object: texel samples on the surface (``raster`` stage)."""
        ctx, scene = self.ctx, self.ctx.scene
        objs = []
        with ctx.report.stage("raster"):
            for oi in [i for i, o in enumerate(scene.objects) if o.bake]:
                w, h = (int(v) for v in scene.objects[oi].resolution)
                tris = np.flatnonzero((scene.object_index == oi) & ctx.valid)
                samples = rasterize(scene.uvs[tris], w, h)
                tri = tris[samples.tri]
                # (texels whose centre lies inside a triangle sample the mean of their
                # footprint as Cycles folds it into that triangle; border texels move inside)
                bary = np.where(samples.inside[:, None],
                                fold_centres(samples, scene.uvs[tri], w, h),
                                pull_inside(samples, scene.uvs[tri], w, h, self.edge_open[tri]))
                gnrm = ctx.tri_normal[tri]
                objs.append(ObjectTexels(
                    oi=oi, w=w, h=h, tris=tris, samples=samples, tri=tri, bary=bary,
                    pts=np.einsum("sb,sbx->sx", bary, scene.triangles[tri]),
                    nrm=shading_normals(scene, tri, bary, gnrm), gnrm=gnrm,
                    island=uv_islands(scene.uvs[tris])[samples.tri],
                ))
        return objs

    def _shafts(self, points, normals, tri_index):
        """Shaft-culling clusters of texel points (lifted as the rays start)."""
        ctx = self.ctx
        if not ctx.settings.shaft_culling:
            return None
        A = make_clusters(points + ctx.offset * normals, normals, ctx.planes[tri_index],
                          leaf=SHAFT_LEAF)
        return A, self.occluders, ctx.weld

    def cast(self, points, normals, tris, run_start, caps, span, call):
        """``call(sel, shafts, rng, check)`` for each block of the objects' ``points`` (object
        i owns ``points[run_start[i]:run_start[i + 1]]``), with the block's shaft clusters,
        its own random stream and its part of ``span``; settings.threads blocks at once.
        A call writes its own rows and returns the report's increments
        ``[(attribute, key, n)]``, added here in the blocks' order."""
        ctx = self.ctx
        n_obj = len(run_start) - 1
        clusters = np.zeros(n_obj, dtype=np.int64)
        if caps is not None:
            owner = np.repeat(np.arange(n_obj), np.diff(run_start))
            clusters = object_clusters(ctx.planes[tris], owner, n_obj, SHAFT_LEAF)
        blocks = []
        # (a texel's footprint points stay in one block, which shares out their strata)
        size = TEXEL_BLOCK - TEXEL_BLOCK % len(FOOTPRINT_OFFSETS)
        for items, cull in batches(np.diff(run_start), clusters, caps):
            sel = np.concatenate([np.arange(run_start[i], run_start[i + 1]) for i in items])
            # (a part of a culled batch has at most its clusters: still culled)
            blocks += [(sel[b : b + size], cull) for b in range(0, len(sel), size)]
        parts = progress_parts(span, [len(b[0]) for b in blocks])

        def run(job):
            i, (sel, cull), block_rng = job
            sh = self._shafts(points[sel], normals[sel], tris[sel]) if cull else None
            return call(sel, sh, block_rng, parts[i])

        jobs = zip(range(len(blocks)), blocks, block_rngs(ctx.rng, len(blocks)), strict=True)
        for increments in ordered_map(run, jobs, ctx.settings.threads):
            for attr, key, n in increments:
                counts = getattr(ctx.report, attr)
                counts[key] = counts.get(key, 0) + int(n)

    def emitter_direct(self, points, normals, tris, run_start, rays, span, **gather):
        """(n, groups) direct light of the emitters at points, per group at unit luminance
        (``gather``: more of :func:`gather_irradiance`'s options)."""
        ctx, em = self.ctx, self.em
        out = np.zeros((len(points), em.n_groups))

        def call(sel, sh, block_rng, check):
            extra = {k: (v(sel) if callable(v) else v) for k, v in gather.items()}
            H, st = gather_irradiance(
                points[sel], normals[sel], self.patches.corners[em.patches], em.src,
                ctx.tracer, ctx.offset, rays, block_rng, near=DIRECT_NEAR, shafts=sh,
                check=check, parents=em.parents, kernel_shares=True, **extra,
            )
            out[sel] = H / np.maximum(em.lum, TINY)[None, :]
            return [("rays", "direct", st["rays"]), _cleared(st, "texels_emitters_clear")]

        self.cast(points, normals, tris, run_start, self.direct_cap, span, call)
        return out

    def light_direct(self, points, normals, tris, run_start, geometric, lift, span,
                     unreachable=True):
        """(lights, n) the Blender lights' irradiance at points, per light at unit colour."""
        ctx, scene = self.ctx, self.ctx.scene
        out = np.zeros((len(scene.lights), len(points)))

        def call(sel, sh, block_rng, check):
            unit, st = light_irradiance(
                points[sel], normals[sel], scene.lights, ctx.tracer, ctx.offset,
                4.0 * ctx.diag, ctx.settings.direct_rays, block_rng, per_light=True, shafts=sh,
                geometric=geometric[sel], lift=None if lift is None else lift[sel],
                terminator=self.tri_terminator[tris[sel]],
            )
            out[:, sel] = unit
            check(1.0)
            inc = [("rays", "lights", st["rays"]), _cleared(st, "texel_lights_clear")]
            if unreachable:
                inc.append(("skipped", "texel_lights_unreachable", st["skipped"]))
            return inc

        self.cast(points, normals, tris, run_start, self.light_caps, span, call)
        return out

    def direct_and_lights(self, contacts) -> None:
        """(2) the direct light, hidden texels and lights of every object's texels."""
        ctx, report = self.ctx, self.ctx.report
        with report.stage("direct"):
            H_all = self.emitter_direct(self.pts, self.nrm, self.tri, self.start,
                                        ctx.settings.direct_rays, self.span["direct"])
        hidden_all = np.zeros(len(self.pts), dtype=bool)
        if ctx.settings.fix_hidden:
            with report.stage("hidden_texels"):
                # texels inside other geometry are never seen: they are filled from their
                # visible neighbours, so their indirect light is not gathered
                hidden_all = ctx.hidden_points(self.pts, self.gnrm, self.span["hidden"])
                if contacts is not None:
                    # (a partner touches the point if it lies on it, within the rays' own
                    # precision, or up to the coplanar tolerance in front of it)
                    touching = coincident_samples(
                        self.pts, self.tri, ctx.scene.triangles, contacts,
                        gap=(-ctx.offset, COINCIDENT_DISTANCE * ctx.diag))
                    report.texels["touching"] = int(touching.sum())
                    hidden_all |= touching
        with report.stage("lights"):
            unit_all = self.light_direct(self.pts, self.nrm, self.tri, self.start, self.gnrm,
                                         self.lift, self.span["lights"])
        for i, o in enumerate(self.objs):
            sl = slice(self.start[i], self.start[i + 1])
            o.direct, o.hidden, o.lights = H_all[sl], hidden_all[sl], unit_all[:, sl].copy()

    def direct_lum(self, o) -> np.ndarray:
        """(s,) the direct light of an object's samples from emitters and lights, summed over
        the channels (the sources' luminance)."""
        scene, em = self.ctx.scene, self.em
        out = np.zeros(len(o.pts))
        if em.n_groups:
            out += o.direct @ (np.pi * self.ctx.emission[em.tri]).sum(axis=1)
        if len(scene.lights):
            out += o.lights.T @ scene.lights.color.sum(axis=1)
        return out

    def footprint_points(self, o, i):
        """The footprint points (FOOTPRINT_OFFSETS, folded into the triangle as Cycles folds
        its jitter) of an object's samples ``i``: positions, shading normals, triangles and
        barycentrics, ``len(i) * 8`` rows each (the direct filter's and the final gather's)."""
        scene = self.ctx.scene
        sb = footprint_bary(o.samples.xy[i], scene.uvs[o.tri[i]], o.w, o.h)
        st_ = np.repeat(o.tri[i], len(FOOTPRINT_OFFSETS))
        return (np.einsum("sb,sbx->sx", sb, scene.triangles[st_]),
                shading_normals(scene, st_, sb, self.ctx.tri_normal[st_]), st_, sb)

    def indirect(self, src) -> None:
        """(3) per object, the samples that gather indirect light: the dense path gathers
        them here (:meth:`dense_indirect`); the large path keeps them for
        :meth:`large_gather`."""
        ctx = self.ctx
        with ctx.report.stage("indirect"):
            n_all = max(len(self.pts), 1)
            for count, o in enumerate(self.objs):
                samples = o.samples
                o.visible = visible = np.flatnonzero(~o.hidden)
                # (border texels, sampled off their triangle, and samples pulled far inside
                # it are evaluated exactly; samples pulled a little way from a crease are
                # filled and filled from like the others)
                shift = (np.einsum("sb,sbx->sx", o.bary - samples.bary,
                                   ctx.scene.uvs[o.tri]) * [o.w, o.h])
                moved = (np.linalg.norm(shift, axis=1) > FILL_SHIFT) | ~samples.inside
                o.plan = []
                if self.large:
                    o.exact = o.gather = o.open_sky = None
                    self.large_in.append((
                        o.oi, o.pts[visible], o.nrm[visible], samples.xy[visible],
                        o.island[visible], moved[visible], o.gnrm[visible],
                        self.direct_lum(o)[visible], samples.inside[visible],
                        lambda sel, o=o, rows=visible: self.footprint_points(o, rows[sel])))
                    continue
                tcheck = self.span["indirect"].part(self.start[count] / n_all,
                                                    self.start[count + 1] / n_all)
                self.dense_indirect(o, src, moved, tcheck)

    def _open_sky(self, p, n):
        # the share of each texel's hemisphere that sees the world: stratified rays that hit
        # nothing. (Measured on truck_town's track and grass against 16,384 rays: 2.4 % RMSE
        # with 64 rays, 0.86 % with 256 and no bias; the earlier estimate, 1 minus the
        # gathered cover of a constant 4th channel minus back faces, was 18 % off with a
        # -4 % bias whatever its rays: the cut's cluster estimates are not made for a cover.)
        ctx = self.ctx
        return 1.0 - backface_fraction(p, n, ctx.tracer, ctx.offset, ctx.settings.sky_rays,
                                       any_face=True)

    def _local_rays(self):
        if self.near_gatherer is None:
            self.near_gatherer = self.ctx.ray_gatherer(self.patches)
        return self.near_gatherer

    def dense_indirect(self, o, src, moved, tcheck) -> None:
        """The dense path's indirect light of one object: analytic factors to every patch
        with shadow rays, on the adaptive fill's lattice and where it cannot fill."""
        ctx, settings, report = self.ctx, self.ctx.settings, self.ctx.report
        scene, visible, pts, nrm = ctx.scene, o.visible, o.pts, o.nrm
        seed = int(ctx.rng.integers(1 << 62))
        parts = []

        def gather_at(p, n, into, idx, key, check=None):
            rec = {}
            # one sample pattern for every call: lattice and fill-in texels agree; where
            # rays end near a patch, the light there (final_gather.near_light)
            H, st = gather_irradiance(
                p, n, self.patches.corners, src, ctx.tracer, ctx.offset,
                settings.indirect_rays, np.random.default_rng(seed), record=rec, check=check,
                near_hit=NEAR_HIT if len(scene.lights) or ctx.world_on else None,
            )
            report.rays["indirect"] += st["rays"]
            if "near_hit" in rec and rec["near"].any():
                before = ctx.tracer.rays_cast + self._local_rays().rays_cast
                near_light(rec, p, n, self._local_rays(), scene.lights, ctx.tracer,
                           ctx.offset, 4.0 * ctx.diag, ctx.world_on,
                           np.random.default_rng((seed, key)))
                report.rays["indirect"] += int(ctx.tracer.rays_cast
                                               + self._local_rays().rays_cast - before)
            into.append((np.asarray(idx), rec))
            if ctx.world_on:
                rec["open"] = self._open_sky(p, n)
                H = H + np.pi * ctx.world[None, :] * rec["open"][:, None]
            return H

        def evaluate(idx):
            k = visible[idx]
            return gather_at(pts[k], nrm[k], parts, idx, int(k[0]) if len(k) else 0,
                             share_of(tcheck, sum(len(q[0]) for q in parts), len(k),
                                      max(len(visible), 1)))

        values, st = adaptive_evaluate(
            o.samples.xy[visible], o.island[visible], o.gnrm[visible], moved[visible],
            evaluate, settings.interpolate_tolerance, settings.interpolate_levels,
            plan=o.plan, base=self.direct_lum(o)[visible], plane_cos=SMOOTH_COS,
        )
        for key, val in st.items():
            report.texels[key] = report.texels.get(key, 0) + val
        o.exact, record, o.open_sky = merge_records(parts, len(self.patches), ctx.world_on)
        o.gather = DenseGather(record)
        o.indirect_footprint = self._dense_footprint(o, values, gather_at)
        tcheck(1.0)

    def _dense_footprint(self, o, values, gather_at):
        """The dense path's indirect footprint filter of one object (a
        :class:`DenseFootprint`, or None): texels whose gathered light (bounce and world)
        steps or bends by more than :data:`INDIRECT_FOOTPRINT_SPREAD` of their whole light
        around them, or that have a hidden neighbour (a contact: part of the footprint lies
        under a box), take their footprint's mean of it, as Cycles' jittered samples do (the
        direct light's own filter is :meth:`footprint`). Their centres and footprint points
        are gathered in one call of the same pattern, so the differences share its rays."""
        ctx = self.ctx
        if ctx.settings.footprint_spread <= 0:
            return None
        field = np.zeros(len(o.tri))
        field[o.visible] = values.sum(axis=1)
        flag = varying_texels(o.samples.xy, o.island, field, o.hidden, o.w, o.h,
                              INDIRECT_FOOTPRINT_SPREAD, whole=field + self.direct_lum(o))
        texels = np.flatnonzero(flag & o.samples.inside)
        ctx.report.texels["indirect_footprint"] = (ctx.report.texels.get("indirect_footprint",
                                                                         0) + len(texels))
        if not len(texels):
            return None
        f, k = len(texels), len(FOOTPRINT_OFFSETS)
        fp_pts, fp_nrm, _, _ = self.footprint_points(o, texels)
        parts = []
        gather_at(np.concatenate([o.pts[texels], fp_pts]),
                  np.concatenate([o.nrm[texels], fp_nrm]), parts, np.arange((k + 1) * f),
                  len(o.tri) + int(texels[0]))  # (a key no centre's call has)
        _, record, open_sky = merge_records(parts, len(self.patches), ctx.world_on)
        row_of = np.full(len(o.tri), -1, dtype=np.int64)
        row_of[o.visible] = np.arange(len(o.visible))
        return DenseFootprint(gather=DenseGather(record), open_sky=open_sky,
                              rows=row_of[texels], centre=np.arange(f),
                              subs=f + np.arange(k * f).reshape(f, k))

    def footprint(self) -> None:
        """(4) texels on shadow edges and contacts filter their direct light over their
        footprint (Cycles' pixel filter, 9 points); elsewhere the centre stands for the
        texel. All objects' footprint points are lit at once."""
        ctx, report, k_sub = self.ctx, self.ctx.report, len(FOOTPRINT_OFFSETS)
        for o in self.objs:
            o.sub_parent = np.zeros(0, dtype=np.int64)
            o.sub_direct = np.zeros((0, self.em.n_groups))
            o.sub_lights = np.zeros((len(ctx.scene.lights), 0))
        if ctx.settings.footprint_spread <= 0:
            return
        with report.stage("footprint"):
            sub = [self._footprint_of(o) for o in self.objs]
            sub_start = np.concatenate([[0], np.cumsum([len(s[0]) for s in sub])]).astype(
                np.int64)
            if not sub_start[-1]:
                return
            sp, sn, s_tri, s_bary, centres, centre_n = (np.concatenate([s[j] for s in sub])
                                                         for j in range(6))
            s_lift = samples_lift(ctx.scene, s_tri, s_bary, ctx.tri_normal)
            footprint_rays = max(4, int(np.ceil(ctx.settings.direct_rays * FOOTPRINT_RAY_SHARE)))
            # the filter points of texels far from every emitter (FOOTPRINT_SHARE_RATIO
            # footprints) take their centre's unoccluded factors: one row per texel
            reach = np.linalg.norm(sp.reshape(-1, k_sub, 3) - centres[:, None, :],
                                   axis=2).max(axis=1)
            far = far_from_sources(centres, reach, self.patches.corners[self.em.patches],
                                   FOOTPRINT_SHARE_RATIO)
            share_index = np.repeat(np.where(far, np.arange(len(centres)), -1), k_sub)
            # (a texel's filter points share out their strata: together they cast
            # FOOTPRINT_RAY_SHARE x their count times the centre's rays)
            sub_direct = self.emitter_direct(
                sp, sn, s_tri, sub_start, footprint_rays, self.span["footprint_direct"],
                phase=lambda sel: (sel % k_sub, k_sub),
                shared=lambda sel: (share_index[sel], centres, centre_n))
            sub_lights = self.light_direct(sp, sn, s_tri, sub_start, ctx.tri_normal[s_tri],
                                           s_lift, self.span["footprint_lights"],
                                           unreachable=False)
            for i, o in enumerate(self.objs):
                sl = slice(sub_start[i], sub_start[i + 1])
                if sub_start[i + 1] > sub_start[i]:
                    o.sub_direct, o.sub_lights = sub_direct[sl], sub_lights[:, sl].copy()

    def _footprint_of(self, o):
        """An object's footprint texels (``o.sub_parent``) and their 9 points: positions,
        normals, triangles, barycentrics, and per texel its centre and normal."""
        samples, k_sub = o.samples, len(FOOTPRINT_OFFSETS)
        # (border texels, sampled at the triangle's closest point to their centre, keep
        # that sample: their footprint lies mostly outside the triangle)
        flag = varying_texels(
            samples.xy, o.island, self.direct_lum(o), o.hidden, o.w, o.h,
            self.ctx.settings.footprint_spread) & samples.inside
        o.sub_parent = np.repeat(np.flatnonzero(flag), k_sub)
        report = self.ctx.report
        report.texels["footprint"] = report.texels.get("footprint", 0) + int(flag.sum())
        if not len(o.sub_parent):
            return (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64),
                    np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
        # (folded into the texel's triangle as Cycles folds its jitter: kept an eighth of a
        # texel from borders and creases as well, truck_town_sun 1.86 % -> 1.92 %, zdm2
        # 4.30 % -> 4.53 %, House02's wall top 0.56 -> 0.51 of Cycles' 0.82)
        return (*self.footprint_points(o, np.flatnonzero(flag)), o.pts[flag], o.nrm[flag])

    def terms(self, geo: GeometryTerms, gatherer=None) -> None:
        """(5) per object: its seams and its terms, into ``geo.objects`` (with
        ``settings.directional``, the directional lightmaps' rays, by ``gatherer`` or the
        dense path's own)."""
        ctx, scene, settings = self.ctx, self.ctx.scene, self.ctx.settings
        # (each object's share of the stage by its visible samples: the extra maps' rays
        # report inside it, and a real scene's ambient occlusion takes a minute)
        sizes = np.array([len(o.visible) for o in self.objs], dtype=np.float64) + 1.0
        ends = np.cumsum(sizes) / sizes.sum()
        for count, o in enumerate(self.objs):
            both = settings.directional and settings.ambient_occlusion
            start, width = ends[count] - sizes[count] / sizes.sum(), sizes[count] / sizes.sum()

            def part(lo, hi, start=start, width=width):
                return lambda f: self.span["terms"](start + width * (lo + (hi - lo) * f))

            directional = None
            if settings.directional:
                with ctx.report.stage("directional"):
                    g = gatherer if gatherer is not None else self._local_rays()
                    before = g.rays_cast
                    directional = directional_rays(g, o.pts[o.visible], o.nrm[o.visible],
                                                   ctx.offset, settings.directional_rays,
                                                   part(0.0, 0.2 if both else 0.9))
                    ctx.report.rays["directional"] = (ctx.report.rays.get("directional", 0)
                                                      + int(g.rays_cast - before))
            ao = None
            if settings.ambient_occlusion:
                with ctx.report.stage("ambient_occlusion"):
                    before = ctx.tracer.rays_cast
                    fp_pts, fp_nrm, _, _ = self.footprint_points(o, o.visible)
                    ao = footprint_occlusion(
                        ctx.tracer, (o.pts[o.visible], o.nrm[o.visible]), (fp_pts, fp_nrm),
                        ctx.offset, settings.ao_rays, settings.ao_distance,
                        part(0.2 if both else 0.0, 0.9))
                    ctx.report.rays["ambient_occlusion"] = (
                        ctx.report.rays.get("ambient_occlusion", 0)
                        + int(ctx.tracer.rays_cast - before))
            with ctx.report.stage("seams"):
                seams = None
                tris = o.tris
                if settings.stitch_seams:
                    _, material = np.unique(
                        np.concatenate([ctx.albedo[tris], ctx.emission[tris]], axis=1),
                        axis=0, return_inverse=True)
                    seams = seam_edges(scene.triangles[tris], scene.uvs[tris],
                                       ctx.tri_normal[tris], ctx.weld, SMOOTH_COS,
                                       group=material.ravel())
            geo.objects[o.oi] = ObjectTerms(
                w=o.w, h=o.h, tris=tris, samples=o.samples, tri=o.tri, bary=o.bary,
                island=o.island, hidden=o.hidden, direct=o.direct, lights=o.lights,
                visible=o.visible, exact=o.exact, gather=o.gather, open_sky=o.open_sky,
                plan=o.plan, seams=seams, sub_parent=o.sub_parent, sub_direct=o.sub_direct,
                sub_lights=o.sub_lights, directional=directional, ao=ao,
                indirect_footprint=o.indirect_footprint,
            )
            self.span["terms"](ends[count])
        self.objs = None

    def large_gather(self, geo: GeometryTerms, gatherer, src, rho, keep: bool) -> None:
        """(6) the large path's final gather into the solved patches, for all objects'
        texels in one adaptive evaluation: few, large calls. ``keep``: the terms keep what
        the rays met (a re-shade re-lights them), else the values gathered."""
        if not self.large_in:
            return
        ctx, scene, report = self.ctx, self.ctx.scene, self.ctx.report
        with report.stage("indirect"):
            # (where the transport carries the emission, the emitters' part of a hit's light
            # is not apart from the rest: one gather ray a hit would then have to find the
            # emitters, too noisy, so such hits keep their patch's mean)
            emitter_light = geo.emitter_light(ctx.emission)
            carried = emitter_light is None and bool((self.patches.emission > 0).any())
            local = None if carried else LocalRadiance(
                albedo=rho, lights=scene.lights, tracer=ctx.tracer,
                far=4.0 * ctx.diag, world=ctx.world if ctx.world_on else None,
                emitter_light=emitter_light, seed=ctx.settings.seed)
            limit = max(1, int(RECORD_SHARE * memory_budget(ctx.settings))) if keep else 0
            per_object = large_indirect(self.large_in, gatherer, src, ctx.offset, ctx.settings,
                                        report, self.span["hier_indirect"], ctx.world_on,
                                        ctx.world, local, limit)
            if local is not None:
                report.hierarchy.update(
                    {f"gather_{k}": v for k, v in gatherer.local_stats.items()})
            for oi, (exact, gather, open_sky, plan) in per_object.items():
                ob = geo.objects[oi]
                ob.exact, ob.gather, ob.open_sky, ob.plan = exact, gather, open_sky, plan

    @property
    def own_rays(self) -> int:
        """Rays of the dense path's own gatherer into the patches."""
        return self.near_gatherer.rays_cast if self.near_gatherer is not None else 0
