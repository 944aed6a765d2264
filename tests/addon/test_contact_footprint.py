"""The final gather's footprint filter at a contact (``core.texels.footprint.indirect_footprint``).

A ramp meets a wall along the centre line of a row of the wall's texels (zdm2's ramps meet
its walls so), under a white sky: the row's footprint lies half over the ramp, lit, half
under it, dark, and Cycles' jittered samples average the two. The reference is
``bench/path_ref.py``'s path tracer at the same texels (the same jitter, folded into the
triangle).
"""

from __future__ import annotations

import numpy as np
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake

from ..support.scenes import quad_grid
from .conftest import REPO, load_script

path_ref = load_script("path_ref", REPO / "bench" / "path_ref.py")

RES = 16
ROW = 9  # the contact runs through this row's texel centres
TEXELS = (3, 7, 11)  # the columns compared with the path tracer


def _facing(tris: np.ndarray, axis: int) -> np.ndarray:
    n = np.cross(tris[0, 1] - tris[0, 0], tris[0, 2] - tris[0, 0])
    return tris if n[axis] > 0 else tris[:, ::-1]


def _ramp_scene() -> Scene:
    zc = (ROW + 0.5) / RES
    wall = _facing(quad_grid([0, 0, 0], [1, 0, 0], [0, 0, 1], 1), 1)  # y = 0, facing +y
    wall_uv = wall[:, :, [0, 2]]  # (x, z): texel rows run along z
    ramp = _facing(quad_grid([-2, 0, zc], [5, 0, 0], [0, 1.5, -0.75], 1), 2)
    ground = _facing(quad_grid([-10, -10, -0.001], [20, 0, 0], [0, 20, 0], 1), 2)
    unit = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2]
    faces = [wall, ramp, ground]
    counts = [len(f) for f in faces]
    return Scene(
        triangles=np.concatenate(faces),
        albedo=np.repeat([(0.8,) * 3, (0.5,) * 3, (0.3,) * 3], counts, axis=0),
        emission=np.zeros((sum(counts), 3)),
        object_index=np.repeat(np.arange(3), counts),
        uvs=np.concatenate([wall_uv, unit, unit]),
        objects=[ObjectInfo("wall", True, (RES, RES)), ObjectInfo("ramp", False, (4, 4)),
                 ObjectInfo("ground", False, (4, 4))],
        world_color=(1.0, 1.0, 1.0),
    )


def test_a_contact_row_takes_its_footprints_gathered_light():
    scene = _ramp_scene()
    result = bake(scene, preset("default", solver="rays"))
    lum = result.images[0][..., :3].mean(axis=-1)
    assert result.report.texels["indirect_footprint"] > 0
    pt = path_ref.PathTracer(scene, seed=1)

    def ratio(row):
        ref = [pt.texel(0, row, x, points=8, paths=256, bounces=20)[0] for x in TEXELS]
        return float(lum[row, list(TEXELS)].mean() / np.mean(ref))

    # measured: the contact row 1.106 (its centres alone, before the filter: 1.890; the
    # nine-point rule puts five of its points on the lit side of a step through the centre),
    # the row above 0.998
    assert abs(ratio(ROW) - 1) < 0.15
    assert abs(ratio(ROW + 1) - 1) < 0.03
