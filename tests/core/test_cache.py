"""Cached geometry terms: re-shading with new light values casts no ray and stays right."""

import dataclasses

import numpy as np
import pytest
from radiosity_baker.core import preset
from radiosity_baker.core.model.scene import Lights
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.pipeline.cache import GeometryCache, geometry_key

from ..support.scenes import closed_cube, quad_grid
from .test_bake_core import F_PARALLEL, _mean_covered, _scene


def _squares():
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    emitter = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    return _scene(
        [receiver, emitter], [[0.5] * 3, [0.0] * 3], [[0.0] * 3, [1.0] * 3], [True, True], res=32
    )


@pytest.fixture
def rays_traced(monkeypatch):
    """Every ray any tracer casts and every tracer built, whatever the report says:
    ``counts["rays"]`` (the rays of every occlusion, intersection and segment call),
    ``counts["tracers"]``."""
    from radiosity_baker.core.geometry import rays

    counts = {"rays": 0, "tracers": 0}
    init = rays.Tracer.__init__

    def counted(name):
        method = getattr(rays.Tracer, name)

        def call(self, origins, *args, **kwargs):
            counts["rays"] += len(origins)
            return method(self, origins, *args, **kwargs)
        return call

    def built(self, *args, **kwargs):
        counts["tracers"] += 1
        init(self, *args, **kwargs)

    for name in ("occluded", "intersect", "segments_occluded"):
        monkeypatch.setattr(rays.Tracer, name, counted(name))
    monkeypatch.setattr(rays.Tracer, "__init__", built)
    return counts


# the dense path (what Automatic picks for these small scenes) and the two large ones: the
# geometry cache serves every transport
SOLVERS = pytest.mark.parametrize("solver", ["auto", "rays", "hierarchical"])


@SOLVERS
def test_identical_rebake_is_a_hit_with_no_rays_and_the_same_images(solver, rays_traced):
    scene = _squares()
    cache = GeometryCache()
    first = bake(scene, preset("default", solver=solver), cache=cache)
    assert first.report.cache["hit"] is False and first.report.rays["total"] > 0
    assert first.report.cache["stored"] is True
    # (a bake with a cache keeps its terms re-lightable: the same images as one without)
    alone = bake(scene, preset("default", solver=solver))
    for oi, img in first.images.items():
        np.testing.assert_array_equal(alone.images[oi], img)
    assert rays_traced["rays"] >= first.report.rays["total"] > 0
    rays_traced.update(rays=0, tracers=0)
    again = bake(scene, preset("default", solver=solver), cache=cache)
    assert rays_traced == {"rays": 0, "tracers": 0}  # (the back sides' checks included)
    assert again.report.cache["hit"] is True
    assert again.report.rays["total"] == 0
    for oi, img in first.images.items():
        np.testing.assert_array_equal(again.images[oi], img)


@SOLVERS
def test_new_emission_and_albedo_match_the_closed_form_without_rays(solver):
    scene = _squares()
    cache = GeometryCache()
    bake(scene, preset("default", solver=solver), cache=cache)
    scene.emission[scene.object_index == 1] = [3.0, 2.0, 0.5]
    scene.albedo[scene.object_index == 0] = [0.8, 0.2, 0.4]
    result = bake(scene, preset("default", solver=solver), cache=cache)
    assert result.report.cache["hit"] and result.report.rays["total"] == 0
    expect = np.array([0.8, 0.2, 0.4]) * F_PARALLEL * np.array([3.0, 2.0, 0.5])
    np.testing.assert_allclose(_mean_covered(result.images[0]), expect, rtol=0.02)
    np.testing.assert_allclose(_mean_covered(result.images[1]), [3.0, 2.0, 0.5], rtol=1e-6)


