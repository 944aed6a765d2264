"""Texel sampling: coverage against analytic areas, one sample per texel, barycentrics."""

import numpy as np
import pytest
from radiosity_baker.core.model.errors import InputError
from radiosity_baker.core.texels.raster import inside_pairs, rasterize


def _area(tri):
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    return 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])


def _perimeter(tri):
    return sum(np.linalg.norm(tri[(i + 1) % 3] - tri[i]) for i in range(3))


def _centres(s):
    return (s.xy + 0.5) / [s.width, s.height]


def test_big_triangle_inside_count_matches_area():
    w, h = 128, 96
    tri = np.array([[0.05, 0.1], [0.93, 0.22], [0.41, 0.87]])
    s = rasterize(tri[None], w, h)
    px = tri * [w, h]
    exact = _area(px)
    # lattice points inside a convex region: area within about half the perimeter
    assert abs(s.inside.sum() - exact) <= 0.5 * _perimeter(px) + 1
    # conservative coverage adds at most a band of ~1 texel around the edges
    assert s.inside.sum() <= len(s.pixel) <= exact + np.sqrt(2) * _perimeter(px) + 4


def test_one_sample_per_texel_and_coverage():
    rng = np.random.default_rng(1)
    uvs = rng.random((200, 1, 2)) + rng.normal(0, 0.03, (200, 3, 2))
    s = rasterize(np.clip(uvs, 0, 1), 64, 64)
    assert len(np.unique(s.pixel)) == len(s.pixel)
    assert s.coverage.sum() == len(s.pixel)
    assert s.coverage.reshape(-1)[s.pixel].all()
    assert np.allclose(s.bary.sum(axis=1), 1.0)
    assert (s.bary >= 0).all()


def test_barycentrics_reproduce_texel_centres():
    rng = np.random.default_rng(2)
    uvs = rng.random((50, 3, 2))
    s = rasterize(uvs, 40, 30)
    point = np.einsum("sk,skd->sd", s.bary, uvs[s.tri])
    assert s.inside.any()
    assert np.allclose(point[s.inside], _centres(s)[s.inside], atol=1e-12)


def test_centres_on_pixel_aligned_edges_go_where_blender_puts_them():
    # xatlas puts chart corners on texel centres: a chart of two triangles spanning texel
    # centres 2.5 .. 6.5 in x and y, split along the row y = 4.5. Blender's bake rasteriser
    # tests texel (x, y) at (x + 0.501, y + 0.502) (render/intern/zbuf.cc), so the centres on
    # the lower and left edges are inside, those on the upper and right edges are not, and
    # the row on the split goes to the triangle above it
    w = h = 10
    below = [[2.5, 2.5], [6.5, 2.5], [6.5, 4.5]], [[2.5, 2.5], [6.5, 4.5], [2.5, 4.5]]
    above = [[2.5, 4.5], [6.5, 4.5], [6.5, 6.5]], [[2.5, 4.5], [6.5, 6.5], [2.5, 6.5]]
    uvs = np.array([*below, *above]) / w
    s = rasterize(uvs, w, h)
    inside = s.xy[s.inside]
    assert sorted(map(tuple, inside)) == [(x, y) for x in range(2, 6) for y in range(2, 6)]
    row = s.inside & (s.xy[:, 1] == 4)
    assert set(s.tri[row]) <= {2, 3} and row.sum() == 4
    # and the sample is the texel's centre, on that triangle's edge
    point = np.einsum("sk,skd->sd", s.bary, uvs[s.tri]) * w
    np.testing.assert_allclose(point[row], s.xy[row] + 0.5, atol=1e-12)


def test_subtexel_triangle_gets_exactly_one_sample():
    w = h = 32
    # 0.2 texel wide, away from the texel centre (centre of texel (9, 12) is (9.5, 12.5))
    tri = np.array([[9.1, 12.1], [9.3, 12.1], [9.2, 12.3]]) / [w, h]
    s = rasterize(tri[None], w, h)
    assert len(s.pixel) == 1
    assert s.xy.tolist() == [[9, 12]]
    assert not s.inside[0]
    # the sample is the point of the triangle nearest to the texel centre: compare with a
    # dense sampling of the triangle
    point = (s.bary @ tri)[0] * [w, h]
    a, b = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    keep = a + b <= 1
    px = tri * [w, h]
    dense = px[0] + a[keep, None] * (px[1] - px[0]) + b[keep, None] * (px[2] - px[0])
    nearest = np.linalg.norm(dense - [9.5, 12.5], axis=1).min()
    assert np.linalg.norm(point - [9.5, 12.5]) == pytest.approx(nearest, abs=1e-3)
    assert (s.bary >= 0).all()


