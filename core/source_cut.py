"""Whole emitter triangles standing for their patches where a chunk of points is far from them.

The direct gathers' sources are patches: an emitting triangle split by the refinement into
many. Seen from far away (beyond :data:`CUT_FAR` of its sizes) a triangle's patches all sit
in the far zone of the factors, where each one's factor is the centroid kernel: the whole
triangle's centroid kernel is as accurate there, and one source instead of its patches. A
chunk of nearby points (runs of a Z-order) takes each far triangle whole and the patches of
the others (:func:`cut_columns`), so a point's work grows with the sources near it rather
than with all of them (the 100-panel hall: 1,912 emitter patches, 600-770 sources per point).
"""

from __future__ import annotations

import numpy as np

#: A chunk of points takes a source triangle whole (one source for its patches) beyond this
#: many of its sizes (longest edge) from the chunk: the far zone of
#: ``gather._unoccluded_factors``, where a patch's factor is the centroid kernel too, so the
#: whole triangle's factor is as accurate as a patch's at the same relative distance.
CUT_FAR = 6.0
#: Points per chunk where whole triangles may stand in (compact runs of a spatial order: the
#: smaller, the more triangles each chunk takes whole; measured on the 100-panel hall, mean
#: sources per point 614 / 749 / 960 of 1,912 for 256 / 1,024 / 4,096 points).
CUT_CHUNK = 1024
#: Fewer sources than this are gathered without whole triangles (the smaller chunks' own
#: cost outweighs the far-field work saved: the 4-panel hall, 76 sources, baked 0.3-0.8 s
#: slower with them).
CUT_MIN_SOURCES = 256


def source_cut(parent: np.ndarray, triangles: np.ndarray, corners: np.ndarray,
               W: np.ndarray) -> dict | None:
    """The sources extended by the whole triangles that may stand for their patches, or None
    when no triangle can: the triangles with more than one patch, all of one radiosity,
    whose patches cover them (areas within 1e-6), appended after the patches.

    Returns ``{"corners", "W"}`` (the extended sources), ``e`` (the patches), ``leaf_parent``
    (e,) the appended triangle of each patch (-1: none), and per appended triangle its
    ``centre``, ``radius`` (farthest corner) and ``size`` (longest edge)."""
    e = len(corners)
    tri, inv, count = np.unique(parent, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    leaf_area = 0.5 * np.linalg.norm(cross, axis=1)
    tc = np.asarray(triangles, dtype=np.float64)[tri]
    t_area = 0.5 * np.linalg.norm(np.cross(tc[:, 1] - tc[:, 0], tc[:, 2] - tc[:, 0]), axis=1)
    covered = np.abs(np.bincount(inv, weights=leaf_area, minlength=len(tri)) - t_area) \
        <= 1e-6 * t_area
    first = np.zeros(len(tri), dtype=np.int64)
    first[inv[::-1]] = np.arange(e)[::-1]
    uniform = np.ones(len(tri), dtype=bool)
    np.logical_and.at(uniform, inv, (W == W[first[inv]]).all(axis=1))
    ok = (count > 1) & covered & uniform
    if not ok.any():
        return None
    new = np.full(len(tri), -1, dtype=np.int64)
    new[ok] = np.arange(int(ok.sum()))
    whole = tc[ok]
    centre = whole.mean(axis=1)
    return {
        "corners": np.concatenate([corners, whole]),
        "W": np.concatenate([W, W[first[ok]]]),
        "e": e,
        "leaf_parent": new[inv],
        "centre": centre,
        "radius": np.linalg.norm(whole - centre[:, None, :], axis=2).max(axis=1),
        "size": np.linalg.norm(whole - np.roll(whole, 1, axis=1), axis=2).max(axis=1),
    }


def cut_columns(cut: dict, points: np.ndarray) -> np.ndarray:
    """The sources (columns of the extended set) a chunk of ``points`` takes: each whole
    triangle farther than ``CUT_FAR`` of its sizes from the chunk's bounding sphere, and the
    patches of every other one."""
    m = points.mean(axis=0)
    r = float(np.sqrt(((points - m) ** 2).sum(axis=1).max(initial=0.0)))
    far = np.linalg.norm(cut["centre"] - m, axis=1) - r - cut["radius"] > CUT_FAR * cut["size"]
    if not far.any():
        return np.arange(cut["e"])
    lp = cut["leaf_parent"]
    leaves = np.flatnonzero((lp < 0) | ~far[np.maximum(lp, 0)])
    return np.concatenate([leaves, cut["e"] + np.flatnonzero(far)])


def spatial_order(points: np.ndarray) -> np.ndarray:
    """A permutation of ``points`` along a Morton (Z-order) curve of 10 bits per axis over
    their bounding box: consecutive runs are compact."""
    lo = points.min(axis=0)
    span = max(float(np.ptp(points, axis=0).max()), 1e-300)
    q = np.clip((points - lo) / span * 1023.0, 0, 1023).astype(np.int64)
    code = np.zeros(len(points), dtype=np.int64)
    for b in range(10):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(code, kind="stable")
