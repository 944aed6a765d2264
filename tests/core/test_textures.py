"""core/materials/textures.py: bilinear / closest lookups, wrap modes, triangle and patch means,
sRGB."""

import numpy as np
import pytest
from radiosity_baker.core.geometry.patches import make_patches
from radiosity_baker.core.materials.texel_filter import texel_mean
from radiosity_baker.core.materials.texture_box import box_mean, box_table
from radiosity_baker.core.materials.textures import (
    CLIP,
    CLOSEST,
    EXTEND,
    LINEAR,
    MIRROR,
    REPEAT,
    Textures,
    barycentric,
    patch_mean,
    sample,
    sample_image,
    srgb_to_linear,
    triangle_mean,
)


def _ramp(w=8, h=4):
    """Image whose texel (x, y) holds (x, y, x + 2 y): linear in the texel centre (x+.5, y+.5)."""
    x, y = np.meshgrid(np.arange(w), np.arange(h))  # [y, x]
    return np.stack([x, y, x + 2 * y], -1).astype(np.float32)


def _unit_square_textures(image, wrap=REPEAT, interp=LINEAR, scale=None, offset=None):
    """Two triangles covering the texture's unit square: (0,0),(1,0),(1,1) and (0,0),(1,1),(0,1)."""
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    return Textures([image], [0, 0], uv, [wrap], [interp], scale, offset)


def test_bilinear_is_exact_on_a_linear_ramp_between_texel_centres():
    img = _ramp()
    h, w = img.shape[:2]
    rng = np.random.default_rng(0)
    # points between the first and last texel centres: no wrap involved
    u = rng.uniform(0.5 / w, 1 - 0.5 / w, 1000)
    v = rng.uniform(0.5 / h, 1 - 0.5 / h, 1000)
    out = sample_image(img, np.stack([u, v], 1), REPEAT, LINEAR)
    x, y = u * w - 0.5, v * h - 0.5
    np.testing.assert_allclose(out, np.stack([x, y, x + 2 * y], 1), atol=1e-9)
    # texel centres give the texel values exactly, bottom row first
    c = sample_image(img, [[2.5 / w, 1.5 / h]], EXTEND, LINEAR)
    np.testing.assert_allclose(c, [[2, 1, 4]])


def test_wrap_modes_at_and_past_the_border():
    img = _ramp(4, 2)[..., :1]  # one channel: value = x
    w = 4
    u = np.array([0.0, 1.0 / 8, -1.0 / 8, 1.0 + 1.0 / 8, 1.0 - 1.0 / 8])
    uv = np.stack([u, np.full_like(u, 0.25)], 1)  # v on the centre of row 0
    rep = sample_image(img, uv, REPEAT, LINEAR)[:, 0]
    # u = 0 sits halfway between the last texel (3) and the first (0)
    np.testing.assert_allclose(rep, [1.5, 0.0, 3.0, 0.0, 3.0])
    ext = sample_image(img, uv, EXTEND, LINEAR)[:, 0]
    np.testing.assert_allclose(ext, [0.0, 0.0, 0.0, 3.0, 3.0])
    mir = sample_image(img, uv, MIRROR, LINEAR)[:, 0]
    np.testing.assert_allclose(mir, [0.0, 0.0, 0.0, 3.0, 3.0])
    # CLIP: black outside the square, and half a texel of fade to black inside the border
    clip = sample_image(img + 1, uv, CLIP, LINEAR)[:, 0]
    np.testing.assert_allclose(clip, [0.5, 1.0, 0.0, 0.0, 4.0])
    # repeat is periodic
    far = sample_image(img, uv + [3.0, -2.0], REPEAT, LINEAR)
    np.testing.assert_allclose(far, rep[:, None], atol=1e-9)
    assert w == img.shape[1]
    # mirror reflects the second copy
    m2 = sample_image(img, [[1.0 + 1.0 / 8 + 0.5, 0.25]], MIRROR, CLOSEST)  # u = 1.625
    np.testing.assert_allclose(m2, [[1.0]])  # x = floor(6.5) = 6 -> mirrored 8 - 1 - 6 = 1


