"""Faces lying on other faces facing the same way (z-fighting): found exactly, and baked as
lit from outside with the texels reported. Faces touching back to back: their overlap hidden."""

import numpy as np
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.texels.coincident import (
    coincident_pairs,
    coincident_samples,
    coplanar_pairs,
)

from ..support.scenes import cornell_scene, quad_grid


def _overlap_area_mc(a, b, rng, n=4000):
    """Share of triangle ``a`` inside triangle ``b`` (both in the plane z = const), by
    uniform samples and a plain 2D edge-sign test: the independent reference."""
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    p = (1 - s)[:, None] * a[0] + (s * (1 - r2))[:, None] * a[1] + (s * r2)[:, None] * a[2]

    def side(p, q, r):
        return (q[0] - p[:, 0]) * (r[1] - p[:, 1]) - (q[1] - p[:, 1]) * (r[0] - p[:, 0])

    d = [side(p, b[i], b[(i + 1) % 3]) for i in range(3)]
    inside = ((d[0] > 0) & (d[1] > 0) & (d[2] > 0)) | ((d[0] < 0) & (d[1] < 0) & (d[2] < 0))
    return inside.mean()


def _reference_pairs(tris, same_plane):
    rng = np.random.default_rng(0)
    out = set()
    for i in range(len(tris)):
        for j in range(i + 1, len(tris)):
            if same_plane[i] and same_plane[j] and _overlap_area_mc(tris[i], tris[j], rng) > 0.01:
                out.add((i, j))
    return out


def test_pairs_are_the_overlapping_same_facing_coplanar_triangles():
    a = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)  # up
    b = quad_grid([0.5, 0.5, 0], [1, 0, 0], [0, 1, 0], 1)  # overlaps a, up
    down = quad_grid([0, 0, 0], [0, 1, 0], [1, 0, 0], 1)  # on a, facing down: not z-fighting
    lifted = quad_grid([0, 0, 1e-3], [1, 0, 0], [0, 1, 0], 1)  # a millimetre above
    beside = quad_grid([1, 0, 0], [1, 0, 0], [0, 1, 0], 1)  # shares a's edge
    tris = np.concatenate([a, b, down, lifted, beside])
    pa, pb = coincident_pairs(tris, 1e-6)
    got = set(zip(pa.tolist(), pb.tolist(), strict=True))
    up_at_0 = np.array([True] * 4 + [False] * 4 + [True] * 2)
    want = _reference_pairs(tris, up_at_0)
    assert got == want
    # a with b, b with beside; never the face turned down nor the lifted one
    assert {(i < 2, j < 4) for i, j in got} == {(True, True), (False, False)}
    assert not {4, 5, 6, 7} & {k for p in got for k in p}


def test_large_plane_groups_give_the_same_pairs_as_brute_force():
    # 128 touching triangles of one plane (the swept path for large groups) and two triangles
    # lying on them, one rotated in the plane
    floor = quad_grid([0, 0, 2], [4, 0, 0], [0, 4, 0], 8)
    c, s = np.cos(0.3), np.sin(0.3)
    extra = np.array([[[1.1, 1.2, 2], [1.1 + 0.9 * c, 1.2 + 0.9 * s, 2], [1.3, 2.4, 2]],
                      [[3.2, 0.1, 2], [3.9, 0.2, 2], [3.5, 0.45, 2]]])
    tris = np.concatenate([floor, extra])
    pa, pb = coincident_pairs(tris, 1e-6)
    got = set(zip(pa.tolist(), pb.tolist(), strict=True))
    assert got == _reference_pairs(tris, np.ones(len(tris), bool))
    assert all(j >= len(floor) for _, j in got)


def test_samples_inside_a_partner_are_flagged():
    a = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    b = quad_grid([0.5, 0.5, 0], [1, 0, 0], [0, 1, 0], 1)
    tris = np.concatenate([a, b])
    pairs = coincident_pairs(tris, 1e-6)
    pts = np.array([[0.75, 0.6, 0], [0.2, 0.1, 0], [1.4, 1.2, 0], [0.6, 0.9, 0]])
    on = np.array([0, 0, 2, 1])  # triangle each point lies on
    # inside b / only a / only b / inside both
    np.testing.assert_array_equal(coincident_samples(pts, on, tris, pairs),
                                  [True, False, False, True])