def test_straddling_small_triangle_covers_both_texels():
    w = h = 16
    tri = np.array([[4.9, 7.2], [5.1, 7.2], [5.0, 7.4]]) / [w, h]
    s = rasterize(tri[None], w, h)
    assert sorted(s.xy[:, 0].tolist()) == [4, 5]
    assert (s.xy[:, 1] == 7).all()


def test_closest_point_is_on_the_triangle_and_nearest():
    w = h = 8
    # texel (3, 3), centre (3.5, 3.5); two slivers inside the texel, the second nearer
    far = np.array([[3.05, 3.05], [3.15, 3.05], [3.1, 3.1]])
    near = np.array([[3.4, 3.05], [3.45, 3.05], [3.42, 3.2]])
    s = rasterize(np.stack([far, near]) / [w, h], w, h)
    assert len(s.pixel) == 1 and s.tri[0] == 1


def test_inside_sample_wins_over_nearer_overlap():
    w = h = 8
    big = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])  # contains the centre of texel (1, 1)
    sliver = np.array([[1.52, 1.45], [1.6, 1.45], [1.56, 1.49]])  # 0.02 texel from that centre
    s = rasterize(np.stack([sliver, big]) / [w, h], w, h)
    i = np.flatnonzero(s.pixel == 1 * w + 1)[0]
    assert s.tri[i] == 1 and s.inside[i]


def test_shared_edge_texels_counted_once():
    w, h = 37, 23
    quad = np.array([[0.1, 0.1], [0.9, 0.13], [0.85, 0.9], [0.12, 0.8]])
    tris = np.stack([quad[[0, 1, 2]], quad[[0, 2, 3]]])
    s = rasterize(tris, w, h)
    tri, pix = inside_pairs(tris, w, h)
    # every centre inside the quad is sampled exactly once, as an inside sample
    assert set(s.pixel[s.inside].tolist()) == set(pix.tolist())
    assert len(s.pixel) == len(np.unique(s.pixel))


def test_bottom_row_is_v_zero():
    w, h = 10, 20
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.04]]])  # v < 1/20: bottom texel row only
    s = rasterize(tri, w, h)
    assert (s.xy[:, 1] == 0).all()
    assert s.coverage[0].any() and not s.coverage[1:].any()


def test_chunking_does_not_change_the_result():
    rng = np.random.default_rng(3)
    uvs = rng.random((30, 1, 2)) + rng.normal(0, 0.1, (30, 3, 2))
    a = rasterize(uvs, 50, 50)
    b = rasterize(uvs, 50, 50, chunk=97)
    assert np.array_equal(a.pixel, b.pixel) and np.array_equal(a.tri, b.tri)
    assert np.allclose(a.bary, b.bary)


def test_overlaps_are_reported_by_inside_pairs():
    w = h = 20
    tri = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]])
    tri_idx, pix = inside_pairs(np.stack([tri, tri]), w, h)
    assert (np.bincount(tri_idx) == np.bincount(tri_idx)[0]).all()
    assert len(pix) == 2 * len(np.unique(pix))


def test_degenerate_and_nan_rows():
    w = h = 16
    line = np.array([[0.2, 0.2], [0.6, 0.6], [0.4, 0.4]])  # zero area, diagonal
    nan = np.full((3, 2), np.nan)
    s = rasterize(np.stack([line, nan]), w, h)
    assert (s.tri == 0).all() and not s.inside.any()
    # the segment from (3.2, 3.2) to (9.6, 9.6) crosses the diagonal texels 3..9
    diag = s.xy[s.xy[:, 0] == s.xy[:, 1]][:, 0]
    assert set(range(3, 10)) <= set(diag.tolist())


def test_bad_input():
    with pytest.raises(InputError):
        rasterize(np.zeros((4, 2, 2)), 8, 8)
    with pytest.raises(InputError):
        rasterize(np.zeros((1, 3, 2)), 0, 8)


def test_ties_are_deterministic():
    w = h = 16
    tri = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]])
    s = rasterize(np.stack([tri, tri, tri]), w, h)
    assert (s.tri == 0).all()
