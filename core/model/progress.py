"""Progress of a bake: the callback interface, spans of a stage's range, the remapping by
expected time, ETAs."""

from __future__ import annotations

import math

import numpy as np

from .errors import BakeCancelled
from .numeric import TINY


class Progress:
    """Progress and cancellation channel given to the core. The default does nothing.

    Subclass and override :meth:`update`; return ``True`` from :meth:`cancelled` to stop the
    bake at the next check (the core raises :class:`BakeCancelled`).
    """

    def update(self, stage: str, fraction: float) -> None:  # pragma: no cover - trivial
        pass

    def cancelled(self) -> bool:
        return False

    def check(self, stage: str, fraction: float) -> None:
        """Report progress, then raise :class:`BakeCancelled` if cancellation was requested."""
        self.update(stage, float(fraction))
        if self.cancelled():
            raise BakeCancelled(f"bake cancelled during {stage}")


def eta_seconds(elapsed: float, fraction: float) -> float | None:
    """Seconds left by linear extrapolation of the progress fraction; None before any."""
    f = float(fraction)
    if not (f > 0.0) or not math.isfinite(f):
        return None
    return max(0.0, float(elapsed) * (1.0 - min(f, 1.0)) / f)


def saturating_share(done: float, expected: float, knee: float = 0.5) -> float:
    """Progress of work whose amount is only estimated: ``done / expected`` up to ``knee``,
    then ``1 - (1 - knee) / (1 + (x - knee) / (1 - knee))`` for ``x = done / expected`` (the
    same slope at the knee). It moves with every unit done and stays below 1 however far the
    estimate is passed: with the knee at 0.5, 0.75 where the estimate is met, 0.875 at twice
    it and 0.99 at 25 times. (An exponential tail reached the stages' 0.99 cap at 2.3 times the
    estimate: zdm2's links, past it, reported nothing for minutes.) The stage's end reports 1."""
    x = max(float(done), 0.0) / max(float(expected), TINY)
    k = min(max(float(knee), 0.0), 0.999)
    if x <= k:
        return x
    return 1.0 - (1.0 - k) / (1.0 + (x - k) / (1.0 - k))


class Span:
    """One stage's part ``[lo, hi]`` of the bake's progress fraction.

    ``span(f)`` reports ``lo + (hi - lo) * f`` for the stage's own fraction ``f`` in [0, 1]
    (never going back); ``span()`` repeats the last one (a cancellation check only). Long
    loops call it once per chunk with the share of their work done, so the fraction moves
    inside every stage. ``span.part(a, b)`` is the sub-span ``[a, b]`` of this one.
    """

    def __init__(self, progress: Progress, stage: str, lo: float, hi: float):
        self.progress, self.stage, self.lo, self.hi = progress, stage, float(lo), float(hi)
        self.done = 0.0

    def __call__(self, fraction: float | None = None) -> None:
        if fraction is not None:
            self.done = max(self.done, min(max(float(fraction), 0.0), 1.0))
        self.progress.check(self.stage, self.lo + (self.hi - self.lo) * self.done)

    def part(self, a: float, b: float) -> Span:
        w = self.hi - self.lo
        return Span(self.progress, self.stage, self.lo + w * a, self.lo + w * b)


class Remapped(Progress):
    """A progress channel that maps the fractions the stages report on their nominal layout
    to fractions proportional to the expected time: ``np.interp(f, nominal, actual)`` with
    knots set once the bake knows its work (:meth:`set_knots`; identity until then, so a
    fraction reported before is never taken back as long as the knots below it stay put)."""

    def __init__(self, inner: Progress):
        self.inner = inner
        self.nominal = (0.0, 1.0)
        self.actual = (0.0, 1.0)

    def set_knots(self, nominal, actual) -> None:

        nominal, actual = (np.asarray(a, dtype=np.float64) for a in (nominal, actual))
        if (len(nominal) != len(actual) or np.any(np.diff(nominal) <= 0)
                or np.any(np.diff(actual) < 0) or nominal[0] != 0 or nominal[-1] != 1
                or actual[0] != 0 or actual[-1] != 1):
            raise ValueError("progress knots must rise from 0 to 1")
        self.nominal, self.actual = tuple(nominal), tuple(actual)

    def map(self, fraction: float) -> float:

        return float(np.interp(fraction, self.nominal, self.actual))

    def update(self, stage: str, fraction: float) -> None:
        self.inner.update(stage, self.map(fraction))

    def cancelled(self) -> bool:
        return self.inner.cancelled()
