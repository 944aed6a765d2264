"""Directional lightmaps (L1 coefficients, core.texels.directional) against closed forms and a
simple reference: the irradiance their decode gives for tilted normals, against the
irradiance computed directly for those normals."""

import numpy as np
import pytest
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.pipeline.cache import GeometryCache
from radiosity_baker.core.texels.directional import (
    TILTS,
    Y00,
    Y1,
    sh_coefficients,
    sh_irradiance,
    uniform_pattern,
)

from ..support.cycles_ref import relative_rmse
from ..support.scenes import cornell_scene, grid_uvs, quad_grid
from ..support.tilted_ref import tilted_irradiance_reference


def _polygon_vector(x, poly):
    """Lambert's irradiance vector of a unit-radiance polygon seen from ``x``: the
    irradiance at a normal n (the whole polygon above its plane) is ``n . V``
    (V = 1/2 sum_i gamma_i normalize(v_i x v_i+1), v_i = corner_i - x, the corners in the
    order that makes it point towards the polygon)."""
    v = poly[None, :, :] - x[:, None, :]
    v /= np.linalg.norm(v, axis=2, keepdims=True)
    w = np.roll(v, -1, axis=1)
    cross = np.cross(v, w)
    gamma = np.arccos(np.clip((v * w).sum(axis=2), -1, 1))
    u = cross / np.linalg.norm(cross, axis=2, keepdims=True)
    vec = 0.5 * (gamma[:, :, None] * u).sum(axis=1)
    return np.where((vec @ np.array([0.0, 0.0, 1.0]))[:, None] < 0, -vec, vec)


def _tilted(n0, deg, azimuths=8):
    """(a, 3) unit normals ``deg`` from ``n0`` = +z."""
    a = np.radians(deg)
    phi = 2 * np.pi * np.arange(azimuths) / azimuths
    return np.stack([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi),
                     np.full(azimuths, np.cos(a))], axis=1)


