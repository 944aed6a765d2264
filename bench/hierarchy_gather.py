"""The gather through the cluster cut against the dense gather: time and error.

Usage::

    .venv/bin/python bench/hierarchy_gather.py TRIANGLES POINTS [--reference]
        [--lattice SPACING] [--group EXTENT]
    .venv/bin/python bench/hierarchy_gather.py --tree TRIANGLES [--patches]

Builds the hall scene of about ``TRIANGLES`` triangles (``bench/hall.py``), patches of 1 m,
a radiosity field (the emitter panels 50x their emission, the rest their albedo) and
``POINTS`` random floor points (``--lattice``: a square block of them at that spacing, like
texels), then gathers their shadowed irradiance with
``core.gather.gather_irradiance`` (every patch) and ``core.hierarchy.cut_gather`` (the cut),
64 rays each (``--group``: the cut gather's far field once per group of points within cubes
of that edge). ``--reference`` adds a 1024-ray dense gather and prints both errors against it.

``--tree`` times ``build_tree`` alone on one patch per triangle of the hall scene (with
``--patches``, on the 1 m patches), and prints the peak resident memory.
"""

from __future__ import annotations

import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from hall import hall  # noqa: E402
from radiosity_baker.core import hierarchy  # noqa: E402
from radiosity_baker.core.gather import gather_irradiance  # noqa: E402
from radiosity_baker.core.patches import make_patches, triangle_areas_normals  # noqa: E402
from radiosity_baker.core.rays import make_tracer  # noqa: E402
from radiosity_baker.core.shaft import plane_groups  # noqa: E402


def tree_only(triangles: int, patches: bool) -> int:
    s = hall(triangles)
    tris = s.triangles
    if patches:
        p = make_patches(tris, s.albedo, s.emission, 1.0)
        _, tn = triangle_areas_normals(tris)
        corners, normals, area = p.corners, p.normal, p.area
        groups = plane_groups(tris, tn, s.object_index, 1e-6 * s.diagonal)[p.tri]
    else:
        cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        length = np.linalg.norm(cross, axis=1)
        corners, normals, area = tris, cross / length[:, None], 0.5 * length
        groups = plane_groups(tris, normals, s.object_index, 1e-6 * s.diagonal)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    tree = hierarchy.build_tree(corners, normals, area, groups)
    t = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{len(area)} patches, {len(np.unique(groups))} plane groups: build_tree {t:.2f} s, "
          f"{len(tree)} nodes; peak RSS {rss:.0f} MB (before the build {rss0:.0f} MB)")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[0] == "--tree":
        return tree_only(int(argv[1]), "--patches" in argv)
    triangles, count = int(argv[0]), int(argv[1])
    group = float(argv[argv.index("--group") + 1]) if "--group" in argv else 0.0
    s = hall(triangles)
    p = make_patches(s.triangles, s.albedo, s.emission, 1.0)
    _, tn = triangle_areas_normals(s.triangles)
    groups = plane_groups(s.triangles, tn, s.object_index, 1e-6 * s.diagonal)[p.tri]
    t0 = time.perf_counter()
    tree = hierarchy.build_tree(p.corners, p.normal, p.area, groups)
    t_tree = time.perf_counter() - t0
    src = 50.0 * p.emission + p.albedo
    tracer = make_tracer(s.triangles)
    offset = 3e-7 * s.diagonal
    rng = np.random.default_rng(3)
    side = s.triangles[s.object_index == 0].reshape(-1, 3).max(axis=0)[0]
    x = np.column_stack([rng.random(count) * side, rng.random(count) * side, np.zeros(count)])
    if "--lattice" in argv:  # a square block of texel-like points at this spacing
        h = float(argv[argv.index("--lattice") + 1])
        k = int(np.ceil(np.sqrt(count)))
        gx, gy = np.meshgrid(np.arange(k) * h, np.arange(k) * h)
        x = np.column_stack([side / 3 + gx.ravel(), side / 3 + gy.ravel(), np.zeros(k * k)])
        x = x[:count]
    n = np.tile([0.0, 0.0, 1.0], (count, 1))
    t0 = time.perf_counter()
    Hd, sd = gather_irradiance(x, n, p.corners, src, tracer, offset, 64, np.random.default_rng(1))
    t_dense = time.perf_counter() - t0
    t0 = time.perf_counter()
    Hc, sc = hierarchy.cut_gather(tree, p.corners, p.normal, p.area, src, x, n, tracer, offset,
                                  64, np.random.default_rng(1), group_extent=group)
    t_cut = time.perf_counter() - t0
    print(f"{len(s.triangles)} triangles, {len(p.area)} patches, {count} points: tree "
          f"{t_tree:.1f} s; dense {t_dense:.2f} s ({sd['rays']} rays); cut {t_cut:.2f} s "
          f"({sc['rays']} rays, {sc['entries'] / count:.0f} entries per point)")
    if "--reference" in argv:
        Href, _ = gather_irradiance(x, n, p.corners, src, tracer, offset, 1024,
                                    np.random.default_rng(2), refine_factor=1)
        ok = Href[:, 0] > 1e-3 * Href[:, 0].max()
        for name, H in (("dense", Hd), ("cut", Hc)):
            rel = np.abs(H[ok, 0] / Href[ok, 0] - 1)
            bias = H[ok, 0].sum() / Href[ok, 0].sum() - 1
            print(f"{name:>5} vs 1024 rays: mean {100 * rel.mean():.2f} %, "
                  f"p95 {100 * np.percentile(rel, 95):.2f} %, bias {100 * bias:+.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
