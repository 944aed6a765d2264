"""Small analytic scenes built in numpy for the core tests (no bpy)."""

from __future__ import annotations

import numpy as np
from radiosity_baker.core import Progress

from .hall import box_triangles


class RecordProgress(Progress):
    """A progress channel that keeps every ``(stage, fraction)`` it is told, in order."""

    def __init__(self):
        self.seen = []

    def update(self, stage, fraction):
        self.seen.append((stage, fraction))


def quad_grid(origin, u, v, n: int) -> np.ndarray:
    """Triangles of an n x n grid of quads spanning origin + [0,1]u + [0,1]v (normal u x v).

    Returns
    -------
    (2 n^2, 3, 3) float
    """
    origin, u, v = (np.asarray(a, float) for a in (origin, u, v))
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i = i.ravel()[:, None]
    j = j.ravel()[:, None]
    p00 = origin + (i / n) * u + (j / n) * v
    p10 = origin + ((i + 1) / n) * u + (j / n) * v
    p11 = origin + ((i + 1) / n) * u + ((j + 1) / n) * v
    p01 = origin + (i / n) * u + ((j + 1) / n) * v
    t1 = np.stack([p00, p10, p11], axis=1)
    t2 = np.stack([p00, p11, p01], axis=1)
    return np.concatenate([t1, t2])


def grid_uvs(n: int) -> np.ndarray:
    """Per-corner UVs of :func:`quad_grid` mapping the quad onto the whole [0, 1]^2.

    Texel centres then sample the face on a regular midpoint grid, so the texel mean is the
    midpoint-rule area mean (1e-4 accurate for the configuration factors used here).
    """
    t = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    return t[:, :, :2]


def closed_cube(n: int, size: float = 1.0) -> list[np.ndarray]:
    """Six inward-facing faces of a cube [0,size]^3, each an n x n quad grid."""
    s = float(size)
    o = np.zeros(3)
    X, Y, Z = np.eye(3) * s
    faces = [
        quad_grid(o, X, Y, n),  # z = 0 floor, normal +z
        quad_grid(o + Z, Y, X, n),  # z = s ceiling, normal -z
        quad_grid(o, Z, X, n),  # y = 0, normal +y
        quad_grid(o + Y, X, Z, n),  # y = s, normal -y
        quad_grid(o, Y, Z, n),  # x = 0, normal +x
        quad_grid(o + X, Z, Y, n),  # x = s, normal -x
    ]
    return faces


def _box_faces(lo, size, angle: float = 0.0):
    """Outward faces (quad grids of 2 x 2) of a box at ``lo`` of ``size``, turned by ``angle``
    (radians) about the vertical axis through its centre; with per-corner UVs in a 3 x 2
    cell layout."""
    t, uv = box_triangles(np.zeros(3), np.ones(3), 2)
    t = t * np.asarray(size, float)
    c = np.asarray(size, float) * np.array([0.5, 0.5, 0.0])
    ca, sa = np.cos(angle), np.sin(angle)
    R = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    t = (t - c) @ R.T + c + np.asarray(lo, float)
    return t, uv


def cornell_scene(res: int = 24, n: int = 4):
    """A Cornell box in numpy: a 2 m room (floor, ceiling, back, red left and green right
    walls; open front), a ceiling lamp 0.5 m wide facing down, and two blocks turned by
    +-17 degrees (non-axis-aligned normals, contacts with the floor).

    Returns a core ``Scene`` with analytic lightmap UVs (every object bakes at ``res``^2).
    """
    from radiosity_baker.core import ObjectInfo, Scene

    s = 2.0
    X, Y, Z = np.eye(3) * s
    o = np.zeros(3)
    parts = [
        ("Floor", quad_grid(o, X, Y, n), (0.73, 0.73, 0.73), 0.0),
        ("Ceiling", quad_grid(o + Z, Y, X, n), (0.73, 0.73, 0.73), 0.0),
        ("Back", quad_grid(o + Y, X, Z, n), (0.73, 0.73, 0.73), 0.0),
        ("Left", quad_grid(o, Y, Z, n), (0.63, 0.07, 0.05), 0.0),
        ("Right", quad_grid(o + X, Z, Y, n), (0.14, 0.45, 0.09), 0.0),
        ("Lamp", quad_grid([0.75, 0.75, s - 0.01], [0, 0.5, 0], [0.5, 0, 0], 1),
         (0.0, 0.0, 0.0), 15.0),
    ]
    uv = [quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)[:, :, :2]] * 5
    uv.append(quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1)[:, :, :2])
    tall, tall_uv = _box_faces([0.35, 0.9, 0.0], [0.6, 0.6, 1.2], np.radians(17))
    short, short_uv = _box_faces([1.1, 0.3, 0.0], [0.6, 0.6, 0.6], np.radians(-17))
    parts += [("Tall", tall, (0.73, 0.73, 0.73), 0.0), ("Short", short, (0.73, 0.73, 0.73), 0.0)]
    uv += [tall_uv, short_uv]
    tris = np.concatenate([p[1] for p in parts])
    counts = [len(p[1]) for p in parts]
    return Scene(
        triangles=tris,
        albedo=np.repeat([p[2] for p in parts], counts, axis=0),
        emission=np.repeat([[p[3]] * 3 for p in parts], counts, axis=0),
        object_index=np.repeat(np.arange(len(parts)), counts),
        uvs=np.concatenate(uv),
        objects=[ObjectInfo(p[0], p[0] != "Lamp", (res, res)) for p in parts],
    )


