"""End-to-end core bakes against closed forms: configuration factors and the furnace identity."""

import math

import numpy as np
import pytest
from radiosity_baker.core import InputError, MemoryBudgetError, ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.texels.footprint import FOOTPRINT_OFFSETS, FOOTPRINT_RAY_SHARE

from ..support.scenes import closed_cube, cornell_scene, grid_uvs, quad_grid

F_PARALLEL = 0.19982  # unit squares, distance 1 (Howell C-11)
F_PERPENDICULAR = 0.20004  # unit squares sharing an edge (Howell C-14)


def _scene(faces, albedo, emission, bake_mask, res=16):
    n = len(faces[0])
    tris = np.concatenate(faces)
    k = len(faces)
    uv = np.concatenate([grid_uvs(int(round(np.sqrt(n / 2))))] * k)
    return Scene(
        triangles=tris,
        albedo=np.repeat(np.asarray(albedo, float), n, axis=0),
        emission=np.repeat(np.asarray(emission, float), n, axis=0),
        object_index=np.repeat(np.arange(k), n),
        uvs=uv,
        objects=[ObjectInfo(f"face{i}", bool(b), (res, res)) for i, b in enumerate(bake_mask)],
    )


def _mean_covered(img):
    cov = img[..., 3] == 1
    return img[cov, :3].mean(axis=0)


@pytest.mark.parametrize(
    "emitter, F",
    [
        (quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2), F_PARALLEL),  # z = 1, facing down
        (quad_grid([0, 0, 0], [0, 0, 1], [1, 0, 0], 2), F_PERPENDICULAR),  # y = 0, facing +y
    ],
    ids=["parallel", "perpendicular"],
)
def test_receiver_radiance_matches_configuration_factor(emitter, F):
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)  # z = 0, facing up
    scene = _scene(
        [receiver, emitter], [[0.5] * 3, [0.0] * 3], [[0.0] * 3, [1.0] * 3], [True, True], res=32
    )
    result = bake(scene, preset("default"))
    recv = _mean_covered(result.images[0])
    # texels are uniform in area (affine UVs), so their mean is the area mean
    np.testing.assert_allclose(recv, 0.5 * F, rtol=0.02)
    np.testing.assert_allclose(_mean_covered(result.images[1]), 1.0, rtol=1e-6)
    rep = result.report
    assert rep.solver["converged"] and rep.energy["relative_error"] < 1e-3
    # nothing lies between the two squares: shaft culling proves every texel centre's direct
    # light unoccluded (no shadow ray); the footprint points along the contact edge cast a
    # quarter of the rays each (FOOTPRINT_RAY_SHARE), too few to pay for the proof there, and
    # all see the emitter (no second pass)
    per_point = max(4, math.ceil(preset("default").direct_rays * FOOTPRINT_RAY_SHARE))
    footprint_rays = len(FOOTPRINT_OFFSETS) * rep.texels.get("footprint", 0) * per_point
    assert rep.rays["direct"] in (0, footprint_rays)
    assert rep.skipped["texels_emitters_clear"] > 0
    assert rep.patches > 0


@pytest.mark.parametrize("rho, tol", [(0.9, 0.002), (0.99, 0.005), (0.999, 0.005)])
def test_furnace_closed_box_reaches_le_over_one_minus_rho(rho, tol):
    # L = L_e / (1 - rho) needs visibility-weighted row sums exact to ~1e-5 at rho = 0.999:
    # no spurious occlusion of rays between faces meeting at an edge
    faces = closed_cube(2)
    scene = _scene(faces, [[rho] * 3] * 6, [[1.0] * 3] * 6, [True] * 6, res=16)
    result = bake(scene, preset("draft", patch_size=0.25))
    for oi in range(6):
        np.testing.assert_allclose(_mean_covered(result.images[oi]), 1 / (1 - rho), rtol=tol)
    assert result.report.solver["residual"] < 1e-4


