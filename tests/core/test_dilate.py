"""Dilation: one ring per iteration, masked texels untouched, means of filled neighbours."""

import numpy as np
import pytest
from radiosity_baker.core.model.errors import InputError
from radiosity_baker.core.texels.dilate import dilate


def _chebyshev_to_mask(mask):
    """Chebyshev distance of every texel to the mask (brute force)."""
    ys, xs = np.nonzero(mask)
    gy, gx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    d = np.maximum(np.abs(gy[..., None] - ys), np.abs(gx[..., None] - xs))
    return d.min(axis=-1)


def test_one_ring_per_iteration():
    rng = np.random.default_rng(0)
    mask = np.zeros((30, 40), bool)
    mask[10:14, 12:20] = True
    mask[22, 30] = True
    image = np.where(mask[..., None], rng.random((30, 40, 3)), np.nan)
    dist = _chebyshev_to_mask(mask)
    for k in range(4):
        out = dilate(image, mask, k)
        filled = np.isfinite(out).all(axis=-1)
        assert np.array_equal(filled, dist <= k)


def test_masked_texels_never_change():
    rng = np.random.default_rng(1)
    image = rng.random((25, 25, 4))
    mask = rng.random((25, 25)) < 0.2
    out = dilate(image, mask, 5)
    assert np.array_equal(out[mask], image[mask])


def test_constant_image_stays_constant():
    mask = np.zeros((16, 16), bool)
    mask[5:9, 3:6] = True
    image = np.zeros((16, 16, 3))
    image[mask] = [0.25, 2.0, 7.0]
    out = dilate(image, mask, 20)
    assert np.allclose(out, [0.25, 2.0, 7.0])


def test_fill_is_the_mean_of_filled_neighbours():
    image = np.zeros((5, 7, 1))
    mask = np.zeros((5, 7), bool)
    image[2, 2], image[2, 4] = 1.0, 3.0
    mask[2, 2] = mask[2, 4] = True
    out = dilate(image, mask, 1)
    assert out[2, 3, 0] == pytest.approx(2.0)  # neighbours 1 and 3
    assert out[1, 1, 0] == pytest.approx(1.0)  # only the texel at (2, 2)
    assert out[1, 3, 0] == pytest.approx(2.0)


def test_unreached_texels_keep_input_and_2d_images():
    image = np.full((9, 9), -1.0)
    mask = np.zeros((9, 9), bool)
    mask[0, 0] = True
    image[0, 0] = 5.0
    out = dilate(image, mask, 2)
    assert out.shape == (9, 9)
    assert (out[:3, :3] == 5.0).all()
    assert (out[3:, :] == -1.0).all() and (out[:, 3:] == -1.0).all()
    assert np.array_equal(dilate(image, mask, 0), image)


def test_bad_input():
    with pytest.raises(InputError):
        dilate(np.zeros((4, 4, 3)), np.zeros((4, 5), bool), 1)
    with pytest.raises(InputError):
        dilate(np.zeros((4, 4, 3)), np.zeros((4, 4), bool), -1)
