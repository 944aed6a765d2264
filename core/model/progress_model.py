"""The large path's progress model: which share of the progress fraction each stage of a
hierarchical bake gets, from the stage's expected time (:func:`hier_progress`), so that the
ETA the fraction gives is honest (issue 15: within a factor of two).

The stages report nominal fractions (:data:`NOMINAL`, :func:`texel_layout`); the model maps
them onto knots spaced by expected seconds: the patch stage per patch it starts from, the
transport per patch, the texel stages per texel the charts cover. The constants are fitted
on quiet runs of the real-scene corpus (``bench/real.py``'s scenes, 2 cores).
"""

from __future__ import annotations

import numpy as np

from .numeric import TINY
from .scene import Scene

# the nominal layout of the fractions bake(), geometry() and shade() report (the input
# checks to VALIDATE_SHARE, patches to 0.05, links and solves to 0.6, texel stages to 0.8,
# hierarchical gather to 0.9, the rest to 1). (The checks, with the coincident faces and the
# back sides, took 3-12 % of the real scenes' bakes, fifteenth session; at 0.4 % zdm2's ETA
# during them ran 2.1x over the time left.)
VALIDATE_SHARE = 0.04
NOMINAL = (0.0, VALIDATE_SHARE, 0.05, 0.6, 0.8, 0.9, 1.0)


def texel_layout(hier: bool) -> list[tuple[str, tuple[float, float]]]:
    """The nominal parts of the texel stages in :func:`core.pipeline.bake.geometry` (the progress
    fraction 0.6 to 0.9; :func:`core.pipeline.shade.shade`'s per-object texels take 0.9 to 1), in
    their order. The hierarchical path gathers every object's indirect light after the
    per-object loop, in its own tenth, so the loop's indirect part is small there."""
    ind_end = 0.7 if hier else 0.8
    return [
        ("raster", (0.6, 0.62)),
        ("direct", (0.62, 0.64)),
        ("hidden", (0.64, 0.65)),
        ("lights", (0.65, 0.66)),
        ("indirect", (0.66, ind_end)),
        ("footprint_direct", (ind_end, round(ind_end + 0.04, 6))),
        ("footprint_lights", (round(ind_end + 0.04, 6), round(ind_end + 0.08, 6))),
        ("terms", (round(ind_end + 0.08, 6), round(ind_end + 0.1, 6))),
        ("hier_indirect", (0.8, 0.9)),
        ("final", (0.9, 1.0)),
    ]


# Expected time of a hierarchical bake's stages (on 2 cores): the links per patch, the texel
# stages per texel the charts cover (a lightmap's padding costs nothing: zdm2's charts cover
# 21 % of its 1.0M texels, truck_town's 52 %). (2026-12-24: the ray transport's set-up,
# links and solve 7.1 s for 80,843 patches on truck_town_sun, 5.0 s for 47,258 on its
# emissive variant, 18.9 s for 167,616 on zdm2_sun.)
HIER_LINK_SECONDS = 3.0e-3
RAY_LINK_SECONDS = 1.1e-4
# Per covered texel and stage of texel_layout ("hier_indirect" the final gather, "final"
# shade()'s per-object texels): the base, and the extra where the scene has Blender lights,
# emitting faces or image textures (the albedo filter). Fifteenth session, a quiet machine,
# seconds for truck_town_sun / truck_town_emissive (525k covered texels, textured) / zdm2_sun
# (212k, untextured): raster 0.78 / 1.06 / 0.69, emitter rays - / 11.9 / -, hidden texels
# 1.78 / 1.93 / 1.86, lights 2.73 / - / 0.95, footprint 1.71 / 5.87 / 0.81, terms 0.2 / 0.2 /
# 0.75, final gather 8.0 / 10.9 / 9.7 (it follows the texels gathered exactly: 30 / 45 /
# 71 %), the texels after it 8.5 / 8.0 / 0.64. (The fourteenth session's model, one constant
# for every texel stage, gave the emissive variant's emitter rays and footprint, 43 s of
# 173 s, 4 % of the fraction: its ETA was 2.7 times the time left.)
TEXEL_STAGE_SECONDS = {"raster": 2.5e-6, "hidden": 5.0e-6, "terms": 1.5e-6, "final": 3.0e-6}
# the final gather per texel it gathers exactly, and that share of the covered texels: a
# floor, plus what small charts add (per covered texel per baked triangle; few texels per
# triangle leave the adaptive evaluation few texels to interpolate): truck_town 17 covered
# texels per triangle and 30-45 % exact, zdm2 3.0 and 71 %; 4.6e-5 to 6.5e-5 s each, and
# since the near hits read the light at the hit (seventeenth session) 8.5e-5 to 1.15e-4 s
GATHER_EXACT_SECONDS = 1.0e-4
GATHER_EXACT_FLOOR = 0.3
GATHER_EXACT_SMALL = 1.2
TEXEL_LIGHT_SECONDS = {"lights": 5.0e-6, "footprint_lights": 3.5e-6}
TEXEL_EMITTER_SECONDS = {"direct": 2.3e-5, "footprint_direct": 1.1e-5}
TEXEL_TEXTURE_SECONDS = {"final": 1.3e-5}
# the patch stage (checks, refinement, hidden patches) per patch it starts from, and the
# patches the refinement ends with per patch it starts from (fifteenth session: truck_town
# 2.4e-4 s and 2.5x, its emissive variant 4.9e-4 s and 1.5x, zdm2 1.35e-4 s and 2.3x)
# the extra maps, per ray a covered texel casts (twenty-fourth session, truck_town_sun:
# ambient occlusion 61 s for 291M rays, the directional rays 13.7 s for 66M) and the
# directional fit per covered texel in shade() (11 s for 515k)
EXTRA_RAY_SECONDS = 2.1e-7
DIRECTIONAL_FIT_SECONDS = 2.2e-5
REFINE_SECONDS = 1.9e-4
REFINE_EMITTER_SECONDS = 3.0e-4  # more, where faces emit (their shadow probes)
REFINE_GROWTH = 2.5