@pytest.mark.parametrize("solver", ["dense", "hierarchical"])
def test_furnace_passes_light_on_with_the_passed_on_albedo(solver):
    # Scene.passed_on: the albedo light leaves a surface with (a Principled BSDF's specular
    # layer adds to it), apart from the albedo its lightmap shows. In a closed box emitting
    # L_e everywhere B = pi L_e / (1 - rho_passed) and each texel shows L_e + a B / pi
    a, rho = 0.5, 0.8
    faces = closed_cube(2)
    scene = _scene(faces, [[a] * 3] * 6, [[1.0] * 3] * 6, [True] * 6, res=16)
    scene.passed_on = np.full((len(scene.triangles), 3), rho)
    result = bake(scene, preset("draft", patch_size=0.25, solver=solver))
    for oi in range(6):
        np.testing.assert_allclose(_mean_covered(result.images[oi]), 1.0 + a / (1.0 - rho),
                                   rtol=0.005)


def test_no_emitter_is_a_clear_error():
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    scene = _scene([receiver], [[0.5] * 3], [[0.0] * 3], [True])
    with pytest.raises(InputError, match="no emitters"):
        bake(scene, preset("draft"))


def test_memory_guard_refuses_before_allocating():
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    emitter = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    scene = _scene([receiver, emitter], [[0.5] * 3, [0.0] * 3], [[0.0] * 3, [1.0] * 3], [True] * 2)
    settings = preset("default", memory_budget=1024)
    with pytest.raises(MemoryBudgetError, match="budget.*coarser preset"):
        bake(scene, settings)


def test_report_carries_timings_rays_solver_and_energy():
    faces = closed_cube(1)
    scene = _scene(faces, [[0.5] * 3] * 6, [[1.0] * 3] + [[0.0] * 3] * 5, [True] * 6, res=8)
    rep = bake(scene, preset("draft", patch_size=0.5)).report.to_dict()
    for stage in ("patches", "form_factors", "visibility", "solve", "direct", "indirect", "total"):
        assert rep["timings"][stage] >= 0
    assert rep["rays"]["visibility"] > 0 and rep["rays"]["indirect"] > 0
    assert rep["solver"]["iterations"] > 0 and rep["solver"]["residual"] < 1e-4
    # closed box: only the emitting face's back side (two-sided emission, as in Cycles) sends
    # light out, pi L_e A = pi; everything emitted inside is absorbed
    e = rep["energy"]
    assert e["relative_error"] < 1e-3
    np.testing.assert_allclose(e["escaped"], np.pi, rtol=1e-4)
    np.testing.assert_allclose(e["absorbed"], np.subtract(e["emitted"], np.pi), rtol=2e-3)


def test_irradiance_mode_stores_light_only():
    # H / pi: no albedo, no emission. The receiver (albedo 0.3) stores F * L_e; the emitter,
    # lit only by the receiver's reflection, stores far less than its own L_e = 1
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    emitter = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    scene = _scene(
        [receiver, emitter], [[0.3] * 3, [0.0] * 3], [[0.0] * 3, [1.0] * 3], [True] * 2, res=32
    )
    result = bake(scene, preset("default", mode="irradiance"))
    np.testing.assert_allclose(_mean_covered(result.images[0]), F_PARALLEL, rtol=2e-3)
    # the emitter receives 0.3 * F * L_e of reflected radiosity through F again (~ 0.012)
    em = _mean_covered(result.images[1])
    assert (em > 0.005).all() and (em < 0.02).all()


def test_out_of_range_colours_warn_per_object_and_white_is_silent():
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    emitter = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    white = _scene([receiver, emitter], [[1.0] * 3, [0.0] * 3], [[0.0] * 3, [1.0] * 3],
                   [True, False])
    assert not [w for w in bake(white, preset("draft")).report.warnings if "albedo" in w]
    bad = _scene([receiver, emitter], [[1.5, 0.5, -0.1], [0.0] * 3],
                 [[0.0] * 3, [1.0, -2.0, 1.0]], [True, False])
    result = bake(bad, preset("draft"))
    warnings = result.report.warnings
    assert "object 'face0': 8 triangles have a diffuse colour outside [0, 1]: clamped to [0, 1]" \
        in warnings
    assert "object 'face1': 8 triangles have a negative or non-finite emission: clamped to 0" \
        in warnings
    img = result.images[0]
    assert np.isfinite(img).all() and (img[..., :3] >= 0).all()


