"""Lightmap UVs per Blender loop with xatlas: polygon-consistent charts packed into N x N."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..geometry.planar import bbox_cells, pair_chunks, triangles_overlap
from ..model.errors import InputError
from ..model.progress import saturating_share
from . import xatlas_worker

#: Typical share of a square atlas that xatlas charts cover (used to size lightmaps).
UTILIZATION_GUESS = 0.7
#: Most packing attempts made to fit the atlas into the requested resolution.
MAX_PACK_ATTEMPTS = 8
#: Longest chart boundary xatlas may grow, relative to sqrt(surface area).
BOUNDARY_LIMIT = 2.0
#: Expected seconds of xatlas charting per triangle, for progress while it runs (measured on
#: the real-scene corpus: 36 us on zdm2's 70k triangles to 340 us on truck_town's grass).
CHART_SECONDS_PER_TRIANGLE = 1e-4
_CHUNK = 1 << 20


@dataclass
class Unwrap:
    """Lightmap UVs of one mesh.

    Attributes
    ----------
    loop_uvs : (n_loops, 2) float32
        UV per Blender loop in [0, 1]; UV (0, 0) is the bottom-left image corner and texel
        ``(x, y)`` covers ``[x / N, (x + 1) / N) x [y / N, (y + 1) / N)``.
    charts : int
        Charts in the packed atlas.
    utilization : float
        Share of the N x N image covered by triangles.
    texels_per_unit : float
        Texels per scene unit (average; xatlas' conformal maps stretch a little locally).
    warnings : list of str
    resolution : int
        Side N of the square lightmap the UVs are laid out for.
    stats : dict
        Measurements: conflicting loops before/after the repair, re-placed and detached
        polygons, xatlas calls and timings.
    """

    loop_uvs: np.ndarray
    charts: int
    utilization: float
    texels_per_unit: float
    warnings: list[str] = field(default_factory=list)
    resolution: int = 0
    stats: dict = field(default_factory=dict)


def resolution_for_area(
    area: float, texels_per_meter: float, minimum: int = 16, maximum: int = 4096
) -> int:
    """Side of a square lightmap giving ``area`` about ``texels_per_meter`` texels per metre.

    Accounts for charts covering only ~``UTILIZATION_GUESS`` of the atlas:
    ``N = sqrt(area / 0.7) * texels_per_meter``, rounded up to a multiple of 4 and clamped.

    Parameters
    ----------
    area : float
        Surface area of the object in square scene units.
    texels_per_meter : float
    minimum, maximum : int
        Clamp of the result.

    Returns
    -------
    int
    """
    area, tpm = float(area), float(texels_per_meter)
    if not math.isfinite(area) or area < 0:
        raise InputError(f"surface area must be finite and >= 0, got {area}")
    if not math.isfinite(tpm) or tpm <= 0:
        raise InputError(f"texels per metre must be positive, got {texels_per_meter}")
    if int(minimum) < 1 or int(maximum) < int(minimum):
        raise InputError(f"bad resolution clamp [{minimum}, {maximum}]")
    n = math.sqrt(area / UTILIZATION_GUESS) * tpm
    n = 4 * math.ceil(min(n, 4.0 * maximum) / 4.0 - 1e-9)
    return int(min(max(n, int(minimum)), int(maximum)))


def budget_density(
    area, budget: float, max_density: float, cap: float = math.inf
) -> tuple[float, float]:
    """Texels per metre that give objects of surface ``area`` about ``budget`` texels together,
    and the most texels one object then takes.

    A lightmap sized by :func:`resolution_for_area` holds ``a T^2 / UTILIZATION_GUESS``
    texels at density ``T``. ``T`` solves ``sum_i min(a_i T^2 / UTILIZATION_GUESS, cap) =
    budget`` (water filling: objects so large that they reach ``cap`` keep it, the others
    share the rest), capped at ``max_density`` (small scenes keep the density asked for).
    What the others leave of the budget then goes to the capped objects: the cap returned is
    ``max(cap, (budget - the others' texels) / k)`` for ``k`` capped objects, so a scene of one
    large object still gets the whole budget. Per-object clamps and rounding make the real
    total differ a little; the report gives it.

    Parameters
    ----------
    area : float or (n,) float
        Surface areas (m^2) of the objects sized by area.
    budget : float
        Texels those objects may use together (what per-object overrides leave; at or below
        zero every object gets the smallest lightmap).
    max_density : float
        Texels per metre asked for.
    cap : float, optional
        Most texels of one object's lightmap while others need the budget.

    Returns
    -------
    density : float
    cap : float
        Most texels of one object's lightmap (``inf`` where no object reaches ``cap``).
    """
    a = np.sort(np.asarray(area, dtype=np.float64).reshape(-1))[::-1]
    budget, tpm, cap = float(budget), float(max_density), float(cap)
    if not math.isfinite(tpm) or tpm <= 0:
        raise InputError(f"texels per metre must be positive, got {max_density}")
    if not math.isfinite(budget):
        raise InputError(f"texel budget must be finite, got {budget}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise InputError("surface areas must be finite and >= 0")
    a = a[a > 0]
    g = UTILIZATION_GUESS
    rest = np.concatenate([np.cumsum(a[::-1])[::-1], [0.0]])  # area of objects k, k + 1, ...
    for k in range(len(a) + 1):  # the k largest objects at the cap
        left = budget - (k * cap if k else 0.0)
        t = tpm if rest[k] <= 0 else min(tpm, math.sqrt(g * max(left, 1.0) / rest[k]))
        if k < len(a) and a[k] * t * t / g > cap:
            continue  # the next object reaches the cap too
        if k == 0:
            return t, math.inf
        # the capped objects share what the others leave (never more than they would take
        # at the density asked for)
        share = (budget - rest[k] * t * t / g) / k
        top = min(max(cap, share), float(a[0] * tpm * tpm / g))
        if rest[k] <= 0:  # every object capped: the density of the largest one
            t = min(tpm, math.sqrt(g * top / a[0]))
        return t, top
    return tpm, math.inf


# --------------------------------------------------------------------------------------------
# small vectorised helpers


def _signed_area(p):
    """Signed areas of 2D triangles ``p : (t, 3, 2)`` (counter-clockwise positive)."""
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _components(rows, cols, n_rows, n_cols):
    """Connected components of rows linked through shared columns (bipartite graph)."""
    n = n_rows + n_cols
    g = coo_matrix((np.ones(len(rows)), (rows, n_rows + cols)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    _, labels = np.unique(labels[:n_rows], return_inverse=True)
    return labels


def _unfold(pa, pb, pc, ua, ub, orient):
    """Place the third corner of triangles in UV by unfolding them across edge ``(a, b)``.

    Parameters
    ----------
    pa, pb, pc : (k, 3) float
        3D corners; ``(a, b, c)`` is in the triangle's corner order (a cyclic rotation).
    ua, ub : (k, 2) float
        UVs of ``a`` and ``b``.
    orient : (k,) float
        +1 or -1: the sign of the UV area the triangle must get (its chart's winding).

    Returns
    -------
    (k, 2) float
        UV of ``c``: the 3D triangle isometric up to the edge's scale ``|ub - ua| / |pb - pa|``.
    """
    e = pb - pa
    length = np.linalg.norm(e, axis=1)
    safe = np.where(length > 0, length, 1.0)
    d = pc - pa
    x = (d * e).sum(axis=1) / safe
    y = np.linalg.norm(np.cross(e, d), axis=1) / safe
    f = ub - ua
    lu = np.linalg.norm(f, axis=1)
    direction = np.where(lu[:, None] > 0, f / np.where(lu > 0, lu, 1.0)[:, None], [1.0, 0.0])
    scale = np.where((lu > 0) & (length > 0), lu / safe, 1.0)
    perp = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    out = ua + scale[:, None] * (x[:, None] * direction + (y * orient)[:, None] * perp)
    return np.where((length > 0)[:, None], out, ua)


def _overlapping(tri_uv, movers, others, eps):
    """Pairs ``(mover, other)`` of UV triangles that overlap, found through a uniform grid.

    Parameters
    ----------
    tri_uv : (t, 3, 2) float
    movers, others : (m,) int, (o,) int
        Triangle indices to test against each other.
    eps : float
        Overlap tolerance in UV units.

    Returns
    -------
    (q,) int, (q,) int
    """
    empty = np.zeros(0, np.int64)
    if len(movers) == 0 or len(others) == 0:
        return empty, empty
    lo = tri_uv.min(axis=1)
    hi = tri_uv.max(axis=1)
    ext = (hi - lo).max(axis=1)
    box_area = np.prod(hi[others] - lo[others], axis=1).sum()
    cell = max(2.0 * float(np.median(ext[movers])), math.sqrt(box_area / len(others)), 1e-12)
    origin = lo[np.concatenate([movers, others])].min(axis=0) - cell
    top = hi[np.concatenate([movers, others])].max(axis=0) + cell
    gw, gh = (np.ceil((top - origin) / cell).astype(np.int64) + 1).tolist()

    def cells(idx):
        x0, y0, bw, count = bbox_cells((tri_uv[idx] - origin) / cell, gw, gh)
        for tri, off in pair_chunks(count, _CHUNK):
            yield idx[tri], (y0[tri] + off // bw[tri]) * gw + x0[tri] + off % bw[tri]

    m_tri, m_key = (np.concatenate(v) for v in zip(*cells(movers), strict=True))
    order = np.argsort(m_key, kind="stable")
    m_tri, m_key = m_tri[order], m_key[order]
    pairs_m, pairs_o = [empty], [empty]
    for o_tri, o_key in cells(others):
        first = np.searchsorted(m_key, o_key, side="left")
        n = np.searchsorted(m_key, o_key, side="right") - first
        hit = n > 0
        o_tri, first, n = o_tri[hit], first[hit], n[hit]
        rep = np.repeat(np.arange(len(n)), n)
        idx = first[rep] + np.arange(len(rep)) - np.repeat(np.cumsum(n) - n, n)
        pm, po = m_tri[idx], o_tri[rep]
        keep = (pm != po) & (lo[pm] < hi[po]).all(axis=1) & (lo[po] < hi[pm]).all(axis=1)
        pairs_m.append(pm[keep])
        pairs_o.append(po[keep])
    pm, po = np.concatenate(pairs_m), np.concatenate(pairs_o)
    if len(pm) == 0:
        return empty, empty
    key = np.unique(pm * len(tri_uv) + po)
    pm, po = key // len(tri_uv), key % len(tri_uv)
    hit = np.zeros(len(pm), dtype=bool)
    for s in range(0, len(pm), _CHUNK):
        sl = slice(s, s + _CHUNK)
        hit[sl] = triangles_overlap(tri_uv[pm[sl]], tri_uv[po[sl]], eps)
    return pm[hit], po[hit]


def _loop_conflicts(corner_uv, loops, n_loops, tol):
    """Loops whose triangle corners carry different UVs.

    Parameters
    ----------
    corner_uv : (t, 3, 2) float
    loops : (t, 3) int
    tol : float

    Returns
    -------
    (n_loops,) bool
    """
    flat = loops.reshape(-1)
    uv = corner_uv.reshape(-1, 2)
    lo = np.full((n_loops, 2), np.inf)
    hi = np.full((n_loops, 2), -np.inf)
    np.minimum.at(lo, flat, uv)
    np.maximum.at(hi, flat, uv)
    spread = np.where(np.isfinite(lo) & np.isfinite(hi), hi - lo, 0.0)
    return spread.max(axis=1) > tol


# --------------------------------------------------------------------------------------------
# xatlas passes


def _chart_pass(positions, tri_vertices, valid, scale, total_area, wait=None):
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


def _pack_pass(uv, tri, material, resolution, padding, tpu, wait=None):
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


def _check_inputs(positions, tri_vertices, tri_loops, n_loops, resolution, padding):
    positions = np.asarray(positions, dtype=np.float64)
    tri_vertices = np.asarray(tri_vertices)
    tri_loops = np.asarray(tri_loops)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise InputError(f"positions must have shape (v, 3), got {positions.shape}")
    if tri_vertices.ndim != 2 or tri_vertices.shape[1] != 3:
        raise InputError(f"tri_vertices must have shape (t, 3), got {tri_vertices.shape}")
    if tri_loops.shape != tri_vertices.shape:
        raise InputError(
            f"tri_loops {tri_loops.shape} must match tri_vertices {tri_vertices.shape}"
        )
    for name, arr in (("tri_vertices", tri_vertices), ("tri_loops", tri_loops)):
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise InputError(f"{name} must be integers")
    n_loops = int(n_loops)
    if tri_vertices.size and (tri_vertices.min() < 0 or tri_vertices.max() >= len(positions)):
        raise InputError("tri_vertices index a vertex that does not exist")
    if tri_loops.size and (tri_loops.min() < 0 or tri_loops.max() >= n_loops):
        raise InputError("tri_loops index a loop that does not exist")
    if int(resolution) < 8:
        raise InputError(f"lightmap resolution must be at least 8, got {resolution}")
    if int(padding) < 0:
        raise InputError(f"padding must be >= 0, got {padding}")
    if not np.isfinite(positions).all():
        raise InputError("mesh has non-finite vertex positions")
    return (
        positions,
        tri_vertices.astype(np.int64),
        tri_loops.astype(np.int64),
        n_loops,
        int(resolution),
        int(padding),
    )


def unwrap(
    positions, tri_vertices, tri_loops, n_loops, resolution, padding=2, tri_group=None,
    max_resolution=None, check=None,
) -> Unwrap:
    """Lightmap UVs per loop: xatlas charts made polygon-consistent, packed into N x N texels.

    1. xatlas charts and parametrises the triangles (it splits polygons between charts).
    2. Every polygon whose loops received different UVs keeps its first charted triangle;
       its other triangles are unfolded across shared edges (isometric, at the edge's texel
       density, same winding), so each loop gets one UV. A re-placed polygon that would
       overlap its chart is detached into a chart of its own.
    3. The per-loop UV charts are re-packed by xatlas (packing only) with ``padding`` and
       bilinear margins; texels per unit shrink until the atlas fits ``resolution``.
    4. Charts that cannot fit ``resolution`` at any scale (each chart takes at least its
       padding and margins, so thousands of small fragments need room of their own) grow
       the lightmap, up to ``max_resolution``, to the size they need at the texel density
       ``resolution`` asked for; a warning names the size chosen.

    Parameters
    ----------
    positions : (v, 3) float
        Mesh vertex positions.
    tri_vertices : (t, 3) int
        Vertex of each triangle corner.
    tri_loops : (t, 3) int
        Blender loop of each triangle corner; triangles sharing loops form one polygon.
    n_loops : int
    resolution : int
        Side N of the square lightmap.
    padding : int
        Empty texels between charts.
    tri_group : (t,) int, optional
        Group of each triangle (e.g. its material): no chart crosses a group boundary, so
        bilinear filtering never blends, say, an emitter's texels into its surroundings.
    max_resolution : int, optional
        Largest side the lightmap may grow to when its charts do not fit ``resolution``
        (``Unwrap.resolution`` is then the side chosen). Default: no growth, an
        :class:`InputError` instead.
    check : callable, optional
        ``check(fraction)`` after every xatlas call (progress: a mesh of 70k triangles takes
        seconds a call; it may raise to cancel).

    Returns
    -------
    Unwrap
    """
    positions, tri_vertices, tri_loops, n_loops, resolution, padding = _check_inputs(
        positions, tri_vertices, tri_loops, n_loops, resolution, padding
    )
    warnings: list[str] = []
    stats: dict = {"xatlas_calls": 0, "last_call_seconds": 0.0}
    ticks = {"check": check}
    t = len(tri_vertices)
    group = np.zeros(t, dtype=np.int64)
    if tri_group is not None:
        _, group = np.unique(np.asarray(tri_group).reshape(t), return_inverse=True)
        group = group.ravel().astype(np.int64)
        if group.max(initial=0) > 0:
            # a vertex used by several groups becomes one vertex per group: disconnected
            # components never share a chart
            vg = np.stack([tri_vertices.reshape(-1), np.repeat(group, 3)], axis=1)
            uniq, inv = np.unique(vg, axis=0, return_inverse=True)
            positions = positions[uniq[:, 0]]
            tri_vertices = inv.reshape(t, 3)
    loop_uv = np.zeros((n_loops, 2))
    if t == 0:
        warnings.append("mesh has no triangles; all lightmap UVs are (0, 0)")
        return Unwrap(loop_uv.astype(np.float32), 0, 0.0, 0.0, warnings, resolution, stats)

    p = positions[tri_vertices]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    diag = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0))) or 1.0
    valid = area3 > 1e-14 * diag * diag
    if not valid.any():
        warnings.append(f"all {t} triangles are degenerate; all lightmap UVs are (0, 0)")
        return Unwrap(loop_uv.astype(np.float32), 0, 0.0, 0.0, warnings, resolution, stats)
    total_area = float(area3[valid].sum())

    # ---- 1. charts and parametrisation (scene units)
    scale1 = 1024.0 / math.sqrt(total_area)
    chart, corner, dt = _chart_pass(
        positions, tri_vertices, valid, scale1, total_area,
        wait=_waiting(stats, ticks, CHART_SECONDS_PER_TRIANGLE * int(valid.sum())))
    _tick(stats, ticks)
    stats["time_charts"] = dt
    t0 = time.perf_counter()
    placed = chart >= 0
    uv_area = _signed_area(corner)
    placed &= np.abs(uv_area) > 0

    # ---- 2. polygon-consistent charts
    poly = _components(np.repeat(np.arange(t), 3), tri_loops.reshape(-1), t, n_loops)
    tol = 1e-6 * diag
    masked = np.where(placed[:, None, None], corner, np.nan)
    conflict_loop = _loop_conflicts(masked, tri_loops, n_loops, tol)
    stats["conflict_loops_before"] = int(conflict_loop.sum())
    bad_tri = conflict_loop[tri_loops].any(axis=1) | ~placed
    bad_poly = np.zeros(poly.max() + 1, dtype=bool)
    bad_poly[poly[bad_tri]] = True
    tri_bad = bad_poly[poly]

    # good polygons: every loop takes its (unique) corner UV
    good = ~tri_bad
    loop_uv[tri_loops[good].reshape(-1)] = corner[good].reshape(-1, 2)
    loop_done = np.zeros(n_loops, dtype=bool)
    loop_done[tri_loops[good].reshape(-1)] = True

    # anchors: first charted triangle of every bad polygon
    cand = np.flatnonzero(tri_bad & placed)
    anchor_of_poly = np.full(len(bad_poly), -1)
    first = np.unique(poly[cand], return_index=True)[1]
    anchor_of_poly[poly[cand[first]]] = cand[first]
    anchors = anchor_of_poly[anchor_of_poly >= 0]
    loop_uv[tri_loops[anchors].reshape(-1)] = corner[anchors].reshape(-1, 2)
    loop_done[tri_loops[anchors].reshape(-1)] = True
    orient_of_poly = np.ones(len(bad_poly))
    orient_of_poly[poly[anchors]] = np.sign(uv_area[anchors])

    # UV of (chart, vertex) in the xatlas charts
    v_count = len(positions)
    ck = (chart[placed][:, None] * v_count + tri_vertices[placed]).reshape(-1)
    ck, first_ck = np.unique(ck, return_index=True)
    ck_uv = corner[placed].reshape(-1, 2)[first_ck]

    def lookup_chart_vertex(c, v):
        key = c * v_count + v
        i = np.minimum(np.searchsorted(ck, key), len(ck) - 1)
        return ck[i] == key, ck_uv[i]

    stats["reused_vertices"] = 0
    pending = np.flatnonzero(tri_bad & ~np.isin(np.arange(t), anchors))
    pending = pending[anchor_of_poly[poly[pending]] >= 0]  # polygons with no charted triangle
    replaced = pending.copy()
    waves = 0
    while len(pending):
        waves += 1
        done = loop_done[tri_loops[pending]]
        n_done = done.sum(axis=1)
        pending = pending[n_done < 3]
        done = done[n_done < 3]
        two = np.flatnonzero(done.sum(axis=1) == 2)
        if len(two) == 0:
            break
        tri = pending[two]
        j = np.argmin(done[two], axis=1)  # the corner still missing
        c_a, c_b = (j + 1) % 3, (j + 2) % 3
        la, lb, lc = tri_loops[tri, c_a], tri_loops[tri, c_b], tri_loops[tri, j]
        # one triangle per missing loop and wave
        lc_u, pick = np.unique(lc, return_index=True)
        tri = tri[pick]
        va, vb, vc = (tri_vertices[tri, c[pick]] for c in (c_a, c_b, j))
        ua, ub = loop_uv[la[pick]], loop_uv[lb[pick]]
        orient = orient_of_poly[poly[tri]]
        new = _unfold(positions[va], positions[vb], positions[vc], ua, ub, orient)
        # where the anchor's chart already has a UV for the vertex, use it (it fills the gap
        # between chart triangles exactly) unless that flips the triangle
        reuse = lookup_chart_vertex(chart[anchor_of_poly[poly[tri]]], vc)
        ok = reuse[0] & (_signed_area(np.stack([ua, ub, reuse[1]], axis=1)) * orient > 0)
        new[ok] = reuse[1][ok]
        stats["reused_vertices"] += int(ok.sum())
        loop_uv[lc_u] = new
        loop_done[lc_u] = True
    stats["unfold_waves"] = waves

    # loops still without UV: polygons without charted triangles, stuck unfoldings, loops
    # used only by degenerate triangles -> a loop of the same polygon, or the origin
    lost = ~loop_done
    used = np.zeros(n_loops, dtype=bool)
    used[tri_loops.reshape(-1)] = True
    point_loops = np.zeros(n_loops, dtype=bool)
    if (lost & used).any():
        tri_lost = np.flatnonzero(lost[tri_loops].any(axis=1))
        owner = anchor_of_poly[poly[tri_lost]]
        has = owner >= 0
        src = tri_loops[owner[has], 0]
        for c in range(3):
            lo = tri_loops[tri_lost[has], c]
            fill = lost[lo]
            loop_uv[lo[fill]] = loop_uv[src[fill]]
        point_loops[tri_loops[tri_lost[~has]].reshape(-1)] = True
        n_point = int(np.unique(poly[tri_lost[~has]]).size)
        if n_point:
            warnings.append(f"{n_point} polygons have only degenerate triangles: UVs at a point")
    if (~valid).any():
        warnings.append(f"{int((~valid).sum())} degenerate (zero-area) triangles")
    if (~used).any():
        warnings.append(f"{int((~used).sum())} loops belong to no triangle: UV (0, 0)")

    # ---- overlap check of the re-placed triangles against the rest of their chart
    material = group.copy()  # packing islands never join across groups
    tri_uv = loop_uv[tri_loops]
    area_ok = np.abs(_signed_area(tri_uv)) > 1e-12 * total_area
    movers = replaced[area_ok[replaced]]
    others = np.flatnonzero(area_ok)
    pm, po = _overlapping(tri_uv, movers, others, 1e-6 * math.sqrt(total_area / t))
    same_poly = poly[pm] == poly[po]
    pm, po = pm[~same_poly], po[~same_poly]
    keep = np.zeros(len(pm), dtype=bool)
    if len(pm):
        # only overlaps inside one island matter: islands = triangles linked by shared UVs
        island = _uv_islands(tri_uv, material)
        keep = island[pm] == island[po]
    detached = np.unique(poly[pm[keep]])
    material[np.isin(poly, detached)] = (
        1
        + group.max(initial=0)
        + np.arange(len(detached))[np.searchsorted(detached, poly[np.isin(poly, detached)])]
    )
    stats["replaced_polygons"] = int(np.unique(poly[replaced]).size)
    stats["detached_polygons"] = int(len(detached))
    stats["time_repair"] = time.perf_counter() - t0

    # ---- 3. packing into the N x N image
    t0 = time.perf_counter()
    key = np.concatenate([np.repeat(material, 3)[:, None], tri_uv.reshape(-1, 2)], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(t, 3)
    mesh_uv = uniq[:, 1:]
    center = 0.5 * (mesh_uv.min(axis=0) + mesh_uv.max(axis=0))
    mesh_uv = mesh_uv - center
    uv_total = float(np.abs(_signed_area(tri_uv)).sum()) or total_area
    requested = resolution
    first = _pack_pass(mesh_uv, inv, material, resolution, padding,
                       resolution * math.sqrt(0.75 / uv_total),
                       wait=_waiting(stats, ticks, stats["last_call_seconds"]))
    _tick(stats, ticks)
    best = _fit(mesh_uv, inv, material, resolution, padding, uv_total, stats, first=first,
                ticks=ticks)
    if best is None and max_resolution is not None and max_resolution > resolution:
        best, resolution = _grow(
            mesh_uv, inv, material, resolution, padding, uv_total, max_resolution, stats,
            first, ticks=ticks,
        )
        if best is not None:
            warnings.append(
                f"{int(best[0]['chart_count'])} charts do not fit {requested} x {requested} "
                f"with their padding: lightmap grown to {resolution} x {resolution}"
            )
    if best is None:
        raise InputError(
            f"xatlas could not pack the charts into {resolution} x {resolution}"
        )
    atlas, tpu = best
    ind, out, chart_of_vertex = atlas["indices"], atlas["uv"], atlas["chart_of_vertex"]
    px = out.astype(np.float64)[ind] * [atlas["width"], atlas["height"]]
    corner_ok = (chart_of_vertex[ind] != 0xFFFFFFFF) & area_ok[:, None]
    pre = loop_uv.copy()
    loop_ok = np.zeros(n_loops, dtype=bool)
    loop_ok[tri_loops[corner_ok]] = True
    loop_uv[tri_loops[corner_ok]] = px[corner_ok]
    # loops whose triangle corners xatlas placed apart (polygons split by the packing)
    split = _loop_conflicts(np.where(corner_ok[..., None], px, np.nan), tri_loops, n_loops, 1e-3)
    stats["conflict_loops_after"] = int(split.sum())
    if split.any():
        warnings.append(f"{int(split.sum())} loops ended up in two charts after packing")
    lost = _restore_lost(pre, loop_uv, tri_loops, loop_ok | ~used | point_loops)
    if lost:
        warnings.append(f"{lost} loops of degenerate triangles could not be placed: UV (0, 0)")
    loop_uv /= resolution
    stats["time_pack"] = time.perf_counter() - t0
    stats["atlas_size"] = (int(atlas["width"]), int(atlas["height"]))
    loop_uv = np.clip(loop_uv, 0.0, 1.0)
    final_area = float(np.abs(_signed_area(loop_uv[tri_loops])).sum())
    return Unwrap(
        loop_uvs=loop_uv.astype(np.float32),
        charts=int(atlas["chart_count"]),
        utilization=final_area,
        texels_per_unit=float(tpu),
        warnings=warnings,
        resolution=resolution,
        stats=stats,
    )


def _tick(stats: dict, ticks: dict | None) -> None:
    """One more xatlas call: counted, timed, and reported as progress (each call tells the
    remaining ones to take as long again, as the packing search halves its bracket)."""
    stats["xatlas_calls"] += 1
    if ticks is not None and "started" in ticks:
        stats["last_call_seconds"] = time.perf_counter() - ticks.pop("started")
    if ticks is not None and ticks.get("check") is not None:
        ticks["check"](1.0 - 0.5 ** stats["xatlas_calls"])


def _waiting(stats: dict, ticks: dict | None, expected: float):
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


def _fit(mesh_uv, inv, material, resolution, padding, uv_total, stats, tpu=None,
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
            atlas = _pack_pass(mesh_uv, inv, material, resolution, padding, tpu,
                               wait=_waiting(stats, ticks, stats["last_call_seconds"]))
            _tick(stats, ticks)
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


def _grow(mesh_uv, inv, material, resolution, padding, uv_total, max_resolution, stats,
          first, ticks=None):
    """Smallest lightmap side, up to ``max_resolution``, that the charts fit at the density
    ``resolution`` asked for (or at the largest density that fits ``max_resolution``).

    ``first`` is the packing at the asked density with no size limit: the side it needs (a
    multiple of 4) is tried first, then sides 1.5 times larger. Returns
    ``((atlas, tpu), side)``, or ``(None, max_resolution)`` if the charts fit nowhere.
    """
    tpu = resolution * math.sqrt(0.75 / uv_total)
    need = max(first["width"], first["height"]) + 1
    side = min(max(_ceil4(need), _ceil4(1.25 * resolution)), int(max_resolution))
    while True:
        fits_first = side >= need
        best = _fit(mesh_uv, inv, material, side, padding, uv_total, stats, tpu=tpu,
                    first=first if fits_first else None, ticks=ticks)
        if best is not None or side >= max_resolution:
            stats["grown_from"] = int(resolution)
            return best, side
        side = min(_ceil4(1.5 * side), int(max_resolution))
        tpu = None  # past the size the asked density needs: the largest that fits


def _ceil4(x: float) -> int:
    return int(4 * math.ceil(x / 4.0 - 1e-9))


def _uv_islands(tri_uv, material):
    """Island of every triangle: components of triangles sharing a UV position (and material)."""
    t = len(tri_uv)
    key = np.concatenate([np.repeat(material, 3)[:, None], tri_uv.reshape(-1, 2)], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return _components(np.repeat(np.arange(t), 3), inv.reshape(-1), t, int(inv.max()) + 1)


def _restore_lost(pre, post, tri_loops, ok):
    """Place loops xatlas did not pack (corners of zero-area UV triangles), in place.

    Each such loop is mapped from its pre-packing UV ``pre`` by the similarity that takes an
    edge of two packed loops of the same triangle from ``pre`` to ``post``, or sits on the one
    packed loop of its triangle. ``ok`` marks the loops already placed in ``post``.

    Returns
    -------
    int
        Loops that could not be placed (left at the origin).
    """
    ok = ok.copy()
    post[~ok] = 0.0
    for _ in range(3):
        tri = np.flatnonzero(ok[tri_loops].any(axis=1) & ~ok[tri_loops].all(axis=1))
        if len(tri) == 0:
            break
        good = ok[tri_loops[tri]]
        # reference corners: a good corner, and the next good one if any
        a = np.argmax(good, axis=1)
        rows = np.arange(len(tri))
        b = (a + 1) % 3
        b = np.where(good[rows, b], b, (a + 2) % 3)
        has_b = good[rows, b] & (b != a)
        la, lb = tri_loops[tri, a], tri_loops[tri, b]
        za = pre[la, 0] + 1j * pre[la, 1]
        zb = pre[lb, 0] + 1j * pre[lb, 1]
        wa = post[la, 0] + 1j * post[la, 1]
        wb = post[lb, 0] + 1j * post[lb, 1]
        span = zb - za
        sim = np.where(has_b & (span != 0), (wb - wa) / np.where(span != 0, span, 1.0), 0.0)
        for c in range(3):
            lc = tri_loops[tri, c]
            todo = ~ok[lc]
            zc = pre[lc, 0] + 1j * pre[lc, 1]
            wc = wa + sim * (zc - za)
            post[lc[todo]] = np.stack([wc.real, wc.imag], axis=1)[todo]
        ok[tri_loops[tri].reshape(-1)] = True
    used = np.zeros(len(ok), dtype=bool)
    used[tri_loops.reshape(-1)] = True
    return int((used & ~ok).sum())
