"""Every light type, the world and emissive meshes baked by us and by Cycles agree (noise-aware).

A fast version of bench/accuracy.py (which runs 64 x 64 texels against 2 x 1024 Cycles samples;
see the README table): 32 x 32 texels per object, our default preset, Cycles 2 x 128 samples
(seeds 1 and 2; 256 for the line emitter, whose thin source is the noisiest to sample). The
Cornell box has its own test (test_cornell_cycles.py).

Plus the line emitter's 1/r law, checked against the closed form for a thin box, on our bake
and on Cycles'.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import accuracy  # noqa: E402
import radiosity_baker  # noqa: E402

from ..support import cycles_compare  # noqa: E402

RES = 32
SAMPLES = {"line_emitter": 256}
DEFAULT_SAMPLES = 128

# Tolerances on the pooled noise-corrected relative RMSE (non-emitting texels) at 32 x 32 and
# 2 x 128 samples (256 for the line). Measured with the baker at 8a77eef, "value (upper 2-sigma
# bound sqrt(err2 + 2 err2_stderr) / ref_rms)" at 32 x 32, and the 64 x 64 / 2 x 1024 figure:
#   light_point     0.027 (0.039) | 0.019      light_spot    0.041 (0.049) | 0.027
#   light_sun       0.025 (0.034) | 0.017      light_area    0.040 (0.055) | 0.031
#   emissive_sphere 0.018 (0.028) | 0.016      line_emitter  0.040 (0.065) | 0.000 (noise 3 %)
#   world           0.21  (0.24)  | 0.20   before back faces counted as sky cover (fixed)
# At this sample count the noise-corrected estimate itself is uncertain (err2_stderr is of the
# order of err2, most of all for the line, whose Cycles noise is 8.7 % per texel), so each
# tolerance is ~1.2x the upper 2-sigma bound: it catches a real regression (the errors that are
# there are texel-footprint errors at contacts and penumbrae, which halve from 32 to 64 texels),
# not the noise of the statistic. The line's 1/r test below is the tight check of that scene.
POOLED_TOL = {
    "light_point": 0.05,
    "light_spot": 0.06,
    "light_sun": 0.045,
    "light_area": 0.065,
    "world": 0.04,  # after the fix: the 64 x 64 figure without the under-box texels is 0.016
    "emissive_sphere": 0.035,
    "line_emitter": 0.08,
}
XFAIL_POOLED: dict[str, str] = {}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """cycles_compare.compare for every scene (Cycles bakes cached in a temporary folder)."""
    cache = tmp_path_factory.mktemp("cycles_cache")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cycles_compare, "CACHE", str(cache))
        for stem in POOLED_TOL:
            blend = str(ROOT / "sample_blends" / f"{stem}.blend")
            spp = SAMPLES.get(stem, DEFAULT_SAMPLES)
            r = cycles_compare.compare(blend, RES, "default", spp, cache=True)
            if stem == "line_emitter":
                r["floor_maps"] = _floor_maps(blend, spp)
            out[stem] = r
    yield out
    if hasattr(bpy.types.Scene, "radiosity"):
        radiosity_baker.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _folded_positions(obj, res: int) -> tuple[np.ndarray, np.ndarray]:
    """World positions of each texel's sample, ``(res, res, 3)``, and of its footprint's
    filter points, ``(res, res, 8, 3)`` (NaN where no texel centre lies inside a triangle):
    the centre, or where the texel's footprint crosses an edge of its triangle, the mean of
    the footprint folded into it, and the folded points (as Cycles folds its jitter:
    ``core.texels.samples.fold_centres``, checked against Cycles in
    tests/addon/test_real_surfaces.py)."""
    from radiosity_baker.core.texels.footprint import FOOTPRINT_OFFSETS, footprint_bary
    from radiosity_baker.core.texels.raster import rasterize
    from radiosity_baker.core.texels.samples import fold_centres

    mesh = obj.data
    mesh.calc_loop_triangles()
    loops = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    verts = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", verts)
    uv = np.empty(2 * len(mesh.loops), np.float32)
    mesh.uv_layers["Lightmap"].uv.foreach_get("vector", uv)
    uvs = uv.reshape(-1, 2).astype(np.float64)[loops].reshape(-1, 3, 2)
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world, dtype=np.float64)
    co = co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    tris = co[verts].reshape(-1, 3, 3)
    s = rasterize(uvs, res, res)
    bary = fold_centres(s, uvs[s.tri], res, res)
    k = len(FOOTPRINT_OFFSETS)
    fb = footprint_bary(s.xy, uvs[s.tri], res, res).reshape(len(s.tri), k, 3)
    out = np.full((res * res, 3), np.nan)
    out[s.pixel[s.inside]] = np.einsum("sk,skx->sx", bary, tris[s.tri])[s.inside]
    feet = np.full((res * res, k, 3), np.nan)
    feet[s.pixel[s.inside]] = np.einsum("sjk,skx->sjx", fb, tris[s.tri])[s.inside]
    return out.reshape(res, res, 3), feet.reshape(res, res, k, 3)


def _floor_maps(blend: str, spp: int) -> dict:
    """Our floor image, both Cycles bakes (cache hits), the texel positions of the floor and
    where its texels sample."""
    with open(blend, "rb") as f:
        key = hashlib.sha256(f.read()).hexdigest()[:12] + "_"
    names = [o.name for o in bpy.data.objects if o.type == "MESH"]
    res_of = {n: (RES, RES) for n in names}
    a, _ = cycles_compare.cached_cycles(names, spp, 1, res_of, key)
    b, _ = cycles_compare.cached_cycles(names, spp, 2, res_of, key)
    floor = bpy.data.objects["Floor"]
    return {
        "ours": cycles_compare.image_array(floor.radiosity.image),
        "a": a["Floor"],
        "b": b["Floor"],
        "pos": accuracy.texel_positions(floor, RES, RES),
        **dict(zip(("sample", "footprint"), _folded_positions(floor, RES), strict=True)),
    }


@pytest.mark.parametrize("stem", list(POOLED_TOL))
def test_pooled_relative_rmse(results, stem, request):
    if stem in XFAIL_POOLED:
        request.applymarker(pytest.mark.xfail(strict=True, reason=XFAIL_POOLED[stem]))
    p = results[stem]["pooled"]
    assert p["relative_rmse"] < POOLED_TOL[stem], p


@pytest.mark.parametrize("stem", list(POOLED_TOL))
def test_object_means(results, stem, request):
    """Object means are insensitive to texel-footprint error: within 2 % of Cycles'."""
    if stem in XFAIL_POOLED:
        request.applymarker(pytest.mark.xfail(strict=True, reason=XFAIL_POOLED[stem]))
    r = results[stem]
    for name, ratio in r["mean_ratio"].items():
        if r["per_object"][name]["n_texels"] == 0:
            continue  # all emission (sphere, line): bakes to L_e, nothing to compare
        np.testing.assert_allclose(ratio, 1.0, atol=0.02, err_msg=f"{stem}: {name}")


