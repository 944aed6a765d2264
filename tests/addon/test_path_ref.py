"""bench/path_ref.py, the second reference, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from radiosity_baker.core.model.scene import ObjectInfo, Scene

from ..support.scenes import closed_cube, grid_uvs, quad_grid, sun_light
from .conftest import REPO, load_script

path_ref = load_script("path_ref", REPO / "bench" / "path_ref.py")


def _scene(faces, albedo, emission, res=16, **kw):
    n = len(faces[0])
    k = len(faces)
    return Scene(
        triangles=np.concatenate(faces),
        albedo=np.repeat(np.asarray(albedo, float), n, axis=0),
        emission=np.repeat(np.asarray(emission, float), n, axis=0),
        object_index=np.repeat(np.arange(k), n),
        uvs=np.concatenate([grid_uvs(int(round(np.sqrt(n / 2))))] * k),
        objects=[ObjectInfo(f"face{i}", True, (res, res)) for i in range(k)], **kw)


def test_furnace():
    # a closed box emitting L_e = 1 with albedo 0.5 everywhere: L = L_e / (1 - rho) = 2
    # (texels off the edges: next to one, the emitters' area samples are heavy-tailed)
    scene = _scene(closed_cube(2), [[0.5] * 3] * 6, [[1.0] * 3] * 6)
    pt = path_ref.PathTracer(scene, seed=1)
    for obj, y, x in [(0, 8, 8), (3, 6, 9)]:
        value, _ = pt.texel(obj, y, x, points=4, paths=256)
        assert value == pytest.approx(2.0, rel=0.015)


def _corner_factor(a, b, h):
    """Point under the corner of a parallel a x b rectangle at height h (closed form)."""
    x, y = a / h, b / h
    return (x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
            + y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))) / (2 * math.pi)


def test_parallel_square_emitter():
    # the receiver's centre under a 1 x 1 emitter 1 above: L = rho L_e F, F four corner
    # factors of a 0.5 x 0.5 rectangle; the emitter is black, so nothing bounces back
    receiver = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    emitter = quad_grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    scene = _scene([receiver, emitter], [[0.5] * 3, [0.0] * 3], [[0.0] * 3, [2.0] * 3], res=64)
    value, _ = path_ref.PathTracer(scene, seed=2).texel(0, 31, 31, points=4, paths=64)
    f = 4 * _corner_factor(0.5, 0.5, 1.0)
    assert value == pytest.approx(0.5 * 2.0 * f, rel=0.01)


def test_sun_and_world():
    # a floor alone under a sun 50 degrees up and a uniform world: L = rho (S sin 50 + pi W) / pi
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    el = math.radians(50.0)
    lights = sun_light(el, 3.0)
    scene = _scene([floor], [[0.6] * 3], [[0.0] * 3], lights=lights,
                   world_color=np.array([0.2, 0.3, 0.4]))
    value, _ = path_ref.PathTracer(scene).texel(0, 5, 9, points=2, paths=64)
    assert value == pytest.approx(0.6 * (3.0 * math.sin(el) + math.pi * 0.3) / math.pi,
                                  rel=1e-6)
