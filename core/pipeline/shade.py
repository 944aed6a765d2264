"""Shading: the patch solve for this bake's light values, then every texel's light.

From the geometry terms alone: no ray is cast unless a term asks for one.
"""

from __future__ import annotations

import hashlib

import numpy as np

from ..materials.texel_filter import texel_mean
from ..materials.textures import barycentric, patch_mean
from ..model.progress import Progress, Span
from ..model.report import BakeReport, BakeResult
from ..model.scene import ALBEDO_MAX, Scene
from ..model.settings import BakeSettings
from ..texels.adaptive import replay
from ..texels.dilate import dilate
from ..texels.directional import group_shape, light_shape, sh_coefficients, tilted_irradiance
from ..texels.footprint import FOOTPRINT_CENTRE, FOOTPRINT_OFFSETS, FOOTPRINT_WEIGHTS
from ..texels.gather_terms import ShadingLight
from ..texels.seams import stitch
from ..transport.solve import energy_balance, solve
from .terms import GeometryTerms

HIDDEN_FILL = 12  # extra dilation rings that fill hidden texels from visible neighbours


def patch_albedo(scene: Scene, patches, albedo: np.ndarray, threads: int = 1) -> np.ndarray:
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


def solve_patches(scene, settings, geo, albedo, emission, report, x0=None, check=None):
    """The patch radiosity for this scene's lights, emission and albedo; returns (B, rho, E).
    ``x0``: a starting radiosity (the solution before the links were refined again);
    ``check``: progress inside the solve (:func:`core.transport.solve.solve`)."""
    patches = geo.patches
    rho = patch_albedo(scene, patches, albedo, settings.threads)
    E = np.pi * emission[patches.tri]
    # the ray transport takes the emitters' light on the patches from their own gather
    # (geo.emitter_light) and solves for the reflected radiosity alone
    emitter_light = geo.emitter_light(emission)
    E_total = E.copy() if emitter_light is None else rho * emitter_light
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
    if emitter_light is not None:
        return sol.radiosity + E, rho, E
    return sol.radiosity, rho, E


def shade(
    scene: Scene,
    settings: BakeSettings,
    valid: np.ndarray,
    geo: GeometryTerms,
    report: BakeReport,
    progress=None,
    solved: tuple | None = None,
) -> BakeResult:
    """Images from geometry terms and this scene's light values: no ray is cast.

    ``solved``: the patch radiosity and albedo :func:`geometry` already solved for these very
    lights (``report.solver`` and ``report.energy`` hold that solve); otherwise solved here."""
    progress = progress or Progress()
    light = _Light(scene, settings, geo, report, solved)
    result = BakeResult(images={}, report=report, hidden={}, emitting={},
                        object_names=[o.name for o in scene.objects])
    # (each object's part of the stage's progress by its texels; its albedo filter reports
    # inside it)
    order = sorted(geo.objects.items())
    sizes = np.array([ob.w * ob.h for _, ob in order], dtype=np.float64)
    ends = np.cumsum(sizes) / max(float(sizes.sum()), 1.0)
    for count, (oi, ob) in enumerate(order):
        span = Span(progress, "texels", 0.9 + 0.1 * (ends[count] - sizes[count] / max(
            float(sizes.sum()), 1.0)), 0.9 + 0.1 * ends[count])
        with report.stage("texels"):
            # (the values 0-0.6 of the object's span, the layers' dilation and seams the rest:
            # with the extra maps they are six layers)
            rgb, h_pi, sh = light.texel_values(oi, ob, span.part(0.0, 0.6))
            ao = None
            if ob.ao is not None:
                ao = np.zeros((len(ob.tri), 3))
                ao[ob.visible] = ob.ao[:, None]
            layers = ([rgb] + ([] if h_pi is None else [h_pi]) + list(sh)
                      + ([] if ao is None else [ao]))
            imgs = _object_images(scene, settings, report, result, oi, ob, layers,
                                  light.emission, span.part(0.6, 0.9))
        with report.stage("seams"):
            if ob.seams is not None:
                for k, img in enumerate(imgs):
                    img[..., :3], st = stitch(img[..., :3], ob.samples.coverage, *ob.seams)
                    if k == 0:
                        report.seams[scene.objects[oi].name] = st
                    span(0.9 + 0.1 * (k + 1) / len(imgs))
            result.images[oi] = imgs[0].astype(np.float32)
            if settings.keep_irradiance:
                result.irradiance[oi] = (result.images[oi] if h_pi is None
                                         else imgs[1].astype(np.float32))
            if ao is not None:
                result.ao[oi] = imgs.pop().astype(np.float32)
            if sh:
                result.directional[oi] = np.stack(imgs[-4:]).astype(np.float32)
        span(1.0)
    return result