def test_world_box_matches_cycles(results):
    """The box under the sky agrees with Cycles (the world bug is on the floor under the box)."""
    r = results["world"]
    assert r["per_object"]["Box"]["relative_rmse"] < 0.02, r["per_object"]["Box"]


# --------------------------------------------------------------------------------------------
# line emitter: the 1/r law


def line_floor_radiance(points: np.ndarray, height=0.5, length=4.0, side=0.02, radiance=50.0,
                        albedo=0.5) -> np.ndarray:
    """Closed-form radiance of the floor (z = 0, facing +z) under ``line_emitter.blend``'s line.

    Each of the box's four long faces is a strip of width ``side`` along x; seen from a point at
    distance D from the strip's centre line, in front of the strip, it gives the irradiance
    ``L_e side |n_f . u| (n . u) / D * J`` with u the unit direction from the point to the line
    (perpendicular to it), ``J = integral cos^2(phi) dphi`` over the angles phi (from the
    perpendicular) under which the strip's ends are seen (pi / 2 for an infinite line). Exact up
    to O((side / D)^2); the end caps are not seen from |x| < 2 m.
    """
    p = np.asarray(points, dtype=np.float64)
    h2 = 0.5 * side
    faces = [((0.0, height - h2), (0.0, -1.0)), ((0.0, height + h2), (0.0, 1.0)),
             ((h2, height), (1.0, 0.0)), ((-h2, height), (-1.0, 0.0))]  # (y, z), (ny, nz)
    H = np.zeros(len(p))
    for (yc, zc), (ny, nz) in faces:
        dy, dz = yc - p[:, 1], zc - p[:, 2]
        D = np.hypot(dy, dz)
        uy, uz = dy / D, dz / D
        facing = -(ny * uy + nz * uz)  # cosine at the strip, > 0 if the point is in front
        cos_r = uz  # floor normal +z
        phi2 = np.arctan2(0.5 * length - p[:, 0], D)
        phi1 = np.arctan2(-0.5 * length - p[:, 0], D)
        J = 0.5 * ((phi2 - phi1) + 0.5 * (np.sin(2 * phi2) - np.sin(2 * phi1)))
        H += np.where((facing > 0) & (cos_r > 0), radiance * side * facing * cos_r / D * J, 0.0)
    return albedo * H / np.pi