def test_closest_takes_the_texel_under_the_point():
    img = _ramp()
    h, w = img.shape[:2]
    rng = np.random.default_rng(1)
    uv = rng.uniform(-2, 3, (500, 2))
    out = sample_image(img, uv, REPEAT, CLOSEST)
    x = np.floor(uv[:, 0] * w) % w
    y = np.floor(uv[:, 1] * h) % h
    np.testing.assert_array_equal(out, np.stack([x, y, x + 2 * y], 1))
    ext = sample_image(img, uv, EXTEND, CLOSEST)
    x = np.clip(np.floor(uv[:, 0] * w), 0, w - 1)
    y = np.clip(np.floor(uv[:, 1] * h), 0, h - 1)
    np.testing.assert_array_equal(ext, np.stack([x, y, x + 2 * y], 1))


def test_sample_interpolates_corner_uvs_and_applies_scale_offset_and_clamp():
    img = _ramp() / 16.0
    tex = _unit_square_textures(img, EXTEND, LINEAR)
    tex.tri_texture = np.array([0, -1])
    rng = np.random.default_rng(2)
    b = rng.dirichlet([1, 1, 1], 200)
    fallback = np.array([[9, 9, 9], [0.1, 0.2, 0.3]], float)
    out = sample(tex, np.zeros(200, int), b, fallback)
    uv = b @ tex.tri_uv[0]
    np.testing.assert_allclose(out, np.clip(sample_image(img, uv, EXTEND, LINEAR), 0, 1))
    np.testing.assert_allclose(sample(tex, [1, 1], b[:2], fallback), fallback[[1, 1]])
    # offset + scale * texture, clamped to [0, 1]
    tex2 = _unit_square_textures(
        np.full((2, 2, 3), 0.5, np.float32), scale=[[0.5, 2, 4]] * 2, offset=[[0.1, 0, 0]] * 2
    )
    np.testing.assert_allclose(sample(tex2, [0], [[1 / 3] * 3]), [[0.35, 1.0, 1.0]])


def _checker(n=8):
    x, y = np.meshgrid(np.arange(n), np.arange(n))
    return np.repeat(((x + y) % 2).astype(np.float32)[..., None], 3, axis=2)


@pytest.mark.parametrize("interp", [LINEAR, CLOSEST])
def test_triangle_mean_of_a_checker_is_one_half(interp):
    # whole squares (two triangles) and the texture repeated 3 times: both halves of each
    # square cover the checker's black and white equally
    tex = _unit_square_textures(_checker(8), REPEAT, interp)
    tex.tri_uv = tex.tri_uv * 3.0
    m = triangle_mean(tex)
    np.testing.assert_allclose(m, 0.5, atol=0.02)
    # the area-weighted mean of the two triangles is exactly the image mean
    assert abs(m.mean() - 0.5) < 0.01


def test_triangle_mean_reports_its_lookups_as_they_go():
    # (the texture means are most of a textured scene's read: truck_town 3.4 s of 4.2 s,
    # with no progress inside before)
    tex = _unit_square_textures(_checker(64), REPEAT, LINEAR)
    tex.tri_uv = tex.tri_uv * 40.0  # 2,560 texels along an edge: the largest grids
    many = Textures(tex.images, np.zeros(1000, int), np.repeat(tex.tri_uv, 500, axis=0),
                    [REPEAT], [LINEAR])  # the whole lookup budget, in chunks
    seen = []
    m = triangle_mean(many, threads=2, check=seen.append)
    assert len(seen) >= 4 and np.all(np.diff(seen) > 0) and seen[-1] == pytest.approx(1.0)
    np.testing.assert_array_equal(m, triangle_mean(many))


