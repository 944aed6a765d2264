"""Adaptive texel evaluation: interpolates only where the field is smooth."""

import numpy as np
import pytest
from radiosity_baker.core.adaptive import adaptive_evaluate


def _grid(w, h):
    y, x = np.mgrid[0:h, 0:w]
    return np.c_[x.ravel(), y.ravel()]


def _run(xy, field, label=None, normal=None, exact=None, tol=0.05, levels=2):
    s = len(xy)
    label = np.zeros(s, dtype=int) if label is None else label
    normal = np.tile([0.0, 0.0, 1.0], (s, 1)) if normal is None else normal
    exact = np.zeros(s, dtype=bool) if exact is None else exact
    calls = []

    def evaluate(idx):
        calls.append(np.asarray(idx))
        return field(xy[idx])

    values, stats = adaptive_evaluate(xy, label, normal, exact, evaluate, tol, levels)
    evaluated = np.concatenate(calls) if calls else np.zeros(0, int)
    return values, stats, evaluated


def test_smooth_fields_are_interpolated_exactly_and_mostly():
    xy = _grid(64, 64)

    def field(p):
        return np.c_[1.0 + 0.01 * p[:, 0] + 0.005 * p[:, 1], 2.0 + 0.001 * p[:, 0]]

    values, stats, evaluated = _run(xy, field)
    np.testing.assert_allclose(values, field(xy), rtol=1e-12)
    assert stats["interpolated"] + stats["evaluated"] == len(xy)
    assert len(np.unique(evaluated)) == stats["evaluated"] == len(evaluated)
    # the lattice (every 4th row and column) and a border 3 half-spacings wide, where the
    # cubic rule lacks its outer taps
    assert stats["evaluated"] < 0.25 * len(xy)
    # the cubic midpoint rule is exact for quadratics as well
    quad = _run(xy, lambda p: np.c_[1.0 + 1e-3 * (p[:, 0] - 20.0) ** 2], tol=0.5)[0]
    np.testing.assert_allclose(quad[:, 0], 1.0 + 1e-3 * (xy[:, 0] - 20.0) ** 2, rtol=1e-12)


def test_a_fill_is_accepted_only_within_its_error_estimate():
    xy = _grid(64, 64)

    def field(p):  # a bump: curvature varies, so the cubic fill is not exact
        r2 = ((p - 31.5) ** 2).sum(axis=1)
        return np.c_[1.0 + np.exp(-r2 / 200.0)]

    exact = field(xy)[:, 0]
    for tol in (0.01, 0.001):
        values, stats, _ = _run(xy, field, tol=tol)
        assert stats["interpolated"] > 0
        assert np.abs(values[:, 0] / exact - 1.0).max() <= tol


def test_a_step_is_evaluated_exactly_where_it_is():
    xy = _grid(32, 32)

    def field(p):
        return np.where(p[:, :1] < 13, 1.0, 3.0)

    values, stats, _ = _run(xy, field)
    np.testing.assert_array_equal(values, field(xy))
    assert stats["interpolated"] > 0


def test_never_across_islands_planes_or_from_exact_only_texels():
    xy = _grid(32, 32)
    label = (xy[:, 0] >= 16).astype(int)

    def field(p):
        return np.c_[np.where(p[:, 0] >= 16, 5.0, 1.0) + 1e-3 * p[:, 1]]

    # the islands' values differ by a factor 5 but the tolerance would accept it: only the
    # labels keep the fills apart
    values, _, _ = _run(xy, field, label=label, tol=10.0)
    np.testing.assert_allclose(values, field(xy), rtol=1e-12)
    normal = np.where((xy[:, 0] >= 16)[:, None], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    values, _, _ = _run(xy, field, normal=normal, tol=10.0)
    np.testing.assert_allclose(values, field(xy), rtol=1e-12)
    exact = np.zeros(len(xy), bool)
    exact[(xy[:, 0] == 8)] = True  # a lattice column marked exact-only

    values, stats, evaluated = _run(xy, lambda p: np.c_[1.0 + 0.0 * p[:, 0]], exact=exact)
    assert set(np.flatnonzero(exact)) <= set(evaluated)


@pytest.mark.parametrize("tol,levels", [(0.0, 2), (0.1, 0)])
def test_zero_tolerance_or_levels_evaluates_everything(tol, levels):
    xy = _grid(10, 7)
    values, stats, evaluated = _run(xy, lambda p: np.c_[p[:, 0] * 1.0], tol=tol, levels=levels)
    assert stats == {"evaluated": 70, "interpolated": 0}
    np.testing.assert_array_equal(values[:, 0], xy[:, 0])


def test_sparse_and_empty_inputs():
    values, stats, _ = _run(np.zeros((0, 2), int), lambda p: np.zeros((len(p), 3)))
    assert values.shape == (0, 3) and stats["evaluated"] == 0
    # scattered texels with no lattice corners are all evaluated
    xy = np.array([[1, 1], [3, 5], [7, 2]])
    values, stats, _ = _run(xy, lambda p: p[:, :1] * 2.0)
    np.testing.assert_array_equal(values[:, 0], xy[:, 0] * 2.0)
    assert stats["evaluated"] == 3
