"""Texel footprints: Cycles' pixel filter of a texel as 9 points folded into its triangle.

Which texels need it (their direct or gathered light bends across the footprint), and the
final gather's filter over it.
"""

from __future__ import annotations

import numpy as np

from ..materials.texel_filter import filter_points
from ..model.numeric import TINY

# the filter points of a shadow-edge texel's footprint (FOOTPRINT_OFFSETS) each cast this share
# of ``direct_rays`` to the emitters; sharing out their strata, the texel's 8 cast twice the
# centre's
FOOTPRINT_RAY_SHARE = 0.25
# filter points of a texel whose emitters all lie farther than this many footprint radii
# take the texel centre's unoccluded factors (gather's ``shared``): the factors' mean over
# the footprint then differs from the centre's by about (1 / ratio)^2 / 3
FOOTPRINT_SHARE_RATIO = 8.0
# the final gather's footprint filter (indirect_footprint, the hierarchical and ray
# transports): the exact samples whose gathered light bends by more than this share of the
# largest whole light around them, and the rays of each of their nine points. zdm2_sun
# against Cycles on the same masks, 2.48 % without the filter; first rule (every bend over
# 0.1 of the gathered light, 26k texels): 64 rays 2.13 % for 33M more rays, 32 rays 2.19 %,
# 16 rays 2.34 %; with 32 rays a spread of 0.2 2.17 % (13k texels), 0.35 2.19 % (7k). A
# bend of the gathered light is a contact or a crease in view (the direct filter's spread,
# settings.footprint_spread, finds shadow edges), and a texel there costs nine gathers: the
# larger share. With the noise floor below and the filled samples' light as neighbours:
# 8.4k texels, 64 rays 2.13 % for 13M more rays (32 rays 2.16 %, 7M; the ledge of
# tests/addon/test_real_surfaces.py 2.1 % off Cycles with 64 and 128 rays, 3.4 % with 32,
# 1.2 % without the filter)
INDIRECT_FOOTPRINT_SPREAD = 0.2
FOOTPRINT_GATHER_RAYS = 64
# ... and only where the bend exceeds this many standard errors of the sample's gather
# (the bend's own error is about sqrt(6) of them: 3 sigma)
BEND_SIGMAS = 7.5


def varying_texels(xy, island, values, hidden, w, h, spread, whole=None, floor=None):
    """Samples whose value bends by more than ``spread`` of the largest value around them,
    or that have a hidden neighbour: shadow edges and contacts. ``whole`` (s,): the largest
    around is taken of these values instead (the texels' whole light, of which ``values``
    is a part); ``floor`` (s,): a bend (or step) must exceed it too (the values' noise).

    Along each axis with both neighbours in the sample's island, the second difference
    ``|2 v - v_left - v_right|`` against ``spread`` times the largest of the three; with one
    neighbour, the difference from it (as at a border, where the bend is unknown). A step
    between two texels bends both by its whole height; a smooth falloff bends by its second
    derivative only, and the footprint filter's correction there is that second difference
    times its variance over two (s.d. 0.14 texel: 1 % of it), so a bend under ``spread``
    leaves less than 0.1 % to filter. (A difference from a neighbour, the rule before,
    flagged every texel of a steep smooth falloff: 83 % of the 100-panel hall's ceiling, lit
    by the panels' backs 1 cm below it.)"""
    s = len(xy)
    grid = np.full((h, w), -1, dtype=np.int64)
    grid[xy[:, 1], xy[:, 0]] = np.arange(s)
    flag = np.zeros(s, dtype=bool)
    near_hidden = np.zeros(s, dtype=bool)
    for axis in ((1, 0), (0, 1)):
        side = []
        for sign in (1, -1):
            nx, ny = xy[:, 0] + sign * axis[0], xy[:, 1] + sign * axis[1]
            ok = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
            j = np.where(ok, grid[np.clip(ny, 0, h - 1), np.clip(nx, 0, w - 1)], -1)
            jj = np.maximum(j, 0)
            has = (j >= 0) & (island[jj] == island)
            near_hidden |= has & hidden[jj]
            side.append((has, values[jj], jj))
        (ha, va, ja), (hb, vb, jb) = side
        both = ha & hb
        ref, ra, rb = (values, va, vb) if whole is None else (whole, whole[ja], whole[jb])
        top = np.maximum(np.maximum(ref, np.where(ha, ra, 0.0)), np.where(hb, rb, 0.0))
        lo = 0.0 if floor is None else floor
        bend = np.abs(2.0 * values - va - vb) > np.maximum(spread * top, lo)
        one = np.where(ha, va, vb)
        step = np.abs(values - one) > np.maximum(spread * np.maximum(ref, np.where(ha, ra, rb)),
                                                 lo)
        flag |= np.where(both, bend, (ha ^ hb) & step)
    return (flag | near_hidden) & ~hidden