def test_more_maps_over_the_same_lookups_equal_their_own_means():
    # (the scene read takes the albedo's and the passed-on light's means in one pass)
    import dataclasses

    tex = _unit_square_textures(_checker(8), REPEAT, LINEAR)
    tex.tri_uv = tex.tri_uv * 3.0
    off2, scl2, fb2 = np.full((2, 3), 0.2), np.full((2, 3), 0.9), np.full((2, 3), 0.4)
    a, b = triangle_mean(tex, also=[(off2, scl2, fb2)])
    np.testing.assert_array_equal(a, triangle_mean(tex))
    np.testing.assert_array_equal(
        b, triangle_mean(dataclasses.replace(tex, tri_offset=off2, tri_scale=scl2), fallback=fb2))


def test_triangle_mean_of_a_linear_texture_is_its_centroid_value():
    """A linear image under bilinear lookup is linear in UV: the mean is its centroid value."""
    img = _ramp(16, 16) / 64.0
    rng = np.random.default_rng(3)
    uv = rng.uniform(0.5 / 16, 1 - 0.5 / 16, (30, 3, 2))  # stays inside the texel centres
    tex = Textures([img], np.zeros(30, int), uv, [EXTEND], [LINEAR])
    m = triangle_mean(tex)
    centroid = sample_image(img, uv.mean(axis=1), EXTEND, LINEAR)
    np.testing.assert_allclose(m, centroid, atol=1e-9)
    # untextured triangles take the fallback
    tex.tri_texture[:5] = -1
    fb = np.full((30, 3), 0.7)
    np.testing.assert_allclose(triangle_mean(tex, fallback=fb)[:5], 0.7)
    np.testing.assert_allclose(triangle_mean(tex, np.arange(5, 10)), centroid[5:10], atol=1e-9)


def test_patch_means_average_to_the_triangle_mean():
    tris = np.array([[[0, 0, 0], [2, 0, 0], [2, 2, 0]], [[0, 0, 0], [2, 2, 0], [0, 2, 0]]], float)
    tex = _unit_square_textures(_checker(2), REPEAT, CLOSEST)  # one colour per quadrant
    p = make_patches(tris, np.full((2, 3), 0.5), np.zeros((2, 3)), 0.5)
    corner_bary = barycentric(tris[p.tri], p.corners)
    np.testing.assert_allclose(np.einsum("mcb,mbx->mcx", corner_bary, tris[p.tri]), p.corners,
                               atol=1e-12)
    pm = patch_mean(tex, p.tri, corner_bary, max_steps=32)
    # patches are equal-area sub-triangles: their mean is the triangle mean
    for t in range(2):
        sel = p.tri == t
        assert abs(pm[sel].mean() - 0.5) < 0.01
    # but they resolve the pattern: patches inside one quadrant have its colour
    assert (pm < 0.01).any() and (pm > 0.99).any()


def test_texel_mean_averages_over_the_lightmap_texel():
    # the lightmap maps the square 1:1, one lightmap texel over a 4 x 4 block of the checker
    tex = _unit_square_textures(_checker(16), REPEAT, CLOSEST)
    lm = tex.tri_uv.copy()
    # u = b1 + b2, v = b2 in triangle 0: the centre (0.625, 0.375) of lightmap texel (2, 1)
    pts = np.array([[0.375, 0.25, 0.375]])
    point = sample(tex, [0], pts)
    avg = texel_mean(tex, [0], pts, lm[[0]], (4, 4), n=8)
    assert point[0, 0] in (0.0, 1.0)
    np.testing.assert_allclose(avg, 0.5, atol=1e-9)
    # with a lightmap finer than the texture it is the point sample
    inner = np.array([[0.4, 0.3, 0.3]])  # (0.6, 0.3): inside checker texel (9, 4)
    np.testing.assert_allclose(texel_mean(tex, [0], inner, lm[[0]], (1024, 1024), n=2),
                               sample(tex, [0], inner), atol=1e-9)


