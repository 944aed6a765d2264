"""Patch refinement where the direct light varies: children partition their parents."""

import numpy as np
from radiosity_baker.core import Lights, preset
from radiosity_baker.core.geometry.patches import (
    make_patches,
    refine_patches,
    triangle_areas_normals,
)
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.model.scene import POINT, SQUARE, SUN
from radiosity_baker.core.pipeline import patch_stages, refine
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.pipeline.refine import varying_patches

from ..support.scenes import RecordProgress, cornell_scene, quad_grid


def test_children_partition_their_parents():
    rng = np.random.default_rng(0)
    tris = rng.random((6, 3, 3))
    p = make_patches(tris, np.full((6, 3), 0.5), np.zeros((6, 3)), 0.2)
    mask = rng.random(len(p)) < 0.4
    r = refine_patches(p, mask)
    assert len(r) == len(p) + 3 * mask.sum()
    np.testing.assert_allclose(np.bincount(r.tri, r.area), np.bincount(p.tri, p.area))
    _, n = triangle_areas_normals(r.corners)
    assert (np.einsum("ij,ij->i", n, r.normal) > 0.999).all()  # winding kept


def test_only_patches_across_a_shadow_edge_are_split():
    # a plate at z = 0.5 shadows part of the floor from a point light at z = 2
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)
    plate = quad_grid([-0.5, -0.5, 0.5], [0.95, 0, 0], [0, 2.0, 0], 1)[:, ::-1]  # faces down
    p = make_patches(floor, np.full((len(floor), 3), 0.5), np.zeros((len(floor), 3)), 0.1)
    tracer = make_tracer(np.concatenate([floor, plate]))
    lights = Lights(
        kind=np.array([POINT]),
        position=np.array([[0.5, 0.5, 2.0]]),
        direction=np.array([[0, 0, -1.0]]),
        axis_u=np.array([[1.0, 0, 0]]),
        axis_v=np.array([[0, 1.0, 0]]),
        color=np.array([[10.0] * 3]),
        radius=np.zeros(1),
        spot_size=np.zeros(1),
        spot_blend=np.zeros(1),
        shape=np.array([SQUARE]),
        size=np.ones((1, 2)),
        cast_shadow=np.array([True]),
        name=["L"],
    )
    split = varying_patches(
        p, lights, np.zeros(3), tracer, 1e-6, 1.7, preset("default"), np.random.default_rng(0)
    )
    # the plate's edge x = 0.45 at z = 0.5, seen from the light at x = 0.5, z = 2, casts the
    # shadow edge x = 0.5 - 0.05 * 2 / 1.5 onto the floor
    edge = 0.5 - 0.05 * 2 / 1.5
    xs = p.corners[:, :, 0]
    across = (xs.min(axis=1) < edge) & (xs.max(axis=1) > edge)
    assert split.any() and not split[~across].any()


def test_patch_refinement_probes_in_blocks_report_progress(monkeypatch):
    # the refinement's probes run PROBE_BLOCK patches at a time with a progress check after
    # each block: blocks of 7 patches split the same patches as one block up to borderline
    # ones (the probes' random light samples are drawn per block, so a patch whose spread is
    # at the threshold may flip; measured 521 against 530 patches after three levels)
    from radiosity_baker.core.pipeline import bake as core_bake

    scene = cornell_scene(n=2)
    one = core_bake.bake(scene, preset("draft"))
    monkeypatch.setattr(refine, "PROBE_BLOCK", 7)
    rec = RecordProgress()
    many = core_bake.bake(scene, preset("draft"), rec)
    assert abs(many.report.patches / one.report.patches - 1) < 0.03
    assert one.report.patches_refined > 0
    probe = [f for s, f in rec.seen if s == "patches" and 0 < f < 0.05]
    assert len(set(probe)) > 10 and np.all(np.diff(probe) >= 0)


def _plate_over_ground(ground_res=64, plate_res=16, W=0.3):
    """A 12 m ground (2 triangles) under a 0.3 m x 4 m plate 0.5 m above it, lit by a sun from
    straight above (the plate's shadow is a 0.3 m strip across both ground triangles). The
    plate is a 1 mm slab: two faces in one plane facing apart touch, and Cycles bakes them
    black (tests/core/test_coincident.py)."""
    from radiosity_baker.core import ObjectInfo, Scene

    from .test_lights import lights

    ground = quad_grid([-6, -6, 0], [12, 0, 0], [0, 12, 0], 1)
    top = quad_grid([-W / 2, -2, 0.5], [W, 0, 0], [0, 4, 0], 1)
    under = quad_grid([-W / 2, -2, 0.499], [0, 4, 0], [W, 0, 0], 1)  # faces the ground
    uv = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2]
    parts = [("Ground", ground, (ground_res, ground_res)), ("Top", top, (4, 4)),
             ("Under", under, (plate_res, plate_res))]
    tris = np.concatenate([p[1] for p in parts])
    return Scene(
        triangles=tris,
        albedo=np.full((len(tris), 3), 0.7),
        emission=np.zeros((len(tris), 3)),
        object_index=np.repeat(np.arange(3), [len(p[1]) for p in parts]),
        uvs=np.concatenate([uv] * 3),
        objects=[ObjectInfo(p[0], True, p[2]) for p in parts],
        lights=lights(kind=[SUN], direction=[[0, 0, -1.0]], color=[[3.0] * 3]),
    )