class _Light:
    """This scene's light values applied to the geometry terms: the patch solve (unless
    given), and per object its texels' outgoing radiance (or irradiance / pi)."""

    def __init__(self, scene, settings, geo, report, solved):
        self.scene, self.settings, self.geo = scene, settings, geo
        self.albedo = np.clip(np.nan_to_num(scene.albedo, nan=0.0), 0.0, ALBEDO_MAX)
        self.emission = np.where(np.isfinite(scene.emission), np.maximum(scene.emission, 0.0),
                                 0.0)
        self.world = np.clip(np.nan_to_num(scene.world_color), 0.0, None)
        if solved is None:
            with report.stage("solve"):
                B, rho, E = solve_patches(scene, settings, geo, self.albedo, self.emission,
                                          report)
        else:
            (B, rho), E = solved, np.pi * self.emission[geo.patches.tri]
        self.group_exitance = np.pi * self.emission[geo.emitter_tri]  # (G, 3)
        self.texture_key = None  # (made on first use: the textures' fingerprint)
        # radiosity from reflection alone; the texel gather adds emission exactly
        self.values = ShadingLight(
            reflected=B - E, albedo=rho,
            colors=scene.lights.color if len(scene.lights) else None,
            world=self.world if (self.world > 0).any() else None,
            emitter_light=geo.emitter_light(self.emission), light_patch=geo.light_patch,
            escape=geo.escape, gathered=solved is not None, threads=settings.threads)

    def _direct_terms(self, ob):
        """The object's direct terms, footprint-filtered on shadow-edge and contact texels."""
        direct, lights_unit = ob.direct, ob.lights
        if len(ob.sub_parent):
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
        return direct, lights_unit

    def _indirect(self, ob) -> np.ndarray:
        """(s, 3) the object's indirect irradiance: its exact samples' and the fills'."""
        vals = np.zeros((len(ob.visible), 3))
        if len(ob.exact):
            exact_vals = ob.gather.irradiance(self.values)
            if ob.open_sky is not None:
                exact_vals = exact_vals + np.pi * self.world[None, :] * ob.open_sky[:, None]
            vals[ob.exact] = exact_vals
        replay(ob.plan, vals)
        if ob.indirect_footprint is not None:
            ob.indirect_footprint.apply(vals, self.values)
        H_ind = np.zeros((len(ob.tri), 3))
        H_ind[ob.visible] = vals
        return H_ind

    def texel_values(self, oi, ob, span) -> tuple:
        """(s, 3) what object ``oi``'s texel samples store (``settings.mode``), their
        irradiance / pi where ``settings.keep_irradiance`` asks for it apart (else None),
        and with ``settings.directional`` the four (s, 3) L1 coefficient layers (else ())."""
        scene, settings, tri = self.scene, self.settings, ob.tri
        direct, lights_unit = self._direct_terms(ob)
        H_dir = direct @ self.group_exitance if len(self.group_exitance) else 0.0
        H_light = lights_unit.T @ scene.lights.color if len(scene.lights) else 0.0
        H_ind = self._indirect(ob)
        H = H_dir + H_light + H_ind
        sh = () if ob.directional is None else self._directional(ob, direct, lights_unit,
                                                                 H_ind, span)
        if settings.mode != "radiance":
            return H / np.pi, None, sh
        alb = self.albedo[tri]
        if scene.textures is not None:
            alb = self._texture_albedo(oi, ob, span)
        return (self.emission[tri] + alb * H / np.pi,
                H / np.pi if settings.keep_irradiance else None, sh)

    def _directional(self, ob, direct, lights_unit, H_ind, span) -> list:
        """The four (s, 3) L1 coefficient layers of :mod:`core.texels.directional` (zero on
        hidden samples); progress in the last part of the object's ``span``."""
        scene, geo, dr, vis = self.scene, self.geo, ob.directional, ob.visible
        parts = {"indirect": H_ind[vis], "reflected": self.values.reflected,
                 "world": self.world if (self.world > 0).any() else None}
        if len(scene.lights):
            parts.update(lights=lights_unit[:, vis], light_colors=scene.lights.color,
                         light_shape=light_shape(scene.lights, dr.points, dr.frame))
        G = len(self.group_exitance)
        if G:
            parts["groups"] = direct[vis][:, :, None] * self.group_exitance[None, :, :]
            parts["group_shape"] = group_shape(
                dr.points, dr.frame, geo.patches.corners[geo.emitter_patches],
                geo.emitter_group, G, self.settings.two_sided_emission)
        coeffs = sh_coefficients(tilted_irradiance(dr, parts, span.part(0.8, 1.0)), dr.frame)
        layers = []
        for cf in coeffs:
            full = np.zeros((len(ob.tri), cf.shape[1]))
            full[vis] = cf
            layers.append(full)
        return layers

    def _texture_albedo(self, oi, ob, span) -> np.ndarray:
        """(s, 3) the texture's mean over each lightmap texel's footprint, around the texel's
        centre as in Cycles (not the sample pulled inside for the light); kept with the
        terms for a re-shade with the same textures and colours."""
        scene, tri = self.scene, ob.tri
        if self.texture_key is None:
            self.texture_key = scene.textures.fingerprint() + _array_key(self.albedo)
        kept = self.geo.texture_albedo.get(oi)
        if kept is not None and kept[0] == self.texture_key:
            return kept[1]
        alb = np.clip(
            texel_mean(scene.textures, tri, ob.samples.bary, scene.uvs[tri], (ob.w, ob.h),
                       self.albedo, threads=self.settings.threads, check=span.part(0.0, 0.8)),
            0.0,
            ALBEDO_MAX,
        )
        self.geo.texture_albedo[oi] = (self.texture_key, alb)
        return alb


