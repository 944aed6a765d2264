"""The texels' indirect gather: the large path's one adaptive evaluation over every object's
texels (rays into the solved patches), and the dense path's gather records merged per object.
"""

from __future__ import annotations

import numpy as np

from ..model.progress import saturating_share
from ..texels.adaptive import adaptive_evaluate
from ..texels.footprint import indirect_footprint
from ..texels.gather_terms import FixedValues, RayGather, RayGatherRows
from ..texels.seams import SMOOTH_COS

# the share of the memory budget the final gather's records may take when kept for the
# geometry cache (zdm2_sun's: 0.97 GB)
RECORD_SHARE = 0.25
# the gather's progress follows the adaptive evaluation's forecast of its exact count up to
# this share of it, then saturates (core.model.progress.saturating_share)
GATHER_KNEE = 0.9


def share_of(check, done: int, size: int, total: int):
    """``check`` of a whole job, for a call doing items ``done .. done + size`` of ``total``:
    the call's own fraction ``f`` becomes ``(done + f size) / total`` of the job."""
    return lambda f=None: check(None if f is None else (done + f * size) / total)


def large_indirect(objects, gatherer, src, offset, settings, report, check, with_sky,
                   world, local=None, keep: int = 0):
    """The hierarchical bake's texel gather (the final gather, :mod:`core.texels.final_gather`) of
    every object at once.

    ``objects``: ``(oi, points, normals, xy, island, moved, geometric normals, direct
    light)`` of each object's visible samples (the direct light from emitters and
    lights summed over the channels: the ``base`` the adaptive fill's tolerance is relative
    to). Their texels are laid side by side in one texel plane (islands numbered apart) for
    one :func:`adaptive_evaluate`, so each lattice level is one call over all objects. The
    same rays give the bounce light and, with ``with_sky``, the share of the world each
    sample sees; ``local`` (:class:`core.texels.final_gather.LocalRadiance`): near hits read the
    radiance at the hit. Returns per object ``(exact, gather, open_sky, plan)`` in its own
    sample indices, ``gather`` its exact samples' :class:`core.texels.gather_terms.GatherTerms`:
    with ``keep`` (the most bytes their records may take), the rows of what every object's
    rays met (re-lit by a re-shade), else (or past that) the values gathered."""
    start = np.concatenate([[0], np.cumsum([len(o[1]) for o in objects])])
    pts, nrm, moved, gnrm, direct = (np.concatenate([o[j] for o in objects])
                                     for j in (1, 2, 5, 6, 7))
    xy, label = side_by_side([o[3] for o in objects], [o[4] for o in objects])
    parts = []

    def indirect(idx):
        nonlocal keep
        done = sum(len(q[0]) for q in parts)

        # (the adaptive evaluation gathers only part of the points exactly; it forecasts how
        # many before each call, round by round: the progress saturates on that count)
        def gather_check(f=None):
            if f is None:
                return check(None)
            return check(saturating_share(done + f * len(idx), forecast[0], GATHER_KNEE))

        cast0 = gatherer.rays_cast
        records = [] if keep else None
        H, open_, se = gatherer.gather(
            pts[idx], nrm[idx], src, offset, settings.sky_rays, check=gather_check,
            local=local, error=np.pi * float(np.sum(world)) if with_sky else 0.0,
            record=records)
        if keep:
            calls.append(records)
            kept[0] += sum(r.nbytes for r in records)
            if kept[0] > keep:
                # (past the records' share of the memory budget: this bake's values only)
                report.warnings.append(
                    f"the final gather's records passed {keep / 1e9:.1f} GB "
                    f"({RECORD_SHARE:.0%} of the memory budget): this bake's geometry terms "
                    "are not kept for re-shading with other light values")
                keep = 0
                calls.clear()
        sky = open_ if with_sky else None
        report.hierarchy["gather_points"] = report.hierarchy.get("gather_points", 0) + len(idx)
        report.rays["indirect"] += gatherer.rays_cast - cast0
        parts.append((np.asarray(idx), H, sky, se))
        if sky is not None:
            return H + np.pi * world[None, :] * sky[:, None]
        return H

    plan, calls, kept = [], [], [0]
    forecast = [float(len(pts))]

    def expect(n):
        forecast[0] = max(float(n), 1.0)

    field, st = adaptive_evaluate(xy, label, gnrm, moved, indirect,
                                  settings.interpolate_tolerance, settings.interpolate_levels,
                                  plan=plan, expect=expect, base=direct, plane_cos=SMOOTH_COS)
    for key, val in st.items():
        report.texels[key] = report.texels.get(key, 0) + val
    idx = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    values = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 3))
    sky = np.concatenate([p[2] for p in parts]) if parts and with_sky else None
    owner = np.searchsorted(start, idx, side="right") - 1
    shared = RayGather(calls, gathered=values) if keep else None
    if settings.footprint_spread > 0 and len(idx):
        se = np.concatenate([p[3] for p in parts])
        fp_records = [] if keep else None
        filtered = indirect_footprint(objects, start, idx, owner, xy, label, field, values,
                                      sky, se, gatherer, src, offset, report, local,
                                      record=fp_records)
        if keep and filtered is not None:
            shared.footprint = fp_records
            shared.fp_rows, shared.fp_centre, shared.fp_subs = filtered
    out = {}
    for i, o in enumerate(objects):
        mine = owner == i
        rows = np.flatnonzero(mine)
        gather = (RayGatherRows(shared, rows, owner_bytes=i == 0) if keep else
                  FixedValues(values[rows]))
        out[o[0]] = (idx[mine] - start[i], gather, sky[mine] if sky is not None else None,
                     plan_part(plan, start[i], start[i + 1]))
    return out


