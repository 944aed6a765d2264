"""The bake's input checks: finite geometry, degenerate and coincident faces."""

from __future__ import annotations

import numpy as np

from ..geometry.patches import triangle_areas_normals, valid_triangles
from ..model.errors import InputError
from ..model.report import BakeReport
from ..model.scene import Scene
from ..model.settings import MODES, BakeSettings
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
    bad_albedo = (
        ~np.isfinite(scene.albedo).all(axis=1)
        | (scene.albedo < 0).any(axis=1)
        | (scene.albedo > 1.0).any(axis=1)
    )
    bad_emission = ~np.isfinite(scene.emission).all(axis=1) | (scene.emission < 0).any(axis=1)
    for bad, what in ((bad_albedo, "albedo outside [0, 1]: clamped"),
                      (bad_emission, "negative or non-finite emission: clamped to 0")):
        per_obj = np.bincount(scene.object_index[bad & valid], minlength=len(scene.objects))
        for oi in np.flatnonzero(per_obj):
            report.warnings.append(f"{scene.objects[oi].name}: {per_obj[oi]} triangles had {what}")
    emission = np.where(np.isfinite(scene.emission), np.maximum(scene.emission, 0.0), 0.0)
    lights_on = len(scene.lights) and (scene.lights.color > 0).any()
    world_on = (scene.world_color > 0).any()
    if not (emission[valid] > 0).any() and not lights_on and not world_on:
        raise InputError(
            "the scene has no light: no emissive material, no Blender light and a black world"
        )
    return valid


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
