"""Numerical stress: scale, float32 rays far from the origin, slivers, near-touching and
overlapping surfaces, T-junctions, non-manifold edges, tiny next to huge patches, emitters
1e9 apart in radiance, high albedo. Every bake must be finite, non-negative and conserve
energy (absorbed + escaped = emitted, as reported), and where an exact relation holds
(scale invariance, linearity in the emission, the furnace) it is checked."""

from __future__ import annotations

import numpy as np
import pytest
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.transport.contour import point_triangle_factor

from ..support.scenes import closed_cube, grid_uvs, quad_grid


def _planar_uvs(tris: np.ndarray) -> np.ndarray:
    """Per-corner UVs of a planar object: its plane's coordinates fitted into [0.02, 0.98]."""
    n = np.cross(tris[0, 1] - tris[0, 0], tris[0, 2] - tris[0, 0])
    n /= np.linalg.norm(n)
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p = np.stack([tris @ u, tris @ v], axis=-1)
    lo = p.reshape(-1, 2).min(axis=0)
    span = (p.reshape(-1, 2).max(axis=0) - lo).max()
    return 0.02 + 0.96 * (p - lo) / span


def soup(objects, res=16):
    """Scene from ``(triangles, albedo, emission, bake)`` per planar object."""
    tris = np.concatenate([o[0] for o in objects])
    counts = [len(o[0]) for o in objects]
    return Scene(
        triangles=tris,
        albedo=np.concatenate([np.tile(np.asarray(o[1], float), (c, 1))
                               for o, c in zip(objects, counts, strict=True)]),
        emission=np.concatenate([np.tile(np.asarray(o[2], float), (c, 1))
                                 for o, c in zip(objects, counts, strict=True)]),
        object_index=np.repeat(np.arange(len(objects)), counts),
        uvs=np.concatenate([_planar_uvs(o[0]) for o in objects]),
        objects=[ObjectInfo(f"o{i}", bool(o[3]), (res, res)) for i, o in enumerate(objects)],
    )


GREY, BLACK, WHITE = [0.5] * 3, [0.0] * 3, [1.0] * 3


def _room(scale=1.0, shift=(0.0, 0.0, 0.0)):
    """A floor under an emitting ceiling with a blocker between and a side wall."""
    s = float(scale)
    o = np.asarray(shift, float)

    def q(origin, u, v, n):
        return quad_grid(o + s * np.asarray(origin, float), s * np.asarray(u, float),
                         s * np.asarray(v, float), n)

    return [
        (q([0, 0, 0], [1, 0, 0], [0, 1, 0], 2), GREY, BLACK, True),  # floor
        (q([0, 0, 1], [0, 1, 0], [1, 0, 0], 2), BLACK, WHITE, False),  # emitting ceiling
        (q([0.3, 0.3, 0.4], [0, 0.4, 0], [0.4, 0, 0], 1), GREY, BLACK, False),  # blocker (down)
        (q([0, 0, 0], [0, 0, 1], [1, 0, 0], 2), GREY, BLACK, True),  # wall y = 0, facing +y
    ]


def _check_sane(result):
    for img in result.images.values():
        assert np.isfinite(img).all()
        assert (img[..., :3] >= 0).all()
    rep = result.report
    assert rep.solver["converged"]
    assert rep.energy["relative_error"] < 1e-3, rep.energy


def _covered(img):
    return img[img[..., 3] == 1, :3]


@pytest.fixture(scope="module")
def unit_room():
    return bake(soup(_room()), preset("draft"))


@pytest.mark.parametrize(
    "scale, shift",
    [(1e-3, (0, 0, 0)), (1e4, (0, 0, 0)), (1.0, (1e5, -3e4, 2e4))],
    ids=["1e-3", "1e4", "far-from-origin"],
)
def test_scale_and_position_invariance(unit_room, scale, shift):
    # radiance does not depend on the units or on where the scene sits: ray offsets and
    # tolerances are relative to the scene size, and Embree's float32 works around the
    # scene's centre
    result = bake(soup(_room(scale, shift)), preset("draft"))
    _check_sane(result)
    for oi in (0, 3):
        ref = _covered(unit_room.images[oi])
        got = _covered(result.images[oi])
        rel = np.sqrt(((got - ref) ** 2).mean()) / ref.mean()
        assert rel < 0.005, (oi, rel)
        np.testing.assert_allclose(got.mean(axis=0), ref.mean(axis=0), rtol=0.005)


