"""Roberts' R_d, the additive recurrence of the generalised golden ratio."""

from __future__ import annotations

import numpy as np

__all__ = ["r_sequence"]


def r_sequence(n: int, d: int, shift: float = 0.0) -> np.ndarray:
    """First ``n`` points of Roberts' ``d``-dimensional R-sequence, ``(n, d)`` in [0, 1).

    Point ``k`` (from 1) is ``(shift + k alpha) mod 1`` with ``alpha = phi^-(1..d)`` and ``phi``
    the root of ``x^(d+1) = x + 1`` (``d = 2``: the plastic number).
    """
    phi = 1.0
    for _ in range(64):  # the fixed point iteration converges to the last bit
        phi = (1.0 + phi) ** (1.0 / (d + 1))
    alpha = phi ** -np.arange(1, d + 1, dtype=np.float64)
    return np.mod(shift + np.arange(1, n + 1)[:, None] * alpha[None, :], 1.0)