# The texel filter: Cycles' bake jitters a texel's samples uniformly over a square
# TEXEL_JITTER = 0.5 texel wide about its centre, whatever the film's filter (measured in bpy
# 5.0.1, tests/addon/test_cycles_jitter.py: a step texture baked as DIFFUSE COLOR and as
# emission at 21 sub-texel offsets falls linearly from 1 to 0 between -0.25 and +0.25; the
# Blackman-Harris of width 1 this rule used before has about the same s.d., 0.139 against
# 0.144, but another shape). The textures' filter (core.materials.texel_filter.filter_points) is the
# same
# model. What the filter meets on a flagged texel is a step (a shadow edge, a contact), so the
# rule is built for steps: 9 points of equal weight whose x and whose y take each of the
# filter's 9 quantiles ((i + 0.5) / 9) once (an N-rooks pattern). Against the box itself
# (3,000 fresh straight edges through the footprint) its RMS error is 0.053 of the step at
# random angles and 0.029 along the texel axes (the Blackman-Harris points: 0.062 / 0.047;
# the best of the 384 permutations symmetric about the centre: 0.051 / 0.029). The pattern
# is symmetric about the centre and holds it: the centre point is the texel's own sample.
_JITTER_QUANTILES = filter_points(9)
_ROOKS = (1, 6, 3, 8, 4, 0, 5, 2, 7)  # y quantile of the point at x quantile i
FOOTPRINT_OFFSETS = np.array(
    [(_JITTER_QUANTILES[i], _JITTER_QUANTILES[j]) for i, j in enumerate(_ROOKS) if i != 4]
)
FOOTPRINT_WEIGHTS = np.full(len(FOOTPRINT_OFFSETS), 1.0 / 9.0)
FOOTPRINT_CENTRE = 1.0 / 9.0


def footprint_bary(xy, uvs, w, h):
    """Barycentrics of the :data:`FOOTPRINT_OFFSETS` points of each texel's footprint in its
    triangle, ``(s * 8, 3)``, folded into it as Cycles folds its bake jitter: a point beyond
    an edge is mirrored back across it (every edge, shared or not: Cycles mirrors in the
    triangle's barycentrics, whatever lies beyond), and one still outside after two rounds
    (a sliver's sharp corner) moves onto the triangle."""
    t = uvs * np.array([w, h], dtype=np.float64)  # (s, 3, 2) texel units
    p = (xy[:, None, :] + 0.5) + FOOTPRINT_OFFSETS[None]  # (s, k, 2)
    # each edge's inward unit normal and offset, once per texel: edge e runs opposite corner e
    a = t[:, [1, 2, 0]]
    d = t[:, [2, 0, 1]] - a
    n = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), TINY)
    n *= np.where(((t - a) * n).sum(axis=-1) < 0, -1.0, 1.0)[..., None]
    c = (a * n).sum(axis=-1)  # (s, 3): inside where p . n >= c
    for _ in range(2):  # a point may cross two edges near a corner
        for e in range(3):
            ne = n[:, None, e]  # (s, 1, 2)
            dist = np.einsum("skx,sx->sk", p, n[:, e]) - c[:, e, None]
            p -= (2.0 * np.minimum(dist, 0.0))[..., None] * ne
    e1 = t[:, 1] - t[:, 0]
    e2 = t[:, 2] - t[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > TINY, det, TINY)[:, None]
    q = p - t[:, None, 0]
    b1 = (q[..., 0] * e2[:, None, 1] - q[..., 1] * e2[:, None, 0]) / det
    b2 = (e1[:, None, 0] * q[..., 1] - e1[:, None, 1] * q[..., 0]) / det
    b = np.maximum(np.stack([1.0 - b1 - b2, b1, b2], axis=-1), 0.0).reshape(-1, 3)
    return b / np.maximum(b.sum(axis=1, keepdims=True), TINY)