def test_sliver_emitter_aspect_1e4():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    # a 1 x 1e-4 emitting sliver (two triangles of aspect 1e4) facing down, and a ceiling lamp
    sliver = quad_grid([0, 0.5, 0.5], [0, 1e-4, 0], [1, 0, 0], 1)
    lamp = quad_grid([0.4, 0.4, 1], [0, 0.2, 0], [0.2, 0, 0], 1)
    result = bake(soup([(floor, GREY, BLACK, True), (sliver, BLACK, [1e3] * 3, True),
                        (lamp, BLACK, WHITE, False)]), preset("draft"))
    _check_sane(result)
    # the sliver's own texels carry its emission exactly
    np.testing.assert_allclose(_covered(result.images[1]), 1e3, rtol=1e-9)


def test_near_touching_parallel_plates():
    size = 1.0
    gap = 1e-6 * size
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)
    plate = quad_grid([0, 0, gap], [0.5, 0, 0], [0, 1, 0], 2)  # covers x < 0.5
    lamp = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    result = bake(soup([(floor, GREY, BLACK, True), (plate, GREY, BLACK, True),
                        (lamp, BLACK, WHITE, False)], res=16), preset("draft"))
    _check_sane(result)
    # the plate's top is lit like the floor's open half (the set-up is mirror-symmetric);
    # the floor under the plate is found enclosed, not lit through the 1e-6 gap
    top = _covered(result.images[1]).mean()
    img = result.images[0]
    h, w = img.shape[:2]
    open_half = img[:, w // 2 + 1 :][img[:, w // 2 + 1 :, 3] == 1, :3].mean()
    assert abs(top / open_half - 1) < 0.03, (top, open_half)
    assert result.hidden[0].sum() > 0.3 * h * w


def test_coplanar_overlapping_faces():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    overlap = quad_grid([0.5, 0, 0], [1, 0, 0], [0, 1, 0], 2)  # the same plane, half over it
    lamp = quad_grid([0, 0, 1], [0, 1.5, 0], [1.5, 0, 0], 2)
    result = bake(soup([(floor, GREY, BLACK, True), (overlap, GREY, BLACK, True),
                        (lamp, BLACK, WHITE, False)]), preset("draft"))
    _check_sane(result)
    a, b = _covered(result.images[0]).mean(), _covered(result.images[1]).mean()
    assert a > 0 and b > 0


def test_t_junction_and_non_manifold_fin():
    # floor: the left quad is one triangle pair, the right half is split finer, so the
    # vertex at (0.5, 0.5) lies on the left triangle's edge (a T-junction)
    left = np.array([[[0, 0, 0], [0.5, 0, 0], [0.5, 1, 0]], [[0, 0, 0], [0.5, 1, 0], [0, 1, 0]]],
                    float)
    right = quad_grid([0.5, 0, 0], [0.5, 0, 0], [0, 1, 0], 2)
    floor = np.concatenate([left, right])
    # a fin of three faces sharing the edge x = 0.5, z in [0, 0.3] at y = 0.5 (non-manifold)
    e0, e1 = np.array([0.5, 0.5, 0.0]), np.array([0.5, 0.5, 0.3])
    fin = np.array([[e0, e1, e0 + [0.2, 0, 0]], [e0, e0 + [-0.2, 0, 0], e1],
                    [e0, e1, e0 + [0, 0.2, 0]]])
    lamp = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    result = bake(soup([(floor, GREY, BLACK, True), (fin, GREY, BLACK, False),
                        (lamp, BLACK, WHITE, False)], res=32), preset("draft"))
    _check_sane(result)
    # no crack along the T-junction: texels just left and right of x = 0.5, away from the fin
    img = result.images[0]
    h, w = img.shape[:2]
    rows = slice(2, h // 4)  # y < 0.25: far from the fin at y = 0.5
    ok = (img[rows, w // 2 - 2, 3] == 1) & (img[rows, w // 2 + 1, 3] == 1)
    lhs, rhs = img[rows, w // 2 - 2, 0][ok], img[rows, w // 2 + 1, 0][ok]
    np.testing.assert_allclose(lhs, rhs, rtol=0.05)


def test_tiny_patch_next_to_a_huge_one():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    tiny = quad_grid([1, 0.5, 0], [1e-4, 0, 0], [0, 1e-4, 0], 1)  # touches the floor's edge
    lamp = quad_grid([0, 0, 1], [0, 1.2, 0], [1.2, 0, 0], 2)
    result = bake(soup([(floor, GREY, BLACK, True), (tiny, GREY, BLACK, True),
                        (lamp, BLACK, WHITE, False)], res=16), preset("draft"))
    _check_sane(result)
    # the floor is coplanar with the 1e-4 square and the lamp is black, so the square's
    # radiance is exactly rho L_e F(point -> lamp): the 1e-4 patch beside 0.5-size ones is
    # neither lost nor swamped
    centre = np.array([[1 + 5e-5, 0.5 + 5e-5, 0.0]])
    F = point_triangle_factor(np.repeat(centre, len(lamp), 0),
                              np.tile([0.0, 0.0, 1.0], (len(lamp), 1)), lamp).sum()
    np.testing.assert_allclose(_covered(result.images[1]), 0.5 * F, rtol=0.01)


def test_emitters_1e6_and_1e_minus_3_side_by_side():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    bright = quad_grid([0.1, 0.1, 1], [0, 0.3, 0], [0.3, 0, 0], 1)
    dim = quad_grid([0.6, 0.6, 1], [0, 0.3, 0], [0.3, 0, 0], 1)
    objs = [(floor, GREY, BLACK, True), (bright, BLACK, [1e6] * 3, True),
            (dim, BLACK, [1e-3] * 3, True)]
    both = bake(soup(objs), preset("draft"))
    _check_sane(both)
    np.testing.assert_allclose(_covered(both.images[2]), 1e-3, rtol=1e-9)
    np.testing.assert_allclose(_covered(both.images[1]), 1e6, rtol=1e-9)
    # the floor is linear in the emission: bright alone + dim alone (same sampling, seeded)
    alone = [objs[0], objs[1], (dim, BLACK, BLACK, True)]
    only_dim = [objs[0], (bright, BLACK, BLACK, True), objs[2]]
    fa = bake(soup(alone), preset("draft")).images[0]
    fd = bake(soup(only_dim), preset("draft")).images[0]
    cov = both.images[0][..., 3] == 1
    np.testing.assert_allclose(both.images[0][cov, :3], fa[cov, :3] + fd[cov, :3], rtol=1e-5)
    assert (fd[cov, :3] > 0).all()  # the dim lamp is not lost next to the bright one


@pytest.mark.parametrize("rho", [0.9, 0.99, 0.999])
def test_high_albedo_furnace_iterations_stay_bounded(rho):
    # conjugate gradients on the reciprocity-symmetrised system: its condition number grows
    # like 1 / (1 - rho), so the iteration count grows like 1 / sqrt(1 - rho) at worst
    faces = closed_cube(2)
    tris = np.concatenate(faces)
    n = len(faces[0])
    scene = Scene(
        triangles=tris,
        albedo=np.full((len(tris), 3), rho),
        emission=np.full((len(tris), 3), 1.0),
        object_index=np.repeat(np.arange(6), n),
        uvs=np.concatenate([grid_uvs(2)] * 6),
        objects=[ObjectInfo(f"f{i}", True, (8, 8)) for i in range(6)],
    )
    result = bake(scene, preset("draft", patch_size=0.25))
    rep = result.report
    assert rep.solver["converged"] and rep.solver["residual"] <= rep.solver["tolerance"]
    assert rep.solver["iterations"] <= 10 + 3 / np.sqrt(1 - rho), rep.solver
    for img in result.images.values():
        np.testing.assert_allclose(_covered(img), 1 / (1 - rho), rtol=0.005)


def test_open_scene_energy_balance_has_escape():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    lamp = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    rep = bake(soup([(floor, GREY, BLACK, True), (lamp, BLACK, WHITE, False)]),
               preset("draft")).report
    e = rep.energy
    assert min(e["escaped"]) > 0.5 * max(e["emitted"])  # most light leaves two facing squares
    np.testing.assert_allclose(np.add(e["absorbed"], e["escaped"]), e["emitted"], rtol=1e-3)
