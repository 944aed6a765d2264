"""Atlas packing: inside, no overlaps, the gap holds, deterministic, compose and UV remap."""

from __future__ import annotations

import numpy as np
import pytest
from radiosity_baker.core.output import atlas


def _check(p, gap):
    W, H = p.size
    r = p.rects()
    assert (r[:, :2] >= 0).all()
    assert (r[:, 0] + r[:, 2] <= W).all() and (r[:, 1] + r[:, 3] <= H).all()
    for i in range(len(r)):
        for j in range(i + 1, len(r)):
            xi, yi, wi, hi = r[i]
            xj, yj, wj, hj = r[j]
            # separated by >= gap along x or along y
            apart_x = xi + wi + gap <= xj or xj + wj + gap <= xi
            apart_y = yi + hi + gap <= yj or yj + hj + gap <= yi
            assert apart_x or apart_y, (i, j, r[i], r[j])


CASES = [
    [[8, 8]] * 14,
    [[16, 16], [24, 24], [8, 8], [64, 32]],
    [[128, 128]],
    [[5, 40], [40, 5], [17, 17], [3, 3], [64, 1], [1, 64]],
    np.random.default_rng(0).integers(4, 90, (40, 2)).tolist(),
]


@pytest.mark.parametrize("sizes", CASES)
@pytest.mark.parametrize("rule", ["pow2", "mult4"])
@pytest.mark.parametrize("gap", [0, 2, 4])
def test_inside_no_overlap_gap(sizes, rule, gap):
    p = atlas.pack(sizes, gap=gap, rule=rule)
    _check(p, gap)
    W, H = p.size
    if rule == "pow2":
        assert W & (W - 1) == 0 and H & (H - 1) == 0
    else:
        assert W % 4 == 0 and H % 4 == 0
    assert np.array_equal(p.sizes, np.asarray(sizes))
    assert W * H >= int(np.prod(np.asarray(sizes), axis=1).sum())


def test_small_cases_are_tight():
    # 14 lightmaps of 8 x 8 with 4-texel gaps: 12 x 12 cells, 2016 texels -> 32 x 64 = 2048
    p = atlas.pack([[8, 8]] * 14, gap=4)
    assert p.size == (32, 64)
    assert atlas.pack([[128, 128]], gap=4).size == (128, 128)
    assert atlas.pack([[16, 16]] * 4, gap=0).size == (32, 32)
    p = atlas.pack([[16, 16]] * 4, gap=4, rule="mult4")
    assert p.size[0] * p.size[1] <= 36 * 36


def test_deterministic():
    sizes = CASES[-1]
    a, b = atlas.pack(sizes), atlas.pack([list(s) for s in sizes])
    assert a.size == b.size and np.array_equal(a.offsets, b.offsets)


def test_errors():
    with pytest.raises(ValueError, match="nothing"):
        atlas.pack([])
    with pytest.raises(ValueError, match="at least 1"):
        atlas.pack([[0, 4]])
    with pytest.raises(ValueError, match="do not fit"):
        atlas.pack([[300, 300]] * 4, max_size=512)
    with pytest.raises(ValueError, match="rule"):
        atlas.pack([[4, 4]], rule="odd")


def test_compose_equals_images_at_offsets():
    rng = np.random.default_rng(2)
    sizes = [[16, 8], [8, 16], [12, 12], [4, 4]]
    images = [rng.random((h, w, 4)).astype(np.float32) + 1 for w, h in sizes]
    p = atlas.pack(sizes, gap=2)
    out = atlas.compose(images, p)
    covered = np.zeros(out.shape[:2], bool)
    for img, (x, y), (w, h) in zip(images, p.offsets, p.sizes, strict=True):
        assert np.array_equal(out[y:y + h, x:x + w], img)
        covered[y:y + h, x:x + w] = True
    assert (out[~covered] == 0).all()
    with pytest.raises(ValueError, match="packed as"):
        atlas.compose([images[1], images[0], images[2], images[3]], p)


def test_remap_texel_centres_to_texel_centres():
    p = atlas.pack([[16, 8], [8, 16]], gap=4)
    W, H = p.size
    for (x0, y0), (w, h) in zip(p.offsets, p.sizes, strict=True):
        i, j = np.meshgrid(np.arange(w), np.arange(h), indexing="xy")
        uv = np.stack([(i + 0.5) / w, (j + 0.5) / h], -1).reshape(-1, 2)
        out = atlas.remap_uvs(uv, (x0, y0), (w, h), (W, H)).astype(np.float64)
        expect = np.stack([(x0 + i + 0.5) / W, (y0 + j + 0.5) / H], -1).reshape(-1, 2)
        assert np.abs(out - expect).max() < 1e-6
