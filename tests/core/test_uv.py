"""Lightmap unwrapping: per-loop UVs, charts disjoint and padded, uniform texel density."""

import numpy as np
import pytest
from radiosity_baker.core.model.errors import InputError
from radiosity_baker.core.texels.raster import inside_pairs, rasterize
from radiosity_baker.core.uv.unwrap import resolution_for_area, unwrap

# ---------------------------------------------------------------------------------- meshes


def _mesh(positions, polygons):
    """Blender-like mesh arrays from polygons (lists of vertex indices), fan-triangulated.

    Returns positions, tri_vertices, tri_loops, n_loops (loops numbered polygon by polygon).
    """
    tri_v, tri_l = [], []
    start = 0
    for poly in polygons:
        n = len(poly)
        for k in range(1, n - 1):
            tri_v.append([poly[0], poly[k], poly[k + 1]])
            tri_l.append([start, start + k, start + k + 1])
        start += n
    return np.asarray(positions, float), np.array(tri_v), np.array(tri_l), start


def cube():
    p = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return _mesh(p, faces)


def uv_sphere(segments=24, rings=12):
    """Quads between rings, triangle fans at the poles."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    pos = np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]])
    top, bottom = len(ring), len(ring) + 1
    faces = []
    for s in range(segments):
        s1 = (s + 1) % segments
        faces.append([top, s, s1])
        for r in range(rings - 3):
            faces.append(
                [
                    r * segments + s,
                    (r + 1) * segments + s,
                    (r + 1) * segments + s1,
                    r * segments + s1,
                ]
            )
        last = (rings - 2) * segments
        faces.append([bottom, last + s1, last + s])
    return _mesh(pos, faces)


def wavy_grid(n=40, size=2 * np.pi, amp=1.0):
    """n x n non-planar quads on z = amp sin(3x) cos(2y), each split into 2 triangles."""
    xs = np.linspace(0, size, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    pos = np.stack([X, Y, amp * np.sin(3 * X) * np.cos(2 * Y)], -1).reshape(-1, 3)
    i, j = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    quads = np.stack(
        [i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1], 1
    )
    return _mesh(pos, quads.tolist())


def hex_prism():
    """Hexagonal prism: two n-gon caps (one bent out of plane) and six quads."""
    a = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    bottom = np.stack([np.cos(a), np.sin(a), np.zeros(6)], 1)
    top = np.stack([np.cos(a), np.sin(a), 1.5 + 0.2 * np.cos(3 * a)], 1)
    faces = [list(range(5, -1, -1)), list(range(6, 12))]
    faces += [[k, (k + 1) % 6, 6 + (k + 1) % 6, 6 + k] for k in range(6)]
    return _mesh(np.concatenate([bottom, top]), faces)


# ---------------------------------------------------------------------------------- checks


def _islands(loop_uvs, tri_loops):
    """Charts of the result, found independently: triangles linked by identical UV points."""
    _, vid = np.unique(loop_uvs, axis=0, return_inverse=True)
    vid = vid.reshape(-1)[tri_loops]
    parent = np.arange(vid.max() + 1)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, c in vid:
        ra, rb, rc = find(a), find(b), find(c)
        parent[rb] = ra
        parent[find(rc)] = ra
    roots = np.array([find(x) for x in vid[:, 0]])
    return np.unique(roots, return_inverse=True)[1]


def _signed_area2d(t):
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _check_layout(mesh, n, padding, result):
    pos, tri_v, tri_l, n_loops = mesh
    uv = result.loop_uvs
    assert uv.shape == (n_loops, 2) and uv.dtype == np.float32
    assert np.isfinite(uv).all() and (uv >= 0).all() and (uv <= 1).all()
    tri = uv.astype(np.float64)[tri_l]

    # every polygon (triangles sharing loops) lies in one chart
    island = _islands(uv, tri_l)
    loop_island = np.full(n_loops, -1)
    for c in range(3):
        loop_island[tri_l[:, c]] = island
    assert (loop_island[tri_l] == island[:, None]).all()

    # the atlas fits the resolution: the UV box in texels
    assert (tri * n).max() <= n and (tri * n).min() >= 0

    # no texel centre inside triangles of two charts
    t_idx, pix = inside_pairs(tri, n, n)
    order = np.lexsort((island[t_idx], pix))
    p, c = pix[order], island[t_idx][order]
    assert not ((p[1:] == p[:-1]) & (c[1:] != c[:-1])).any()

    # consistent winding inside each chart (no folded triangles)
    area = _signed_area2d(tri)
    big = np.abs(area) > 1e-9
    for c in np.unique(island):
        s = np.sign(area[big & (island == c)])
        assert (s == s[0]).all()

    # texel density: UV area / 3D area close to texels_per_unit^2 / n^2
    p3 = pos[tri_v]
    area3 = 0.5 * np.linalg.norm(np.cross(p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0]), axis=1)
    ratio = np.abs(area[big]) * n * n / area3[big] / result.texels_per_unit**2
    assert (ratio > 0.5).all() and (ratio < 2.0).all()

    # padding: conservative footprints of different charts are more than `padding` apart
    label = np.full((n, n), -1)
    for c in np.unique(island):
        cov = rasterize(tri[island == c], n, n).coverage
        assert (label[cov] == -1).all()
        label[cov] = c
    for dy in range(-padding, padding + 1):
        for dx in range(-padding, padding + 1):
            a = label[max(0, dy) : n + min(0, dy), max(0, dx) : n + min(0, dx)]
            b = label[max(0, -dy) : n + min(0, -dy), max(0, -dx) : n + min(0, -dx)]
            assert not ((a >= 0) & (b >= 0) & (a != b)).any()

    # utilisation is the covered share of the image
    assert result.utilization == pytest.approx(np.abs(area).sum(), rel=1e-3)
    assert 0.1 < result.utilization < 1
    return island


# ---------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("n", [64, 128])
def test_cube(n):
    mesh = cube()
    result = unwrap(*mesh, n, 2)
    _check_layout(mesh, n, 2, result)
    assert result.warnings == []


def test_uv_sphere():
    mesh = uv_sphere()
    result = unwrap(*mesh, 256, 2)
    _check_layout(mesh, 256, 2, result)


def test_wavy_grid_polygons_are_repaired():
    mesh = wavy_grid()
    result = unwrap(*mesh, 512, 3)
    # xatlas splits some of these non-planar quads between charts: the repair path runs
    assert result.stats["conflict_loops_before"] > 0
    island = _check_layout(mesh, 512, 3, result)
    assert len(np.unique(island)) == result.charts
    assert result.stats["conflict_loops_after"] == 0


def test_ngons():
    mesh = hex_prism()
    result = unwrap(*mesh, 64, 2)
    _check_layout(mesh, 64, 2, result)


def test_degenerate_triangles_do_not_crash():
    # a unit quad, a quad whose first triangle is degenerate (collinear corners), and a
    # polygon that is degenerate as a whole
    pos = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [2, 0, 0],
            [2.5, 0, 0],
            [3, 0, 0],
            [2.5, 1, 0],
            [4, 0, 0],
            [5, 0, 0],
            [6, 0, 0],
        ],
        float,
    )
    mesh = _mesh(pos, [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10]])
    result = unwrap(*mesh, 64, 2)
    uv = result.loop_uvs
    assert np.isfinite(uv).all() and (uv >= 0).all() and (uv <= 1).all()
    assert any("degenerate" in w for w in result.warnings)
    # the collinear corner of the second quad sits half-way between its neighbours
    assert np.allclose(uv[5], 0.5 * (uv[4] + uv[6]), atol=1e-4)


def test_resolution_for_area():
    assert resolution_for_area(0.7, 100.0) == 100
    assert resolution_for_area(7.0, 64.0) == 204  # sqrt(10) * 64 = 202.4 -> 204
    assert resolution_for_area(0.0, 10.0) == 16
    assert resolution_for_area(1e6, 100.0) == 4096
    sizes = [resolution_for_area(a, 50.0) for a in np.geomspace(0.01, 1e4, 40)]
    assert all(s % 4 == 0 for s in sizes)
    assert sizes == sorted(sizes)
    dens = [resolution_for_area(2.0, t) for t in np.geomspace(1, 3000, 40)]
    assert dens == sorted(dens)
    with pytest.raises(InputError):
        resolution_for_area(-1.0, 10.0)
    with pytest.raises(InputError):
        resolution_for_area(1.0, 0.0)


def test_bad_input():
    pos, tv, tl, nl = cube()
    with pytest.raises(InputError):
        unwrap(pos, tv, tl, nl - 1, 64)
    with pytest.raises(InputError):
        unwrap(pos, tv[:, :2], tl, nl, 64)
    with pytest.raises(InputError):
        unwrap(pos, tv, tl, nl, 2)


def _fragments(n=600, size=0.02, seed=0):
    """A 4 m x 4 m quad plus ``n`` tiny disconnected quads (one chart each): many charts."""
    rng = np.random.default_rng(seed)
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    pos = [corners * 4.0] + [rng.uniform(0, 4, 3) + corners * size for _ in range(n)]
    pos = np.concatenate(pos)
    base = 4 * np.arange(n + 1)[:, None]
    tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return pos, tri


def test_many_small_charts_grow_the_lightmap_instead_of_failing():
    pos, tri = _fragments()
    loops = np.arange(tri.size).reshape(-1, 3)
    area = 16.0 + 600 * 0.02**2
    res = resolution_for_area(area, 32.0)
    with pytest.raises(InputError, match=f"could not pack the charts into {res} x {res}"):
        unwrap(pos, tri, loops, tri.size, res, padding=4)  # no growth allowed: the old error
    u = unwrap(pos, tri, loops, tri.size, res, padding=4, max_resolution=4096)
    assert u.charts == 601 and u.resolution > res and u.resolution % 4 == 0
    assert u.warnings == [
        f"601 charts do not fit {res} x {res} with their padding: lightmap grown to "
        f"{u.resolution} x {u.resolution}"
    ]
    # the texel density the area asked for is kept (not shrunk to squeeze the charts in)
    px = u.loop_uvs[loops] * u.resolution
    e1, e2 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
    texels = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    big = texels[0] + texels[601]  # the 4 m quad's two triangles
    assert big / 16.0 == pytest.approx(32.0**2, rel=0.25)
    # charts do not overlap: every texel centre is inside at most one triangle
    _assert_no_overlap(px)
    # growth stops at the cap: the error names the largest size tried
    with pytest.raises(InputError, match="into 64 x 64"):
        unwrap(pos, tri, loops, tri.size, 32, padding=4, max_resolution=64)


def _assert_no_overlap(px):
    """No texel centre inside triangles of two different quads (rows t and t + q share one)."""
    q = len(px) // 2
    owner = {}
    for i, t in enumerate(px):  # a plain reference: each triangle's bounding box of centres
        lo, hi = np.floor(t.min(0)).astype(int), np.ceil(t.max(0)).astype(int)
        ys, xs = np.mgrid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] + 0.5
        p = np.stack([xs.ravel(), ys.ravel()], 1)
        d = [np.cross(t[(k + 1) % 3] - t[k], p - t[k]) for k in range(3)]
        inside = ((d[0] > 0) & (d[1] > 0) & (d[2] > 0)) | ((d[0] < 0) & (d[1] < 0) & (d[2] < 0))
        for key in map(tuple, np.floor(p[inside]).astype(int)):
            assert owner.setdefault(key, i % q) == i % q, f"texel {key} in two charts"


def test_budget_density():
    from radiosity_baker.core.uv.unwrap import budget_density

    assert budget_density(30.0, 1e6, 32.0) == (32.0, float("inf"))  # a room keeps its 32
    # a 29,000 m^2 level: sqrt(0.7 * 1e6 / 29,000) = 4.91 texels/m
    t, cap = budget_density(29_000.0, 1e6, 32.0)
    assert t == pytest.approx(4.913, abs=1e-3) and cap == float("inf")
    assert 29_000.0 * t**2 / 0.7 == pytest.approx(1e6)
    assert budget_density(0.0, 1e6, 8.0)[0] == 8.0
    assert 0 < budget_density(1e4, -5.0, 32.0)[0] < 0.01  # overrides ate the budget
    with pytest.raises(InputError):
        budget_density(10.0, 1e6, 0.0)
    # water filling: a 4 km^2 ground skirt takes the cap (250k texels), the 19 buildings
    # share the 750k left: T = sqrt(0.7 * 750,000 / 22,000) = 4.885 (not the 0.41 texels/m
    # one density for all would give)
    areas = [4_183_409.0] + [22_000.0 / 19] * 19
    t, cap = budget_density(areas, 1e6, 32.0, cap=250_000.0)
    assert t == pytest.approx((0.7 * 750_000 / 22_000) ** 0.5) and cap == 250_000.0
    t, cap = budget_density(areas, 1e6, 32.0)
    assert t == pytest.approx((0.7e6 / sum(areas)) ** 0.5) and cap == float("inf")
    # one large object alone takes the whole budget: the cap only frees texels for others
    t, cap = budget_density([3600.0], 4e4, 32.0, cap=1e4)
    assert t == pytest.approx((0.7 * 4e4 / 3600.0) ** 0.5) and cap == pytest.approx(4e4)
    # the others saturate at the density asked for: the capped one takes what they leave
    t, cap = budget_density([1e5, 1.0], 1e6, 32.0, cap=2.5e5)
    assert t == 32.0 and cap == pytest.approx(1e6 - 1.0 * 32.0**2 / 0.7)


def test_the_unwrap_reports_its_progress_after_every_xatlas_call():
    # a mesh of many charts takes several packings (seconds each on a real level): the
    # fraction rises after each call, below 1, and the calls are all counted
    pos, tri = _fragments()
    loops = np.arange(tri.size).reshape(-1, 3)
    seen = []
    u = unwrap(pos, tri, loops, tri.size, resolution_for_area(16.0 + 600 * 0.02**2, 32.0),
               padding=4, max_resolution=4096, check=seen.append)
    assert len(seen) == u.stats["xatlas_calls"] >= 3
    assert np.all(np.diff(seen) > 0) and 0.0 < seen[0] and seen[-1] < 1.0


def test_the_fraction_moves_while_xatlas_works_and_stays_below_each_calls_mark(monkeypatch):
    # xatlas reports nothing during a call (seconds on a real level's mesh): the fraction
    # advances while the helper works, never past the mark the running call ends at
    from radiosity_baker.core.uv import xatlas_worker

    monkeypatch.setattr(xatlas_worker, "WAIT_TICK", 0.001)
    pos, tri = _fragments()
    loops = np.arange(tri.size).reshape(-1, 3)
    seen = []
    u = unwrap(pos, tri, loops, tri.size, resolution_for_area(16.0 + 600 * 0.02**2, 32.0),
               padding=4, max_resolution=4096, check=seen.append)
    marks = 1.0 - 0.5 ** np.arange(1, u.stats["xatlas_calls"] + 1)
    assert len(seen) > u.stats["xatlas_calls"]  # also between the calls' ends
    assert np.all(np.diff(seen) > 0) and seen[-1] < 1.0
    on_mark = np.isin(seen, marks)
    assert on_mark.sum() == u.stats["xatlas_calls"]
    # every in-between value lies below the next mark
    for value in np.asarray(seen)[~on_mark]:
        assert value < marks[np.searchsorted(marks, value)]
