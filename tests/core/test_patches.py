"""Patch subdivision: exact partition of each triangle, and point location."""

import numpy as np
from radiosity_baker.core.geometry.patches import (
    make_patches,
    subdivision_steps,
    triangle_areas_normals,
)


def test_patches_partition_each_triangle_exactly():
    rng = np.random.default_rng(0)
    tris = rng.random((20, 3, 3))
    p = make_patches(tris, np.full((20, 3), 0.5), np.zeros((20, 3)), 0.1)
    area, normal = triangle_areas_normals(tris)
    np.testing.assert_allclose(np.bincount(p.tri, p.area, minlength=20), area, rtol=1e-12)
    np.testing.assert_allclose(p.normal, normal[p.tri], atol=1e-12)
    # every patch keeps its parent's winding
    _, pn = triangle_areas_normals(p.corners)
    assert (np.einsum("ij,ij->i", pn, normal[p.tri]) > 0.999).all()
    assert len(p) == int((p.k**2).sum()) == p.offset[-1]


def test_slivers_are_split_along_their_length():
    sliver = np.array([[[0, 0, 0], [1, 0, 0], [0, 1e-4, 0]]], float)
    k = subdivision_steps(sliver, 0.1)
    assert k[0] >= 7  # 1 / (1.5 * 0.1)


def test_invalid_triangles_get_no_patches():
    tris = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]]], float)
    p = make_patches(tris, np.zeros((2, 3)), np.zeros((2, 3)), 0.5, valid=np.array([True, False]))
    assert p.k[1] == 0 and (p.tri == 0).all()