def indirect_footprint(objects, start, idx, owner, xy, label, field, values, sky, se,
                        gatherer, src, offset, report, local, record=None):
    """The footprint filter of the gathered light, in place on ``values`` (and ``sky``).
    Returns the rows of ``values`` filtered and, for each, its centre's and its footprint
    points' indices in the filter's gather (whose records go to ``record``), or None.

    The exactly gathered samples whose gathered light (bounce and world) bends by more than
    :data:`INDIRECT_FOOTPRINT_SPREAD` of the largest whole light (with the direct) around
    them take their footprint's mean, as Cycles' jittered samples do (only the direct light
    was filtered before): a contact line through the texel, where a ramp meets a wall. The
    bends are those of ``field``, the adaptive evaluation's light at every sample, the
    filled ones' too (:func:`varying_texels`). The mean is the centre's value plus the mean
    difference of the footprint points (:data:`FOOTPRINT_OFFSETS`) from the centre, each of
    the nine gathered with :data:`FOOTPRINT_GATHER_RAYS` rays of the same stratified
    pattern (their shared directions cancel in the differences: correlated sampling), so
    the filter adds no grain where the light is smooth. Border samples (taken off their
    triangle) keep their value, as in the direct filter. A bend must also exceed
    :data:`BEND_SIGMAS` times the gather's standard error ``se`` at the sample: the gathers'
    own noise bends too (the emissive truck_town: 89k of its 160k exact samples flagged
    without, its error 2.97 % -> 2.94 % for 38M more rays)."""
    w = int(xy[:, 0].max(initial=-1)) + 1
    h = int(xy[:, 1].max(initial=-1)) + 1
    lum = field.sum(axis=1)  # every sample's gathered light, the filled ones' too
    floor = np.zeros(len(xy))
    floor[idx] = BEND_SIGMAS * se
    flag = varying_texels(xy, label, lum, np.zeros(len(xy), dtype=bool), w, h,
                           INDIRECT_FOOTPRINT_SPREAD,
                           whole=lum + np.concatenate([o[7] for o in objects]), floor=floor)
    inside = np.concatenate([o[8] for o in objects])
    rows = np.flatnonzero((flag & inside)[idx])  # (the exact samples only)
    report.texels["indirect_footprint"] = (report.texels.get("indirect_footprint", 0)
                                           + len(rows))
    if not len(rows):
        return None
    k = len(FOOTPRINT_OFFSETS)
    per_object = [rows[owner[rows] == i] for i in range(len(objects))]
    pts, nrm, centre, subs = [], [], [], []
    at = 0
    for i, (o, mine) in enumerate(zip(objects, per_object, strict=True)):
        if len(mine):
            f = len(mine)
            p_, n_, *_ = o[9](idx[mine] - start[i])
            pts.append(np.concatenate([o[1][idx[mine] - start[i]], p_]))
            nrm.append(np.concatenate([o[2][idx[mine] - start[i]], n_]))
            centre.append(at + np.arange(f))
            subs.append(at + f + np.arange(k * f).reshape(f, k))
            at += f + k * f
    # (object by object, each object's centres first, then their footprint points)
    pts, nrm = np.concatenate(pts), np.concatenate(nrm)
    centre, subs = np.concatenate(centre), np.concatenate(subs)
    rows = np.concatenate(per_object)
    cast0 = gatherer.rays_cast
    H, open_ = gatherer.gather(pts, nrm, src, offset, FOOTPRINT_GATHER_RAYS, local=local,
                               record=record)
    report.rays["indirect"] += gatherer.rays_cast - cast0
    apply_footprint(values, H, rows, centre, subs)
    if sky is not None:
        sky[rows] = np.clip(sky[rows] + (open_[subs] - open_[centre][:, None]).sum(axis=1)
                            / (k + 1), 0.0, 1.0)
    return rows, centre, subs


def apply_footprint(values, H, rows, centre, subs) -> None:
    """In place on ``values``: the filtered ``rows`` take their footprint's mean, the
    centre's value plus the mean difference of the footprint points ``H[subs]`` from the
    centre ``H[centre]`` (of the nine); then no value below zero."""
    values[rows] += (H[subs] - H[centre][:, None, :]).sum(axis=1) / (subs.shape[1] + 1)
    np.maximum(values, 0.0, out=values)