def test_srgb_eotf():
    c = np.array([0.0, 0.04045, 0.5, 1.0, 0.2])
    lin = srgb_to_linear(c)
    np.testing.assert_allclose(lin[[0, 3]], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(lin[1], 0.04045 / 12.92)
    np.testing.assert_allclose(lin[2], 0.21404114, rtol=1e-6)  # the textbook value
    np.testing.assert_allclose(lin[4], ((0.2 + 0.055) / 1.055) ** 2.4)


def test_bad_texture_index_is_refused():
    with pytest.raises(ValueError):
        Textures([np.zeros((2, 2, 3))], [1], np.zeros((1, 3, 2)), [REPEAT], [LINEAR])
    assert CLIP != EXTEND


def test_texel_mean_matches_a_monte_carlo_of_cycles_bake_jitter():
    """Independent reference: Cycles' bake jitter as plain Monte Carlo (each texel's samples
    uniform over the half-texel square around its centre; an 8-bit sRGB image interpolated as
    stored, then decoded), 4096 seeded samples per texel, against the stratified filter of
    :func:`texel_mean` on a fine non-square texture with UVs from -4.9 to 5.9."""
    rng = np.random.default_rng(7)
    h, w = 59, 80
    image = rng.integers(0, 256, (h, w, 3)).astype(np.float32) / 255.0  # sRGB-encoded
    uv = np.array([[[-4.9, -4.9], [5.9, -4.9], [5.9, 5.9]], [[-4.9, -4.9], [5.9, 5.9],
                                                          [-4.9, 5.9]]])
    tex = Textures([image], [0, 0], uv, [REPEAT], [LINEAR], srgb=[True])
    lm = np.array([[[0.05, 0.05], [0.95, 0.05], [0.95, 0.95]],
                   [[0.05, 0.05], [0.95, 0.95], [0.05, 0.95]]])
    res = 128  # about 6 texture pixels per lightmap texel
    # texel centres well inside triangle 0 (below its diagonal, away from its edges)
    cx, cy = np.meshgrid(np.arange(30, 90), np.arange(20, 40))
    cx, cy = cx[cx - cy > 4] + 0.5, cy[cx - cy > 4] + 0.5
    centres = np.stack([cx, cy], 1) / res

    def bary_of(p):  # in triangle 0: p = a + b1 (b - a) + b2 (c - a)
        a, b, c = lm[0]
        m = np.stack([b - a, c - a], 1)
        b12 = np.linalg.solve(m, (p - a).T).T
        return np.stack([1 - b12[:, 0] - b12[:, 1], b12[:, 0], b12[:, 1]], 1)

    ours = texel_mean(tex, np.zeros(len(centres), int), bary_of(centres),
                      np.repeat(lm[[0]], len(centres), 0), (res, res))
    k = 4096
    jit = (rng.random((len(centres), k, 2)) - 0.5) * 0.5 / res
    pts = (centres[:, None, :] + jit).reshape(-1, 2)
    tuv = bary_of(pts) @ uv[0]
    stored = sample_image(image, tuv, REPEAT, LINEAR)  # interpolated as stored
    ref = srgb_to_linear(stored).reshape(len(centres), k, 3).mean(axis=1)
    mc = np.sqrt(srgb_to_linear(stored).reshape(len(centres), k, 3).var(axis=1) / k)
    err = np.sqrt(((ours - ref) ** 2).mean()) / np.sqrt((ref**2).mean())
    # the reference's own noise is 1.0 % (relative RMS); measured 1.4 %
    assert err < 0.02, err
    assert np.abs(ours - ref).max() < 6 * mc.max() + 0.01
    # the texture varies a lot within a texel: a point sample or decoding before the
    # interpolation would be far off
    point = sample(tex, np.zeros(len(centres), int), bary_of(centres))
    assert np.sqrt(((point - ref) ** 2).mean()) / np.sqrt((ref**2).mean()) > 5 * err
    linear_first = Textures([srgb_to_linear(image)], [0, 0], uv, [REPEAT], [LINEAR])
    decoded = texel_mean(linear_first, np.zeros(len(centres), int), bary_of(centres),
                         np.repeat(lm[[0]], len(centres), 0), (res, res))
    assert np.sqrt(((decoded - ref) ** 2).mean()) / np.sqrt((ref**2).mean()) > 2 * err


@pytest.mark.parametrize("wrap, interp, srgb", [(REPEAT, LINEAR, True), (REPEAT, CLOSEST, False),
                                                (MIRROR, LINEAR, False)])
def test_box_mean_is_the_mean_of_the_lookups_over_the_box(wrap, interp, srgb):
    # independent reference: the midpoint rule over a 640 x 640 grid of plain lookups
    # (sample_image) in each box; boxes 20 to 80 pixels wide, anywhere, also past the image
    # (a box's edges cut the table's cells as if each were constant: up to 0.5 % on random
    # pixels; boxes that tile a texel share their edges, and the cuts cancel inside)
    rng = np.random.default_rng(11)
    image = rng.random((23, 37, 3)).astype(np.float32)
    h, w = image.shape[:2]
    centre = rng.uniform(-3.0, 4.0, (12, 2))
    half = rng.uniform(10.0, 40.0, (12, 2))
    table, shift = box_table(image, mirror=wrap == MIRROR, bilinear=interp == LINEAR,
                             decode=srgb_to_linear if srgb else None)
    ours = box_mean(table, shift, (w, h), centre, half)
    g = (np.arange(640) + 0.5) / 640 * 2 - 1
    gx, gy = np.meshgrid(g, g)
    for i in range(len(centre)):
        pts = centre[i] + np.c_[gx.ravel() * half[i, 0] / w, gy.ravel() * half[i, 1] / h]
        ref = sample_image(image, pts, wrap, interp, srgb).mean(axis=0)
        np.testing.assert_allclose(ours[i], ref, rtol=6e-3, atol=1e-4)


def test_texel_mean_integrates_a_texture_much_finer_than_the_texel(monkeypatch):
    """A ground of large lightmap texels under a fine repeated texture (truck_town's skirt: a
    4 m texel over grass pixels of 1.6 cm, ~250 pixels a texel): 8 x 8 point lookups a
    texel were 3.0 % off the texel's mean albedo, the whole error of that ground against
    Cycles; the boxed points are exact. Reference: 128 x 128 plain lookups a texel."""
    import radiosity_baker.core.materials.texel_filter as texel_filter
    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (64, 48, 3)).astype(np.float32) / 255.0
    uv = np.array([[[0, 0], [40, 0], [40, 40]], [[0, 0], [40, 40], [0, 40]]], float)
    tex = Textures([image], [0, 0], uv, [REPEAT], [LINEAR], srgb=[True])
    lm = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    res = 8  # 40 x 48 / 8 = 240 texture pixels across a lightmap texel
    cx, cy = np.meshgrid(np.arange(res), np.arange(res))
    keep = cx > cy  # texel centres inside triangle 0, off its diagonal
    centres = (np.stack([cx[keep], cy[keep]], 1) + 0.5) / res
    bary = np.stack([1 - centres[:, 0], centres[:, 0] - centres[:, 1], centres[:, 1]], 1)
    tri = np.zeros(len(centres), int)
    lms = np.repeat(lm[[0]], len(centres), 0)
    ours = texel_mean(tex, tri, bary, lms, (res, res))
    monkeypatch.setattr(texel_filter, "BOX_PIXELS", np.inf)  # plain lookups only
    ref = texel_mean(tex, tri, bary, lms, (res, res), n=128, budget=10**9)
    points = texel_mean(tex, tri, bary, lms, (res, res), n=8)

    def rel(a):
        return np.sqrt(((a - ref) ** 2).mean() / (ref ** 2).mean())

    assert rel(ours) < 0.002, rel(ours)
    assert rel(points) > 5 * rel(ours)