def side_by_side(xy: list, label: list):
    """Objects' texel positions ``xy`` and island labels laid side by side in one texel
    plane, 8 texels apart, islands numbered apart: ``(xy, label)`` concatenated."""
    shift_x, shift_label, out_xy, out_label = 0, 0, [], []
    for o_xy, o_label in zip(xy, label, strict=True):
        out_xy.append(o_xy + np.array([shift_x, 0]))
        out_label.append(o_label + shift_label)
        shift_x += int(o_xy[:, 0].max(initial=-1)) + 1 + 8
        shift_label += int(o_label.max(initial=-1)) + 1
    return np.concatenate(out_xy), np.concatenate(out_label)


def plan_part(plan: list, lo: int, hi: int) -> list:
    """The steps of an adaptive plan (:func:`core.texels.adaptive.replay`) over the samples
    ``lo .. hi`` of the plane, in their own indices (a fill's taps lie on its island, so in
    its object)."""
    steps = []
    for step in plan:
        sel = (step[0] >= lo) & (step[0] < hi)
        if sel.any():
            steps.append((step[0][sel] - lo, step[1][sel] - lo, step[2][sel]))
    return steps


def merge_records(parts, m, world_on):
    """One record (gather.regather) for all exactly gathered samples of an object."""
    if not parts:
        empty = {"F": np.zeros((0, m), np.float32), "point": np.zeros(0, np.int32),
                 "source": np.zeros(0, np.int32), "visible": np.zeros(0, bool),

                 "weight": np.ones(m)}
        return np.zeros(0, np.int64), empty, (np.zeros(0) if world_on else None)
    exact = np.concatenate([idx for idx, _ in parts])
    open_sky = np.concatenate([rec["open"] for _, rec in parts]) if world_on else None
    offsets = np.cumsum([0] + [len(idx) for idx, _ in parts])
    weight = parts[0][1]["weight"]
    merged = {
        "F": np.concatenate([rec["F"] for _, rec in parts]),
        "point": np.concatenate(
            [rec["point"] + o for (_, rec), o in zip(parts, offsets[:-1], strict=True)]
        ).astype(np.int32),
        "source": np.concatenate([rec["source"] for _, rec in parts]),
        "visible": np.concatenate([rec["visible"] for _, rec in parts]),
        "weight": weight,
    }
    with_local = [rec for _, rec in parts if "local_rays" in rec]
    if with_local:  # the near hits' light (final_gather.near_light; not every part has it)
        none = np.zeros(0, np.int32)
        merged["local_rays"] = with_local[0]["local_rays"]
        merged["local_point"] = np.concatenate(
            [rec.get("local_point", none) + o
             for (_, rec), o in zip(parts, offsets[:-1], strict=True)]).astype(np.int32)
        merged["local_patch"] = np.concatenate([rec.get("local_patch", none)
                                                for _, rec in parts])
        n_lights = [rec["local_lights"].shape[0] for _, rec in parts if "local_lights" in rec]
        if n_lights:  # (a part with no near hit has no lights' array: zero columns)
            merged["local_lights"] = np.concatenate(
                [rec.get("local_lights", np.zeros((n_lights[0], len(rec.get("local_patch", ()))),
                                                  np.float32)) for _, rec in parts], axis=1)
        if any("local_open" in rec for _, rec in parts):
            merged["local_open"] = np.concatenate(
                [rec.get("local_open", np.zeros(len(rec.get("local_patch", ())), np.float32))
                 for _, rec in parts])
    return exact, merged, open_sky
