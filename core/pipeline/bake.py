"""The bake pipeline: scene -> patches -> form factors -> solve -> texels -> images + report."""

from __future__ import annotations

import time

import numpy as np

from ..model.progress import Progress, Remapped
from ..model.report import BakeReport, BakeResult
from ..model.scene import ALBEDO_MAX, Scene
from ..model.settings import BakeSettings
from ..sources.back_sides import add_back_sides
from ..texels.coincident import coincident_samples
from ..transport.hr import link_allowance
from .cache import geometry_key
from .context import add_planes, make_context
from .patch_stages import patch_stage, world_on_patches
from .shade import patch_albedo, shade
from .terms import GeometryTerms, terms_nbytes
from .texel_stages import TexelStages
from .transports import choose_transport
from .validate import check_inputs, prepare

# cached links serve albedos whose allowance is at least this share of theirs (a re-bake
# of the very albedos must hit whatever the rounding)
ALLOWANCE_SLACK = 1.0 - 1e-9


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
        valid = check_inputs(scene, settings, report)
    geo = key = solved = None
    stale = False
    if cache is not None:
        with report.stage("cache"):
            key = geometry_key(scene, settings, valid)
            geo = cache.get(key)
    with report.stage("validate"):
        # (seconds on a real level: the checks report the first VALIDATE_SHARE of the bake)
        pre = geo.prepared if geo is not None else prepare(scene, valid, settings, progress)
        pre.to_report(report)
        scene, valid = add_back_sides(scene, valid, pre.backs)
    if geo is not None and not links_serve(scene, settings, geo):
        geo, stale = None, True
    if cache is not None:
        report.cache = {"key": key, "hit": geo is not None}
        if stale:
            report.cache["stale"] = "albedo"
    if geo is None:
        # (with a cache, the large path's terms keep what its final gather's rays met)
        geo = geometry(scene, settings, valid, report, progress, pre.contacts,
                       keep=cache is not None)
        geo.prepared = pre
        # (geometry() solved this scene already; report.solver and .energy hold that solve)
        solved, geo.solved = geo.solved, None
    else:
        report.rays.update({k: 0 for k in geo.rays})
        report.patches = len(geo.patches)
    result = shade(scene, settings, valid, geo, report, progress, solved=solved)
    if cache is not None and solved is not None:
        # (after the shade: the terms keep its filtered texture albedo too)
        geo.nbytes = terms_nbytes(geo)
        report.cache["stored"] = bool(geo.relightable and cache.put(key, geo))
    with report.stage("validate"):
        for oi, ob in geo.objects.items():
            pts = np.einsum("sk,skx->sx", ob.bary, scene.triangles[ob.tri])
            flag = coincident_samples(pts, ob.tri, scene.triangles, pre.twins)
            if flag.any():
                m = np.zeros(ob.h * ob.w, dtype=bool)
                m[ob.samples.pixel[flag]] = True
                result.coincident[oi] = m.reshape(ob.h, ob.w)
                report.coincident_texels[scene.objects[oi].name] = int(flag.sum())
    report.rays["total"] = int(sum(v for k, v in report.rays.items() if k != "total"))
    report.timings["total"] = time.perf_counter() - t_total
    return result


def links_serve(scene: Scene, settings: BakeSettings, geo: GeometryTerms) -> bool:
    """Whether cached terms serve this scene's albedos: the hierarchical links were refined
    to an error allowance that brighter surfaces tighten (their errors come back with the
    bounces, :func:`core.transport.hr.link_allowance`; a closed room's links refined at
    albedo 0.5 are 50 times too loose at 0.99, its furnace 13 % low). Terms without links,
    or whose links are as fine as these albedos ask everywhere, serve."""
    if geo.allowance is None:
        return True
    albedo = np.clip(np.nan_to_num(scene.albedo, nan=0.0), 0.0, ALBEDO_MAX)
    rho = patch_albedo(scene, geo.patches, albedo, settings.threads)
    return bool((link_allowance(rho, geo.closure) >= geo.allowance * ALLOWANCE_SLACK).all())


def geometry(
    scene: Scene, settings: BakeSettings, valid: np.ndarray, report: BakeReport, progress,
    contacts: tuple[np.ndarray, np.ndarray] | None = None, keep: bool = False,
) -> GeometryTerms:
    """All ray casting and form factors of a bake: patches, visibility, texel samples, and the
    light-independent parts of every light term (see :class:`GeometryTerms`), stage by stage
    (:mod:`core.pipeline.patch_stages`, :mod:`core.pipeline.texel_stages`). ``contacts``:
    pairs of touching triangles (:func:`core.texels.coincident.coplanar_pairs`), whose texel
    samples in the overlap are hidden. ``keep``: the terms can be re-lit (what the large
    path's final gather met, about 20 bytes a ray, is kept), else they serve this bake's
    light values only."""
    ctx = make_context(scene, settings, valid, report, progress)
    pa = patch_stage(ctx)
    add_planes(ctx)
    transport = choose_transport(pa, settings)
    tr, ev, light_patch, em = transport.build(ctx, pa)
    patches = pa.patches
    geo = GeometryTerms(
        patches=patches, F=tr.F, area=ev.area, light_patch=light_patch,
        escape=world_on_patches(ctx, ev, tr, len(patches)), emitter_tri=em.tri,
        emitter_patches=em.patches, emitter_group=em.group, objects={},
        emitter_unit=tr.emitter_unit, allowance=tr.allowance,
        closure=None if tr.allowance is None else 1.0 - tr.open_share,
    )
    B_first, rho_first = transport.solve(ctx, pa, geo, ev, tr)
    src = B_first - np.pi * patches.emission  # the reflected radiosity the texels gather

    texels = TexelStages(ctx, patches, em, transport.large)
    texels.direct_and_lights(contacts)
    texels.indirect(src)
    texels.footprint()
    texels.terms(geo, tr.gatherer)
    texels.large_gather(geo, tr.gatherer, src, rho_first, keep)
    # hidden-point probes, sky and back-face rays
    final_rays = tr.gatherer.rays_cast if tr.gatherer is not None else 0  # its own tracers'
    final_rays += texels.own_rays
    report.rays["other"] = int(ctx.tracer.rays_cast + final_rays - sum(report.rays.values()))
    geo.rays = dict(report.rays)
    geo.nbytes = terms_nbytes(geo)
    return geo