def large_bake_progress(scene, solver: str):
    """A draft bake of ``scene`` with the large path's ``solver``, its progress recorded and
    checked to rise to 1, and the progress layout it used, rebuilt (``core.pipeline.bake``'s two
    ``progress_model.hier_progress`` calls): ``(seen, layout)``, ``seen`` the
    ``(stage, fraction)`` pairs."""
    import pytest
    from radiosity_baker.core import preset
    from radiosity_baker.core.model import progress_model
    from radiosity_baker.core.model.progress import Remapped
    from radiosity_baker.core.pipeline import bake as bake_module

    rec = RecordProgress()
    res = bake_module.bake(scene, preset("draft", solver=solver), rec)
    fr = [f for _, f in rec.seen]
    assert np.all(np.diff(fr) >= 0) and fr[-1] == pytest.approx(1.0)
    layout = Remapped(Progress())
    m0 = res.report.patches - 3 * res.report.patches_refined  # before the refinement
    first = progress_model.hier_progress(layout, int(progress_model.REFINE_GROWTH * m0), scene,
                                       solver, refine=m0)
    progress_model.hier_progress(layout, res.report.patches, scene, solver, first=first)
    return rec.seen, layout


def sun_light(elevation: float, strength: float = 3.0):
    """A sun ``elevation`` (rad) above the horizon, shining towards +y."""
    from radiosity_baker.core import Lights
    from radiosity_baker.core.model.scene import SQUARE, SUN

    return Lights(
        kind=np.array([SUN]), position=np.zeros((1, 3)),
        direction=np.array([[0.0, np.cos(elevation), -np.sin(elevation)]]),
        axis_u=np.array([[1.0, 0, 0]]), axis_v=np.array([[0, 1.0, 0]]),
        color=np.full((1, 3), float(strength)), radius=np.array([0.0]),
        spot_size=np.array([0.5]), spot_blend=np.array([0.0]), shape=np.array([SQUARE]),
        size=np.ones((1, 2)), cast_shadow=np.array([True]), name=["Sun"],
    )


def floor_with_wall(lights=None, world=(0.0, 0.0, 0.0), wall_albedo=0.5, split=True):
    """A 4 x 4 m floor (albedo 0.5, baked, 20 x 20 texels, 4 texels/m) on which a 1 m wall
    of no thickness stands along y = 0 (not baked); the line y = 0 runs through the centres
    of texel row 8, as xatlas puts chart corners on texel centres and grid-built levels their
    walls with them. The floor is split along that line, or (``split=False``) one quad whose
    diagonal crosses it at texel (8, 8)."""
    from radiosity_baker.core import Lights, ObjectInfo, Scene

    def quad(a, b, c, d):
        return [np.array([a, b, c], dtype=np.float64), np.array([a, c, d], dtype=np.float64)]

    tris, uvs, obj = [], [], []
    for y0, y1 in ((-2.0, 0.0), (0.0, 2.0)) if split else ((-2.0, 2.0),):
        for t in quad((0, y0, 0), (4, y0, 0), (4, y1, 0), (0, y1, 0)):
            tris.append(t)
            uvs.append([[(0.5 + 4 * p[0]) / 20, (0.5 + 4 * (p[1] + 2)) / 20] for p in t])
            obj.append(0)
    for t in quad((0, 0, 0), (0, 0, 1), (4, 0, 1), (4, 0, 0)):
        tris.append(t)
        uvs.append(np.zeros((3, 2)))
        obj.append(1)
    n = len(tris)
    albedo = np.full((n, 3), 0.5)
    albedo[np.array(obj) == 1] = wall_albedo
    return Scene(
        triangles=np.array(tris), albedo=albedo, emission=np.zeros((n, 3)),
        object_index=np.array(obj), uvs=np.array(uvs, dtype=np.float64),
        objects=[ObjectInfo("Floor", True, (20, 20)), ObjectInfo("Wall", False, (8, 8))],
        world_color=np.asarray(world, dtype=np.float64),
        lights=lights if lights is not None else Lights.empty(),
    )