def one_over_r_constant(points: np.ndarray, L: np.ndarray, height=0.5, length=4.0) -> np.ndarray:
    """``k = L * D / (cos(a) (cos(a) + sin(a)) J / (pi / 2))``: constant if L falls off as 1/D.

    D = distance from the line, a = angle of the point-to-line direction from the vertical
    (cos a: the floor's cosine; cos a + sin a: the apparent width of the square box, bottom
    plus one side), J / (pi / 2): the finite length. For an infinite thin line
    ``k = albedo L_e side / 2`` (0.25 here).
    """
    y, x = np.abs(points[:, 1]), points[:, 0]
    D = np.hypot(y, height)
    ca, sa = height / D, y / D
    phi2, phi1 = np.arctan2(0.5 * length - x, D), np.arctan2(-0.5 * length - x, D)
    J = 0.5 * ((phi2 - phi1) + 0.5 * (np.sin(2 * phi2) - np.sin(2 * phi1)))
    return L * D / (ca * (ca + sa) * J / (0.5 * np.pi))


BINS = [(0.3, 0.6), (0.6, 0.9), (0.9, 1.2), (1.2, 1.5)]


def _line_samples(results):
    m = results["line_emitter"]["floor_maps"]
    pos = m["pos"]
    cov = ((m["ours"][..., 3] == 1) & (m["a"][..., 3] == 1) & (m["b"][..., 3] == 1)
           & np.isfinite(pos[..., 0]))
    # perpendicular to the line's middle: |x| <= 1 m (ends at +-2 m, J accounts for them),
    # horizontal distance 0.3 .. 1.5 m on both sides
    sel = cov & (np.abs(pos[..., 0]) <= 1.0) & (np.abs(pos[..., 1]) >= 0.3) \
        & (np.abs(pos[..., 1]) <= 1.5)
    return (pos[sel], m["ours"][sel, :3].mean(axis=1), m["a"][sel, :3].mean(axis=1),
            m["b"][sel, :3].mean(axis=1))


