"""The dense path's gathered light at contacts: a texel whose footprint runs under a box on the
floor is, as Cycles bakes it, the mean over its footprint, the part under the box dark. Only
the direct light was filtered so before; the sky light (the gather's) was the centre's."""

import numpy as np
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.pipeline.bake import bake

from ..support.scenes import _box_faces, grid_uvs, quad_grid

RES = 48
SIDE = 2.0  # the floor: SIDE x SIDE m, its UVs the unit square
BOX_LO, BOX_SIZE, BOX_TURN = (0.7, 0.7, 0.0), (0.6, 0.6, 0.5), np.radians(30.0)


def _scene():
    floor = quad_grid([0, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], 8)
    box, box_uv = _box_faces(BOX_LO, BOX_SIZE, BOX_TURN)
    return Scene(
        triangles=np.concatenate([floor, box]),
        # a black box: the floor's light is the sky it sees, nothing bounces
        albedo=np.concatenate([np.full((len(floor), 3), 0.5), np.zeros((len(box), 3))]),
        emission=np.zeros((len(floor) + len(box), 3)),
        object_index=np.repeat([0, 1], [len(floor), len(box)]),
        uvs=np.concatenate([grid_uvs(8), box_uv]),
        objects=[ObjectInfo("Floor", True, (RES, RES)), ObjectInfo("Box", False, (RES, RES))],
        world_color=np.ones(3),
    )


def _under_box(p):
    """Floor points (n, 3) the box stands on."""
    c = np.asarray(BOX_LO[:2]) + 0.5 * np.asarray(BOX_SIZE[:2])
    ca, sa = np.cos(BOX_TURN), np.sin(BOX_TURN)
    q = (p[:, :2] - c) @ np.array([[ca, -sa], [sa, ca]])  # into the box's axes
    return (np.abs(q) <= 0.5 * np.asarray(BOX_SIZE[:2])).all(axis=1)


def _reference(scene, texels, jitter=8, rays=2048, seed=5):
    """E / pi of each texel (j, i) by brute force, as Cycles bakes it: the mean over a uniform
    jitter square half a texel wide (``core.texels.footprint``'s TEXEL_JITTER) of the sky a
    floor point sees (cosine-weighted rays that meet nothing; zero under the box)."""
    tracer = make_tracer(scene.triangles)
    rng = np.random.default_rng(seed)
    g = (np.arange(jitter) + 0.5) / jitter * 0.5 - 0.25
    gx, gy = (a.ravel() for a in np.meshgrid(g, g))
    out = []
    for j, i in texels:
        p = np.stack([(i + 0.5 + gx) / RES * SIDE, (j + 0.5 + gy) / RES * SIDE,
                      np.zeros(len(gx))], axis=1)
        u1, u2 = rng.random((2, len(p), rays))
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        d = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], axis=-1).reshape(-1, 3)
        o = np.repeat(p + [0, 0, 1e-6], rays, axis=0)
        open_ = ~tracer.occluded(o, d, np.full(len(d), 100.0))
        sky = open_.reshape(len(p), rays).mean(axis=1)
        sky[_under_box(p)] = 0.0
        out.append(sky.mean())
    return np.array(out)


def test_contact_texels_take_the_footprint_mean_of_the_sky_light():
    scene = _scene()
    result = bake(scene, preset("default", mode="irradiance", solver="dense"))
    img, hidden = result.images[0], result.hidden[0]
    near = np.zeros_like(hidden)
    for axis, shift in ((0, 1), (0, -1), (1, 1), (1, -1)):
        near |= np.roll(hidden, shift, axis=axis)
    ring = np.argwhere(near & ~hidden & (img[..., 3] == 1))
    assert len(ring) >= 40
    ref = _reference(scene, ring)
    got = img[ring[:, 0], ring[:, 1], 0]
    lit = ref > 0.05  # (texels all but under the box compare on their absolute error below)
    rel = np.abs(got[lit] / ref[lit] - 1)
    rms = float(np.sqrt(np.mean((got - ref) ** 2)))
    print(len(ring), round(float(np.median(rel)), 4), round(float(np.quantile(rel, 0.9)), 4),
          round(rms, 4))
    # measured: 52 ring texels; relative error median 0.4 %, 90th percentile 9.4 %, RMS of
    # the difference 0.031 (the sky light outside is about 0.6; the worst texels sit at the
    # box's corners, where 9 footprint points are coarse); with the centre's value (before):
    # 0.7 %, 44 %, 0.068
    assert np.median(rel) < 0.02 and np.quantile(rel, 0.9) < 0.2 and rms < 0.045
    assert result.report.texels["indirect_footprint"] >= len(ring)


def test_the_contact_filter_is_kept_with_the_terms():
    """A re-bake from the cache with the sky's colour scaled casts no ray and (all light is
    the sky's, the transport linear) gives the first bake's contact texels scaled."""
    from radiosity_baker.core.pipeline.cache import GeometryCache

    scene = _scene()
    settings = preset("default", mode="irradiance", solver="dense")
    cache = GeometryCache()
    first = bake(scene, settings, cache=cache)
    assert first.report.texels["indirect_footprint"] > 0
    scene.world_color = np.array([0.5, 0.25, 1.0])
    again = bake(scene, settings, cache=cache)
    assert again.report.cache["hit"] and again.report.rays["total"] == 0
    np.testing.assert_allclose(again.images[0][..., :3], first.images[0][..., :3]
                               * scene.world_color, rtol=1e-6, atol=1e-9)