def test_a_thin_shadow_on_a_large_patch_is_found_and_followed_down(monkeypatch):
    # with REFINE_PROBES points on each of the ground's two 72 m^2 patches the 0.3 m shadow
    # strip is missed; one probe per 8 ground texels finds it, and the later levels split only
    # the children that straddle it (the preset's levels: the look probes' extra levels off)
    from radiosity_baker.core.pipeline import bake as core_bake

    monkeypatch.setattr(patch_stages, "LOOK_LEVELS", 0)

    scene = _plate_over_ground()
    # (the ground's two triangles stay whole; with 6 patches the per-level budget would allow
    # one split)
    settings = preset("default", patch_size=20.0, refine_budget=1.0)
    patches = make_patches(scene.triangles, scene.albedo, scene.emission, 20.0)
    args = (patches, scene.lights, np.zeros(3), make_tracer(scene.triangles), 1e-6, 17.0,
            settings, np.random.default_rng(0))
    assert not varying_patches(*args)[:2].any()
    texel = 12.0 / 64
    per_probe = np.full(len(patches), refine.REFINE_PROBE_TEXELS * texel**2)
    assert varying_patches(*args, probe_area=per_probe)[:2].all()
    deep = core_bake.bake(scene, settings)
    one = core_bake.bake(scene, preset("default", patch_size=20.0, refine_budget=1.0,
                                       refine_levels=1))
    assert one.report.patches_refined >= 2
    # later levels split only children across the strip's two edges (a few per level and
    # triangle), not every child
    extra = deep.report.patches_refined - one.report.patches_refined
    assert 0 < extra < 8 * (settings.refine_levels - 1) * 2


def test_the_underside_of_a_plate_sees_the_shadowed_ground_as_fine_patches_do():
    # the plate's underside gathers the ground right below it, which its own shadow darkens:
    # the refined coarse ground must give it about the light a uniformly fine ground gives
    # (0.5 m and 0.25 m patches agree within 1.3 %; measured -0.8 %). The two unrefined
    # ground patches' sunlit mean gave +45 %; their near hits now read the sun where they
    # are (final_gather.near_light): -15 %, still far from the refined ground
    scene = _plate_over_ground(W=1.0)
    i = scene.objects.index(next(o for o in scene.objects if o.name == "Under"))

    def under(**kw):
        img = bake(scene, preset("default", **kw)).images[i]
        return img[..., :3][img[..., 3] > 0].mean()

    ref = under(patch_size=0.5, refine_levels=0, solver="dense")
    coarse, refined = under(patch_size=20.0, refine_levels=0), under(patch_size=20.0)
    assert abs(refined / ref - 1) < 0.1
    assert abs(coarse / ref - 1) > 2 * abs(refined / ref - 1)


def test_a_coarse_ground_under_a_fine_plate_is_probed_at_the_plate_s_scale():
    # a ground whose own lightmap is coarse (4 x 4 texels of 3 m: a level's distant skirt)
    # under a plate baked finely: probed at one point per 8 of its own texels, the ground's
    # two patches miss the plate's 1 m shadow and the underside gathers their sunlit mean
    # (truck_town: the racetrack's underside over the skirt, +13 %); probed at the density
    # its patches may be split down to, they find it
    scene = _plate_over_ground(ground_res=4, plate_res=16, W=1.0)
    i = scene.objects.index(next(o for o in scene.objects if o.name == "Under"))

    def under(s, **kw):
        img = bake(s, preset("default", **kw)).images[i]
        return img[..., :3][img[..., 3] > 0].mean()

    ref = under(_plate_over_ground(W=1.0), patch_size=0.5, refine_levels=0, solver="dense")
    assert abs(under(scene, patch_size=20.0) / ref - 1) < 0.1


def _plate_over_wide_ground(G):
    """A 4 m x 20 m plate (its top 0.3 m over its underside) 1 m above a G x G ground of 2
    triangles (a level's skirt under a racetrack), a slanted sun and a sky: the ground's
    patches are G / 6 wide."""
    from radiosity_baker.core import ObjectInfo, Scene

    from .test_lights import lights

    g = G / 2
    ground = quad_grid([-g, -g, 0], [G, 0, 0], [0, G, 0], 1)
    top = quad_grid([-10, -2, 1.3], [20, 0, 0], [0, 4, 0], 1)
    under = quad_grid([-10, -2, 1.0], [0, 4, 0], [20, 0, 0], 1)  # faces the ground
    uv = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2]
    parts = [("Ground", ground, (8, 8)), ("Top", top, (8, 8)), ("Under", under, (32, 32))]
    tris = np.concatenate([p[1] for p in parts])
    return Scene(
        triangles=tris,
        albedo=np.full((len(tris), 3), 0.5),
        emission=np.zeros((len(tris), 3)),
        object_index=np.repeat(np.arange(3), [len(p[1]) for p in parts]),
        uvs=np.concatenate([uv] * 3),
        objects=[ObjectInfo(p[0], True, p[2]) for p in parts],
        lights=lights(kind=[SUN], direction=[[-0.3214, 0.5567, -0.766]], color=[[3.0] * 3]),
        world_color=np.array([0.35, 0.45, 0.6]),
    )


