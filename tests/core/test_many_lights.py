"""Direct light from many emitter groups: a fixed ray budget per point, not one per group.

The direct gather keeps one channel per emitter group (a panel). Its visibility rays are
spread over all groups by importance; groups expected to get a ray keep their own ratio
estimator, the rest share one (``core.gather._one_hot_visibility``). Checked against the
unoccluded closed form, fully hidden points, and a brute-force 2048-ray reference.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from radiosity_baker.core.gather import gather_irradiance
from radiosity_baker.core.rays import make_tracer

_spec = importlib.util.spec_from_file_location(
    "hall", Path(__file__).resolve().parents[2] / "bench" / "hall.py"
)
hall = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hall)


def _setup(panels, n=60):
    s = hall.hall(3000, panels=panels)
    tris = s.triangles
    em = (s.emission > 0).any(axis=1)
    g = np.linspace(0.05, 0.95, n) * tris[:, :, 0].max()
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 1e-4)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    E = tris[em]
    group = np.repeat(np.arange(len(E) // 2), 2)  # two triangles per panel
    W = np.zeros((len(E), group.max() + 1))
    W[np.arange(len(E)), group] = 25.0
    return tris, em, pts, nrm, E, W


def test_unoccluded_points_get_the_closed_form_of_every_group():
    tris, em, pts, nrm, E, W = _setup(6, n=40)
    # only the walls occlude: every floor point sees every panel
    walls = tris[~em & (np.abs(tris[:, :, 2].max(axis=1) - tris[:, :, 2].min(axis=1)) > 1.0)]
    H, st = gather_irradiance(pts, nrm, E, W, make_tracer(walls), 1e-4, 32,
                              np.random.default_rng(1), near=3.0)
    H0, _ = gather_irradiance(pts, nrm, E, W, None, 1e-4, 32, np.random.default_rng(1),
                              near=3.0)
    assert W.shape[1] == 36 and st["rays"] > 0
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=1e-15)
    assert st["penumbra_points"] == 0


def test_points_inside_a_box_get_no_light_from_any_group():
    tris, em, pts, nrm, E, W = _setup(6, n=40)
    tracer = make_tracer(tris[~em])
    # the centre of the first box's footprint, on the floor (inside the box)
    inside = np.array([[0.9, 0.9, 1e-4], [1.1, 1.2, 1e-4]])
    H, _ = gather_irradiance(inside, nrm[:2], E, W, tracer, 1e-4, 32,
                             np.random.default_rng(2), near=3.0)
    assert np.abs(H).max() == 0.0


@pytest.fixture(scope="module")
def reference():
    tris, em, pts, nrm, E, W = _setup(6)
    tracer = make_tracer(tris[~em])
    # brute force: 2048 rays per point, no refinement
    ref = np.concatenate([
        gather_irradiance(pts[a:a + 600], nrm[a:a + 600], E, W, tracer, 1e-4, 2048,
                          np.random.default_rng(100 + a), near=3.0, refine_factor=1)[0]
        for a in range(0, len(pts), 600)])
    return tracer, pts, nrm, E, W, ref


@pytest.mark.parametrize("seed", [5, 6])
def test_many_groups_against_a_brute_force_reference(reference, seed):
    tracer, pts, nrm, E, W, ref = reference
    H, st = gather_irradiance(pts, nrm, E, W, tracer, 1e-4, 32,
                              np.random.default_rng(seed), near=3.0)
    tot, rt = H.sum(axis=1), ref.sum(axis=1)
    lit = rt > 0
    l1 = np.abs(tot - rt)[lit].sum() / rt[lit].sum()
    bias = (tot - rt)[lit].sum() / rt[lit].sum()
    # measured: L1 2.30 / 2.37 %, bias -0.58 / -0.62 % (the per-panel refinement before:
    # L1 3.7 / 3.4 %, bias +3.7 / +3.3 %, with twice the rays)
    assert l1 < 0.03 and abs(bias) < 0.012
    # rays per point: 32 first, refinement only where an important group's rays disagree
    assert st["rays"] / len(pts) < 80
    # deterministic
    H2, _ = gather_irradiance(pts, nrm, E, W, tracer, 1e-4, 32,
                              np.random.default_rng(seed), near=3.0)
    assert np.array_equal(H, H2)


def test_rays_per_point_do_not_grow_with_the_number_of_groups():
    rays = {}
    for p in (2, 10):
        tris, em, pts, nrm, E, W = _setup(p, n=40)
        _, st = gather_irradiance(pts, nrm, E, W, make_tracer(tris[~em]), 1e-4, 32,
                                  np.random.default_rng(3), near=3.0)
        rays[p] = st["rays"] / len(pts)
    # (4 and 100 panels; the refinement's rays follow the penumbra share, not the count)
    assert rays[10] < 1.5 * rays[2] and rays[10] <= 32 * 5
