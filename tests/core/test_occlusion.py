"""Ambient occlusion (core.texels.occlusion) against a closed form, and its progress."""

import numpy as np
import pytest
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.model.progress import Progress
from radiosity_baker.core.pipeline.bake import bake

from ..support.scenes import grid_uvs, quad_grid


def _floor_under_ceiling(h: float, half: float, res: int):
    """A 1 x 1 floor (baked) under a wide ceiling at height ``h`` facing down."""
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    c = 0.5 - half
    ceiling = quad_grid([c, c, h], [0, 2 * half, 0], [2 * half, 0, 0], 2)
    tris = np.concatenate([floor, ceiling])
    n = len(floor)
    return Scene(
        triangles=tris, albedo=np.full((len(tris), 3), 0.5),
        emission=np.concatenate([np.zeros((n, 3)), np.ones((len(ceiling), 3))]),
        object_index=np.repeat([0, 1], [n, len(ceiling)]),
        uvs=np.concatenate([grid_uvs(2), grid_uvs(2)]),
        objects=[ObjectInfo("floor", True, (res, res)), ObjectInfo("ceiling", False, (res, res))],
    )


@pytest.mark.parametrize("distance", [0.25, 0.5, 1.0])
def test_ao_under_a_wide_plane_is_h_over_d_squared(distance):
    """A point at height h under an (effectively infinite) plane: a cosine ray meets it nearer
    than D where cos > h / D, so the open share is (h / D)^2 (nothing nearer than h: 1)."""
    h = 0.2
    scene = _floor_under_ceiling(h, half=20.0, res=8)
    ao = bake(scene, preset("draft", ambient_occlusion=True, ao_distance=distance)).ao[0]
    cov = ao[..., 3] == 1
    expected = min(1.0, (h / distance) ** 2)
    np.testing.assert_allclose(ao[cov, 0], expected, atol=0.01)
    assert np.allclose(ao[cov, 0], ao[cov, 1]) and np.allclose(ao[cov, 0], ao[cov, 2])


def test_ao_reports_progress_while_it_casts():
    class Count(Progress):
        def __init__(self):
            self.calls = []

        def update(self, stage, fraction):
            self.calls.append((stage, fraction))

    counts = {}
    for ao in (False, True):
        p = Count()
        scene = _floor_under_ceiling(0.2, half=20.0, res=48)
        bake(scene, preset("draft", ambient_occlusion=ao, ao_distance=0.5), p)
        texels = [f for s, f in p.calls if s == "texels"]
        assert all(b >= a for a, b in zip(texels, texels[1:], strict=False))  # never back
        counts[ao] = len(texels)
    # the occlusion reports as each of a texel's nine points is done (13 -> 31 measured)
    assert counts[True] >= counts[False] + 9
