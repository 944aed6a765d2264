"""Packing charts into a lightmap with xatlas (in its worker process): the padding, the fit
at the size asked, the growth of a lightmap whose charts do not fit."""

from __future__ import annotations

import math
import time

import numpy as np

from ..model.progress import saturating_share
from . import xatlas_worker

#: Longest chart boundary xatlas may grow, relative to sqrt(surface area).
BOUNDARY_LIMIT = 2.0

#: Most packing attempts made to fit the atlas into the requested resolution.
MAX_PACK_ATTEMPTS = 8
#: Expected seconds of xatlas charting per triangle, for progress while it runs (measured on
#: the real-scene corpus: 36 us on zdm2's 70k triangles to 340 us on truck_town's grass).
CHART_SECONDS_PER_TRIANGLE = 1e-4


def chart_pass(positions, tri_vertices, valid, scale, total_area, wait=None):
    """xatlas charting + parametrisation of the valid triangles.

    Returns per-triangle chart (-1 where xatlas gave none), corner UVs in scene units
    ``(t, 3, 2)`` (isometric on average, as xatlas scales every chart to its surface area),
    and the elapsed time.
    """
    t0 = time.perf_counter()
    t = len(tri_vertices)
    idx = np.flatnonzero(valid)
    # Without a limit xatlas grows long, strongly stretched strips on dense curved meshes
    # (Suzanne at subdivision 3: 13 % of the area off by more than 2x in texel density, and a
    # 7:1 chart that wastes most of a square atlas). Planar regions are not affected.
    atlas = xatlas_worker.run(
        "chart",
        positions=np.asarray(positions, dtype=np.float32),
        tri_vertices=np.asarray(tri_vertices[idx], dtype=np.uint32),
        texels_per_unit=float(scale),
        max_boundary_length=float(BOUNDARY_LIMIT * math.sqrt(total_area)),
        wait=wait,
    )
    ind, uv, chart_of_vertex = atlas["indices"], atlas["uv"], atlas["chart_of_vertex"]
    chart = np.full(t, -1, dtype=np.int64)
    c = chart_of_vertex[ind[:, 0]].astype(np.int64)
    c[c == 0xFFFFFFFF] = -1  # faces xatlas ignored
    chart[idx] = c
    corner = np.zeros((t, 3, 2))
    size = np.array([atlas["width"], atlas["height"]], dtype=np.float64)
    corner[idx] = uv[ind].astype(np.float64) * size / float(atlas["texels_per_unit"])
    return chart, corner, time.perf_counter() - t0


def xatlas_padding(gap: int) -> int:
    """xatlas ``PackOptions.padding`` that leaves at least ``gap`` empty texels between the
    texels any two charts touch.

    With bilinear margins xatlas pads every chart on each side, so charts end ``2 p + 1``
    texels apart (measured: p = 1, 2, 4 give 3, 5, 9); wherever the chart edges fall inside
    their texels, ``gap + 1`` apart leaves ``gap`` untouched texels: ``p = ceil(gap / 2)``.
    """
    return max(0, math.ceil(int(gap) / 2))


def pack_pass(uv, tri, material, resolution, padding, tpu, wait=None):
    """xatlas packing of a UV mesh (scene units) at ``tpu`` texels per unit, charts at least
    ``padding`` texels apart.

    Returns the plain result of :func:`xatlas_worker.pack` (``indices``, ``uv``,
    ``chart_of_vertex``, ``width``, ``height``, ``atlas_count``, ``chart_count``).
    """
    return xatlas_worker.run(
        "pack",
        uv=np.asarray(uv, dtype=np.float32),
        tri=np.asarray(tri, dtype=np.uint32),
        material=np.asarray(material, dtype=np.uint32),
        texels_per_unit=float(tpu),
        padding=xatlas_padding(padding),
        wait=wait,
    )


def tick(stats: dict, ticks: dict | None) -> None:
    """One more xatlas call: counted, timed, and reported as progress (each call tells the
    remaining ones to take as long again, as the packing search halves its bracket)."""
    stats["xatlas_calls"] += 1
    if ticks is not None and "started" in ticks:
        stats["last_call_seconds"] = time.perf_counter() - ticks.pop("started")
    if ticks is not None and ticks.get("check") is not None:
        ticks["check"](1.0 - 0.5 ** stats["xatlas_calls"])


