"""The point-to-polygon form factor as a contour integral (Lambert's formula).

The polygon is clipped to the receiver's front half-space first (:func:`clipped_kernel`).
"""

from __future__ import annotations

import numpy as np

from ..model.numeric import TINY

__all__ = ["clipped_kernel", "contour_sum", "front_tolerance", "normal_frames",
           "point_triangle_factor"]



_TWO_PI = 2.0 * np.pi


def contour_sum(R, normal=None) -> np.ndarray:
    """Contour-integral form factor of the polygon ``R`` (K, 3, ...) in the local frame.

    ``R`` may also be nested sequences ``R[vertex][component]`` of broadcastable arrays. With
    ``normal`` (3, ...) the corners are in any frame (world space) and ``normal`` is the
    receiver's unit normal there; without it the frame's z axis is the normal.

    ``theta = 2 atan(|a x b| / (|a||b| + a.b))`` (accurate for every angle); zero-length edges
    (repeated vertices) and edges through the point contribute 0 and never NaN.
    """
    K = len(R)
    lengths = [np.sqrt(R[k][0] * R[k][0] + R[k][1] * R[k][1] + R[k][2] * R[k][2]) for k in range(K)]
    total = np.zeros(np.broadcast_shapes(*(x.shape for x in lengths)))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for e in range(K):
            f = (e + 1) % K
            ax, ay, az = R[e]
            bx, by, bz = R[f]
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            s = np.sqrt(cx * cx + cy * cy + cz * cz)
            if normal is not None:  # the normal component of a x b
                cz = normal[0] * cx + normal[1] * cy + normal[2] * cz
            den = lengths[e] * lengths[f]
            den += ax * bx + ay * by + az * bz
            np.abs(den, out=den)
            den += TINY
            theta = np.arctan(s / den)
            # |cz| <= s, so the quotient is bounded; s == 0 implies cz == 0 and gives 0.
            s += TINY
            cz /= s
            theta *= cz
            total -= theta
    total *= 2.0 / _TWO_PI
    return total


_SLOT_BITS = 1 << np.arange(6)
# per pattern of the 6 clip slots' validity (bit s: slot s), the first 4 valid slots in order
# (padded with 0) and how many there are
_CLIP_ORDER = np.array([([s for s in range(6) if c >> s & 1] + [0] * 4)[:4] for c in range(64)])
_CLIP_COUNT = np.array([bin(c).count("1") for c in range(64)])