def test_fit_is_exact_for_a_linear_law_and_the_decode_matches_the_formula():
    rng = np.random.default_rng(3)
    v = 50
    n0 = rng.normal(size=(v, 3))
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    helper = np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t = np.cross(helper, n0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    frame = np.stack([t, np.cross(n0, t), n0], axis=1)
    e, d = rng.uniform(0.5, 1, (v, 3)), rng.uniform(-0.3, 0.3, (v, 3, 3))
    nk = np.einsum("kj,vjl->vkl", TILTS, frame)
    E_k = e[:, None, :] + np.einsum("vkl,vlc->vkc", nk, d)
    coeffs = sh_coefficients(E_k, frame)
    for k in range(len(TILTS)):  # the decode is E / pi
        np.testing.assert_allclose(np.pi * sh_irradiance(coeffs, nk[:, k]), E_k[:, k],
                                   atol=1e-12)
    # the engines' formula, written out
    n = nk[:, 5]
    direct = (Y00 * coeffs[0] + (2 / 3) * Y1 * (coeffs[1] * n[:, :1] + coeffs[2] * n[:, 1:2]
                                                + coeffs[3] * n[:, 2:3]))
    np.testing.assert_allclose(np.pi * direct, E_k[:, 5], atol=1e-12)
    assert Y00 == pytest.approx(0.282095, abs=1e-6) and Y1 == pytest.approx(0.488603, abs=1e-6)


def test_uniform_pattern_integrates_the_cosine():
    p = uniform_pattern(256)
    assert np.allclose(np.linalg.norm(p, axis=1), 1) and (p[:, 2] > 0).all()
    # E(n0) of unit radiance = pi: 2 pi / N sum cos
    assert 2 * np.pi * p[:, 2].mean() == pytest.approx(np.pi, rel=1e-4)


def test_square_emitter_tilted_normals_match_lamberts_formula():
    """A receiver under a square emitter (nothing else lit: the receiver's albedo 0): the
    irradiance at a tilted normal is n . V (Lambert's polygon formula) while the whole
    emitter stays above the tilted plane (here within 23 degrees of the zenith, tilts to
    60): the decode of the baked coefficients against it, texel by texel."""
    n, res = 4, 16
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    half = 0.2
    emitter = quad_grid([0.5 - half, 0.5 - half, 1], [0, 2 * half, 0], [2 * half, 0, 0], 1)
    tris = np.concatenate([receiver, emitter])
    uv = np.concatenate([grid_uvs(n), grid_uvs(1)])
    scene = Scene(
        triangles=tris,
        albedo=np.concatenate([np.zeros((len(receiver), 3)), np.zeros((len(emitter), 3))]),
        emission=np.concatenate([np.zeros((len(receiver), 3)), np.ones((len(emitter), 3))]),
        object_index=np.repeat([0, 1], [len(receiver), len(emitter)]),
        uvs=uv,
        objects=[ObjectInfo("recv", True, (res, res)), ObjectInfo("lamp", False, (res, res))],
    )
    result = bake(scene, preset("default", mode="irradiance", directional=True))
    coeffs = result.directional[0]  # (4, h, w, 4)
    cov = coeffs[0, ..., 3] == 1
    j, i = np.nonzero(cov)
    x = np.stack([(i + 0.5) / res, (j + 0.5) / res, np.zeros(len(i))], axis=1)
    poly = np.array([[0.5 - half, 0.5 - half, 1], [0.5 + half, 0.5 - half, 1],
                     [0.5 + half, 0.5 + half, 1], [0.5 - half, 0.5 + half, 1]])
    V = _polygon_vector(x, poly)
    c = coeffs[:, j, i, :3]  # (4, v, 3)
    # at the normal: the bake's own irradiance mode image
    np.testing.assert_allclose(sh_irradiance(c, np.array([0.0, 0, 1]))[:, 0],
                               result.images[0][j, i, 0], rtol=1e-5)
    # n . V holds while the emitter stays above the tilted plane: within 30 degrees of the
    # zenith for tilts to 60 (texels within 0.25 of the centre; 52 of them)
    near = np.linalg.norm(x[:, :2] - 0.5, axis=1) <= 0.25
    assert near.sum() >= 40
    # measured: 30 degrees median 0.005 %, max 0.8 %; 60 degrees median 0.01 %, max 1.9 %
    # (the emitter as 32 point sources; the bake's own E(n0) 0.4 % off the closed form)
    for deg, p95, worst in ((30, 0.0075, 0.01), (60, 0.015, 0.025)):
        nk = _tilted(None, deg)
        exact = (V[near] @ nk.T) / np.pi  # (v, a): E / pi
        got = np.stack([sh_irradiance(c[:, near], nn)[:, 0] for nn in nk], axis=1)
        rel = np.abs(got - exact) / exact
        assert np.quantile(rel, 0.95) < p95 and rel.max() < worst, (deg, rel.max())


def _clip_to_plane(poly, x, n):
    """The polygon's part above the plane through ``x`` of normal ``n`` (Sutherland-Hodgman)."""
    out = []
    h = (poly - x) @ n
    for k in range(len(poly)):
        a, b, ha, hb = poly[k], poly[(k + 1) % len(poly)], h[k], h[(k + 1) % len(poly)]
        if ha >= 0:
            out.append(a)
        if (ha >= 0) != (hb >= 0):
            out.append(a + ha / (ha - hb) * (b - a))
    return np.array(out)


def _clipped_irradiance(x, n, poly):
    """E / pi at ``x`` for the normal ``n`` of a unit-radiance polygon facing down (-z): Lambert's
    formula on the polygon clipped to n's half space (the irradiance vector's n component)."""
    part = _clip_to_plane(poly, x, n)
    if len(part) < 3:
        return 0.0
    v = part - x
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    w = np.roll(v, -1, axis=0)
    cross = np.cross(v, w)
    gamma = np.arccos(np.clip((v * w).sum(axis=1), -1, 1))
    u = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
    return abs(0.5 * (gamma[:, None] * u).sum(axis=0) @ n) / np.pi


def test_tilted_normals_just_under_a_lamp_match_the_clipped_polygon():
    """A receiver 2 cm under a 0.4 m square emitter (nothing else lit): the lamp fills most of
    every tilted normal's hemisphere, so the tilted planes cut it. The decode against Lambert's
    formula on the lamp clipped to each tilted plane, texel by texel (under the lamp's middle).
    As point sources (before the near pieces were integrated exactly) the decode was up to 2x
    off here."""
    n, res, height, half = 4, 16, 0.02, 0.2
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    emitter = quad_grid([0.5 - half, 0.5 - half, height], [0, 2 * half, 0], [2 * half, 0, 0], 1)
    scene = Scene(
        triangles=np.concatenate([receiver, emitter]),
        albedo=np.zeros((len(receiver) + len(emitter), 3)),
        emission=np.concatenate([np.zeros((len(receiver), 3)), np.ones((len(emitter), 3))]),
        object_index=np.repeat([0, 1], [len(receiver), len(emitter)]),
        uvs=np.concatenate([grid_uvs(n), grid_uvs(1)]),
        objects=[ObjectInfo("recv", True, (res, res)), ObjectInfo("lamp", False, (res, res))],
    )
    result = bake(scene, preset("default", mode="irradiance", directional=True))
    coeffs = result.directional[0]
    poly = np.array([[0.5 - half, 0.5 - half, height], [0.5 + half, 0.5 - half, height],
                     [0.5 + half, 0.5 + half, height], [0.5 - half, 0.5 + half, height]])
    j, i = np.nonzero(coeffs[0, ..., 3] == 1)
    x = np.stack([(i + 0.5) / res, (j + 0.5) / res, np.zeros(len(i))], axis=1)
    mid = np.abs(x[:, :2] - 0.5).max(axis=1) < half - 0.5 / res  # whole texels under the lamp
    assert mid.sum() >= 16
    c = coeffs[:, j[mid], i[mid], :3]
    errors = {}
    for deg in (30, 60):
        nk = _tilted(None, deg)
        exact = np.array([[_clipped_irradiance(p, nn, poly) for nn in nk] for p in x[mid]])
        got = np.stack([sh_irradiance(c, nn)[:, 0] for nn in nk], axis=1)
        errors[deg] = np.abs(got - exact) / exact
    print({d: (round(100 * float(np.median(e)), 2), round(100 * float(e.max()), 2))
           for d, e in errors.items()})
    # measured: median / max 1.3 / 4.8 % at 30 degrees, 0.7 / 5.9 % at 60 (with point sources
    # here: 13 / 54 % and 30 / 138 %). Of the worst texel's (4 cm in from the lamp's edge)
    # the four coefficients fitted to the exact values leave 3.3 / 2.1 %, its E(n0) 1.6 %.
    for deg in (30, 60):
        assert np.median(errors[deg]) < 0.02 and errors[deg].max() < 0.07, deg


def test_tilted_normals_just_under_an_area_light_match_the_clipped_polygon():
    """A Blender area light (0.4 m square, facing down) 2 cm over a receiver: the decode's
    response to tilting, ``E(n) / E(n0)``, against Lambert's formula on the light's square
    clipped to each tilted plane. By the direction to the light's centre (the far-field rule,
    before the near ones were integrated) it was off by 128 / 279 % (median, 30 / 60 degrees)
    here, up to 10x."""
    from radiosity_baker.core import Lights
    from radiosity_baker.core.model.scene import AREA, SQUARE

    n, res, height, half = 4, 16, 0.02, 0.2
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    light = Lights(name=["Area"], **{k: np.asarray(v) for k, v in dict(
        kind=[AREA], position=[[0.5, 0.5, height]], direction=[[0, 0, -1.0]],
        axis_u=[[1.0, 0, 0]], axis_v=[[0, 1.0, 0]], color=[[10.0] * 3], radius=[0.0],
        spot_size=[np.pi / 4], spot_blend=[0.0], shape=[SQUARE], size=[[2 * half] * 2],
        cast_shadow=[True]).items()})
    scene = Scene(triangles=receiver, albedo=np.zeros((len(receiver), 3)),
                  emission=np.zeros((len(receiver), 3)), object_index=np.zeros(len(receiver), int),
                  uvs=grid_uvs(n), objects=[ObjectInfo("recv", True, (res, res))], lights=light)
    coeffs = bake(scene, preset("default", mode="irradiance", directional=True)).directional[0]
    poly = np.array([[0.5 - half, 0.5 - half, height], [0.5 + half, 0.5 - half, height],
                     [0.5 + half, 0.5 + half, height], [0.5 - half, 0.5 + half, height]])
    j, i = np.nonzero(coeffs[0, ..., 3] == 1)
    x = np.stack([(i + 0.5) / res, (j + 0.5) / res, np.zeros(len(i))], axis=1)
    mid = np.abs(x[:, :2] - 0.5).max(axis=1) < half - 0.5 / res
    c = coeffs[:, j[mid], i[mid], :3]
    up = np.array([0.0, 0, 1])
    at0 = sh_irradiance(c, up)[:, 0]
    exact0 = np.array([_clipped_irradiance(p, up, poly) for p in x[mid]])
    errors = {}
    for deg in (30, 60):
        nk = _tilted(None, deg)
        exact = np.array([[_clipped_irradiance(p, nn, poly) for nn in nk] for p in x[mid]])
        got = np.stack([sh_irradiance(c, nn)[:, 0] for nn in nk], axis=1)
        errors[deg] = np.abs(got / at0[:, None] - exact / exact0[:, None]) \
            / (exact / exact0[:, None])
    print({d: (round(100 * float(np.median(e)), 2), round(100 * float(e.max()), 2))
           for d, e in errors.items()})
    # measured: median / max 1.4 / 4.2 % at 30 degrees, 0.7 / 4.4 % at 60
    for deg in (30, 60):
        assert np.median(errors[deg]) < 0.02 and errors[deg].max() < 0.05, deg


CORNELL_WALLS = {  # name -> (origin, u axis, v axis) of its grid UVs (support.scenes)
    "Floor": ((0, 0, 0), (2, 0, 0), (0, 2, 0)),
    "Ceiling": ((0, 0, 2), (0, 2, 0), (2, 0, 0)),
    "Back": ((0, 2, 0), (2, 0, 0), (0, 0, 2)),
    "Left": ((0, 0, 0), (0, 2, 0), (0, 0, 2)),
    "Right": ((2, 0, 0), (0, 0, 2), (0, 2, 0)),
}


def _wall_texels(result, oi, res, count, rng):
    """Texel indices (j, i) inside the wall (two texels from its edges), not hidden."""
    j, i = np.mgrid[2:res - 2, 2:res - 2]
    j, i = j.ravel(), i.ravel()
    keep = ~result.hidden.get(oi, np.zeros((res, res), bool))[j, i]
    pick = rng.choice(np.flatnonzero(keep), count, replace=False)
    return j[pick], i[pick]


def cornell_wall_samples(scene, result, res, count, rng):
    """Per Cornell wall (:data:`CORNELL_WALLS`, in order): ``(name, oi, frame, j, i, pts)``,
    ``count`` of its texels (:func:`_wall_texels`), ``frame`` (3, 3) rows (u axis, v x n,
    normal) and ``pts`` (count, 3) the texel centres."""
    names = [o.name for o in scene.objects]
    for name, (o, A, B) in CORNELL_WALLS.items():
        oi = names.index(name)
        o, A, B = (np.array(v, float) for v in (o, A, B))
        n0 = np.cross(A, B) / np.linalg.norm(np.cross(A, B))
        t = A / np.linalg.norm(A)
        j, i = _wall_texels(result, oi, res, count, rng)
        pts = o + ((i + 0.5) / res)[:, None] * A + ((j + 0.5) / res)[:, None] * B
        yield name, oi, np.stack([t, np.cross(n0, t), n0]), j, i, pts


def test_cornell_walls_tilted_normals_against_a_brute_force_reference():
    """The decode at normals tilted 30 and 60 degrees from each Cornell wall's, against the
    irradiance for those normals by brute force over the bake's own radiance images
    (support.tilted_ref: nothing of the directional code), two independent reference
    seeds, the reference noise subtracted (support.cycles_ref.relative_rmse)."""
    res = 24
    scene = cornell_scene(res=res, n=4)
    result = bake(scene, preset("default", directional=True))
    rng = np.random.default_rng(11)
    errors = {}
    for name, oi, (t, b, n0), j, i, pts in cornell_wall_samples(scene, result, res, 6, rng):
        coeffs = result.directional[oi][:, j, i, :3]  # (4, v, 3)
        for deg in (30, 60):
            ours, ra, rb = [], [], []
            for az in np.radians([0, 90, 180, 270]):
                a = np.radians(deg)
                n = np.cos(a) * n0 + np.sin(a) * (np.cos(az) * t + np.sin(az) * b)
                ours.append(sh_irradiance(coeffs, n))
                ra.append([tilted_irradiance_reference(scene, result.images, p, n0, n,
                                                       32768, 1) for p in pts])
                rb.append([tilted_irradiance_reference(scene, result.images, p, n0, n,
                                                       32768, 2) for p in pts])
            err = relative_rmse(np.array(ours), np.array(ra), np.array(rb))
            errors[(name, deg)] = (err["relative_rmse"], err["ref_noise_relative"])
    print({k: tuple(round(100 * x, 2) for x in v) for k, v in errors.items()})
    # Measured (relative RMSE, the reference's noise of 0.7-2.3 % subtracted): 30 degrees
    # Floor 2.0 %, Ceiling 3.9 %, Back 5.8 %, Left 4.1 %, Right 5.5 %; 60 degrees 2.4 /
    # 7.3 / 12.5 / 6.3 / 13.0 % (no linear decode does better than 7.7-9.3 % on the walls'
    # 60-degree rings: bench/directional_bound.py). Four coefficients are a linear law in
    # the normal: where the lamp drops below a tilted plane the irradiance bends (the fit is
    # 35 % under the truth at the worst of the 13 normals on the right wall); more rays (512)
    # change it by under 1 %.
    for (name, deg), (e, noise) in errors.items():
        assert e < (0.065 if deg == 30 else 0.14), (name, deg, e, noise)
    assert np.mean([e for (_, deg), (e, _) in errors.items() if deg == 30]) < 0.045


def test_directional_rebake_from_the_cache_casts_no_ray_and_scales():
    """The directional rays are geometry terms: a re-bake from the cache with the lamp's
    colour scaled per channel casts no ray, and (all light is the lamp's, the transport is
    linear per channel) its coefficients are the first bake's times that scale."""


    scene = cornell_scene(res=12, n=3)
    settings = preset("draft", directional=True)
    cache = GeometryCache()
    first = bake(scene, settings, cache=cache)
    scale = np.array([1.0, 0.5, 0.25])
    scene.emission = scene.emission * scale
    again = bake(scene, settings, cache=cache)
    assert again.report.cache["hit"] and again.report.rays["total"] == 0
    assert sorted(again.directional) == sorted(first.directional)
    for oi, c in first.directional.items():
        np.testing.assert_allclose(again.directional[oi][..., :3], c[..., :3] * scale,
                                   rtol=1e-5, atol=1e-6 * np.abs(c).max())