@SOLVERS
def test_furnace_rebaked_at_other_albedos_from_the_cache(solver):
    faces = closed_cube(2)
    scene = _scene(faces, [[0.5] * 3] * 6, [[1.0] * 3] * 6, [True] * 6, res=16)
    cache = GeometryCache()
    bake(scene, preset("draft", patch_size=0.25, solver=solver), cache=cache)
    for rho, brighter in ((0.9, True), (0.99, True), (0.9, False)):
        scene.albedo[:] = rho
        result = bake(scene, preset("draft", patch_size=0.25, solver=solver), cache=cache)
        if solver == "hierarchical" and brighter:
            # its links were refined for darker surfaces (too loose here: 13 % low at
            # 0.99 from links of 0.5): baked afresh
            assert not result.report.cache["hit"]
            assert result.report.cache["stale"] == "albedo"
        else:
            assert result.report.cache["hit"] and result.report.rays["total"] == 0
        for oi in range(6):
            np.testing.assert_allclose(_mean_covered(result.images[oi]), 1 / (1 - rho),
                                       rtol=0.005)


def _lit_floor(color):
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    wall = quad_grid([0, 1, 0], [1, 0, 0], [0, 0, 1], 2)[:, ::-1]  # y = 1, facing -y
    scene = _scene([floor, wall], [[0.5] * 3] * 2, [[0.0] * 3] * 2, [True, True], res=16)
    scene.lights = Lights(
        kind=np.array([0]), position=np.array([[0.5, 0.3, 0.8]]),
        direction=np.array([[0.0, 0.0, -1.0]]), axis_u=np.array([[1.0, 0, 0]]),
        axis_v=np.array([[0, 1.0, 0]]), color=np.array([color], float),
        radius=np.array([0.05]), spot_size=np.array([0.0]), spot_blend=np.array([0.0]),
        shape=np.array([0]), size=np.zeros((1, 2)), cast_shadow=np.array([True]),
        name=["Point"],
    )
    return scene


@SOLVERS
def test_light_power_and_colour_are_a_factor_and_the_layout_is_geometry(solver):
    cache = GeometryCache()
    scene = _lit_floor([100.0, 100.0, 100.0])
    first = bake(scene, preset("default", solver=solver), cache=cache)
    scene.lights.color = np.array([[300.0, 50.0, 10.0]])
    result = bake(scene, preset("default", solver=solver), cache=cache)
    assert result.report.cache["hit"] and result.report.rays["total"] == 0
    # a single light: every texel's light (direct and bounced) scales per channel
    for oi, img in first.images.items():
        cov = img[..., 3] == 1
        np.testing.assert_allclose(result.images[oi][cov, :3],
                                   img[cov, :3] * [3.0, 0.5, 0.1], rtol=1e-5, atol=1e-7)
    # moving the light is a new key: baked afresh
    scene.lights.position = np.array([[0.5, 0.3, 0.7]])
    moved = bake(scene, preset("default", solver=solver), cache=cache)
    assert moved.report.cache["hit"] is False and moved.report.rays["total"] > 0


def test_the_key_follows_geometry_uvs_layout_and_settings_only():
    scene = _lit_floor([100.0, 100.0, 100.0])
    valid = np.ones(len(scene.triangles), bool)
    key = geometry_key(scene, preset("default"), valid)
    same = dataclasses.replace(scene, albedo=scene.albedo * 0.5)
    assert geometry_key(same, preset("default", mode="irradiance", tolerance=1e-6), valid) == key
    moved = dataclasses.replace(scene, triangles=scene.triangles + 1e-6)
    assert geometry_key(moved, preset("default"), valid) != key
    uvs = dataclasses.replace(scene, uvs=scene.uvs * 0.5)
    assert geometry_key(uvs, preset("default"), valid) != key
    assert geometry_key(scene, preset("draft"), valid) != key
    lit = dataclasses.replace(scene, emission=scene.emission + (scene.object_index == 1)[:, None])
    assert geometry_key(lit, preset("default"), valid) != key  # a new emitter


