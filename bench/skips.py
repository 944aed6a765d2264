"""What each skip saves: bake time and error against Cycles with the skip on and off.

Usage::

    .venv/bin/python bench/skips.py [--resolution 64] [--samples 1024] [--out bench/out/skips]

For each scene and each variant (every skip on; one skip turned off) the bake runs through the
add-on pipeline in this process (timed from the pipeline call, after one warm-up bake so
imports are paid once), and its error is the noise-corrected relative RMSE against two cached
Cycles bakes on the same UVs (``cycles_compare.compare``). The counters of work skipped come
from ``report["skipped"]``. A last row bakes the Cornell box with only its two blocks
included: the walls still occlude and reflect but get no texels.

Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import bpy
from radiosity_baker.addon import pipeline  # noqa: E402
from radiosity_baker.tests.support import cycles_compare  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SCENES = ("cornell_box", "light_point", "light_spot", "light_sun", "light_area")
VARIANTS = {
    "all skips": {},
    "no shaft culling": {"shaft_culling": False},
    "no interpolation (every texel gathered)": {"interpolate_tolerance": 0.0},
}
_ORIGINAL = pipeline.settings_from_props


def _with(overrides):
    def settings(props):
        return dataclasses.replace(_ORIGINAL(props), **overrides)

    return settings


def run(blend, resolution, samples, overrides):
    pipeline.settings_from_props = _with(overrides)
    try:
        out = cycles_compare.compare(blend, resolution, "default", samples)
    finally:
        pipeline.settings_from_props = _ORIGINAL
    rep = out["report"]
    return {
        "seconds": out["ours_seconds"],
        "error": out["pooled"]["relative_rmse"],
        "rays": rep["rays"]["total"],
    }


def excluded(blend, resolution):
    """Cornell box, all objects vs the two blocks only: time and texels."""
    rows = {}
    for label, only in (("all objects baked", None), ("only the 2 blocks baked", True)):
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blend))
        if not hasattr(bpy.types.Scene, "radiosity"):
            import radiosity_baker

            radiosity_baker.register()
        scene = bpy.context.scene
        scene.radiosity.resolution_mode = "FIXED"
        scene.radiosity.resolution = resolution
        if only:
            for ob in scene.objects:
                if ob.type == "MESH":
                    ob.radiosity.include = "block" in ob.name.lower()
        t0 = time.perf_counter()
        result, images, report = pipeline.bake_scene(scene, bpy.context.evaluated_depsgraph_get())
        rows[label] = {
            "seconds": time.perf_counter() - t0,
            "objects": len(images),
            "rays": report["rays"]["total"],
        }
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--out", default=os.path.join(HERE, "out", "skips"))
    args = ap.parse_args(argv)
    blends = {s: os.path.join(ROOT, "sample_blends", s + ".blend") for s in args.scenes}
    run(blends[args.scenes[0]], args.resolution, args.samples, {})  # warm-up
    results = {}
    for name, blend in blends.items():
        results[name] = {}
        for label, overrides in VARIANTS.items():
            results[name][label] = run(blend, args.resolution, args.samples, overrides)
            r = results[name][label]
            print(f"{name:<12} {label:<42} {r['seconds']:6.2f} s  {100 * r['error']:5.2f} %  "
                  f"{r['rays']:>9} rays", flush=True)
    # the counters of one bake with everything on
    pipeline.settings_from_props = _ORIGINAL
    counters = {}
    for name, blend in blends.items():
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blend))
        scene = bpy.context.scene
        scene.radiosity.resolution_mode = "FIXED"
        scene.radiosity.resolution = args.resolution
        _, _, report = pipeline.bake_scene(scene, bpy.context.evaluated_depsgraph_get())
        counters[name] = {"skipped": report["skipped"], "texels": report["texels"],
                          "solver": report["solver"]}
    excl = excluded(blends.get("cornell_box", os.path.join(ROOT, "sample_blends",
                                                           "cornell_box.blend")), args.resolution)
    lines = [
        f"Skips on and off, {args.resolution} x {args.resolution} per object, default preset; "
        f"error against 2 x {args.samples}-sample Cycles (noise-corrected); time of the "
        "pipeline call in one process. Command: `.venv/bin/python bench/skips.py`.",
        "",
        "| scene | variant | time (s) | error | rays |",
        "|---|---|---:|---:|---:|",
    ]
    for name, rows in results.items():
        for label, r in rows.items():
            lines.append(f"| {name} | {label} | {r['seconds']:.2f} | {100 * r['error']:.2f} % | "
                         f"{r['rays']:,} |")
    lines += ["", "| Cornell box | time (s) | lightmaps | rays |", "|---|---:|---:|---:|"]
    for label, r in excl.items():
        lines.append(f"| {label} | {r['seconds']:.2f} | {r['objects']} | {r['rays']:,} |")
    lines += ["", "Work skipped in one bake with everything on (`report.json` `skipped`):", ""]
    for name, c in counters.items():
        lines.append(f"- {name}: " + ", ".join(f"{k} {v:,}" for k, v in c["skipped"].items())
                     + f"; texels interpolated {c['texels'].get('interpolated', 0):,}, gathered "
                     f"{c['texels'].get('evaluated', 0):,}; solver iterations "
                     f"{c['solver'].get('iterations')}")
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump({"variants": results, "excluded": excl, "counters": counters}, f, indent=1,
                  default=float)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