@pytest.mark.parametrize("two_sided", [True, False])
def test_emission_is_two_sided_like_cycles_unless_turned_off(two_sided):
    # a lamp square at z = 1 facing down between a floor (z = 0, up) and a ceiling (z = 2,
    # down): both see the lamp as two unit squares at distance 1 see each other
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    lamp = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    ceiling = quad_grid([0, 0, 2], [0, 1, 0], [1, 0, 0], 2)
    scene = _scene([floor, lamp, ceiling], [[0.5] * 3, [0.0] * 3, [0.5] * 3],
                   [[0.0] * 3, [1.0] * 3, [0.0] * 3], [True, True, True], res=16)
    result = bake(scene, preset("default", two_sided_emission=two_sided))
    np.testing.assert_allclose(_mean_covered(result.images[0]), 0.5 * F_PARALLEL, rtol=0.02)
    top = _mean_covered(result.images[2])
    if two_sided:
        np.testing.assert_allclose(top, 0.5 * F_PARALLEL, rtol=0.02)
    else:
        assert (top < 0.02 * F_PARALLEL).all()  # only the floor's light scattered past the lamp
    assert sorted(result.images) == [0, 1, 2]  # the back side gets no lightmap of its own


def test_enclosed_back_sides_of_emitters_are_left_out():
    # an emissive closed cube: its back sides face its inside and light nothing
    faces = closed_cube(1)
    outward = [f[:, ::-1] for f in faces]
    floor = quad_grid([-2, -2, -1], [5, 0, 0], [0, 5, 0], 1)
    scene = _scene([floor, *outward], [[0.5] * 3] + [[0.0] * 3] * 6,
                   [[0.0] * 3] + [[1.0] * 3] * 6, [True] + [False] * 6, res=8)
    one = bake(scene, preset("draft", two_sided_emission=False)).report
    two = bake(scene, preset("draft")).report
    assert two.patches == one.patches
    assert two.triangles == one.triangles


@pytest.mark.parametrize("stage, after", [("rays", 0.05), ("visibility", 0.2), ("texels", 0.6)])
def test_cancel_lands_inside_the_long_stages(stage, after):
    # the form factors, the visibility rays and the texel gathers check for cancellation
    # chunk by chunk, so a cancel lands in the stage it was asked in (within ~0.2 s measured)
    from radiosity_baker.core import BakeCancelled, Progress

    class CancelInside(Progress):
        def __init__(self):
            self.seen = []

        def update(self, s, f):
            self.seen.append((s, f))

        def cancelled(self):
            s, f = self.seen[-1]
            return s == stage and f > after

    faces = closed_cube(2)
    scene = _scene(faces, [[0.5] * 3] * 6, [[1.0] * 3] + [[0.0] * 3] * 5, [True] * 6, res=8)
    p = CancelInside()
    with pytest.raises(BakeCancelled, match=f"during {stage}"):
        bake(scene, preset("draft"), p)
    assert any(s == stage and f > after for s, f in p.seen)


def test_the_input_checks_report_their_share_of_the_progress_first():
    # the back sides' rays take seconds on a real level (zdm2: 4 s of a 6.6 s silence
    # before the patches' first report); they report inside the bake's first VALIDATE_SHARE
    from radiosity_baker.core import preset
    from radiosity_baker.core.model.progress_model import VALIDATE_SHARE
    from radiosity_baker.core.pipeline.bake import bake

    from ..support.scenes import RecordProgress, floor_with_wall, sun_light

    rec = RecordProgress()
    bake(floor_with_wall(sun_light(np.radians(60.0))), preset("draft"), progress=rec)
    fractions = [f for _, f in rec.seen]
    first = fractions[: fractions.index(VALIDATE_SHARE)]
    assert len(set(first)) >= 2 and all(0.0 < f < VALIDATE_SHARE for f in first)
    assert first == sorted(first)


