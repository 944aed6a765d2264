"""Adaptive texel evaluation: interpolates only where the field is smooth."""

import numpy as np
import pytest
from radiosity_baker.core.texels.adaptive import adaptive_evaluate, replay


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


def test_at_an_island_edge_three_taps_fill_a_quadratic_exactly():
    # a strip 7 texels high: every column fill lacks one outer tap (or both); the quadratic
    # through the three taps left fills the texels next to the edges
    xy = _grid(64, 7)

    def field(p):
        return np.c_[1.0 + 1e-3 * (p[:, 1] - 2.0) ** 2 + 1e-3 * p[:, 0]]

    values, stats, evaluated = _run(xy, field, tol=0.5)
    np.testing.assert_allclose(values, field(xy), rtol=1e-12)
    # rows 0, 4 on the lattice; rows 2 (taps 0, 4 and one side of the lattice's spacing
    # beyond) and 1, 3, 5 filled: row 6 has no row below, row 5 fills from 3, 4, 6
    filled_rows = np.unique(xy[np.setdiff1d(np.arange(len(xy)), evaluated), 1])
    assert {1, 3, 5} <= set(filled_rows.tolist())


def test_three_tap_fills_stay_within_the_tolerance_and_replay():
    xy = _grid(40, 6)

    def field(p):  # a cubic across the strip: the three-tap quadratic is not exact
        t = p[:, 1] / 5.0
        return np.c_[1.0 + 0.3 * t ** 3 - 0.2 * t, 2.0 + 0.01 * p[:, 0]]

    exact = field(xy)
    for tol in (0.02, 0.002):
        plan, calls = [], []

        def evaluate(idx, calls=calls):
            calls.append(np.asarray(idx))
            return field(xy[idx])

        s = len(xy)
        values, _ = adaptive_evaluate(xy, np.zeros(s, int), np.tile([0.0, 0.0, 1.0], (s, 1)),
                                      np.zeros(s, bool), evaluate, tol, 2, plan=plan)
        err = np.abs(values.sum(axis=1) / exact.sum(axis=1) - 1.0)
        assert err.max() <= tol
        # the plan rebuilds the fills from the exact values alone
        rebuilt = np.zeros_like(values)
        done = np.concatenate(calls)
        rebuilt[done] = exact[done]
        np.testing.assert_allclose(replay(plan, rebuilt), values, rtol=1e-12)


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


def test_with_a_base_a_fill_meets_the_tolerance_of_the_whole_light():
    # a dim bump on a bright base (bounce light under the sun): relative to the bump alone
    # most fills fail; relative to bump plus base they pass, and the whole light stays
    # within the tolerance
    xy = _grid(64, 64)

    def field(p):
        r2 = ((p - 31.5) ** 2).sum(axis=1)
        return np.c_[0.05 + 0.05 * np.exp(-r2 / 50.0)]

    base = np.full(len(xy), 1.0)
    tol = 0.001
    calls = []

    def evaluate(idx):
        calls.append(len(idx))
        return field(xy[idx])

    zeros, normal = np.zeros(len(xy), int), np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    alone, st_alone = adaptive_evaluate(xy, zeros, normal, zeros.astype(bool), evaluate, tol,
                                        2)
    whole, st_whole = adaptive_evaluate(xy, zeros, normal, zeros.astype(bool), evaluate, tol,
                                        2, base=base)
    exact = field(xy)[:, 0]
    # (the lattice and the border, 700 samples, are evaluated in both)
    assert st_whole["evaluated"] < 0.6 * st_alone["evaluated"]
    assert np.abs(alone[:, 0] / exact - 1.0).max() <= tol
    assert np.abs((whole[:, 0] + base) / (exact + base) - 1.0).max() <= tol
    assert np.abs(whole[:, 0] / exact - 1.0).max() > tol  # (the bump alone: looser)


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


def test_the_forecast_of_exact_evaluations_ends_at_their_count():
    # expect(n) before each call: the exact evaluations done, asked for now and expected of
    # the rounds to come; never below what has been asked for, and the last one is the count
    xy = _grid(64, 64)

    def field(p):
        r2 = ((p - 31.5) ** 2).sum(axis=1)
        return np.c_[1.0 + np.exp(-r2 / 200.0)]

    seen, asked = [], []

    def evaluate(idx):
        asked.append(len(idx))
        return field(xy[idx])

    s = len(xy)
    _, stats = adaptive_evaluate(xy, np.zeros(s, int), np.tile([0.0, 0.0, 1.0], (s, 1)),
                                 np.zeros(s, bool), evaluate, 0.001, 2,
                                 expect=lambda n: seen.append((n, sum(asked))))
    assert len(seen) >= len(asked) > 2
    assert seen[-1][0] == pytest.approx(stats["evaluated"])
    # each forecast covers what was asked for before it plus its own call
    for (n, before), k in zip(seen, asked, strict=False):
        assert n >= before + k - 1e-9


def test_saturating_share_follows_the_count_then_stays_below_one():
    from radiosity_baker.core.model.progress import saturating_share

    x = np.linspace(0.0, 5.0, 501)
    f = np.array([saturating_share(v, 1.0) for v in x])
    assert np.all(np.diff(f) > 0) and f[-1] < 1.0
    np.testing.assert_allclose(f[x <= 0.5], x[x <= 0.5])
    assert saturating_share(1.0, 1.0) == pytest.approx(0.75)
    # far past the estimate it still moves, below the stages' 0.99 cap up to 25 times it
    assert saturating_share(24.0, 1.0) < 0.99 < saturating_share(26.0, 1.0) < 1.0
    assert saturating_share(1000.0 + 1e-3, 1.0) > saturating_share(1000.0, 1.0)
    # the same slope on both sides of the knee
    eps = 1e-7
    assert (saturating_share(0.9 + eps, 1.0, 0.9) - saturating_share(0.9, 1.0, 0.9)) / eps == (
        pytest.approx(1.0, rel=1e-4))
