"""A generated scene family for the scale benchmark: a hall of boxes under emissive panels.

``hall(triangles)`` builds a core :class:`Scene` (no bpy) with about that many triangles: a
square floor with a grid of boxes standing on it, closed by walls and a ceiling with a grid of
emissive panels. The count is reached by the number of boxes and by subdividing every box face
into an ``n x n`` quad grid. Every box, the floor, the walls and the ceiling is its own object
with analytic lightmap UVs (each face of a box gets one cell of a 3 x 2 layout), so the bake
needs no unwrapper. Deterministic: the same count gives the same scene.
"""

from __future__ import annotations

import numpy as np
from radiosity_baker.core import ObjectInfo, Scene

# (origin, u, v) of the six faces of the unit cube, outward normals (u x v points out)
_FACES = [
    ((0, 0, 0), (0, 1, 0), (1, 0, 0)),  # bottom, -z
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),  # top, +z
    ((0, 0, 0), (1, 0, 0), (0, 0, 1)),  # -y
    ((0, 1, 0), (0, 0, 1), (1, 0, 0)),  # +y
    ((0, 0, 0), (0, 0, 1), (0, 1, 0)),  # -x
    ((1, 0, 0), (0, 1, 0), (0, 0, 1)),  # +x
]


def _grid(origin, u, v, n):
    """Triangles (2 n^2, 3, 3) of an n x n quad grid and their unit-square coordinates."""
    origin, u, v = (np.asarray(a, float) for a in (origin, u, v))
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel()[:, None], j.ravel()[:, None]
    st = [np.hstack([(i + a) / n, (j + b) / n]) for a, b in ((0, 0), (1, 0), (1, 1), (0, 1))]
    p = [origin + s[:, :1] * u + s[:, 1:] * v for s in st]
    tris = np.concatenate([np.stack([p[0], p[1], p[2]], 1), np.stack([p[0], p[2], p[3]], 1)])
    uv = np.concatenate([np.stack([st[0], st[1], st[2]], 1), np.stack([st[0], st[2], st[3]], 1)])
    return tris, uv


def box_triangles(lo, size, n):
    """Outward box faces: triangles and per-corner lightmap UVs in a 3 x 2 cell layout."""
    tris, uvs = [], []
    for f, (o, u, v) in enumerate(_FACES):
        t, st = _grid(o, u, v, n)
        tris.append(np.asarray(lo) + t * np.asarray(size))
        cell = np.array([f % 3, f // 3], float)
        uvs.append((cell + 0.08 + 0.84 * st) / np.array([3.0, 2.0]))
    return np.concatenate(tris), np.concatenate(uvs)


def hall(triangles: int, box_resolution: int = 16, room_resolution: int = 128,
         panels: int | None = None, texels_per_meter: float | None = None) -> Scene:
    """A hall of about ``triangles`` triangles (see the module docstring).

    ``panels``: a ``panels x panels`` grid of emissive panels spread evenly over the ceiling
    instead of one over every other box row (the same boxes: an emitter-count sweep at fixed
    geometry). ``texels_per_meter``: size every lightmap by its object's area
    (``core.uv.unwrap.resolution_for_area``, as the add-on does) instead of the fixed resolutions.
    """
    # boxes per side k and face subdivision n with 12 n^2 k^2 ~ triangles (n <= 8 keeps the
    # boxes many rather than finely diced)
    n = int(np.clip(np.round(np.sqrt(triangles / 12.0) / 8.0), 1, 8))
    k = max(1, int(np.round(np.sqrt(triangles / (12.0 * n * n)))))
    side = 2.0 * k  # boxes 1 m wide on a 2 m pitch
    height = 3.0
    objs, albedo, emission = [], [], []

    def add(name, tris, uv, rho, le, res, bake=True):
        objs.append((name, tris, uv, res, bake))
        albedo.append(np.tile(rho, (len(tris), 1)))
        emission.append(np.tile(le, (len(tris), 1)))

    floor, fuv = _grid((0, 0, 0), (side, 0, 0), (0, side, 0), 4)
    add("Floor", floor, 0.02 + 0.96 * fuv, (0.6, 0.6, 0.6), (0, 0, 0), room_resolution)
    ceiling, cuv = _grid((0, 0, height), (0, side, 0), (side, 0, 0), 4)  # faces down
    add("Ceiling", ceiling, 0.02 + 0.96 * cuv, (0.7, 0.7, 0.7), (0, 0, 0), room_resolution)
    for w, (o, u, v) in enumerate([((0, 0, 0), (side, 0, 0), (0, 0, height)),
                                   ((0, side, 0), (0, 0, height), (side, 0, 0)),
                                   ((0, 0, 0), (0, 0, height), (0, side, 0)),
                                   ((side, 0, 0), (0, side, 0), (0, 0, height))]):
        t, st = _grid(o, u, v, 4)
        add(f"Wall{w}", t, 0.02 + 0.96 * st, (0.5, 0.45, 0.4), (0, 0, 0), room_resolution // 2)
    rng = np.random.default_rng(7)
    for a in range(k):
        for b in range(k):
            h = 0.5 + 1.5 * rng.random()
            t, uv = box_triangles((2.0 * a + 0.5, 2.0 * b + 0.5, 0.0), (1.0, 1.0, h), n)
            rho = 0.3 + 0.6 * rng.random(3)
            add(f"Box_{a}_{b}", t, uv, rho, (0, 0, 0), box_resolution)
    # emissive panels 1 cm below the ceiling over every other box row, facing down
    if panels is None:
        at = [(2.0 * a + 0.75, 2.0 * b + 0.75) for a in range(0, k, 2) for b in range(0, k, 2)]
    else:
        c = (np.arange(panels) + 0.5) * side / panels - 0.25
        at = [(x, y) for x in c for y in c]
    for x, y in at:
        t, st = _grid((x, y, height - 0.01), (0, 0.5, 0), (0.5, 0, 0), 1)
        add(f"Panel_{x:.2f}_{y:.2f}", t, st, (0.0, 0.0, 0.0), (8.0, 7.5, 7.0), 4, bake=False)
    if texels_per_meter is not None:
        from radiosity_baker.core.geometry.patches import triangle_areas_normals
        from radiosity_baker.core.uv.unwrap import resolution_for_area

        objs = [(o[0], o[1], o[2], resolution_for_area(
            triangle_areas_normals(o[1])[0].sum(), texels_per_meter, minimum=8), o[4])
            if o[4] else o for o in objs]
    tris = np.concatenate([o[1] for o in objs])
    counts = [len(o[1]) for o in objs]
    return Scene(
        triangles=tris,
        albedo=np.concatenate(albedo),
        emission=np.concatenate(emission),
        object_index=np.repeat(np.arange(len(objs)), counts),
        uvs=np.concatenate([o[2] for o in objs]),
        objects=[ObjectInfo(o[0], o[4], (o[3], o[3])) for o in objs],
    )