def _line_closed_form_texels(results):
    """The closed form per selected texel: Cycles' pixel filter (the baker's 9-point rule) over
    the texel footprint where ours filters (interior texels whose closed-form value differs
    from a neighbour's by > 10 %), the value at the texel's sample elsewhere."""
    from radiosity_baker.core.texels.footprint import FOOTPRINT_CENTRE, FOOTPRINT_WEIGHTS

    m = results["line_emitter"]["floor_maps"]
    pos = m["pos"]
    h, w = pos.shape[:2]
    centre = line_floor_radiance(np.nan_to_num(pos.reshape(-1, 3))).reshape(h, w)
    # (unfiltered texels: the value where the texel samples, its centre but near an edge)
    value = line_floor_radiance(np.nan_to_num(m["sample"].reshape(-1, 3))).reshape(h, w)
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            nb = pos[[y, y, y - 1, y + 1], [x - 1, x + 1, x, x]]
            if not np.isfinite(nb).all() or not np.isfinite(pos[y, x]).all():
                continue
            vals = centre[[y, y, y - 1, y + 1], [x - 1, x + 1, x, x]]
            if not (np.abs(vals - centre[y, x]) > 0.1 * np.maximum(vals, centre[y, x])).any():
                continue
            # (the filter points folded into the texel's triangle, as ours and Cycles')
            value[y, x] = FOOTPRINT_CENTRE * centre[y, x] + FOOTPRINT_WEIGHTS @ \
                line_floor_radiance(m["footprint"][y, x])
    cov = ((m["ours"][..., 3] == 1) & (m["a"][..., 3] == 1) & (m["b"][..., 3] == 1)
           & np.isfinite(pos[..., 0]))
    sel = cov & (np.abs(pos[..., 0]) <= 1.0) & (np.abs(pos[..., 1]) >= 0.3) \
        & (np.abs(pos[..., 1]) <= 1.5)
    return value[sel]


def test_line_emitter_closed_form_sanity():
    """The closed form itself: an infinite thin line gives exactly 1/D (k = albedo L_e side / 2)."""
    y = np.linspace(0.3, 1.5, 7)
    pts = np.stack([np.zeros_like(y), y, np.zeros_like(y)], 1)
    L = line_floor_radiance(pts, length=1e6, side=1e-5, radiance=50.0 * 0.02 / 1e-5)
    k = one_over_r_constant(pts, L, length=1e6)
    np.testing.assert_allclose(k, 0.5 * 50.0 * 0.02 / 2, rtol=1e-6)
    # and a 1/r^2 (point-like) falloff would fail the constancy test by far
    assert (k * np.hypot(y, 0.5) ** -1).max() / (k * np.hypot(y, 0.5) ** -1).min() > 2.5


def test_line_emitter_ours_one_over_r(results):
    pos, ours, _, _ = _line_samples(results)
    assert len(pos) > 100
    k = one_over_r_constant(pos, ours)
    ybin = np.abs(pos[:, 1])
    means = np.array([k[(ybin >= lo) & (ybin < hi)].mean() for lo, hi in BINS])
    # r L / geometry constant across r = 0.3 .. 1.5 m within 2 %, and equal to the thin-line
    # constant albedo L_e side / 2 = 0.25 within 2 % (the box's finite thickness: < 0.2 %).
    # Measured: 0.2501, 0.2502, 0.2503, 0.2504.
    assert means.max() / means.min() < 1.02, means
    np.testing.assert_allclose(means, 0.25, rtol=0.02)
    # texel by texel against the closed form (our direct light from an unoccluded emitter is
    # analytic, no noise): at the texel centre, or, where the field varies by more than 10 %
    # between texels, filtered by Cycles' pixel filter as ours then is. Measured within 0.5 %.
    ratio = ours / _line_closed_form_texels(results)
    assert np.abs(ratio - 1.0).max() < 0.01, (ratio.min(), ratio.max())


def test_line_emitter_cycles_one_over_r(results):
    pos, _, a, b = _line_samples(results)
    ref = 0.5 * (a + b)
    exact = line_floor_radiance(pos)
    ybin = np.abs(pos[:, 1])
    for lo, hi in BINS:
        sel = (ybin >= lo) & (ybin < hi)
        ratio = ref[sel].sum() / exact[sel].sum()
        # noise of the bin's mean from the two seeds' difference (measured: ratios 1.004, 1.007,
        # 1.001, 1.000 with noise 0.010, 0.006, 0.006, 0.004)
        noise = np.sqrt((0.25 * (a[sel] - b[sel]) ** 2).sum()) / exact[sel].sum()
        assert abs(ratio - 1.0) < 0.01 + 3.0 * noise, (lo, hi, ratio, noise)
        assert noise < 0.02, (lo, hi, noise)  # the check above means something