def test_a_decal_on_the_floor_bakes_as_the_floor_and_is_reported():
    base = cornell_scene(res=24, n=4)
    decal = quad_grid([0.05, 0.05, 0.0], [0.25, 0, 0], [0, 0.5, 0], 1)
    scene = Scene(
        triangles=np.concatenate([base.triangles, decal]),
        albedo=np.concatenate([base.albedo, np.full((2, 3), 0.73)]),
        emission=np.concatenate([base.emission, np.zeros((2, 3))]),
        object_index=np.concatenate([base.object_index, [len(base.objects)] * 2]),
        uvs=np.concatenate([base.uvs, quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2]]),
        objects=[*base.objects, ObjectInfo("Decal", True, (8, 8))],
    )
    s = preset("draft")
    with_decal, without = bake(scene, s), bake(base, s)
    names = with_decal.object_names
    floor, dec = names.index("Floor"), names.index("Decal")
    assert set(with_decal.coincident) == {floor, dec}
    cov = with_decal.images[dec][..., 3] > 0
    assert with_decal.coincident[dec][cov].all()
    # the floor's flagged texels are the ones under the decal: its area over the floor's
    share = with_decal.coincident[floor].sum() / (24 * 24)
    assert abs(share - 0.25 * 0.5 / 4.0) < 0.02
    assert any("Decal" in w and "z-fighting" in w for w in with_decal.report.warnings)
    assert with_decal.report.coincident_texels["Decal"] == int(cov.sum())
    # lit from outside: the decal shows the floor's light there (same albedo). The two
    # draft bakes' direct light differs by noise over so few texels: over seeds 4-15 the
    # decal's mean was 2.3 % under the floor's (sd 2.2 %), the worst of seeds 0-15 6.2 %
    under = with_decal.coincident[floor]
    ref = without.images[floor][..., :3][under].mean(axis=0)
    got = with_decal.images[dec][..., :3][cov].mean(axis=0)
    np.testing.assert_allclose(got, ref, rtol=0.08)
    assert not bake(base, s).coincident


def test_opposite_facing_pairs_are_the_touching_triangles():
    up = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)
    down = quad_grid([0.5, 0.5, 0], [0, 1, 0], [1, 0, 0], 1)  # on up's plane, facing down
    apart = quad_grid([3, 0, 0], [0, 1, 0], [1, 0, 0], 1)  # facing down, beside it
    above = quad_grid([0, 0, 1e-3], [0, 1, 0], [1, 0, 0], 1)  # facing down, 1 mm over it
    tris = np.concatenate([up, down, apart, above])
    (sa, sb), (oa, ob) = coplanar_pairs(tris, 1e-6)
    got = set(zip(oa.tolist(), ob.tolist(), strict=True))
    flipped = np.concatenate([up, down[:, ::-1], apart[:, ::-1], above[:, ::-1]])
    assert got == _reference_pairs(flipped, np.r_[[True] * 6, [False] * 2])
    assert got and all(i < 2 <= j < 4 for i, j in got)  # up with down, nothing else
    # the same-facing pairs are coincident_pairs' (the two halves of each quad only touch)
    same = coincident_pairs(tris, 1e-6)
    assert set(zip(sa.tolist(), sb.tolist(), strict=True)) == set(zip(*map(list, same),
                                                                       strict=True))


def test_a_plate_flush_against_a_one_sided_wall_is_hidden_behind_it():
    # a detail brush set flush against a level's wall: its face against the wall faces out
    # of the level, where there is nothing but sky behind the (one-sided) wall. Every ray
    # from it meets the wall at once, so Cycles bakes it black; the back-face test saw the
    # sky and lit it (zdm2: 0.79 where Cycles has 0). A plate 1 cm behind the wall, and one
    # 3 um behind it (within the coplanar tolerance, but the wall and it are the two faces of
    # a thin slab, each seeing its own side: truck_town's grass) stay lit.
    wall = quad_grid([-2, 0, 0], [0, 0, 2], [4, 0, 0], 1)  # facing +y, seen from y > 0
    flush = quad_grid([-1.8, 0, 0.5], [1, 0, 0], [0, 0, 1], 1)  # facing -y, on the wall
    off = quad_grid([-0.5, -0.01, 0.5], [1, 0, 0], [0, 0, 1], 1)  # facing -y, 1 cm behind
    slab = quad_grid([0.8, -3e-6, 0.5], [1, 0, 0], [0, 0, 1], 1)  # facing -y, 3 um behind
    uv = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2]
    scene = Scene(
        triangles=np.concatenate([wall, flush, off, slab]),
        albedo=np.full((8, 3), 0.5), emission=np.zeros((8, 3)),
        object_index=np.repeat([0, 1, 2, 3], 2), uvs=np.concatenate([uv] * 4),
        objects=[ObjectInfo("Wall", False, (8, 8)), ObjectInfo("Flush", True, (8, 8)),
                 ObjectInfo("Off", True, (8, 8)), ObjectInfo("Slab", True, (8, 8))],
        world_color=np.ones(3),
    )
    _, (a, b) = coplanar_pairs(scene.triangles, 1e-6 * scene.diagonal)
    assert {2, 3, 6, 7} <= set(np.r_[a, b].tolist())  # the flush plate and the slab: paired ...
    r = bake(scene, preset("draft"))
    cov = r.images[1][..., 3] > 0
    assert cov.all() and (r.hidden[1] & cov).all()  # the plate's UVs fill its 8 x 8 texels
    assert r.report.texels["touching"] == 64
    for k in (2, 3):  # ... but not touching it
        assert not r.hidden.get(k, np.zeros(1, bool)).any()
        lit = r.images[k][..., :3][r.images[k][..., 3] > 0]
        assert lit.mean() > 0.2  # the sky behind the wall, half the albedo
