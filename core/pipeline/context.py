"""What every stage of a bake's geometry shares: the scene, its settings, the report and the
progress, the one random stream, the clamped materials and the ray tracer over the occluders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.hidden import HIDDEN_REACH, backface_fraction, hidden_samples
from ..geometry.patches import triangle_areas_normals
from ..geometry.rays import Tracer, make_tracer
from ..geometry.shaft import plane_groups
from ..model.chunks import TEXEL_BLOCK
from ..model.parallel import ordered_map
from ..model.progress_model import VALIDATE_SHARE
from ..model.report import BakeReport
from ..model.scene import ALBEDO_MAX, Scene
from ..model.settings import BakeSettings
from ..sources.back_sides import back_emitter_mask, has_back_side
from ..texels.final_gather import RayGatherer


@dataclass
class Context:
    """The fixed inputs of a bake's stages (:func:`make_context`).

    ``valid``: the usable triangles; ``rng``: the bake's one random stream (the stages draw
    from it in their order); ``offset``: ray origins off the surface; ``albedo`` and
    ``emission`` clamped; ``back_mask``: the added back sides of emitters (they lie on their
    fronts and block nothing); ``tracer``: rays against the other valid triangles
    (``occluding``); ``world`` and ``world_on``: the world colour and whether it lights
    anything; ``tri_normal`` and ``planes``: each triangle's normal and its plane group
    (shaft culling, the link tree)."""

    scene: Scene
    settings: BakeSettings
    report: BakeReport
    progress: object
    valid: np.ndarray
    rng: np.random.Generator
    diag: float
    offset: float
    albedo: np.ndarray
    emission: np.ndarray
    back_mask: np.ndarray
    occluding: np.ndarray
    tracer: Tracer
    world: np.ndarray
    world_on: bool
    tri_normal: np.ndarray | None = None
    planes: np.ndarray | None = None

    @property
    def weld(self) -> float:
        """Positions closer than this are the same point (scene units)."""
        return self.settings.tolerances.weld * self.diag

    def hidden_points(self, points, normals, check) -> np.ndarray:
        """Which points lie inside other geometry (:func:`hidden_points` with this bake's
        tracer and reach)."""
        return hidden_points(points, normals, self.tracer, self.offset, HIDDEN_REACH * self.diag,
                             self.settings.threads, check)

    def open_share(self, points, normals, owner, m, rays) -> np.ndarray:
        """:func:`open_share` with this bake's tracer."""
        return open_share(points, normals, owner, m, self.tracer, self.offset, rays)

    def ray_gatherer(self, patches) -> RayGatherer:
        """Rays into ``patches`` (the final gather, the ray transport)."""
        scene, back_mask = self.scene, self.back_mask
        two_sided = has_back_side(scene.triangles, scene.triangles[back_mask])
        return RayGatherer(
            patches.corners, back_mask[patches.tri],
            two_sided[patches.tri] if two_sided is not None else np.zeros(len(patches), bool),
            threads=self.settings.threads)


def make_context(scene: Scene, settings: BakeSettings, valid: np.ndarray, report: BakeReport,
                 progress) -> Context:
    """The bake's shared inputs and its tracer (the ``ray_setup`` stage)."""
    rng = np.random.default_rng(settings.seed)
    diag = scene.diagonal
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
    return Context(scene=scene, settings=settings, report=report, progress=progress,
                   valid=valid, rng=rng, diag=diag,
                   offset=settings.tolerances.ray_offset * diag, albedo=albedo,
                   emission=emission, back_mask=back_mask, occluding=occluding, tracer=tracer,
                   world=world, world_on=bool((world > 0).any()))


def add_planes(ctx: Context) -> None:
    """Each valid triangle's normal and plane group (``ctx.tri_normal``, ``ctx.planes``)."""
    scene, valid = ctx.scene, ctx.valid
    _, ctx.tri_normal = triangle_areas_normals(np.where(valid[:, None, None], scene.triangles,
                                                        0.0))
    ctx.planes = plane_groups(
        np.where(valid[:, None, None], scene.triangles, 0.0), ctx.tri_normal,
        scene.object_index, 1e-6 * ctx.diag,
    )


def hidden_points(points, normals, tracer, offset, length, threads, check) -> np.ndarray:
    """:func:`hidden_samples` of many points, TEXEL_BLOCK at a time, ``threads`` blocks at
    once, with ``check(share done)`` after each block (progress; it may raise)."""
    out = np.zeros(len(points), dtype=bool)

    def block(a):
        sl = slice(a, a + TEXEL_BLOCK)
        out[sl] = hidden_samples(points[sl], normals[sl], tracer, offset, length)
        return a

    for a in ordered_map(block, range(0, len(points), TEXEL_BLOCK), threads):
        check(min(1.0, (a + TEXEL_BLOCK) / len(points)))
    return out


def open_share(points, normals, owner, m, tracer, offset, rays):
    """(m,) share of each patch's hemisphere open to the world: the mean over its points
    ``points`` / ``normals`` (``owner`` gives each point's patch) of the stratified rays
    that hit nothing; 0 for a patch without points (wholly inside other geometry: it sees
    no sky, where 1 lit it by the whole world)."""
    covered = backface_fraction(points, normals, tracer, offset, rays, any_face=True)
    cnt = np.bincount(owner, minlength=m)
    open_ = 1.0 - np.bincount(owner, weights=covered, minlength=m) / np.maximum(cnt, 1)
    return np.where(cnt > 0, np.clip(open_, 0.0, 1.0), 0.0)