def _clip(R: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of local-frame triangles to the half space ``z >= 0``.

    Parameters
    ----------
    R : (3, 3, k) float
        Corners (vertex, component, row); ``R[:, 2]`` is the height above the tangent plane.

    Returns
    -------
    Q : (4, 3, k) float
        The clipped polygon as a quad; a triangle repeats its first vertex, fewer than three
        vertices collapse onto one point (zero factor).
    """
    d = R[:, 2]
    k = R.shape[2]
    slots = np.empty((6, 3, k))
    valid = np.empty((6, k), dtype=bool)
    for e in range(3):
        f = (e + 1) % 3
        de, df = d[e], d[f]
        slots[2 * e] = R[e]
        valid[2 * e] = de >= 0
        cross = ((de > 0) & (df < 0)) | ((de < 0) & (df > 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cross, de / (de - df), 0.0)
        slots[2 * e + 1] = R[e] + t * (R[f] - R[e])
        slots[2 * e + 1, 2][cross] = 0.0  # exactly on the plane
        valid[2 * e + 1] = cross
    # valid slots first, in order: by a table over the 64 patterns of valid slots (an argsort
    # of the 6 flags per row took a sixth of the exact pairs' time)
    code = np.einsum("sk,s->k", valid.astype(np.int64), _SLOT_BITS)
    order = _CLIP_ORDER[code].T  # (4, k)
    count = _CLIP_COUNT[code]
    cols = np.arange(k)
    Q = np.moveaxis(slots[order, :, cols[None, :]], 2, 1)  # (4, 3, k)
    for v in range(1, 4):
        pad = v >= count
        Q[v][:, pad] = Q[0][:, pad]
    return Q


def clipped_kernel(R: np.ndarray, front: np.ndarray) -> np.ndarray:
    """Form factor from points to triangles given in the receivers' local frames.

    Parameters
    ----------
    R : (3, 3, ...) float
        Triangle corners minus the point, local frame (z = receiver normal).
    front : (...) bool
        Rows whose point is strictly in front of the triangle's plane.
    """
    d = R[:, 2]
    # Corners within a relative hair of the tangent plane count as on it (no clipping needed).
    h = -1e-12 * np.sqrt(R[0, 0] * R[0, 0] + R[0, 1] * R[0, 1] + R[0, 2] * R[0, 2])
    full = front & (d[0] >= h) & (d[1] >= h) & (d[2] >= h)
    # (the rows that need no clipping only: callers send straddling pairs, where few do)
    if full.all():
        F = contour_sum(R)
    else:
        F = np.zeros(full.shape)
        if full.any():
            F[full] = contour_sum(R[:, :, full])
    part = front & ~full & ((d[0] > 0) | (d[1] > 0) | (d[2] > 0))
    if part.any():
        F[part] = contour_sum(_clip(R[:, :, part]))
    np.maximum(F, 0.0, out=F)  # round-off only: a front-facing polygon gives F >= 0
    return F


def normal_frames(n: np.ndarray) -> np.ndarray:
    """Orthonormal frames (k, 3, 3) whose last row is the unit normal ``n`` (k, 3).

    Rows with a zero normal get the identity (their factors are zeroed by the callers).
    """
    k = len(n)
    nn = np.sqrt((n * n).sum(axis=1))
    ok = nn > 0
    z = np.zeros_like(n)
    z[:, 2] = 1.0
    np.divide(n, nn[:, None], out=z, where=ok[:, None])
    helper = np.zeros((k, 3))
    helper[np.arange(k), np.argmin(np.abs(z), axis=1)] = 1.0
    x = np.cross(helper, z)
    x /= np.sqrt((x * x).sum(axis=1))[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def front_tolerance(N: np.ndarray) -> np.ndarray:
    """Threshold on ``N . (x - v0)`` (N un-normalised): in front by more than a relative hair."""
    nn = np.sqrt((N * N).sum(axis=-1))
    return 1e-9 * nn * np.sqrt(nn)


def point_triangle_factor(points, normals, triangles) -> np.ndarray:
    """Unoccluded form factor from differential areas to one-sided triangles, row-paired.

    The triangle emits from its front (right-hand normal of the corner order) and is clipped to
    the half space above the point's tangent plane; the exact contour integral
    ``F = 1/(2 pi) sum_e theta_e n . (R_{e+1} x R_e) / |R_{e+1} x R_e|`` is then evaluated.

    Parameters
    ----------
    points : (p, 3) float
        Positions of the differential areas.
    normals : (p, 3) float
        Normals of the differential areas (normalised here; zero rows give 0).
    triangles : (p, 3, 3) float
        One triangle per point.

    Returns
    -------
    F : (p,) float
        In [0, 1]; 0 where the point is behind or in the triangle's plane, where the triangle is
        below the tangent plane, and for degenerate or non-finite rows (never NaN).
    """
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    V = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    ok = np.isfinite(V).all(axis=(1, 2)) & np.isfinite(x).all(axis=1) & np.isfinite(n).all(axis=1)
    ok &= (n * n).sum(axis=1) > 0
    x = np.where(ok[:, None], x, 0.0)
    n = np.where(ok[:, None], n, 0.0)
    V = np.where(ok[:, None, None], V, 0.0)
    nn = np.sqrt((n * n).sum(axis=1))
    n = n / np.where(nn > 0, nn, 1.0)[:, None]
    Rw = V - x[:, None, :]  # (p, 3 vertices, 3)
    N = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0])
    front = (-(N * Rw[:, 0]).sum(axis=1) > front_tolerance(N)) & ok
    R = np.ascontiguousarray(Rw.transpose(1, 2, 0))  # (3 vertices, 3, p), world frame
    nT = np.ascontiguousarray(n.T)
    # heights of the corners above the tangent plane; a relative hair below counts as on it
    d = [nT[0] * R[v, 0] + nT[1] * R[v, 1] + nT[2] * R[v, 2] for v in range(3)]
    h = -1e-12 * np.sqrt(R[0, 0] * R[0, 0] + R[0, 1] * R[0, 1] + R[0, 2] * R[0, 2])
    full = front & (d[0] >= h) & (d[1] >= h) & (d[2] >= h)
    F = np.zeros(len(x))
    if full.any():  # wholly above the horizon: the contour integral in world space
        F[full] = contour_sum(R[:, :, full], nT[:, full])
    part = front & ~full & ((d[0] > 0) | (d[1] > 0) | (d[2] > 0))
    if part.any():  # straddling the horizon: clip in the receiver's local frame
        M = normal_frames(n[part])
        Rl = np.ascontiguousarray(np.einsum("pab,pvb->vap", M, Rw[part]))
        F[part] = contour_sum(_clip(Rl))
    np.maximum(F, 0.0, out=F)  # round-off only: a front-facing polygon gives F >= 0
    F[~ok] = 0.0
    return F