def test_the_progress_model_counts_the_texels_the_charts_cover():
    # a lightmap's padding and empty texels cost the texel stages nothing: the time model
    # counts the UV area of the baked objects' triangles times their lightmaps' sizes (zdm2's
    # charts cover 21 % of its texels, truck_town's 52 %: counting every texel put the ETA
    # 2.9x off at the end of zdm2's bake)
    from radiosity_baker.core.model.progress_model import covered_texels

    quad = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    uv_half = quad[:, :, :2] * [0.5, 1.0]  # half of the unit square
    scene = Scene(
        triangles=np.concatenate([quad, quad + [0, 0, 1]]),
        albedo=np.full((4, 3), 0.5), emission=np.zeros((4, 3)),
        object_index=np.array([0, 0, 1, 1]), uvs=np.concatenate([uv_half, uv_half]),
        objects=[ObjectInfo("Baked", True, (64, 32)), ObjectInfo("Not", False, (128, 128))],
    )
    assert covered_texels(scene) == pytest.approx(0.5 * 64 * 32)


def test_the_progress_model_gives_emitter_and_light_stages_time_only_where_they_have_work():
    # the texel stages' shares follow their own expected time: the emitters' rays and
    # footprint only where faces emit, the lights' only where there are lights (one constant
    # for every texel stage gave truck_town_emissive's emitter rays and footprint, 43 s of
    # its 173 s, 4 % of the fraction, and its ETA was 2.7 times the time left)
    import dataclasses

    from radiosity_baker.core.model.progress import Progress, Remapped
    from radiosity_baker.core.model.progress_model import hier_progress, texel_layout

    from ..support.scenes import sun_light

    quad = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    lamp = quad[:, ::-1] + [0, 0, 1]
    emissive = Scene(
        triangles=np.concatenate([quad, lamp]), albedo=np.full((4, 3), 0.5),
        emission=np.array([[0, 0, 0]] * 2 + [[5, 5, 5]] * 2, dtype=float),
        object_index=np.array([0, 0, 1, 1]), uvs=np.concatenate([quad[:, :, :2]] * 2),
        objects=[ObjectInfo("Floor", True, (256, 256)), ObjectInfo("Lamp", False, (1, 1))],
    )
    sunlit = dataclasses.replace(emissive, emission=np.zeros((4, 3)),
                                 lights=sun_light(0.8))
    span = dict(texel_layout(True))

    def width(scene, stage):
        layout = Remapped(Progress())
        hier_progress(layout, 1000, scene, "rays", first=0.05)
        lo, hi = span[stage]
        return layout.map(hi) - layout.map(lo)

    for stage in ("direct", "footprint_direct"):
        assert width(emissive, stage) > 0.05 and width(sunlit, stage) == 0.0
    for stage in ("lights", "footprint_lights"):
        assert width(sunlit, stage) > 0.01 and width(emissive, stage) == 0.0
    assert width(emissive, "indirect") == 0.0  # the large path gathers after its loop
    # the emitters' rays and footprint outweigh the final gather, which both scenes have
    emitter_stages = width(emissive, "direct") + width(emissive, "footprint_direct")
    assert emitter_stages > width(emissive, "hier_indirect") > 0.0


@pytest.mark.parametrize("solver", ["dense", "rays"])
def test_kept_irradiance_is_the_irradiance_mode_bake(solver):
    """``keep_irradiance`` returns, beside the radiance images, the very images an
    ``irradiance`` bake stores (same rays), and L = L_e + rho H / pi ties the two."""
    scene = cornell_scene(res=16, n=3)
    kept = bake(scene, preset("draft", solver=solver, keep_irradiance=True))
    irr = bake(scene, preset("draft", solver=solver, mode="irradiance", keep_irradiance=True))
    plain = bake(scene, preset("draft", solver=solver))
    assert sorted(kept.irradiance) == sorted(kept.images) and not plain.irradiance
    for oi, img in kept.images.items():
        np.testing.assert_array_equal(img, plain.images[oi])  # keeping it changes nothing
        np.testing.assert_array_equal(kept.irradiance[oi], irr.images[oi])
        assert irr.irradiance[oi] is irr.images[oi]
        cov = img[..., 3] == 1
        tri_albedo = scene.albedo[scene.object_index == oi][0]
        tri_emission = scene.emission[scene.object_index == oi][0]
        np.testing.assert_allclose(
            img[cov, :3], tri_emission + tri_albedo * kept.irradiance[oi][cov, :3],
            rtol=1e-5, atol=1e-7)
