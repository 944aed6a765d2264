"""The ray transport (core.transport.ray_transport): closed forms, the furnace and the dense
bake."""

import numpy as np
import pytest
from radiosity_baker.core import preset
from radiosity_baker.core.geometry.patches import THREE_POINT_RULE, make_patches
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.texels.final_gather import RayGatherer
from radiosity_baker.core.transport.ray_transport import ray_operator

from ..support.scenes import closed_cube, cornell_scene
from .test_bake_core import _mean_covered, _scene


def _cube_operator(n, rays):
    faces = np.concatenate(closed_cube(1))
    P = make_patches(faces, np.full((len(faces), 3), 0.5), np.zeros((len(faces), 3)), 1.0 / n)
    g = RayGatherer(P.corners, np.zeros(len(P), bool), np.zeros(len(P), bool))
    q = len(THREE_POINT_RULE)
    pts = np.einsum("qb,mbx->mqx", THREE_POINT_RULE, P.corners).reshape(-1, 3)
    nrm = np.repeat(P.normal, q, axis=0)
    owner = np.repeat(np.arange(len(P)), q)
    F, open_ = ray_operator(g, pts, nrm, owner, np.full(len(pts), 1.0 / q), P.area, 1e-7,
                            rays, np.random.default_rng(5))
    return P, F, open_


def test_the_balance_stays_bounded_and_stops_where_a_patch_asks_for_more_than_it_can_get():
    # a star: patch 0 exchanges with four others, which exchange with nothing else. Its
    # target asks 4x what the others' targets can give it (t_0 <= sum_j t_j is needed), so
    # Sinkhorn's scales would diverge (d_0 -> inf, d_j -> 0) and never meet the tolerance
    from radiosity_baker.core.transport import ray_transport
    from scipy import sparse

    K = np.zeros((5, 5))
    K[0, 1:] = K[1:, 0] = 0.1
    K = sparse.csr_matrix(K)
    target = np.array([1.6, 0.1, 0.1, 0.1, 0.1])
    sweeps = []
    d = ray_transport.balance_rows(K, target, sweeps.append)
    lo, hi = 1.0 / ray_transport.BALANCE_RANGE, ray_transport.BALANCE_RANGE
    assert np.all((d >= lo) & (d <= hi))
    assert len(sweeps) < ray_transport.BALANCE_ITERATIONS // 4
    # a feasible one is met to the tolerance: the same star asking what it can get
    target = np.array([0.4, 0.1, 0.1, 0.1, 0.1]) * 1.3
    d = ray_transport.balance_rows(K, target)
    rows = d * (K @ d)
    np.testing.assert_allclose(rows, target, rtol=ray_transport.BALANCE_TOL * 10)


def test_a_closed_cube_sees_no_sky_its_operator_is_symmetric_and_faces_see_the_closed_form():
    P, F, open_ = _cube_operator(4, 64)
    assert np.all(open_ == 0)
    K = F.K.toarray()
    assert np.allclose(K, K.T, rtol=0, atol=1e-15)
    # every ray lands: rows of M are 1, and the balanced symmetric estimate keeps them
    np.testing.assert_allclose(F.sum(axis=1), 1.0, rtol=0, atol=1e-8)
    # the floor to the ceiling of a unit cube: opposite unit squares, F = 0.19982 (Howell C-11)
    face = P.tri // 2  # closed_cube(1): two triangles a face, floor first, ceiling second
    floor, ceiling = face == 0, face == 1
    F_fc = K[np.ix_(floor, ceiling)].sum() / P.area[floor].sum()
    assert abs(F_fc / 0.19982 - 1) < 0.02
    # to each adjacent wall 0.20004
    F_fw = K[np.ix_(floor, face == 2)].sum() / P.area[floor].sum()
    assert abs(F_fw / 0.20004 - 1) < 0.02


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_furnace_with_the_ray_transport_reaches_le_over_one_minus_rho(rho):
    faces = closed_cube(4)
    scene = _scene(faces, [[rho] * 3] * 6, [[1.0] * 3] * 6, [True] * 6, res=16)
    result = bake(scene, preset("draft", patch_size=0.125, solver="rays"))
    assert result.report.memory["solver"] == "rays"
    # every row of the balanced operator is 1 in a closed room: measured +0.008 % (rho 0.5)
    # and +0.014 % (0.9), the solver's tolerance (1.1 % at 0.9 before the balancing)
    for oi in range(6):
        np.testing.assert_allclose(_mean_covered(result.images[oi]), 1 / (1 - rho), rtol=1e-3)


def test_cornell_box_with_the_ray_transport_within_a_percent_of_dense():
    scene = cornell_scene()
    dense = bake(scene, preset("default", solver="dense", indirect_rays=256))
    rays = bake(scene, preset("default", solver="rays"))
    tot_a = tot_b = 0.0
    for oi, img in dense.images.items():
        cov = img[..., 3] > 0
        a = img[..., :3][cov].sum(axis=1)
        b = rays.images[oi][..., :3][cov].sum(axis=1)
        tot_a, tot_b = tot_a + a.sum(), tot_b + b.sum()
        assert abs(b.mean() / a.mean() - 1) < 0.02, (scene.objects[oi].name,
                                                     b.mean() / a.mean())
    assert abs(tot_b / tot_a - 1) < 0.01


def test_ray_bake_progress_moves_inside_the_transport_and_the_texel_gather(monkeypatch):
    from radiosity_baker.core.transport import ray_transport

    from ..support.scenes import large_bake_progress

    monkeypatch.setattr(ray_transport, "POINT_BLOCK", 64)
    seen, layout = large_bake_progress(cornell_scene(n=2), "rays")
    links = {f for s, f in seen if s == "links"}
    assert len({f for f in links if f < layout.map(0.45)}) > 5
    texels = sorted({f for s, f in seen if s == "texels"})
    lo, hi = layout.map(0.8), layout.map(0.9)
    assert len([f for f in texels if lo <= f < hi]) > 1  # inside the final gather
