"""Adaptive texel evaluation: compute a smooth field exactly on a coarse lattice of texels and
fill the texels between by cubic interpolation wherever the lattice says it is smooth.

Irradiance caching in texel space. The field (the indirect irradiance) is evaluated exactly
at every ``2**levels``-th texel of each row and column. Then, level by level and first along
rows, then along columns, each texel half way between two known ones is filled from the four
known texels around it on its row (column), at -3, -1, +1, +3 half-spacings, by the cubic
(Catmull-Rom) midpoint rule ``(-a + 9 b + 9 c - d) / 16``; the difference to the linear
midpoint ``(b + c) / 2``, ``(-a + b + c - d) / 16``, estimates the fill's error (it is the
curvature term), and the third difference ``(d - 3 c + 3 b - a) / 16`` catches a step
between the two middle ones. Where one outer tap is missing (next to an island's edge), the
quadratic through the three left fills, with its curvature term, ``|a - 2 b + c| / 8``, times
:data:`THREE_TAP_SAFETY` as its error estimate. A texel is filled only when its taps lie on
its UV island and plane (``plane_cos``) and the estimate is at most ``tolerance`` of its
value (with ``base``, of the texel's whole light: the field plus the light it gets
otherwise); otherwise it is evaluated exactly. Contact shadows, creases and chart borders
therefore keep per-texel evaluation; flat, slowly varying regions cost a fraction.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Normals of interpolated texels and of the texels they are filled from agree this closely
#: by default (one plane; ``plane_cos``).
SAME_PLANE_COS = 0.9995
# share of a round's candidates expected to need an exact evaluation before any round has run
# (for progress: truck_town evaluated 230k of its 497k texel samples, the lattice's 1 in 16
# and 0.43 of the rest)
EXPECTED_EXACT_SHARE = 0.45
#: Tap weights at -3, -1, +1, +3 half-spacings: the cubic (Catmull-Rom) midpoint, and the
#: quadratics through the three taps left where the outer one on the right (left) is missing
CUBIC = np.array([-1.0, 9.0, 9.0, -1.0]) / 16.0
LEFT = np.array([-1.0, 6.0, 3.0, 0.0]) / 8.0
RIGHT = np.array([0.0, 3.0, 6.0, -1.0]) / 8.0
#: A three-tap fill's error estimate, its curvature term, is taken this many times: exact
#: for a quadratic, it sees a cubic term only through the curvature it adds
THREE_TAP_SAFETY = 2.0


def adaptive_evaluate(
    xy: np.ndarray,
    label: np.ndarray,
    normal: np.ndarray,
    exact_only: np.ndarray,
    evaluate: Callable[[np.ndarray], np.ndarray],
    tolerance: float,
    levels: int = 2,
    plan: list | None = None,
    expect: Callable[[float], None] | None = None,
    base: np.ndarray | None = None,
    plane_cos: float = SAME_PLANE_COS,
) -> tuple[np.ndarray, dict]:
    """Values of a field at texel samples, most of them interpolated where it is smooth.

    Parameters
    ----------
    xy : (s, 2) int
        Texel coordinates of the samples (unique).
    label : (s,) int
        UV island of each sample; values are never interpolated across islands.
    normal : (s, 3) float
        Unit surface normal at each sample; values are interpolated only between samples whose
        normals agree within ``plane_cos``.
    exact_only : (s,) bool
        Samples that are always evaluated (and never used to interpolate from): border texels
        sampled off their centre, samples moved far from it.
    evaluate : callable
        ``evaluate(indices) -> (k, c)`` exact values at the given sample indices.
    tolerance : float
        Largest accepted error estimate of a fill relative to its value (summed over
        channels). 0 evaluates every sample exactly.
    levels : int
        The lattice spacing is ``2**levels`` texels.
    plan : list, optional
        Receives the fills in order, ``(filled (k,), taps (k, 4), weights (k, 4))``, so that
        :func:`replay` can rebuild the same values from new exact ones.
    expect : callable, optional
        ``expect(n)`` before each ``evaluate`` call: the expected total of exact evaluations,
        those done and asked for now plus the candidates of the rounds to come times the share
        of the last round's candidates that were evaluated (``EXPECTED_EXACT_SHARE`` before
        the first round) - for progress.
    base : (s,) float, optional
        The light each sample gets otherwise (the direct light, summed over the channels as
        the values are): a fill's error estimate is relative to its value plus its base,
        what the texel shows in the end. None: 0 (relative to the value alone).
    plane_cos : float
        The least cosine between the normals of a filled sample and each of its four taps
        (default :data:`SAME_PLANE_COS`, one plane; the facets of a smooth surface, whose
        field the fill's error estimate checks as anywhere else, may differ more).

    Returns
    -------
    values : (s, c) float
    stats : dict
        ``evaluated`` and ``interpolated`` sample counts.
    """
    s = len(xy)
    if s == 0:
        return evaluate(np.zeros(0, dtype=np.int64)), {"evaluated": 0, "interpolated": 0}
    if base is not None:
        base = np.maximum(np.asarray(base, dtype=np.float64).ravel(), 0.0)
    if tolerance <= 0 or levels < 1:
        return evaluate(np.arange(s)), {"evaluated": s, "interpolated": 0}
    lat = _Lattice(xy, label, normal, exact_only, plane_cos, evaluate)
    x, y = lat.x, lat.y
    rounds = [(lev, axis) for lev in range(levels - 1, -1, -1) for axis in (0, 1)]
    share = EXPECTED_EXACT_SHARE
    done = 0

    def forecast(now: int, later) -> None:
        if expect is not None:
            rest = sum(int((lat.round_sel(*r) & ~lat.known).sum()) for r in later)
            expect(done + now + share * rest)

    step = 1 << levels
    first = np.flatnonzero(((x % step == 0) & (y % step == 0)) | exact_only)
    forecast(len(first), rounds)
    lat.run_exact(first)
    done += len(first)
    if lat.values is None:  # nothing on the lattice: evaluate everything
        lat.run_exact(np.arange(s))
        return lat.values, {"evaluated": s, "interpolated": 0}
    filled = 0
    for r_i, (lev, axis) in enumerate(rounds):
        todo = np.flatnonzero(lat.round_sel(lev, axis) & ~lat.known)
        if len(todo) == 0:
            continue
        goods, tap_idx = lat.taps(todo, 1 << lev, axis)
        fit, err, weight, fits = _fit([lat.values[t] for t in tap_idx], goods)
        whole = np.abs(fit.sum(axis=1)) + (0.0 if base is None else base[todo])
        fill = fits & (err <= tolerance * whole)
        lat.values[todo[fill]] = fit[fill]
        lat.known[todo[fill]] = True
        if plan is not None and fill.any():
            # (a missing tap has weight 0: any index stands for it)
            taps = np.stack([np.where(g, t, tap_idx[1]) for g, t in zip(goods, tap_idx,
                                                                         strict=True)], axis=1)
            plan.append((todo[fill], taps[fill], weight[fill]))
        filled += int(fill.sum())
        share = float((~fill).mean())
        forecast(int((~fill).sum()), rounds[r_i + 1:])
        lat.run_exact(todo[~fill])
        done += int((~fill).sum())
    rest = np.flatnonzero(~lat.known)
    forecast(len(rest), [])
    lat.run_exact(rest)
    return lat.values, {"evaluated": s - filled, "interpolated": filled}


class _Lattice:
    """The samples of :func:`adaptive_evaluate` by texel: which are known, their values, and
    the taps a fill can use."""

    def __init__(self, xy, label, normal, exact_only, plane_cos, evaluate):
        xy = np.asarray(xy, dtype=np.int64)
        self.x, self.y = xy[:, 0], xy[:, 1]
        self.w, self.h = int(self.x.max()) + 1, int(self.y.max()) + 1
        self.s = len(xy)
        # the samples by texel key, for neighbour lookups by binary search (no dense grid: a
        # bake's objects side by side make one wide, sparse texel plane)
        keys = self.y * self.w + self.x
        self.by_key = np.argsort(keys, kind="stable")
        self.sorted_keys = keys[self.by_key]
        self.known = np.zeros(self.s, dtype=bool)
        self.source = ~exact_only  # may serve to interpolate from
        self.label, self.normal, self.plane_cos = label, normal, plane_cos
        self.evaluate = evaluate
        self.values = None

    def run_exact(self, idx) -> None:
        if len(idx) == 0:
            return
        v = self.evaluate(idx)
        if self.values is None:
            self.values = np.zeros((self.s, v.shape[1]))
        self.values[idx] = v
        self.known[idx] = True

    def neighbour(self, todo, dx, dy):
        """Index of the sample at offset (dx, dy) of each ``todo`` sample, and whether it can
        be interpolated from (known, same island, same plane)."""
        nx, ny = self.x[todo] + dx, self.y[todo] + dy
        inside = (nx >= 0) & (nx < self.w) & (ny >= 0) & (ny < self.h)
        want = ny * self.w + nx
        pos = np.minimum(np.searchsorted(self.sorted_keys, want), self.s - 1)
        c = np.where(inside & (self.sorted_keys[pos] == want), self.by_key[pos], -1)
        cc = np.maximum(c, 0)
        good = (
            (c >= 0)
            & self.known[cc]
            & self.source[cc]
            & (self.label[cc] == self.label[todo])
            & (np.einsum("ij,ij->i", self.normal[cc], self.normal[todo]) > self.plane_cos)
        )
        return cc, good

    def taps(self, todo, sp: int, axis: int):
        """The four taps at -3, -1, 1, 3 times ``sp`` along ``axis`` of each ``todo``
        sample: ``(goods, indices)``, four arrays each."""
        goods, tap_idx = [], []
        for k in (-3, -1, 1, 3):
            dx, dy = (k * sp, 0) if axis == 0 else (0, k * sp)
            c, good = self.neighbour(todo, dx, dy)
            goods.append(good)
            tap_idx.append(c)
        return goods, tap_idx

    def round_sel(self, lev, axis):
        """The samples a round fills: along rows (points on the coarse rows), then along
        columns (every point of the level)."""
        sp = 1 << lev
        x, y = self.x, self.y
        if axis == 0:
            return (x % (2 * sp) == sp) & (y % (2 * sp) == 0)
        return (y % (2 * sp) == sp) & (x % sp == 0)


def _fit(tap_values, goods):
    """The fill of samples from their four taps' values ``a, b, c, d`` (the cubic, or at an
    island's edge, where one outer tap is missing, the quadratic through the other three):
    ``(fit, err, weight, fits)``, the filled value, its error estimate, the taps' weights and
    whether the sample has the taps its fit needs."""
    ga, gb, gc, gd = goods
    a, b, c, d = tap_values
    full = ga & gb & gc & gd
    left = ~full & ga & gb & gc
    right = ~full & ~left & gb & gc & gd
    weight = np.where(full[:, None], CUBIC, np.where(left[:, None], LEFT, RIGHT))
    fit = np.einsum("kt,tkc->kc", weight, np.stack([a, b, c, d]))
    # the cubic: the curvature (even) and the asymmetry (odd, a step between b and c)
    # terms, both 0 for a linear field; a quadratic: its curvature term (times
    # THREE_TAP_SAFETY: it cannot tell a cubic term apart)
    err = np.where(
        full,
        (np.abs(b + c - a - d) + np.abs(d - 3.0 * c + 3.0 * b - a)).sum(axis=1) / 16.0,
        THREE_TAP_SAFETY / 8.0 * np.where(left, np.abs(a - 2.0 * b + c).sum(axis=1),
                                          np.abs(b - 2.0 * c + d).sum(axis=1)))
    return fit, err, weight, full | left | right


def replay(plan: list, values: np.ndarray) -> np.ndarray:
    """Fill ``values`` (s, c) in place by the recorded ``plan`` of :func:`adaptive_evaluate`
    (its exact entries already set); returns ``values``."""
    for filled, taps, weight in plan:
        values[filled] = np.einsum("kt,ktc->kc", weight, values[taps])
    return values
