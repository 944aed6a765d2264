"""Radiosity solve: analytic two-patch system, furnace identity, CG vs dense reference."""

import numpy as np
import pytest
from radiosity_baker.core.transport.solve import energy_balance, reference_solve, solve


def test_two_patch_analytic():
    # B1 = E1 + r1 F12 B2, B2 = E2 + r2 F21 B1 with A1 F12 = A2 F21
    A = np.array([1.0, 2.0])
    F12 = 0.3
    F21 = A[0] * F12 / A[1]
    F = np.array([[0, F12], [F21, 0]])
    rho = np.array([[0.5, 0.2, 0.0], [0.8, 0.6, 0.9]])
    E = np.array([[3.0, 1.0, 2.0], [0.0, 0.5, 1.0]])
    B1 = (E[0] + rho[0] * F12 * E[1]) / (1 - rho[0] * rho[1] * F12 * F21)
    B2 = E[1] + rho[1] * F21 * B1
    sol = solve(F, A, rho, E, tolerance=1e-12)
    np.testing.assert_allclose(sol.radiosity, np.stack([B1, B2]), rtol=1e-10)
    assert sol.converged


@pytest.mark.parametrize("albedo", [0.5, 0.9, 0.99, 0.999])
def test_furnace_closed_system(albedo):
    # a closed reciprocal enclosure: rows of F sum to 1 -> uniform B = E / (1 - rho)
    rng = np.random.default_rng(2)
    m = 300
    A = rng.random(m) + 0.5
    # G symmetric with row sums = A: Sinkhorn-style balancing of a random symmetric kernel
    K = rng.random((m, m))
    K = K + K.T
    np.fill_diagonal(K, 0)
    for _ in range(500):
        s = K.sum(axis=1) / A
        K = K / np.sqrt(s[:, None] * s[None, :])
    F = K / A[:, None]
    assert np.abs(F.sum(axis=1) - 1).max() < 1e-9
    E = np.full((m, 3), 2.0)
    rho = np.full((m, 3), albedo)
    sol = solve(F, A, rho, E, tolerance=1e-8)
    np.testing.assert_allclose(sol.radiosity, 2.0 / (1 - albedo), rtol=1e-6)
    assert sol.iterations < 200
    bal = energy_balance(F, A, rho, E, sol.radiosity)
    assert bal["relative_error"] < 1e-6


def test_cg_matches_dense_reference_on_open_scene():
    rng = np.random.default_rng(3)
    m = 200
    A = rng.random(m) + 0.1
    K = rng.random((m, m)) ** 4
    K = K + K.T
    np.fill_diagonal(K, 0)
    F = K / A[:, None]
    F /= F.sum(axis=1).max() * 1.2  # open: rows sum below 1, reciprocity kept
    rho = rng.random((m, 3)) * 0.95
    rho[:20] = 0.0  # black patches are eliminated from the CG
    E = np.zeros((m, 3))
    E[rng.integers(0, m, 10)] = rng.random((10, 3)) * 10
    sol = solve(F, A, rho, E, tolerance=1e-10)
    ref = reference_solve(F, rho, E)
    np.testing.assert_allclose(sol.radiosity, ref, rtol=1e-7, atol=1e-9)
    assert sol.residual < 1e-9
    bal = energy_balance(F, A, rho, E, sol.radiosity)
    assert bal["relative_error"] < 1e-8
    assert np.all(np.array(bal["escaped"]) > 0)


def test_no_emission_gives_zero():
    sol = solve(np.zeros((3, 3)), np.ones(3), np.full((3, 3), 0.5), np.zeros((3, 3)))
    assert not sol.radiosity.any() and sol.iterations == 0


def test_a_warm_start_reaches_the_same_solution_in_fewer_iterations():
    # the hierarchical bake solves again after re-splitting links, from the first solution
    rng = np.random.default_rng(4)
    m = 200
    A = rng.random(m) + 0.1
    K = rng.random((m, m)) ** 4
    K = K + K.T
    np.fill_diagonal(K, 0)
    F = K / A[:, None]
    F /= F.sum(axis=1).max() * 1.01
    rho = rng.random((m, 3)) * 0.3 + 0.65
    rho[:10] = 0.0
    E = np.zeros((m, 3))
    E[rng.integers(10, m, 10)] = rng.random((10, 3)) * 10
    ref = reference_solve(F, rho, E)
    cold = solve(F, A, rho, E, tolerance=1e-8)
    # a nearby system's solution (the operator changed by 1 %) as the start
    near = solve(F * 0.99, A, rho, E, tolerance=1e-8).radiosity
    warm = solve(F, A, rho, E, tolerance=1e-8, x0=near)
    for s in (cold, warm):
        np.testing.assert_allclose(s.radiosity, ref, rtol=1e-6, atol=1e-9)
    assert warm.iterations < cold.iterations
    # black patches keep their exitance whatever the start says
    wild = solve(F, A, rho, E, tolerance=1e-8, x0=np.full((m, 3), 7.0))
    np.testing.assert_allclose(wild.radiosity, ref, rtol=1e-6, atol=1e-9)
