"""Linear solve of the radiosity system (I - diag(rho) F) B = E, fast and reference."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.errors import InputError
from ..model.numeric import TINY


@dataclass
class Solution:
    """Converged radiosity.

    Attributes
    ----------
    radiosity : (m, 3) float
        B per patch and channel (W / m^2).
    iterations : int
    residual : float
        Final ``max_c ||E - (I - rho F) B||_2 / ||E||_2`` over the channels.
    converged : bool
    method : str
    """

    radiosity: np.ndarray
    iterations: int
    residual: float
    converged: bool
    method: str


def reference_solve(F: np.ndarray, rho: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Dense direct solve, obviously right, for tests.

    Parameters
    ----------
    F : (m, m) float
        Form factors (visibility included), ``F[i, j]`` the fraction leaving i that reaches j.
    rho : (m, 3) float
    E : (m, 3) float
        Exitance (W / m^2).

    Returns
    -------
    (m, 3) float
    """
    m = len(F)
    out = np.empty_like(E, dtype=np.float64)
    for c in range(E.shape[1]):
        out[:, c] = np.linalg.solve(np.eye(m) - rho[:, c : c + 1] * F, E[:, c])
    return out


def _residual(F, rho, E, B):
    r = E - (B - rho * (F @ B))
    norm_e = np.linalg.norm(E, axis=0)
    norm_r = np.linalg.norm(r, axis=0)
    rel = np.divide(norm_r, norm_e, out=np.zeros_like(norm_r), where=norm_e > 0)
    return float(rel.max()) if rel.size else 0.0