def test_disk_cache_survives_a_new_process_object(tmp_path):
    scene = _squares()
    bake(scene, preset("draft"), cache=GeometryCache(directory=str(tmp_path)))
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].name.startswith("geometry-")
    fresh = GeometryCache(directory=str(tmp_path))
    result = bake(scene, preset("draft"), cache=fresh)
    assert result.report.cache["hit"] and result.report.rays["total"] == 0


def _corner(sun, emission, world):
    """A floor and a wall meeting at a corner (the final gather's near hits), a small
    emitting panel over them, a sun and the world: every kind of light the large path's
    records carry."""
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)
    wall = quad_grid([0, 1, 0], [1, 0, 0], [0, 0, 1], 4)[:, ::-1]  # y = 1, facing -y
    panel = quad_grid([0.4, 0.4, 0.6], [0, 0.2, 0], [0.2, 0, 0], 4)  # facing down
    scene = _scene([floor, wall, panel], [[0.6, 0.5, 0.4], [0.3, 0.6, 0.5], [0.0] * 3],
                   [[0.0] * 3, [0.0] * 3, emission], [True, True, False], res=24)
    scene.lights = Lights(
        kind=np.array([2]), position=np.zeros((1, 3)),
        direction=np.array([[0.3, 0.5, -0.81]]) / np.linalg.norm([0.3, 0.5, -0.81]),
        axis_u=np.array([[1.0, 0, 0]]), axis_v=np.array([[0, 1.0, 0]]),
        color=np.array([sun], float), radius=np.array([0.01]), spot_size=np.array([0.0]),
        spot_blend=np.array([0.0]), shape=np.array([0]), size=np.zeros((1, 2)),
        cast_shadow=np.array([True]), name=["Sun"],
    )
    scene.world_color = np.asarray(world, float)
    return scene


def _relit(scene, sun, emission, world, albedo=None):
    scene.lights.color = np.array([sun], float)
    scene.emission[scene.object_index == 2] = emission
    scene.world_color = np.asarray(world, float)
    if albedo is not None:
        scene.albedo[scene.object_index == 0] = albedo
    return scene


@pytest.mark.parametrize("solver", ["rays", "hierarchical"])
def test_the_large_path_relit_from_the_cache_is_linear_and_casts_no_ray(solver, rays_traced):
    # what the final gather's rays met (patches, near hits' lights per light at unit colour,
    # open shares) is kept, so a re-shade is linear in every light value: two re-shades
    # add up to the re-shade of their sum (to the solve's tolerance)
    settings = preset("draft", solver=solver, tolerance=1e-9)
    scene = _corner([3.0, 3.0, 3.0], [5.0, 5.0, 5.0], [0.2, 0.2, 0.2])
    cache = GeometryCache()
    first = bake(scene, settings, cache=cache)
    assert first.report.rays["indirect"] > 0
    a = ([2.0, 1.0, 0.5], [4.0, 6.0, 2.0], [0.1, 0.2, 0.3])
    b = ([1.0, 3.0, 2.0], [1.0, 0.5, 3.0], [0.3, 0.1, 0.05])
    both = [np.add(x, y) for x, y in zip(a, b, strict=True)]
    images = []
    rays_traced.update(rays=0, tracers=0)
    for values in (a, b, both):
        result = bake(_relit(scene, *values), settings, cache=cache)
        assert result.report.cache["hit"] and result.report.rays["total"] == 0
        images.append(result.images)
    assert rays_traced == {"rays": 0, "tracers": 0}
    for oi in (0, 1):
        cov = images[0][oi][..., 3] == 1
        summed = images[0][oi][cov, :3] + images[1][oi][cov, :3]
        np.testing.assert_allclose(images[2][oi][cov, :3], summed, rtol=1e-4,
                                   atol=1e-4 * summed.mean())


