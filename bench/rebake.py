"""Re-bakes from the geometry cache (issue 16): time and rays of a re-lit hall against its first
bake, and how far the re-lit images are from a fresh bake with the same light values.

Usage::

    .venv/bin/python bench/rebake.py [--triangles 30000] [--solver auto hierarchical]
        [--preset default] [--texels-per-meter T] [--out bench/out/rebake]

For each solver, the hall of ``tests/support/hall.py`` (about ``--triangles`` triangles, its fixed
lightmap resolutions, or every lightmap sized by its area at ``--texels-per-meter``) is
baked with a :class:`GeometryCache` (the first bake: every ray, and the terms kept), then
its light values are changed, the panels' emission from (8, 7.5, 7) to (4, 6, 9) and the
floor's albedo from 0.6 to (0.5, 0.4, 0.3) (darker: the hierarchical links stay fine
enough), and it is baked again with the cache (the re-bake) and without (a fresh bake of the
new values, the reference). Bakes run in this process one after the other; the time is the
``bake`` call's. The error is the re-bake's relative L1 difference from the fresh bake over
covered texels (the same rays: what differs is what the first bake chose for its light
values, the patch refinement, the adaptive fill's plan and the filtered texels).
Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

from radiosity_baker.core import preset  # noqa: E402
from radiosity_baker.core.pipeline.bake import bake  # noqa: E402
from radiosity_baker.core.pipeline.cache import GeometryCache  # noqa: E402
from radiosity_baker.tests.support.hall import hall  # noqa: E402

NEW_EMISSION = (4.0, 6.0, 9.0)
NEW_FLOOR_ALBEDO = (0.5, 0.4, 0.3)


def relight(scene):
    """The hall with the new light values (in place)."""
    panels = [i for i, o in enumerate(scene.objects) if o.name.startswith("Panel")]
    scene.emission[np.isin(scene.object_index, panels)] = NEW_EMISSION
    floor = [i for i, o in enumerate(scene.objects) if o.name == "Floor"]
    scene.albedo[np.isin(scene.object_index, floor)] = NEW_FLOOR_ALBEDO
    return scene


def timed(scene, settings, cache=None):
    t0 = time.perf_counter()
    result = bake(scene, settings, cache=cache)
    return result, time.perf_counter() - t0


def difference(a, b) -> tuple[float, float]:
    """Relative L1 over covered texels and relative difference of the totals, ``a`` from
    ``b``."""
    num = den = ta = tb = 0.0
    for oi, ib in b.images.items():
        cov = ib[..., 3] > 0
        xa, xb = a.images[oi][cov, :3].astype(np.float64), ib[cov, :3].astype(np.float64)
        num += np.abs(xa - xb).sum()
        den += np.abs(xb).sum()
        ta, tb = ta + xa.sum(), tb + xb.sum()
    return num / max(den, 1e-300), ta / max(tb, 1e-300) - 1.0


def run(triangles: int, solver: str, preset_name: str, tpm: float | None = None) -> dict:
    settings = preset(preset_name, solver=solver)
    cache = GeometryCache(max_bytes=16 * 1024**3)
    scene = hall(triangles, texels_per_meter=tpm)
    first, t_first = timed(scene, settings, cache)
    relit, t_relit = timed(relight(scene), settings, cache)
    fresh, t_fresh = timed(relight(hall(triangles, texels_per_meter=tpm)), settings)
    l1, total = difference(relit, fresh)
    return {
        "solver": solver, "triangles": int(len(scene.triangles)),
        "patches": int(first.report.patches), "texels_per_meter": tpm,
        "texels": int(sum((im[..., 3] > 0).sum() for im in first.images.values())),
        "path": "dense" if "links" not in first.report.rays else (
            "hierarchical" if first.report.hierarchy.get("nodes") else "rays"),
        "first_s": t_first, "rebake_s": t_relit, "fresh_s": t_fresh,
        "speedup": t_first / max(t_relit, 1e-9),
        "first_rays": int(first.report.rays["total"]),
        "rebake_rays": int(relit.report.rays["total"]),
        "hit": bool(relit.report.cache.get("hit")),
        "terms_mb": cache.get(first.report.cache["key"]).nbytes / 1e6,
        "l1": l1, "total": total,
    }


def write(rows, args) -> None:
    tpm = f" --texels-per-meter {args.texels_per_meter:g}" if args.texels_per_meter else ""
    cmd = ("`.venv/bin/python bench/rebake.py --triangles "
           f"{args.triangles} --solver {' '.join(args.solver)} --preset {args.preset}{tpm}`")
    lines = [
        f"Re-bakes from the geometry cache: the hall of about {args.triangles:,} triangles, "
        f"preset `{args.preset}`, panels' emission -> {NEW_EMISSION}, floor albedo -> "
        f"{NEW_FLOOR_ALBEDO}. Command: {cmd}",
        "",
        "| solver | path | triangles | patches | texels | first bake | re-bake | speed-up | rays "
        "(first / re-bake) | terms kept | re-bake vs fresh bake: texel L1, total |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['solver']} | {r['path']} | {r['triangles']:,} | {r['patches']:,} | "
            f"{r['texels']:,} | "
            f"{r['first_s']:.1f} s | {r['rebake_s']:.2f} s | {r['speedup']:.0f}x | "
            f"{r['first_rays'] / 1e6:.1f}M / {r['rebake_rays']} | {r['terms_mb']:.0f} MB | "
            f"{100 * r['l1']:.3f} %, {100 * r['total']:+.3f} % (fresh {r['fresh_s']:.1f} s) |")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump(rows, f, indent=1)
    print("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=30000)
    ap.add_argument("--solver", nargs="+", default=["auto", "hierarchical"])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--texels-per-meter", type=float, default=None)
    ap.add_argument("--out", default=os.path.join(HERE, "out", "rebake"))
    args = ap.parse_args(argv)
    rows = [run(args.triangles, s, args.preset, args.texels_per_meter) for s in args.solver]
    write(rows, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