def _array_key(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.blake2b(a.tobytes(), digest_size=16).hexdigest()


def _object_images(scene, settings, report, result, oi, ob, layers, emission,
                   check=None) -> list:
    """(h, w, 4) float64 per layer: the object's texel values (each (s, 3) of ``layers``) laid
    out and dilated into the padding, alike; its emitting and hidden texel maps into
    ``result`` (``emission``: the clamped emission); ``check(fraction)`` after each layer."""
    w, h, samples = ob.w, ob.h, ob.samples
    imgs = [np.zeros((h, w, 4), dtype=np.float64) for _ in layers]
    for img, rgb in zip(imgs, layers, strict=True):
        flat = img.reshape(-1, 4)
        flat[samples.pixel, :3] = rgb
        flat[samples.pixel, 3] = 1.0
    emitting = np.zeros(h * w, dtype=bool)
    emitting[samples.pixel] = (emission[ob.tri] > 0).any(axis=1)
    result.emitting[oi] = emitting.reshape(h, w)
    labels = np.full(h * w, -1, dtype=np.int64)
    labels[samples.pixel] = ob.island
    known = samples.coverage
    if settings.fix_hidden:
        # texels inside other geometry take their visible neighbours' values; a chart with
        # none (a box's bottom on a floor, a face flush against a wall) stays black, as
        # Cycles bakes it, padding and all
        if ob.hidden.any():
            seen = np.unique(ob.island[~ob.hidden])
            unseen = ob.hidden & ~np.isin(ob.island, seen)
            for img in imgs:
                img.reshape(-1, 4)[samples.pixel[unseen], :3] = 0.0
            known = known.copy().reshape(-1)
            known[samples.pixel[ob.hidden & ~unseen]] = False
            known = known.reshape(h, w)
        report.hidden_texels[scene.objects[oi].name] = int(ob.hidden.sum())
        hidden_map = np.zeros(h * w, dtype=bool)
        hidden_map[samples.pixel[ob.hidden]] = True
        result.hidden[oi] = hidden_map.reshape(h, w)
    for k, img in enumerate(imgs):
        img[..., :3] = dilate(img[..., :3], known, settings.padding + HIDDEN_FILL,
                              labels.reshape(h, w))
        if check is not None:
            check((k + 1) / len(imgs))
    return imgs