def solve(
    F: np.ndarray,
    area: np.ndarray,
    rho: np.ndarray,
    E: np.ndarray,
    tolerance: float = 1e-4,
    max_iterations: int = 10_000,
    x0: np.ndarray | None = None,
    check=None,
) -> Solution:
    """Solve for radiosity with preconditioned conjugate gradients.

    ``A F`` is symmetric (reciprocity), so multiplying row i of the system by ``A_i / rho_i``
    gives ``(diag(A / rho) - A F) B = A E / rho``: symmetric, and positive definite because
    ``rho <= 1`` and the rows of F sum to at most 1 (diagonal dominance). CG on it converges in
    about ``sqrt(1 / (1 - rho))`` iterations per decade, so albedo near 1 stays cheap, where
    Jacobi or Gauss-Seidel would need ``1 / (1 - rho)``. Patches with ``rho = 0`` are
    eliminated first (their radiosity is their exitance). The three channels run in lock-step,
    sharing one matrix product per iteration.

    Parameters
    ----------
    F : (m, m) float or core.transport.hr.HierarchicalOperator
        Form factors with visibility; ``area[:, None] * F`` must be symmetric. An operator
        gives ``F.power(X) = A F X`` (symmetric) and ``F @ X`` matrix-free.
    area : (m,) float
    rho : (m, 3) float
        Albedo in [0, 1).
    E : (m, 3) float
        Exitance.
    tolerance : float
        Stop when every channel's relative residual ``||E - (I - rho F) B|| / ||E||`` is below it.
    max_iterations : int
    x0 : (m, 3) float, optional
        Starting radiosity (a solution of a nearby system); the exitance by default.
    check : callable, optional
        ``check(fraction)`` after every iteration: the decades of residual gained over the
        decades to go, ``log(r_0 / r) / log(r_0 / tolerance)`` (progress; it may raise to
        cancel).

    Returns
    -------
    Solution
    """
    dense = isinstance(F, np.ndarray)
    if dense:
        F = np.asarray(F, dtype=np.float64)
    E = np.asarray(E, dtype=np.float64)
    rho = np.asarray(rho, dtype=np.float64)
    if np.any(rho < 0) or np.any(rho >= 1):
        raise InputError("albedo must lie in [0, 1) for the solve")
    m, nc = E.shape
    B = E.copy()
    if m == 0 or not np.any(E):
        return Solution(B, 0, 0.0, True, "cg")
    active = rho > 0  # (m, nc)
    iterations = 0
    # Lock-step CG over channels on the unknowns with rho > 0 (different per channel): run on
    # the full vector and keep inactive rows pinned at E through a mask.
    mask = active.astype(np.float64)
    # right-hand side: E' = E + rho F_{:, z} E_z for rho=0 patches z, then scaled by A / rho
    Ez = np.where(active, 0.0, E)
    rhs_orig = E + rho * (F @ Ez)
    safe_rho = np.where(active, rho, 1.0)
    d = np.where(active, area[:, None] / safe_rho, 1.0)  # diagonal of the SPD matrix
    b = np.where(active, area[:, None] * rhs_orig / safe_rho, 0.0)
    if dense:
        G = area[:, None] * F  # symmetric
        gather = G.__matmul__
    else:
        gather = F.power  # a matrix-free symmetric operator (core.transport.hr)

    def matvec(X):
        # (diag(A/rho) - G) restricted to active rows/cols of each channel
        Xa = X * mask
        return (d * Xa - gather(Xa)) * mask

    x = np.where(active, rhs_orig if x0 is None else np.asarray(x0, dtype=np.float64), 0.0)
    r = b - matvec(x)
    z = r / d
    p = z.copy()
    rz = np.sum(r * z, axis=0)
    norm_e = np.linalg.norm(E, axis=0)
    norm_e = np.where(norm_e > 0, norm_e, 1.0)

    def rel_residual(r):
        # residual of the original system: r_orig = r_sym * rho / A on active rows
        r_orig = np.where(active, r * safe_rho / area[:, None], 0.0)
        return np.linalg.norm(r_orig, axis=0) / norm_e

    res = rel_residual(r)
    converged = bool(np.all(res <= tolerance))
    res0 = float(np.max(res))
    decades = math.log(max(res0, tolerance * 1.0001) / tolerance)
    while not converged and iterations < max_iterations:
        q = matvec(p)
        pq = np.sum(p * q, axis=0)
        alpha = np.divide(rz, pq, out=np.zeros_like(rz), where=pq > 0)
        x = x + alpha * p
        r = r - alpha * q
        iterations += 1
        res = rel_residual(r)
        converged = bool(np.all(res <= tolerance))
        if check is not None:
            gained = math.log(res0 / max(float(np.max(res)), TINY))
            check(min(max(gained / decades, 0.0), 1.0))
        if converged:
            break
        z = r / d
        rz_new = np.sum(r * z, axis=0)
        beta = np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0)
        p = z + beta * p
        rz = rz_new
    B = np.where(active, x, E)
    residual = _residual(F, rho, E, B)
    return Solution(B, iterations, residual, residual <= tolerance * 1.01 or converged, "cg")


def energy_balance(
    F: np.ndarray, area: np.ndarray, rho: np.ndarray, E: np.ndarray, B: np.ndarray
) -> dict:
    """Power emitted, absorbed and escaped (W per channel) and the relative imbalance.

    Escaped power leaves the scene through the open parts of each patch's hemisphere:
    ``A_j B_j (1 - sum_i F_ji)``; absorbed power is ``A_i (1 - rho_i) H_i`` with
    ``H = F B``. For a converged, reciprocal solution they add up to the emitted power.

    Returns
    -------
    dict with ``emitted``, ``absorbed``, ``escaped`` (lists of 3 floats) and
    ``relative_error`` (float, max over channels).
    """
    H = F @ B
    emitted = (area[:, None] * E).sum(axis=0)
    absorbed = (area[:, None] * (1.0 - rho) * H).sum(axis=0)
    escaped = (area[:, None] * B * (1.0 - F.sum(axis=1))[:, None]).sum(axis=0)
    scale = np.where(emitted > 0, emitted, 1.0)
    rel = np.abs(emitted - absorbed - escaped) / scale
    return {
        "emitted": emitted.tolist(),
        "absorbed": absorbed.tolist(),
        "escaped": escaped.tolist(),
        "relative_error": float(rel.max()),
    }
