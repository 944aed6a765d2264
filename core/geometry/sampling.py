"""Sampling triangles: unit-square samples mapped onto triangles, strata kept."""

from __future__ import annotations

import numpy as np


def point_in_triangles(corners: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Area-uniform map of unit-square points to points on triangles, one per row.

    Parameters
    ----------
    corners : (n, 3, 3) float
    uv : (n, 2) float in [0, 1)

    Returns
    -------
    (n, 3) float
    """
    su = np.sqrt(uv[:, 0])
    b1 = su * (1.0 - uv[:, 1])
    b2 = su * uv[:, 1]
    return (
        (1.0 - su)[:, None] * corners[:, 0]
        + b1[:, None] * corners[:, 1]
        + b2[:, None] * corners[:, 2]
    )