def test_the_ground_a_plate_s_underside_looks_at_is_refined_on_a_wide_ground():
    # under a plate over a 2 km ground, the ground's 333 m patches hold the plate's shadow in
    # a corner their stratified probes miss, and six levels halve them only to 5 m: the
    # underside gathered their sunlit mean, 2.5 to 3 times the light it gets over a 40 m
    # ground (its view of the ground beyond 20 m is under 0.3 % of its hemisphere). Look
    # probes, where the plate's normals meet the ground, find the shadow and follow it down
    # six more levels there
    i = 2

    def under(G):
        img = bake(_plate_over_wide_ground(G), preset("default", solver="dense")).images[i]
        return img[..., :3][img[..., 3] > 0].mean()

    assert abs(under(2000.0) / under(40.0) - 1) < 0.1


def test_a_patch_without_visible_points_sees_no_sky():
    # (a patch wholly inside other geometry has no visible point left to cast its sky rays
    # from: it took the whole world, 1, and lit what was around it)
    from radiosity_baker.core.pipeline.context import open_share

    tris = quad_grid([-1, -1, 1], [2, 0, 0], [0, 2, 0], 1)  # a roof over patch 0's point
    pts = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 0.0]])
    up = np.array([[0, 0, 1.0]] * 2)
    share = open_share(pts, up, np.array([0, 2]), 3, make_tracer(tris), 1e-6, 64)
    assert share[0] < 0.5 and share[2] == 1.0 and share[1] == 0.0


def test_the_emitter_bound_holds_and_far_probes_cast_no_rays_at_the_emitters():
    # a 1 m emitting square over a floor 400 m long, a plate casting a shadow next to the
    # square: the bound is above the emitter's exact unoccluded light everywhere, and the
    # probes of patches whose bound is under EMITTER_NEGLIGIBLE of the brightest cast no
    # ray at the emitter (the split patches are those across the shadow near it)
    from radiosity_baker.core.transport.gather import gather_irradiance

    floor = np.concatenate([quad_grid([-200 + 8 * i, -2, 0], [8, 0, 0], [0, 4, 0], 1)
                            for i in range(50)])
    lamp = quad_grid([-0.5, -0.5, 2.0], [1, 0, 0], [0, 1, 0], 1)[:, ::-1]  # faces down
    plate = quad_grid([0.6, -1, 1.0], [1, 0, 0], [0, 2, 0], 1)[:, ::-1]
    tris = np.concatenate([floor, lamp, plate])
    emission = np.zeros((len(tris), 3))
    emission[len(floor):len(floor) + 2] = 5.0
    p = make_patches(tris, np.full((len(tris), 3), 0.5), emission, 0.5)
    cand = np.flatnonzero(p.tri < len(floor))
    bound = refine.emitter_bound(p, cand)
    em = np.flatnonzero((p.emission > 0).any(axis=1))
    pts = p.corners[cand].reshape(-1, 3) * 0.999 + p.centroid[cand].repeat(3, 0) * 0.001
    exact, _ = gather_irradiance(pts, np.tile([0.0, 0, 1], (len(pts), 1)), p.corners[em],
                                 np.pi * p.emission[em].sum(axis=1, keepdims=True), None,
                                 1e-6, 8, np.random.default_rng(0), near=None)
    assert (exact[:, 0].reshape(-1, 3).max(axis=1) <= bound * (1 + 1e-9)).all()
    assert np.isfinite(bound).sum() > 0.9 * len(cand)
    # probes: the far ones cast no ray at the emitters
    calls = []
    real = refine.gather_irradiance

    def spy(points, normals, corners, W, tracer, *a, **k):
        calls.append((len(points), tracer is not None))
        return real(points, normals, corners, W, tracer, *a, **k)

    tracer = make_tracer(tris)
    refine.gather_irradiance = spy
    try:
        split = varying_patches(p, Lights.empty(),
                                 np.zeros(3), tracer, 1e-6, 400.0, preset("default"),
                                 np.random.default_rng(0), candidates=p.tri < len(floor))
    finally:
        refine.gather_irradiance = real
    free = sum(n for n, traced in calls if not traced)
    traced = sum(n for n, traced in calls if traced)
    # measured: 146,304 probe points unshadowed, 26,496 traced; 79 patches split
    assert free > 0.5 * (free + traced)  # most of the 400 m floor is far from the lamp
    xs = p.corners[split][:, :, 0]
    assert split.any() and (np.abs(xs).min(axis=1) < 8).all()
