"""Lightmap UVs per Blender loop with xatlas: polygon-consistent charts packed into N x N."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..model.errors import InputError
from .charts import (
    chart_islands,
    components,
    loop_conflicts,
    overlapping,
    restore_lost,
    signed_area,
    unfold,
)
from .packing import (
    CHART_SECONDS_PER_TRIANGLE,
    chart_pass,
    fit_charts,
    grow_lightmap,
    pack_pass,
    tick,
    waiting,
)

#: Typical share of a square atlas that xatlas charts cover (used to size lightmaps).
UTILIZATION_GUESS = 0.7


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


# --------------------------------------------------------------------------------------------
# xatlas passes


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
    u = _Unwrapper(positions, tri_vertices, tri_loops, n_loops, tri_group, check)
    if u.t == 0:
        u.warnings.append("mesh has no triangles; all lightmap UVs are (0, 0)")
        return u.empty(resolution)
    if not u.valid.any():
        u.warnings.append(f"all {u.t} triangles are degenerate; all lightmap UVs are (0, 0)")
        return u.empty(resolution)
    u.chart()
    u.consistent_polygons()
    u.unfold_pending()
    u.lost_loops()
    u.detach_overlaps()
    return u.pack(resolution, padding, max_resolution)


class _Unwrapper:
    """The steps of :func:`unwrap` over one mesh, in order, sharing its arrays."""

    def __init__(self, positions, tri_vertices, tri_loops, n_loops, tri_group, check):
        self.warnings: list[str] = []
        self.stats: dict = {"xatlas_calls": 0, "last_call_seconds": 0.0}
        self.ticks = {"check": check}
        self.t = t = len(tri_vertices)
        self.tri_loops, self.n_loops = tri_loops, n_loops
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
        self.group, self.positions, self.tri_vertices = group, positions, tri_vertices
        self.loop_uv = np.zeros((n_loops, 2))
        if t == 0:
            return
        p = positions[tri_vertices]
        area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        self.diag = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0))) or 1.0
        self.valid = area3 > 1e-14 * self.diag * self.diag
        self.total_area = float(area3[self.valid].sum())

    def empty(self, resolution) -> Unwrap:
        return Unwrap(self.loop_uv.astype(np.float32), 0, 0.0, 0.0, self.warnings, resolution,
                      self.stats)

    def chart(self) -> None:
        """1. xatlas charts and parametrises the triangles (scene units)."""
        stats, ticks = self.stats, self.ticks
        scale1 = 1024.0 / math.sqrt(self.total_area)
        self.chart_of, self.corner, dt = chart_pass(
            self.positions, self.tri_vertices, self.valid, scale1, self.total_area,
            wait=waiting(stats, ticks, CHART_SECONDS_PER_TRIANGLE * int(self.valid.sum())))
        tick(stats, ticks)
        stats["time_charts"] = dt
        self.t0 = time.perf_counter()
        self.placed = self.chart_of >= 0
        self.uv_area = signed_area(self.corner)
        self.placed &= np.abs(self.uv_area) > 0

    def consistent_polygons(self) -> None:
        """2. Polygons whose loops got one UV each keep them; every other polygon keeps its
        first charted triangle (its anchor)."""
        t, n_loops, tri_loops = self.t, self.n_loops, self.tri_loops
        corner, placed, loop_uv = self.corner, self.placed, self.loop_uv
        self.poly = poly = components(np.repeat(np.arange(t), 3), tri_loops.reshape(-1), t,
                                      n_loops)
        tol = 1e-6 * self.diag
        masked = np.where(placed[:, None, None], corner, np.nan)
        conflict_loop = loop_conflicts(masked, tri_loops, n_loops, tol)
        self.stats["conflict_loops_before"] = int(conflict_loop.sum())
        bad_tri = conflict_loop[tri_loops].any(axis=1) | ~placed
        bad_poly = np.zeros(poly.max() + 1, dtype=bool)
        bad_poly[poly[bad_tri]] = True
        self.tri_bad = tri_bad = bad_poly[poly]

        # good polygons: every loop takes its (unique) corner UV
        good = ~tri_bad
        loop_uv[tri_loops[good].reshape(-1)] = corner[good].reshape(-1, 2)
        self.loop_done = loop_done = np.zeros(n_loops, dtype=bool)
        loop_done[tri_loops[good].reshape(-1)] = True

        # anchors: first charted triangle of every bad polygon
        cand = np.flatnonzero(tri_bad & placed)
        self.anchor_of_poly = anchor_of_poly = np.full(len(bad_poly), -1)
        first = np.unique(poly[cand], return_index=True)[1]
        anchor_of_poly[poly[cand[first]]] = cand[first]
        self.anchors = anchors = anchor_of_poly[anchor_of_poly >= 0]
        loop_uv[tri_loops[anchors].reshape(-1)] = corner[anchors].reshape(-1, 2)
        loop_done[tri_loops[anchors].reshape(-1)] = True
        self.orient_of_poly = np.ones(len(bad_poly))
        self.orient_of_poly[poly[anchors]] = np.sign(self.uv_area[anchors])

    def unfold_pending(self) -> None:
        """2 (continued). The other triangles of those polygons are unfolded across shared
        edges (isometric, at the edge's texel density, same winding), wave by wave, so each
        loop gets one UV."""
        t, tri_loops, tri_vertices, positions = (self.t, self.tri_loops, self.tri_vertices,
                                                 self.positions)
        poly, anchor_of_poly, loop_uv, loop_done = (self.poly, self.anchor_of_poly,
                                                    self.loop_uv, self.loop_done)
        chart, placed, corner, stats = self.chart_of, self.placed, self.corner, self.stats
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
        pending = np.flatnonzero(self.tri_bad & ~np.isin(np.arange(t), self.anchors))
        pending = pending[anchor_of_poly[poly[pending]] >= 0]  # polygons with no charted tri
        self.replaced = pending.copy()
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
            orient = self.orient_of_poly[poly[tri]]
            new = unfold(positions[va], positions[vb], positions[vc], ua, ub, orient)
            # where the anchor's chart already has a UV for the vertex, use it (it fills the
            # gap between chart triangles exactly) unless that flips the triangle
            reuse = lookup_chart_vertex(chart[anchor_of_poly[poly[tri]]], vc)
            ok = reuse[0] & (signed_area(np.stack([ua, ub, reuse[1]], axis=1)) * orient > 0)
            new[ok] = reuse[1][ok]
            stats["reused_vertices"] += int(ok.sum())
            loop_uv[lc_u] = new
            loop_done[lc_u] = True
        stats["unfold_waves"] = waves

    def lost_loops(self) -> None:
        """Loops still without UV (polygons without charted triangles, stuck unfoldings,
        loops used only by degenerate triangles) take a loop of the same polygon, or the
        origin."""
        tri_loops, n_loops, loop_uv, poly = self.tri_loops, self.n_loops, self.loop_uv, self.poly
        lost = ~self.loop_done
        self.used = used = np.zeros(n_loops, dtype=bool)
        used[tri_loops.reshape(-1)] = True
        self.point_loops = np.zeros(n_loops, dtype=bool)
        if (lost & used).any():
            tri_lost = np.flatnonzero(lost[tri_loops].any(axis=1))
            owner = self.anchor_of_poly[poly[tri_lost]]
            has = owner >= 0
            src = tri_loops[owner[has], 0]
            for c in range(3):
                lo = tri_loops[tri_lost[has], c]
                fill = lost[lo]
                loop_uv[lo[fill]] = loop_uv[src[fill]]
            self.point_loops[tri_loops[tri_lost[~has]].reshape(-1)] = True
            n_point = int(np.unique(poly[tri_lost[~has]]).size)
            if n_point:
                self.warnings.append(
                    f"{n_point} polygons have only degenerate triangles: UVs at a point")
        if (~self.valid).any():
            self.warnings.append(f"{int((~self.valid).sum())} degenerate (zero-area) triangles")
        if (~used).any():
            self.warnings.append(f"{int((~used).sum())} loops belong to no triangle: UV (0, 0)")

    def detach_overlaps(self) -> None:
        """A re-placed polygon that overlaps its chart is detached into a chart of its own."""
        group, poly, replaced, t = self.group, self.poly, self.replaced, self.t
        self.material = material = group.copy()  # packing islands never join across groups
        self.tri_uv = tri_uv = self.loop_uv[self.tri_loops]
        self.area_ok = area_ok = np.abs(signed_area(tri_uv)) > 1e-12 * self.total_area
        movers = replaced[area_ok[replaced]]
        others = np.flatnonzero(area_ok)
        pm, po = overlapping(tri_uv, movers, others, 1e-6 * math.sqrt(self.total_area / t))
        same_poly = poly[pm] == poly[po]
        pm, po = pm[~same_poly], po[~same_poly]
        keep = np.zeros(len(pm), dtype=bool)
        if len(pm):
            # only overlaps inside one island matter: islands = triangles linked by shared UVs
            island = chart_islands(tri_uv, material)
            keep = island[pm] == island[po]
        detached = np.unique(poly[pm[keep]])
        material[np.isin(poly, detached)] = (
            1
            + group.max(initial=0)
            + np.arange(len(detached))[np.searchsorted(detached, poly[np.isin(poly, detached)])]
        )
        self.stats["replaced_polygons"] = int(np.unique(poly[replaced]).size)
        self.stats["detached_polygons"] = int(len(detached))
        self.stats["time_repair"] = time.perf_counter() - self.t0

    def pack(self, resolution, padding, max_resolution) -> Unwrap:
        """3-4. The per-loop charts packed into the N x N image, grown when they cannot fit."""
        stats, ticks, warnings, material = self.stats, self.ticks, self.warnings, self.material
        t, tri_uv = self.t, self.tri_uv
        t0 = time.perf_counter()
        key = np.concatenate([np.repeat(material, 3)[:, None], tri_uv.reshape(-1, 2)], axis=1)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(t, 3)
        mesh_uv = uniq[:, 1:]
        center = 0.5 * (mesh_uv.min(axis=0) + mesh_uv.max(axis=0))
        mesh_uv = mesh_uv - center
        uv_total = float(np.abs(signed_area(tri_uv)).sum()) or self.total_area
        requested = resolution
        first = pack_pass(mesh_uv, inv, material, resolution, padding,
                          resolution * math.sqrt(0.75 / uv_total),
                          wait=waiting(stats, ticks, stats["last_call_seconds"]))
        tick(stats, ticks)
        best = fit_charts(mesh_uv, inv, material, resolution, padding, uv_total, stats,
                          first=first, ticks=ticks)
        if best is None and max_resolution is not None and max_resolution > resolution:
            best, resolution = grow_lightmap(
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
        return self._placed(atlas, tpu, resolution, t0)

    def _placed(self, atlas, tpu, resolution, t0) -> Unwrap:
        """The packed atlas's UVs on the loops (those it could not place restored)."""
        stats, warnings, tri_loops, n_loops = self.stats, self.warnings, self.tri_loops, \
            self.n_loops
        loop_uv = self.loop_uv
        ind, out, chart_of_vertex = atlas["indices"], atlas["uv"], atlas["chart_of_vertex"]
        px = out.astype(np.float64)[ind] * [atlas["width"], atlas["height"]]
        corner_ok = (chart_of_vertex[ind] != 0xFFFFFFFF) & self.area_ok[:, None]
        pre = loop_uv.copy()
        loop_ok = np.zeros(n_loops, dtype=bool)
        loop_ok[tri_loops[corner_ok]] = True
        loop_uv[tri_loops[corner_ok]] = px[corner_ok]
        # loops whose triangle corners xatlas placed apart (polygons split by the packing)
        split = loop_conflicts(np.where(corner_ok[..., None], px, np.nan), tri_loops, n_loops,
                               1e-3)
        stats["conflict_loops_after"] = int(split.sum())
        if split.any():
            warnings.append(f"{int(split.sum())} loops ended up in two charts after packing")
        lost = restore_lost(pre, loop_uv, tri_loops, loop_ok | ~self.used | self.point_loops)
        if lost:
            warnings.append(
                f"{lost} loops of degenerate triangles could not be placed: UV (0, 0)")
        loop_uv /= resolution
        stats["time_pack"] = time.perf_counter() - t0
        stats["atlas_size"] = (int(atlas["width"]), int(atlas["height"]))
        loop_uv = np.clip(loop_uv, 0.0, 1.0)
        final_area = float(np.abs(signed_area(loop_uv[tri_loops])).sum())
        return Unwrap(
            loop_uvs=loop_uv.astype(np.float32),
            charts=int(atlas["chart_count"]),
            utilization=final_area,
            texels_per_unit=float(tpu),
            warnings=warnings,
            resolution=resolution,
            stats=stats,
        )