def waiting(stats: dict, ticks: dict | None, expected: float):
    """``wait(seconds)`` for the xatlas call about to start (None without a ``check``).

    xatlas reports nothing while it works (a large mesh's charting takes seconds), so while
    it does the fraction moves from where the calls so far left it towards the mark the call
    ends at, by :func:`types.saturating_share` of the seconds against ``expected``: three
    quarters of the way for a call as long as expected, slower past it, never at the mark.
    """
    if ticks is None:
        return None
    ticks["started"] = time.perf_counter()
    check = ticks.get("check")
    if check is None:
        return None
    done = 1.0 - 0.5 ** stats["xatlas_calls"]
    share = 0.5 ** (stats["xatlas_calls"] + 1)
    expected = max(float(expected), 1e-3)
    return lambda seconds: check(done + share * saturating_share(seconds, expected))


def fit_charts(mesh_uv, inv, material, resolution, padding, uv_total, stats, tpu=None,
         first=None, ticks=None):
    """Pack at the largest texels-per-unit that fits ``resolution`` (within 5 %).

    Starts at ``tpu`` (default: the density that would fill 75 % of the image; ``first`` is
    the packing already made there) and searches the density in at most
    :data:`MAX_PACK_ATTEMPTS` packings (each one of a large mesh takes seconds). The side of a
    packing follows ``side^2 = a tpu^2 + b``: the charts' area scales with the density, their
    padding (``b``) does not. The last two packings give ``a`` and ``b`` and so the next
    density to try; where ``b`` alone fills the image no density fits and the search stops.
    Returns ``(atlas, tpu)`` of the largest fitting attempt, or None if none fitted.
    """
    target = resolution - 1
    goal = 0.98 * target
    if tpu is None:
        tpu = resolution * math.sqrt(0.75 / uv_total)
    best, seen, fail = None, [], None  # fail: the smallest (tpu, side) that did not fit
    for attempt in range(MAX_PACK_ATTEMPTS):
        if attempt == 0 and first is not None:
            atlas = first
        else:
            atlas = pack_pass(mesh_uv, inv, material, resolution, padding, tpu,
                               wait=waiting(stats, ticks, stats["last_call_seconds"]))
            tick(stats, ticks)
        size = float(max(atlas["width"], atlas["height"]))
        if atlas["atlas_count"] == 1 and size <= resolution:
            if best is None or tpu > best[1]:
                best = (atlas, tpu, size)
            if size >= 0.95 * target:
                break
        elif fail is None or tpu < fail[0]:
            fail = (tpu, size)
        seen.append((tpu, size))
        # the two points to interpolate between: the bracket once there is one
        pts = [(best[1], best[2]), fail] if best is not None and fail is not None else seen[-2:]
        nxt = tpu * goal / max(size, 1.0)  # as if the side were proportional to the density
        if len(pts) == 2 and pts[0][0] != pts[1][0]:
            (t1, s1), (t2, s2) = pts
            a = (s1 * s1 - s2 * s2) / (t1 * t1 - t2 * t2)
            b = s1 * s1 - a * t1 * t1
            if 0.0 < a and b < goal * goal:
                nxt = math.sqrt((goal * goal - b) / a)
            elif best is None and min(t1, t2) <= 0.7 * max(t1, t2) and min(s1, s2) > 0.9 * max(
                    s1, s2):
                break  # 30 % less density, under 10 % smaller: the charts' padding fills it
            else:
                nxt = 0.5 * min(t1, t2)
        if best is not None and fail is not None:
            lo, hi = best[1], fail[0]
            if hi <= 1.03 * lo:
                break
            nxt = min(max(nxt, lo + 0.1 * (hi - lo)), hi - 0.1 * (hi - lo))
        tpu = nxt
    return None if best is None else best[:2]


def grow_lightmap(mesh_uv, inv, material, resolution, padding, uv_total, max_resolution, stats,
          first, ticks=None):
    """Smallest lightmap side, up to ``max_resolution``, that the charts fit at the density
    ``resolution`` asked for (or at the largest density that fits ``max_resolution``).

    ``first`` is the packing at the asked density with no size limit: the side it needs (a
    multiple of 4) is tried first, then sides 1.5 times larger. Returns
    ``((atlas, tpu), side)``, or ``(None, max_resolution)`` if the charts fit nowhere.
    """
    tpu = resolution * math.sqrt(0.75 / uv_total)
    need = max(first["width"], first["height"]) + 1
    side = min(max(ceil4(need), ceil4(1.25 * resolution)), int(max_resolution))
    while True:
        fits_first = side >= need
        best = fit_charts(mesh_uv, inv, material, side, padding, uv_total, stats, tpu=tpu,
                    first=first if fits_first else None, ticks=ticks)
        if best is not None or side >= max_resolution:
            stats["grown_from"] = int(resolution)
            return best, side
        side = min(ceil4(1.5 * side), int(max_resolution))
        tpu = None  # past the size the asked density needs: the largest that fits


def ceil4(x: float) -> int:
    return int(4 * math.ceil(x / 4.0 - 1e-9))
