"""Patches: triangles split on a regular barycentric grid to a target patch size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Patches:
    """The finite elements of the radiosity solve.

    Triangle ``t`` is split into ``k[t]**2`` sub-triangles on a barycentric grid of ``k[t]``
    steps; its patches are ``offset[t] : offset[t] + k[t]**2``.

    Attributes
    ----------
    corners : (m, 3, 3) float
        World-space corners, same winding (front face) as the source triangle.
    tri : (m,) int
        Source triangle of each patch.
    area : (m,) float
    normal : (m, 3) float
        Unit front-face normal.
    centroid : (m, 3) float
    albedo : (m, 3) float
    emission : (m, 3) float
        Emitted radiance L_e.
    k : (n,) int
        Subdivision steps per source triangle (0 for dropped, degenerate triangles).
    offset : (n + 1,) int
        First patch of each triangle; ``offset[-1] == m``.
    """

    corners: np.ndarray
    tri: np.ndarray
    area: np.ndarray
    normal: np.ndarray
    centroid: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    k: np.ndarray
    offset: np.ndarray

    def __len__(self) -> int:
        return len(self.tri)


# symmetric 3-point rule (barycentric coordinates, equal weights), exact for quadratics
THREE_POINT_RULE = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def triangle_areas_normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Areas and unit normals of triangles.

    Parameters
    ----------
    triangles : (n, 3, 3) float

    Returns
    -------
    area : (n,) float
    normal : (n, 3) float
        Unit right-hand normals; zero rows for degenerate triangles.
    """
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    area = 0.5 * norm
    normal = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return area, normal


def valid_triangles(triangles: np.ndarray, min_area: float) -> np.ndarray:
    """Mask of triangles that are finite and have an area of at least ``min_area``.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    min_area : float

    Returns
    -------
    (n,) bool
    """
    finite = np.isfinite(triangles).all(axis=(1, 2))
    safe = np.where(finite[:, None, None], triangles, 0.0)
    area, _ = triangle_areas_normals(safe)
    return finite & (area >= min_area)


def subdivision_steps(triangles: np.ndarray, patch_size: float, max_steps: int = 64) -> np.ndarray:
    """Grid steps ``k`` per triangle so that sub-triangles are about ``patch_size`` across.

    Both the area (``k ~ sqrt(2 A) / size``) and the longest edge (``k ~ edge / (1.5 size)``)
    are respected, so slivers are split along their length.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    patch_size : float
    max_steps : int

    Returns
    -------
    (n,) int
    """
    area, _ = triangle_areas_normals(triangles)
    edges = np.linalg.norm(triangles - np.roll(triangles, -1, axis=1), axis=2).max(axis=1)
    k = np.maximum(np.sqrt(2.0 * area) / patch_size, edges / (1.5 * patch_size))
    return np.clip(np.ceil(k - 1e-9), 1, max_steps).astype(np.int64)


def _grid_template(k: int) -> np.ndarray:
    """Barycentric corners of the ``k**2`` sub-triangles (up triangles, then down triangles).

    Returns
    -------
    (k*k, 3, 3) float
        ``out[p, c]`` are the barycentric coordinates (w.r.t. the source corners) of corner
        ``c`` of sub-triangle ``p``. Up triangles come first (row-major in i, then j), then
        down triangles.
    """
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1
    down = (i + j) <= k - 2
    iu, ju = i[up], j[up]
    idn, jdn = i[down], j[down]
    # grid point (a, b) -> barycentric (1 - a/k - b/k, a/k, b/k)
    up_ab = np.stack(
        [np.stack([iu, ju], -1), np.stack([iu + 1, ju], -1), np.stack([iu, ju + 1], -1)], 1
    )
    dn_ab = np.stack(
        [
            np.stack([idn + 1, jdn], -1),
            np.stack([idn + 1, jdn + 1], -1),
            np.stack([idn, jdn + 1], -1),
        ],
        1,
    )
    ab = np.concatenate([up_ab, dn_ab]).astype(np.float64) / k
    return np.concatenate([1.0 - ab.sum(-1, keepdims=True), ab], axis=-1)


def make_patches(
    triangles: np.ndarray,
    albedo: np.ndarray,
    emission: np.ndarray,
    patch_size: float,
    valid: np.ndarray | None = None,
    max_steps: int = 64,
) -> Patches:
    """Split triangles into patches of about ``patch_size``.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    albedo, emission : (n, 3) float
    patch_size : float
        Target edge length in scene units.
    valid : (n,) bool, optional
        Triangles to keep; the others get ``k = 0`` and no patches.
    max_steps : int
        Cap on the grid steps per triangle.

    Returns
    -------
    Patches
    """
    n = len(triangles)
    k = np.zeros(n, dtype=np.int64)
    keep = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    if keep.any():
        k[keep] = subdivision_steps(triangles[keep], patch_size, max_steps)
    counts = k * k
    offset = np.concatenate([[0], np.cumsum(counts)])
    m = int(offset[-1])
    corners = np.empty((m, 3, 3))
    tri = np.repeat(np.arange(n), counts)
    for kk in np.unique(k[k > 0]):
        sel = np.flatnonzero(k == kk)
        template = _grid_template(int(kk))  # (kk^2, 3 corners, 3 bary)
        out = np.einsum("pcb,tbx->tpcx", template, triangles[sel])  # (t, kk^2, 3, 3)
        idx = offset[sel][:, None] + np.arange(kk * kk)[None, :]
        corners[idx.ravel()] = out.reshape(-1, 3, 3)
    area, normal = triangle_areas_normals(corners)
    # sub-triangles share their parent's plane: use the parent's normal (exact, no cancellation)
    _, tri_normal = triangle_areas_normals(triangles[tri]) if m else (None, np.zeros((0, 3)))
    return Patches(
        corners=corners,
        tri=tri,
        area=area,
        normal=tri_normal if m else normal,
        centroid=corners.mean(axis=1),
        albedo=np.asarray(albedo, float)[tri],
        emission=np.asarray(emission, float)[tri],
        k=k,
        offset=offset,
    )


def refine_patches(patches: Patches, mask: np.ndarray) -> Patches:
    """Split the masked patches into their 4 midpoint children (same winding and parent).

    The per-triangle grid bookkeeping (``k``, ``offset``) describes the unrefined grid only;
    refined patches keep their source triangle in ``tri``.

    Parameters
    ----------
    patches : Patches
    mask : (m,) bool

    Returns
    -------
    Patches
    """
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return patches
    c = patches.corners[mask]
    a, b, d = c[:, 0], c[:, 1], c[:, 2]
    ab, bd, da = 0.5 * (a + b), 0.5 * (b + d), 0.5 * (d + a)
    kids = np.stack(
        [np.stack(t, axis=1) for t in ((a, ab, da), (ab, b, bd), (da, bd, d), (ab, bd, da))],
        axis=1,
    ).reshape(-1, 3, 3)
    keep = ~mask
    rep = lambda x: np.concatenate([x[keep], np.repeat(x[mask], 4, axis=0)])  # noqa: E731
    corners = np.concatenate([patches.corners[keep], kids])
    area, _ = triangle_areas_normals(corners)
    return Patches(
        corners=corners,
        tri=rep(patches.tri),
        area=area,
        normal=rep(patches.normal),
        centroid=corners.mean(axis=1),
        albedo=rep(patches.albedo),
        emission=rep(patches.emission),
        k=patches.k,
        offset=patches.offset,
    )