def hier_progress(progress, m: int, scene: Scene, transport: str = "hierarchical",
                   refine: int | None = None, first: float | None = None,
                   spent: float | None = None, settings=None) -> float:
    """Shares of a large bake's progress by the expected time of its stages (the nominal
    layout gave the gather a tenth of the fraction where it took two thirds of the time, and
    the ETA at a third of truck_town's bake said half of what was left).

    Called twice: before the refinement with ``refine`` (the patches it starts from; ``m``
    then the patches expected after it, REFINE_GROWTH times as many), which gives the patch
    stage its share; after it with the patches made and that share as ``first``, which
    re-divides what is left (a fraction reported is never taken back). Returns the patch
    stage's share. ``spent`` (first call): the seconds the bake has taken so far, whose
    progress reached VALIDATE_SHARE; the fraction then starts from their share of the whole
    expected time (the input checks, the coincident faces and the back sides took 12 % of
    zdm2's bake, where VALIDATE_SHARE is 0.4 %: its ETA ran 2.1x over the time left).
    ``settings``: the bake's (the extra maps' rays and fit, :func:`texel_stage_seconds`)."""
    texels = covered_texels(scene)
    links = (HIER_LINK_SECONDS if transport == "hierarchical" else RAY_LINK_SECONDS) * m
    layout = texel_layout(True)
    w = np.concatenate([[links], texel_stage_seconds(scene, texels, [k for k, _ in layout],
                                                     settings)])
    # (where the input checks end: kept from the first call)
    start = max(VALIDATE_SHARE, float(progress.map(VALIDATE_SHARE)))
    if refine is not None:
        emits = bool((np.nan_to_num(scene.emission) > 0).any())
        patch = (REFINE_SECONDS + emits * REFINE_EMITTER_SECONDS) * refine
        total = max(patch + w.sum(), TINY)
        if spent is not None and spent > 0:
            start = min(max(VALIDATE_SHARE, spent / (spent + total)), 0.5)
        first = start + (1.0 - start) * patch / total
    first = NOMINAL[2] if first is None else max(float(first), start + VALIDATE_SHARE)
    if not w.sum() > 0:
        return first
    nominal = [0.0, VALIDATE_SHARE, NOMINAL[2], layout[0][1][0]] + [hi for _, (_, hi) in layout]
    knots = np.concatenate([[0.0, start, first],
                            first + (1.0 - first) * np.cumsum(w) / w.sum()])
    knots[-1] = 1.0
    progress.set_knots(nominal, knots)
    return first


def texel_stage_seconds(scene: Scene, texels: float, stages, settings=None) -> np.ndarray:
    """Expected seconds of each of the large path's texel ``stages`` (names of
    :func:`texel_layout`) for ``texels`` covered texels: :data:`TEXEL_STAGE_SECONDS`, plus
    :data:`TEXEL_LIGHT_SECONDS` if the scene has Blender lights, :data:`TEXEL_EMITTER_SECONDS`
    if it has emitting faces and :data:`TEXEL_TEXTURE_SECONDS` if it has image textures;
    with ``settings``, the ambient occlusion's and directional lightmaps' rays in "terms"
    (:data:`EXTRA_RAY_SECONDS`) and the directional fit in "final"."""
    emits = bool((np.nan_to_num(scene.emission) > 0).any())
    lit = len(scene.lights) > 0
    textured = scene.textures is not None and bool((scene.textures.tri_texture >= 0).any())
    baked = np.array([bool(o.bake) for o in scene.objects], dtype=bool)
    n_tri = int(baked[scene.object_index].sum()) if len(baked) else 0
    exact = min(1.0, GATHER_EXACT_FLOOR + GATHER_EXACT_SMALL * n_tri / max(texels, 1.0))
    gather = {"hier_indirect": GATHER_EXACT_SECONDS * exact}
    if settings is not None:
        rays = (settings.ambient_occlusion * settings.ao_rays
                + settings.directional * settings.directional_rays)
        gather["terms"] = EXTRA_RAY_SECONDS * rays
        gather["final"] = DIRECTIONAL_FIT_SECONDS * settings.directional
    return np.array([texels * (TEXEL_STAGE_SECONDS.get(k, 0.0) + gather.get(k, 0.0)
                               + lit * TEXEL_LIGHT_SECONDS.get(k, 0.0)
                               + emits * TEXEL_EMITTER_SECONDS.get(k, 0.0)
                               + textured * TEXEL_TEXTURE_SECONDS.get(k, 0.0)) for k in stages])


def covered_texels(scene: Scene) -> float:
    """About how many texels the baked objects' charts cover: the UV area of their triangles
    times their lightmaps' sizes (the texel stages' work; padding and empty texels cost
    nothing)."""
    baked = np.array([bool(o.bake) for o in scene.objects], dtype=bool)
    size = np.array([float(o.resolution[0]) * float(o.resolution[1]) for o in scene.objects])
    if not len(baked) or not baked.any() or not len(scene.uvs):
        return 0.0
    t = np.nan_to_num(np.asarray(scene.uvs, dtype=np.float64))
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    oi = np.asarray(scene.object_index)
    keep = baked[oi]
    return float((area[keep] * size[oi[keep]]).sum())