@pytest.mark.parametrize("solver", ["rays", "hierarchical"])
def test_the_large_path_relit_from_the_cache_matches_a_fresh_bake(solver):
    # the same rays (same seeds) lit afresh: only the choices made for the first light
    # values (patch refinement, the adaptive fill's plan, footprint flags) differ
    settings = preset("draft", solver=solver)
    scene = _corner([3.0, 3.0, 3.0], [5.0, 5.0, 5.0], [0.2, 0.2, 0.2])
    cache = GeometryCache()
    bake(scene, settings, cache=cache)
    new = ([1.0, 4.0, 2.0], [8.0, 2.0, 1.0], [0.4, 0.1, 0.2], [0.4, 0.5, 0.6])
    relit = bake(_relit(scene, *new), settings, cache=cache)
    assert relit.report.cache["hit"] and relit.report.rays["total"] == 0
    fresh = bake(_relit(_corner([3.0] * 3, [5.0] * 3, [0.2] * 3), *new), settings)
    for oi in (0, 1):
        cov = fresh.images[oi][..., 3] == 1
        got, want = relit.images[oi][cov, :3], fresh.images[oi][cov, :3]
        np.testing.assert_allclose(got.mean(axis=0), want.mean(axis=0), rtol=0.002)
        assert np.abs(got - want).mean() < 0.005 * want.mean()


def test_the_large_path_keeps_no_records_past_their_memory_share(monkeypatch):
    # records past RECORD_SHARE of the memory budget are dropped: the bake's images stay,
    # a warning says so, and the terms are not cached (a re-bake is a full one)
    from radiosity_baker.core.pipeline import texel_stages

    settings = preset("draft", solver="rays")
    scene = _corner([3.0, 3.0, 3.0], [5.0, 5.0, 5.0], [0.2, 0.2, 0.2])
    alone = bake(scene, settings)
    monkeypatch.setattr(texel_stages, "RECORD_SHARE", 1e-12)
    cache = GeometryCache()
    first = bake(scene, settings, cache=cache)
    assert first.report.cache["stored"] is False and len(cache) == 0
    assert any("records passed" in w for w in first.report.warnings)
    for oi, img in alone.images.items():
        np.testing.assert_array_equal(first.images[oi], img)
    again = bake(scene, settings, cache=cache)
    assert again.report.cache["hit"] is False and again.report.rays["total"] > 0


def test_a_rebake_with_the_same_textures_keeps_their_filtered_albedo(monkeypatch):
    # the texture filter is most of a textured scene's re-shade: kept with the terms while
    # the textures and colours are the same, filtered again when a pixel changes
    from radiosity_baker.core.materials.textures import LINEAR, REPEAT, Textures
    from radiosity_baker.core.pipeline import shade as shade_mod

    scene = _squares()
    rng = np.random.default_rng(2)
    image = rng.random((16, 16, 3)).astype(np.float32)
    receiver = np.flatnonzero(scene.object_index == 0)
    tri_texture = np.where(scene.object_index == 0, 0, -1)
    scene.textures = Textures([image], tri_texture, scene.uvs * 3.0, [REPEAT], [LINEAR])
    calls = {"n": 0}
    real = shade_mod.texel_mean

    def counted(*args, **kwargs):
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(shade_mod, "texel_mean", counted)
    cache = GeometryCache()
    first = bake(scene, preset("draft"), cache=cache)
    assert calls["n"] == 2 and len(receiver)  # (once per baked object)
    again = bake(scene, preset("draft"), cache=cache)
    assert again.report.cache["hit"] and calls["n"] == 2
    np.testing.assert_array_equal(again.images[0], first.images[0])
    darker_image = image.copy()
    darker_image[:8] *= 0.5  # half the texture darker (as a re-read scene has it: anew)
    scene.textures = Textures([darker_image], tri_texture, scene.uvs * 3.0, [REPEAT], [LINEAR])
    darker = bake(scene, preset("draft"), cache=cache)
    assert darker.report.cache["hit"] and calls["n"] == 4
    fresh = bake(scene, preset("draft"))
    np.testing.assert_allclose(darker.images[0], fresh.images[0], rtol=1e-5, atol=1e-7)
    assert darker.images[0][..., :3].mean() < 0.95 * first.images[0][..., :3].mean()
