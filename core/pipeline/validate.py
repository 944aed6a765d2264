"""The bake's input checks: finite geometry, degenerate and coincident faces, and the back
sides the bake adds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.patches import triangle_areas_normals, valid_triangles
from ..model.errors import InputError
from ..model.progress import Span
from ..model.progress_model import VALIDATE_SHARE
from ..model.report import BakeReport
from ..model.scene import Scene
from ..model.settings import MODES, BakeSettings
from ..sources.back_sides import chosen_back_sides
from ..texels.coincident import COINCIDENT_DISTANCE, coplanar_pairs


def check_inputs(scene: Scene, settings: BakeSettings, report: BakeReport) -> np.ndarray:
    """Validate the scene; return the mask of usable triangles and fill warnings."""
    if settings.mode not in MODES:
        raise InputError(f"unknown mode {settings.mode!r}; use {' or '.join(map(repr, MODES))}")
    if len(scene.triangles) == 0:
        raise InputError("the scene has no triangles to bake")
    if not any(o.bake for o in scene.objects):
        raise InputError("no object is selected for baking")
    diag = scene.diagonal
    valid = valid_triangles(scene.triangles, settings.tolerances.degenerate_area * diag**2)
    dropped = np.flatnonzero(~valid)
    if len(dropped):
        per_obj = np.bincount(scene.object_index[dropped], minlength=len(scene.objects))
        for oi in np.flatnonzero(per_obj):
            report.warnings.append(
                f"{scene.objects[oi].name}: {per_obj[oi]} degenerate or non-finite "
                "triangles skipped"
            )
    # albedo in (ALBEDO_MAX, 1] (a white material) is clamped silently: a closed room of
    # albedo 1 has no finite solution, and 0.9999 differs from 1 by less than any texture
    clamped_colors(scene.albedo[valid], scene.emission[valid], scene.object_index[valid],
                   [o.name for o in scene.objects], report.warnings)
    lights_on = bool(len(scene.lights) and (scene.lights.color > 0).any())
    require_light(scene.emission[valid], lights_on, scene.world_color)
    return valid


@dataclass
class Prepared:
    """What the checks of a scene's geometry found (kept with its geometry terms: a re-bake
    from the cache casts none of their rays): the pairs of :func:`coincident_faces`, the
    triangles whose back sides the bake adds (:func:`core.sources.back_sides.add_back_sides`),
    and what they reported."""

    twins: tuple
    contacts: tuple
    backs: np.ndarray
    warnings: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)

    def to_report(self, report: BakeReport) -> None:
        report.warnings.extend(self.warnings)
        report.skipped.update(self.skipped)


def prepare(scene: Scene, valid: np.ndarray, settings: BakeSettings, progress) -> Prepared:
    """The geometry checks of a scene (:class:`Prepared`), in the first
    ``VALIDATE_SHARE`` of the bake's progress."""
    found = BakeReport()
    twins, contacts = coincident_faces(scene, valid, found)
    progress.check("patches", 0.3 * VALIDATE_SHARE)
    backs = chosen_back_sides(scene, valid, settings, found,
                              check=Span(progress, "patches", 0.3 * VALIDATE_SHARE,
                                         VALIDATE_SHARE))
    return Prepared(twins=twins, contacts=contacts, backs=backs, warnings=found.warnings,
                    skipped=found.skipped)


def coincident_faces(scene: Scene, valid: np.ndarray, report: BakeReport):
    """Pairs of usable triangles lying on each other, facing the same way (z-fighting, one
    warning per object that has them) and facing opposite ways (touching: their overlap is
    hidden) (:func:`core.texels.coincident.coplanar_pairs`)."""
    tris = np.where(valid[:, None, None], scene.triangles, np.nan)
    twins, contacts = coplanar_pairs(tris, COINCIDENT_DISTANCE * scene.diagonal)
    faces = np.unique(np.concatenate(twins))
    if len(faces):
        area, _ = triangle_areas_normals(scene.triangles[faces])
        obj = scene.object_index[faces]
        for oi in np.unique(obj):
            report.warnings.append(
                f"{scene.objects[oi].name}: {int((obj == oi).sum())} faces "
                f"({area[obj == oi].sum():.3g} m²) lie on other faces facing the same way "
                "(z-fighting); baked as lit from outside"
            )
    return twins, contacts


#: the one-line error of a scene nothing lights
NO_LIGHT = ("the scene has no emitters: add a light, give a material an Emission Strength above 0 "
            "or give the world a colour")


def clamped_colors(albedo, emission, object_index, names, warnings):
    """Albedo into [0, 1] and emission to finite values >= 0, with one warning per object
    that names it and counts its triangles (the add-on reads colours through this, the core
    checks its input with it).

    Parameters
    ----------
    albedo, emission : (n, 3) float
    object_index : (n,) int
    names : list of str
        Each object's name.
    warnings : list of str
        Appended to.

    Returns
    -------
    albedo, emission : (n, 3) float
    """
    albedo = np.asarray(albedo, dtype=np.float64)
    emission = np.asarray(emission, dtype=np.float64)
    bad_albedo = ~(np.isfinite(albedo) & (albedo >= 0.0) & (albedo <= 1.0)).all(axis=1)
    bad_emission = ~(np.isfinite(emission) & (emission >= 0.0)).all(axis=1)
    for what, bad, fix in (
        ("a diffuse colour outside [0, 1]", bad_albedo, "clamped to [0, 1]"),
        ("a negative or non-finite emission", bad_emission, "clamped to 0"),
    ):
        if bad.any():
            counts = np.bincount(object_index[bad], minlength=len(names))
            for oi in np.flatnonzero(counts):
                warnings.append(
                    f"object '{names[oi]}': {int(counts[oi])} triangles have {what}: {fix}")
    albedo = np.clip(np.nan_to_num(albedo, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    emission = np.where(np.isfinite(emission), np.maximum(emission, 0.0), 0.0)
    return albedo, emission


def require_light(emission, lights_on: bool, world) -> None:
    """Refuse (:data:`NO_LIGHT`) a scene with no emission above 0, no light of a colour above
    0 and a black world."""
    emission = np.asarray(emission, dtype=np.float64)
    if not ((np.where(np.isfinite(emission), emission, 0.0) > 0).any() or lights_on
            or (np.nan_to_num(np.asarray(world, dtype=np.float64)) > 0).any()):
        raise InputError(NO_LIGHT)
