"""The direct gathers' shadow rays: per point and source, stratified rays whose visible share
weights the unoccluded factor, and a second pass where the first one is mixed."""

from __future__ import annotations

import numpy as np

from ..geometry.sampling import point_in_triangles
from ..geometry.sequences import r_sequence
from ..model.numeric import TINY

TABLE_COMPACT = 0.8  # visibility_pass: tables keep only their sampled sources below this share


def gather_chunk(
    F,
    rid,
    start,
    points,
    normals,
    src,
    chan,
    weight_e,
    tracer,
    offset,
    rays,
    rng,
    refine_factor,
    stats,
    H,
    record=None,
    shaft=None,
    phase=None,
    kernel=False,
):
    """Visibility-weighted irradiance of one chunk of points, written into ``H``: the factors
    ``F`` are rows ``(r, e)``, point ``i`` of the chunk on row ``rid[i]`` (None: a row per
    point); ``kernel``: the shares by :func:`kernel_weights`."""
    if rid is None:
        rid = np.arange(len(F))
    k = len(rid)
    x = points[start : start + k]
    n = normals[start : start + k]
    ph = None if phase is None else np.asarray(phase[0])[start : start + k]

    def phase_of(sel):
        return None if ph is None else (ph[sel], phase[1])

    if record is not None:
        record["F"][start : start + k] = F[rid]
    if tracer is None:  # no shadows (a light with shadows off)
        H[start : start + k] = chan.times(F)[rid]
        return
    per_row = np.bincount(rid, minlength=len(F))  # points on each row
    H[start : start + k] = 0.0
    if shaft is not None:
        pc, sc, M = shaft
        first = np.empty(len(F), dtype=np.int64)
        first[rid] = np.arange(k)  # (every point of a row is in the row's cluster)
        clear = M[pc[start + first]][:, sc]
        Fc = np.where(clear, F, 0.0)
        H[start : start + k] = chan.times(Fc)[rid]
        F = F - Fc
        wc = (Fc * weight_e[None, :]).sum(axis=1)
        stats["clear_weight"] += float(wc @ per_row)
        stats["weight"] += float(wc @ per_row)
    H_unocc = chan.times(F)  # (r, channels)
    Wt = F * weight_e[None, :]
    lit_row = Wt.sum(axis=1) > 0
    if shaft is not None:
        stats["weight"] += float(Wt.sum(axis=1) @ per_row)
        stats["clear_points"] += int(per_row[~lit_row & (wc > 0)].sum())
    lit = lit_row[rid]
    if not lit.any():
        return
    idx = np.flatnonzero(lit)
    rec = None if record is None else (record, start + idx)
    if chan.one_hot:
        one_hot_visibility(x[idx], n[idx], Wt, rid[idx], H_unocc, src, chan, weight_e,
                            tracer, offset, rays, rng, refine_factor, stats, H, start + idx,
                            rec, phase_of(idx), kernel=kernel)
        return
    vis_w, all_w, mixed = visibility_pass(
        x[idx], n[idx], Wt, rid[idx], src, chan, weight_e, tracer, offset, rays, rng, stats,
        rec, phase=phase_of(idx), kernel=kernel,
    )
    if refine_factor > 1 and mixed.any():
        m_idx = np.flatnonzero(mixed)
        stats["penumbra_points"] += len(m_idx)
        v2, a2, _ = visibility_pass(
            x[idx[m_idx]],
            n[idx[m_idx]],
            Wt,
            rid[idx[m_idx]],
            src,
            chan,
            weight_e,
            tracer,
            offset,
            rays * refine_factor,
            rng,
            stats,
            None if record is None else (record, start + idx[m_idx]),
            phase=phase_of(idx[m_idx]),
            kernel=kernel,
        )
        vis_w[m_idx] += v2
        all_w[m_idx] += a2
    frac = np.divide(vis_w, all_w, out=np.ones_like(vis_w), where=all_w > 0)
    H[start + idx] += H_unocc[rid[idx]] * frac


