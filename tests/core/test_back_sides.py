"""Back sides of reflecting triangles: which the bake adds (``core.sources.back_sides``).

Cycles' diffuse surfaces reflect on both sides, so which way a wall's normal points changes
nothing in its render. A roofless courtyard whose walls face outwards (a game level's brush
faces, a level exported inside out) is enclosed by back faces to the hidden test's short
horizontal rays, yet open to the sky: its back sides must reflect as the walls' fronts would.
"""

from __future__ import annotations

import numpy as np
import pytest
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.geometry.hidden import HIDDEN_REACH, hidden_samples
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.sources.back_sides import back_sides_in_use

from ..support.scenes import grid_uvs, quad_grid

W, H, GROUND = 3.0, 4.0, 60.0  # courtyard width and wall height, the ground around it


def _courtyard(outward: bool) -> Scene:
    o = np.zeros(3)
    X, Y, Z = np.array([W, 0, 0.0]), np.array([0, W, 0.0]), np.array([0, 0, H])
    # inward-facing walls (normals into the courtyard), as closed_cube's sides
    walls = [quad_grid(o, Z, X, 4), quad_grid(o + Y, X, Z, 4),
             quad_grid(o, Y, Z, 4), quad_grid(o + X, Z, Y, 4)]
    if outward:
        walls = [w[:, ::-1] for w in walls]
    floor = quad_grid(o, X, Y, 4)
    g = GROUND / 2
    ground = quad_grid([-g, -g, -0.01], [GROUND, 0, 0], [0, GROUND, 0], 2)
    faces = [floor, *walls, ground]
    counts = [len(f) for f in faces]
    return Scene(
        triangles=np.concatenate(faces),
        albedo=np.repeat([(0.5,) * 3, *[(0.8,) * 3] * 4, (0.3,) * 3], counts, axis=0),
        emission=np.zeros((sum(counts), 3)),
        object_index=np.repeat(np.arange(len(faces)), counts),
        uvs=np.concatenate([grid_uvs(4)] * 5 + [grid_uvs(2)]),
        objects=[ObjectInfo("floor", True, (16, 16))]
        + [ObjectInfo(f"wall{i}", False, (8, 8)) for i in range(4)]
        + [ObjectInfo("ground", False, (4, 4))],
        world_color=(1.0, 1.0, 1.0),
    )


def test_an_outward_courtyard_is_enclosed_to_the_hidden_test_but_its_back_sides_are_kept():
    scene = _courtyard(outward=True)
    valid = np.ones(len(scene.triangles), dtype=bool)
    walls = np.flatnonzero((scene.object_index >= 1) & (scene.object_index <= 4))
    tracer = make_tracer(scene.triangles)
    offset = 1e-6 * scene.diagonal
    back = scene.triangles[walls][:, ::-1]
    n = np.cross(back[:, 1] - back[:, 0], back[:, 2] - back[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # the cause: the inner faces' horizontal rays meet the other walls' backs within reach
    enclosed = hidden_samples(back.mean(axis=1) + offset * n, n, tracer, offset,
                              HIDDEN_REACH * scene.diagonal)
    assert enclosed.mean() > 0.5
    # yet they see the sky: every wall's back side is kept
    assert back_sides_in_use(scene, valid, walls, tracer, offset).all()


@pytest.mark.parametrize("solver, mean_tol, texel_tol", [("dense", 1e-3, 1e-3),
                                                     ("rays", 0.01, 0.08)])
def test_an_outward_courtyard_bakes_as_the_inward_one(solver, mean_tol, texel_tol):
    # the floor between the walls, lit by the sky and by the walls: the same whichever way
    # the walls face (measured: dense 0.003 %, texels 0.004 %; the ray transport's own
    # patterns differ: mean 0.06 %, texels at most 5.2 %). Before the back sides open to the
    # sky were kept, the outward floor came out 55 % (dense) and 28 % (rays) darker.
    s = preset("default", solver=solver)
    a = bake(_courtyard(outward=False), s).images[0]
    b = bake(_courtyard(outward=True), s).images[0]
    m = (a[..., 3] == 1) & (b[..., 3] == 1)
    la, lb = a[..., :3].mean(-1)[m], b[..., :3].mean(-1)[m]
    assert abs(lb.mean() / la.mean() - 1) < mean_tol
    assert np.abs(lb / la - 1).max() < texel_tol
