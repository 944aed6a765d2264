"""Core light code against tests/support/light_units.py: Cycles' light definitions, independently
coded.

tests/support/light_units.py integrates each light numerically over the cone of directions it
covers (or with a 720-gon contour for area lights) from the formulas quoted from Cycles'
sources, and tests/addon/test_light_units.py checks it against Cycles bakes. Here the core's
analytic and ray-traced light code must agree with it (no occluders: visibility 1)."""


import numpy as np
import pytest
from radiosity_baker.core import Lights
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.model.scene import (
    AREA,
    DISK,
    ELLIPSE,
    POINT,
    RECTANGLE,
    SPOT,
    SQUARE,
    SUN,
)
from radiosity_baker.core.sources.lights import light_irradiance

from ..support import light_units as lu  # noqa: E402


def one_light(**fields):
    base = dict(
        kind=[POINT],
        position=[[0.2, -0.1, 1.5]],
        direction=[[0, 0, -1]],
        axis_u=[[1, 0, 0]],
        axis_v=[[0, 1, 0]],
        color=[[7.0, 7.0, 7.0]],
        radius=[0.0],
        spot_size=[np.radians(50)],
        spot_blend=[0.3],
        shape=[SQUARE],
        size=[[0.6, 0.6]],
        cast_shadow=[True],
        soft_falloff=[True],
    )
    base.update(fields)
    return Lights(name=["L"], **{k: np.asarray(v) for k, v in base.items()})


@pytest.fixture(scope="module")
def receiver():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-1.5, 1.5, (400, 2)), np.zeros(400)]
    tilt = rng.normal(size=(400, 3)) * 0.3 + [0, 0, 1]
    nrm = tilt / np.linalg.norm(tilt, axis=1, keepdims=True)
    # a far-away triangle so the tracer exists but never occludes
    tracer = make_tracer(np.array([[[50, 50, 50], [51, 50, 50], [50, 51, 50]]], float))
    return pts, nrm, tracer


def ours(receiver, lights, rays=256):
    pts, nrm, tracer = receiver
    H, _ = light_irradiance(pts, nrm, lights, tracer, 1e-6, 100.0, rays, np.random.default_rng(0))
    return H[:, 0]


@pytest.mark.parametrize("radius, soft", [(0.0, True), (0.3, True), (0.3, False)])
def test_point_light(receiver, radius, soft):
    pts, nrm, _ = receiver
    L = one_light(radius=[radius], soft_falloff=[soft])
    ref = lu.point_irradiance(pts, nrm, L.position[0], 7.0, radius, soft)
    # cone clipped by the horizon is the only approximation (a few grazing points)
    err = np.abs(ours(receiver, L) - ref) / ref.max()
    assert np.median(err) < 1e-3 and err.max() < 0.02


@pytest.mark.parametrize("radius", [0.0, 0.2])
def test_spot_light(receiver, radius):
    pts, nrm, _ = receiver
    L = one_light(kind=[SPOT], radius=[radius])
    ref = lu.spot_irradiance(
        pts, nrm, L.position[0], L.direction[0], 7.0, L.spot_size[0], L.spot_blend[0], radius, True
    )
    got = ours(receiver, L, rays=1024)
    err = np.abs(got - ref) / ref.max()
    # r = 0 is exact; r > 0 averages the per-ray mask over 1024 stratified disk samples and
    # takes the cosine at the centre (the reference integrates cos x mask over the cone)
    assert err.max() < (1e-9 if radius == 0 else 0.02)
    assert np.abs(got.sum() / ref.sum() - 1) < (1e-9 if radius == 0 else 0.015)


def test_sun_light(receiver):
    pts, nrm, _ = receiver
    d = np.array([0.3, 0.2, -0.9]) / np.linalg.norm([0.3, 0.2, -0.9])
    L = one_light(kind=[SUN], direction=[d], radius=[np.radians(10)], color=[[2.5] * 3])
    ref = lu.sun_irradiance(nrm, d, 2.5, np.radians(10))
    np.testing.assert_allclose(ours(receiver, L), ref, rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("shape", [SQUARE, RECTANGLE, DISK, ELLIPSE])
def test_area_light(receiver, shape):
    pts, nrm, _ = receiver
    c = np.array([0.1, 0.3, 1.2])
    d = np.array([0.2, 0.0, -1.0]) / np.linalg.norm([0.2, 0.0, -1.0])
    u = np.cross([0, 1.0, 0], d)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    size = [0.8, 0.8] if shape in (SQUARE, DISK) else [0.9, 0.4]
    L = one_light(
        kind=[AREA],
        position=[c],
        direction=[d],
        axis_u=[u],
        axis_v=[v],
        shape=[shape],
        size=[size],
        color=[[30.0] * 3],
    )
    ref = lu.area_irradiance(pts, nrm, c, d, u, v, 30.0, size[0], size[1], shape)
    # the reference formula holds while the light is wholly above the receiver's horizon
    poly = lu.area_light_polygon(c, u, v, size[0], size[1], shape)
    above = (np.einsum("pk,pvk->pv", nrm, poly[None] - pts[:, None]) > 0).all(axis=1)
    assert above.mean() > 0.9
    got = ours(receiver, L)
    # ours: 48-gon of equal area for disks (reference 720-gon): ~1e-3 differences
    np.testing.assert_allclose(
        got[above], ref[above], rtol=2e-3 if shape >= DISK else 1e-6, atol=1e-4 * ref.max()
    )
