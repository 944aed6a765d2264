"""The scale benchmark's generated hall family (tests/support/hall.py)."""

from __future__ import annotations

import numpy as np
import pytest
from radiosity_baker.core.geometry.patches import triangle_areas_normals

from ..support import hall


@pytest.mark.parametrize("n", [1000, 10000, 120000])
def test_hall_has_about_the_requested_triangles_and_valid_uvs(n):
    s = hall.hall(n)
    assert 0.8 * n <= len(s.triangles) <= 1.3 * n
    assert ((s.uvs >= 0) & (s.uvs <= 1)).all()
    assert (s.emission > 0).any() and len(s.objects) == s.object_index.max() + 1
    area, _ = triangle_areas_normals(s.triangles)
    assert (area > 0).all()


def test_hall_boxes_face_outwards_and_the_room_inwards():
    s = hall.hall(1000)
    _, normal = triangle_areas_normals(s.triangles)
    centre = s.triangles.mean(axis=1)
    names = [o.name for o in s.objects]
    for oi, name in enumerate(names):
        sel = s.object_index == oi
        if name.startswith("Box"):
            mid = centre[sel].mean(axis=0)
            assert (np.einsum("ij,ij->i", centre[sel] - mid, normal[sel]) > 0).all()
        elif name == "Floor":
            assert (normal[sel, 2] > 0.99).all()
        elif name == "Ceiling" or name.startswith("Panel"):
            assert (normal[sel, 2] < -0.99).all()


def test_hall_is_deterministic():
    a, b = hall.hall(3000), hall.hall(3000)
    assert np.array_equal(a.triangles, b.triangles) and np.array_equal(a.albedo, b.albedo)