def one_hot_visibility(x, n, Wt, rid, U, src, chan, weight_e, tracer, offset, rays, rng,
                        refine_factor, stats, H, rows, rec, phase=None, kernel=False):
    """Visibility of sources of one channel each (the direct gather: a channel per emitter
    group), writing ``H[rows] += U * visible share``.

    The ``rays`` per point are spread over all sources by importance (as everywhere); the
    estimate is kept per *important* group (one expected to get at least one ray: its own
    ratio estimator, exact when its rays agree) and for the *remainder* of the groups
    together (one ratio estimator of their pooled visibility, shared by each of them), so the
    rays per point do not grow with the number of groups and a far group that drew no ray
    is not taken as fully visible. Points whose rays disagree within an important group or
    within the remainder get more rays at those sources only, in proportion to their share
    of the point's light (``refine_factor * rays`` for all of it, at least ``rays / 4``).
    Keys no ray reached (a remainder drawn no ray) take the visible share of the point's
    other light. ``Wt`` and ``U`` are rows, point ``i`` on row ``rid[i]``."""
    C = chan.c
    Wg = chan.group_sums(Wt)
    imp = rays * Wg >= Wg.sum(axis=1, keepdims=True)
    key = np.where(imp, np.arange(C)[None, :], C)[rid]  # (k, C) -> C + 1 keys
    U = U[rid]
    vis_w, all_w, mixed = visibility_pass(x, n, Wt, rid, src, chan, weight_e, tracer,
                                           offset, rays, rng, stats, rec, key=key,
                                           phase=phase, kernel=kernel)
    if refine_factor > 1 and mixed.any():
        m_idx = np.flatnonzero(mixed.any(axis=1))
        stats["penumbra_points"] += len(m_idx)
        src_key = key[m_idx][:, chan.ch]  # (k2, e)
        Wm = Wt[rid[m_idx]]
        W2 = Wm * np.take_along_axis(mixed[m_idx], src_key, axis=1)
        share = W2.sum(axis=1) / np.maximum(Wm.sum(axis=1), TINY)
        top = rays * refine_factor
        levels = [top >> k for k in range(8) if (top >> k) >= max(rays // 4, 4)]
        need = np.ceil(top * share)
        level = np.zeros(len(m_idx), dtype=np.int64)
        for k, r in enumerate(levels):
            level[need <= r] = k
        for k, r in enumerate(levels):
            sel = np.flatnonzero(level == k)
            if not len(sel):
                continue
            pi = m_idx[sel]
            v2, a2, _ = visibility_pass(
                x[pi], n[pi], W2[sel], None, src, chan, weight_e, tracer, offset, r, rng, stats,
                None if rec is None else (rec[0], rec[1][pi]), key=key[pi],
                phase=None if phase is None else (phase[0][pi], phase[1]), kernel=kernel,
            )
            vis_w[pi] += v2
            all_w[pi] += a2
    got = all_w > 0
    f = np.divide(vis_w, all_w, out=np.zeros_like(vis_w), where=got)
    fk = np.take_along_axis(f, key, axis=1)  # (k, C)
    gk = np.take_along_axis(got, key, axis=1)
    tot = (U * gk).sum(axis=1)
    pooled = np.divide((U * fk).sum(axis=1), tot, out=np.ones(len(U)), where=tot > 0)
    H[rows] += U * np.where(gk, fk, pooled[:, None])


def _sample_sources(W, rid, c: int, rays: int, rng, phase):
    """``(j, seq, K)``: the source (column of ``W``) each of the ``c`` points' ``rays`` rays
    goes to, by systematic sampling of its row ``rid`` of ``W`` (one random offset for the
    pass), each ray's point of the shared sequence and the phases ``K`` (see
    :func:`visibility_pass`)."""
    used = None
    if rid is None:
        rid = np.arange(c)
    else:  # the rows of these points only
        used, rid = np.unique(rid, return_inverse=True)
        rid = rid.ravel()
        if len(used) == len(W):
            used = None
    # the sampling table holds the sources some row may sample only (a chunk of nearby
    # points faces away from about half of the sources: the table is the pass's main work)
    e_all = W.shape[1]
    cols = np.flatnonzero(W.any(axis=0))
    if len(cols) > TABLE_COMPACT * e_all:
        cols = None
    if used is not None:
        W = W[used] if cols is None else W[np.ix_(used, cols)]
    elif cols is not None:
        W = W[:, cols]
    e = W.shape[1]
    cdf = np.cumsum(W, axis=1)
    cdf /= np.maximum(cdf[:, -1:], TINY)
    # systematic sampling: R evenly spaced strata in [0, 1), one random offset for the pass
    if phase is None:
        K, seq = 1, np.tile(np.arange(rays), c)
        u = np.broadcast_to((np.arange(rays)[None, :] + rng.random()) / rays, (c, rays))
    else:
        ph, K = np.asarray(phase[0], dtype=np.int64), int(phase[1])
        seq = (np.arange(rays)[None, :] * K + ph[:, None]).ravel()
        u = (seq.reshape(c, rays) + rng.random()) / (rays * K)
    # vectorised per-row searchsorted: shift each row into its own interval (in place: the
    # (c, e) table is the pass's largest array with many emitters)
    cdf += 2.0 * np.arange(len(W))[:, None]
    j = np.searchsorted(cdf.ravel(), (u + 2.0 * rid[:, None]).ravel(), side="right")
    j = j - np.repeat(rid * e, rays)
    j = np.clip(j, 0, e - 1)
    if cols is not None:
        j = cols[j]
    return j, seq, K


KERNEL_WEIGHT_MAX = 16.0
"""Cap of :func:`kernel_weights` (a ray ending where the kernel is this many times its
source's mean counts no more than that): bounds the ratio estimator's variance next to a
large near source, where the kernel peaks under the point."""


def kernel_weights(x, n, y, m, F, area, valid) -> np.ndarray:
    """Per shadow ray, the point-to-area kernel ``cos_x cos_y / (pi r^2)`` at its end ``y`` on
    a source (unit normal ``m``, ``area``) over that source's mean kernel ``F / area`` (``F``:
    the point's unoccluded factor to it); 0 for rays not ``valid``.

    A source's visible share is then the kernel-weighted share of its rays (uniform over its
    area) that reach it, the share of its irradiance, not of its area: on a large source seen
    from near (an area light over a box, the floor in its penumbra) the two differ: the area
    share of a 2 m emitter 0.5 m over a point, a quarter of it hidden, is 11.5 % under
    Lambert's formula on its visible part, the kernel share 0.03 %
    (``tests/core/test_kernel_shares.py``). Where every ray is visible or every ray hidden
    the ratio is exact either way."""
    d = y - x
    r2 = np.einsum("ij,ij->i", d, d)
    cos_x = np.einsum("ij,ij->i", d, n)
    cos_y = np.abs(np.einsum("ij,ij->i", d, m))
    k = np.maximum(cos_x, 0.0) * cos_y / (np.pi * np.maximum(r2 * r2, TINY))
    mean = F / np.maximum(area, TINY)
    w = np.divide(k, mean, out=np.ones_like(k), where=mean > TINY)
    return np.where(valid, np.minimum(w, KERNEL_WEIGHT_MAX), 0.0)


def visibility_pass(
    x, n, W, rid, src, chan, weight_e, tracer, offset, rays, rng, stats, rec=None, key=None,
    phase=None, kernel=False,
):
    """Cast ``rays`` shadow rays per point; return weighted visible and total sums per channel.

    The sampling weights ``W`` are rows ``(r, e)``, point ``i`` sampling by row ``rid[i]``
    (None: a row per point); points sharing a row share its table.

    With ``key`` (c, channels) int (one channel per source only): the sums are kept per key
    instead, ``(c, keys)``: a ray to a source of channel ``g`` of point ``i`` counts in key
    ``key[i, g]`` (several channels may share one key).

    Both ends of every segment are lifted ``offset`` off their surfaces along the normals (and
    the tracer shortens the segment by ``offset`` at both ends), so rays between surfaces that
    meet at an edge do not graze either of them.

    The sample pattern is shared by all points of the pass (correlated sampling): one offset
    for the R evenly spaced strata of the systematic sampling, and for stratum k the k-th point
    of a shifted 2-D R-sequence on whichever source it selects. Neighbouring points, whose
    importance distributions are nearly the same, then trace nearly the same rays, so the
    remaining error varies smoothly over a surface instead of as per-texel noise.

    With ``phase`` ``(ph (c,) int, K)``, the points are the K filter points of texels (a
    texel's points at phases 0 .. K - 1) and share out K R strata and R-sequence points: point
    ``i``'s ray ``r`` takes stratum and sequence point ``r K + ph[i]``, so a texel's points
    together sample as one point with K R rays.
    """
    src_corners, src_normal = src[0], src[2]
    c = len(x)
    j, seq, K = _sample_sources(W, rid, c, rays, rng, phase)
    e = W.shape[1]
    point_of = np.repeat(np.arange(c), rays)
    # (K R, 2), the same for every point (of a phase)
    uv = (r_sequence(rays * K, 2) + rng.random(2)) % 1.0
    if e * K <= c:
        # every ray of sequence point k to source j ends at the same point: place the
        # e x K R ends once and look them up
        ends = point_in_triangles(np.repeat(src_corners, rays * K, axis=0),
                                  np.tile(uv, (e, 1)))
        end_lift = ends + np.repeat(src_normal, rays * K, axis=0) * offset
        flat = j * (rays * K) + seq
        y, yo = ends[flat], end_lift[flat]
    else:
        y = point_in_triangles(src_corners[j], uv[seq])
        yo = y + src_normal[j] * offset
    xp, n_p = x[point_of], n[point_of]
    xo = (x + n * offset)[point_of]
    valid = np.einsum("ij,ij->i", y - xp, n_p) > 0
    if valid.all():
        occluded = tracer.segments_occluded(xo, yo, offset)
    else:
        occluded = np.zeros(len(j), dtype=bool)
        if valid.any():
            occluded[valid] = tracer.segments_occluded(xo[valid], yo[valid], offset)
    stats["rays"] += int(valid.sum())
    if kernel:
        row = point_of if rid is None else rid[point_of]
        weight = kernel_weights(xp, n_p, y, src_normal[j],
                                W[row, j] / np.maximum(weight_e[j], TINY), src[3][j], valid)
    else:
        weight = valid.astype(np.float64)
    if rec is not None:  # (record, global index of each point of the pass)
        record, global_index = rec
        record["point"].append(global_index[point_of[valid]])
        record["source"].append(j[valid])
        record["visible"].append(~occluded[valid])
        if kernel:
            record.setdefault("kernel", []).append(weight[valid])
        if "near_hit" in record:
            gap = y - xp
            near = valid & (np.einsum("ij,ij->i", gap, gap)
                            < record["near_hit"] ** 2 * src[3][j])
            np.add.at(record["near"], global_index[point_of[near]], 1)
    # channel weight of each ray: W_c / w_j (the sampling pdf is proportional to F w), with
    # ``kernel`` times the kernel at its end over the source's mean kernel (kernel_weights)
    w_ray = weight / np.maximum(weight_e[j], TINY)
    if key is not None:
        nk = int(key.max(initial=0)) + 1
        slot = point_of * nk + key[point_of, chan.ch[j]]
        w_ray = w_ray * chan.val[j]
        tot = np.bincount(slot, weights=w_ray, minlength=c * nk).reshape(c, nk)
        vis = np.bincount(slot, weights=w_ray * ~occluded, minlength=c * nk).reshape(c, nk)
        v_count = np.bincount(slot, weights=valid & ~occluded, minlength=c * nk).reshape(c, nk)
        t_count = np.bincount(slot, weights=valid, minlength=c * nk).reshape(c, nk)
        return vis, tot, (v_count > 0.5) & (v_count < t_count - 0.5)
    tot = chan.ray_sums(point_of, j, w_ray, c)
    vis = chan.ray_sums(point_of, j, w_ray * ~occluded, c)
    v_count = np.bincount(point_of, weights=(valid & ~occluded), minlength=c)
    t_count = np.bincount(point_of, weights=valid, minlength=c)
    mixed = (v_count > 0) & (v_count < t_count)
    return vis, tot, mixed
