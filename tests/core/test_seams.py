"""Seam stitching: both sides of a smooth UV seam read the same value after stitching."""

import numpy as np
from radiosity_baker.core.texels.dilate import dilate
from radiosity_baker.core.texels.raster import rasterize
from radiosity_baker.core.texels.seams import seam_bilinear, seam_edges, stitch


def _split_square():
    """A unit square of two triangles, each in its own chart (diagonal = seam), one rotated."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    tris = np.array([[p[0], p[1], p[2]], [p[0], p[2], p[3]]])
    uv1 = np.array([[0.05, 0.05], [0.45, 0.05], [0.45, 0.45]])
    # second chart elsewhere, rotated by 90 degrees
    uv2 = np.array([[0.95, 0.55], [0.55, 0.95], [0.95, 0.95]])
    return tris, np.stack([uv1, uv2])


def _field(x):
    return np.stack([1 + x[:, 0] + 2 * x[:, 1] ** 2, np.sin(3 * x[:, 0]) + 2, x[:, 1] + 1], 1)


def test_seam_edges_finds_the_diagonal_in_matching_order():
    tris, uvs = _split_square()
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    ua, ub = seam_edges(tris, uvs, n, 1e-9, 0.99)
    assert len(ua) == 1
    # endpoint 0 on both sides is the same 3D corner (0,0,0) or (1,1,0)
    ends_a = {tuple(np.round(ua[0, 0], 6)), tuple(np.round(ua[0, 1], 6))}
    assert ends_a == {(0.05, 0.05), (0.45, 0.45)}
    corner_of = {(0.05, 0.05): 0, (0.45, 0.45): 2, (0.95, 0.55): 0, (0.55, 0.95): 2}
    assert corner_of[tuple(np.round(ua[0, 0], 6))] == corner_of[tuple(np.round(ub[0, 0], 6))]
    # a crease (folded square) is not a seam to stitch
    folded = tris.copy()
    folded[1, 2] = [0, 1, 1]
    nf = np.cross(folded[:, 1] - folded[:, 0], folded[:, 2] - folded[:, 0])
    nf /= np.linalg.norm(nf, axis=1, keepdims=True)
    assert len(seam_edges(folded, uvs, nf, 1e-9, 0.99)[0]) == 0


def _baked_square(W, H, side_scale=(1.0, 1.0)):
    """The split square's lightmap: :func:`_field` at its texels, each side's texels scaled
    by ``side_scale``, dilated into the padding; its texel samples and seams."""
    tris, uvs = _split_square()
    smp = rasterize(uvs, W, H)
    pts = np.einsum("sb,sbx->sx", smp.bary, tris[smp.tri])
    img = np.zeros((H * W, 3))
    img[smp.pixel] = _field(pts) * np.asarray(side_scale)[smp.tri][:, None]
    img = dilate(img.reshape(H, W, 3), smp.coverage, 4)
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    ua, ub = seam_edges(tris, uvs, n, 1e-9, 0.99)
    return img, smp, ua, ub


def test_stitching_removes_the_mismatch_and_changes_little_else():
    W = H = 32
    img, smp, ua, ub = _baked_square(W, H)
    out, st = stitch(img, smp.coverage, ua, ub)
    assert st["mismatch_after"] < 0.05 * st["mismatch_before"]
    # the stitched lookups along the seam match the true field well
    s = np.linspace(0.05, 0.95, 50)
    pa = ua[0, 0] + s[:, None] * (ua[0, 1] - ua[0, 0])
    ia, wa = seam_bilinear(pa, W, H)
    look = (out.reshape(-1, 3)[ia] * wa[..., None]).sum(axis=1)
    t3 = s if np.allclose(ua[0, 0], [0.05, 0.05]) else 1.0 - s  # 3D position along the diagonal
    truth = _field(np.c_[t3, t3, np.zeros_like(s)])
    assert np.abs(look - truth).max() < 0.1
    # only the texels under the seam's bilinear taps move, and only a little
    changed = np.abs(out - img).max(axis=2) > 0
    assert changed.sum() <= st["texels"]
    assert np.abs(out - img).max() < 0.03 * (img.max() - img.min())


def test_material_boundaries_are_not_stitched():
    tris, uvs = _split_square()
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    assert len(seam_edges(tris, uvs, n, 1e-9, 0.99, group=np.array([0, 1]))[0]) == 0
    assert len(seam_edges(tris, uvs, n, 1e-9, 0.99, group=np.array([3, 3]))[0]) == 1


def test_a_seam_the_light_jumps_across_is_left_alone():
    # each side's texels fold into their own side: where a shadow finer than a texel runs
    # along the seam the two sides differ by that much, and a stitch would move them by it
    img, smp, ua, ub = _baked_square(32, 32, (1.0, 0.3))  # side b in a shadow: 70 % darker
    out, st = stitch(img, smp.coverage, ua, ub)
    assert st["jumps"] > 0 and st["constraints"] == 0
    assert np.array_equal(out, img)
    # a step under SEAM_JUMP is stitched as before
    img, smp, ua, ub = _baked_square(32, 32, (1.0, 0.9))
    out, st = stitch(img, smp.coverage, ua, ub)
    assert st["jumps"] == 0 and st["mismatch_after"] < 0.05 * st["mismatch_before"]
