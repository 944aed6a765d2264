"""Accuracy against Cycles for every light type, the world, emissive meshes and the Cornell box.

Usage::

    .venv/bin/python bench/accuracy.py [--resolution 64] [--samples 1024] [--preset default]
        [--scenes light_point world ...] [--no-maps]

For each scene of ``sample_blends.make_samples.ACCURACY_SCENES`` it runs
:func:`cycles_compare.compare` (our add-on pipeline, then two Cycles bakes with seeds 1 and 2 on
the same ``Lightmap`` UVs; Cycles bakes are cached in bench/out/cycles_cache) and writes

* ``bench/out/accuracy.md``: one row per scene -- pooled noise-corrected relative RMSE over the
  non-emitting texels, Cycles' own relative noise (of the two-seed mean), the worst object, our
  bake time and Cycles' time per bake;
* ``bench/out/accuracy.json``: the full :func:`cycles_compare.compare` output per scene;
* ``bench/out/accuracy_maps/<scene>.npz`` (unless ``--no-maps``): per object our image and both
  Cycles bakes (``<name>__ours``, ``<name>__a``, ``<name>__b``, (h, w, 4) float32) and the world
  position of each texel centre (``<name>__pos``, (h, w, 3), NaN off the triangles), for looking
  at where the error is.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import bpy
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "sample_blends"))

from make_samples import ACCURACY_SCENES  # noqa: E402
from radiosity_baker.tests.support import cycles_compare  # noqa: E402

OUT = os.path.join(HERE, "out")
TARGET = 0.02

def texel_positions(obj, width: int, height: int, uv_layer: str = "Lightmap") -> np.ndarray:
    """World position of every texel centre of ``obj``'s lightmap (NaN where no triangle is).

    Texel (x, y) has its centre at UV ((x + 0.5) / width, (y + 0.5) / height), y = 0 the bottom
    row (Blender pixel order, as :func:`cycles_compare.image_array`); a centre inside a triangle
    in UV space gets the matching point of that triangle in world space.

    Returns
    -------
    (height, width, 3) float
    """
    mesh = obj.data
    mesh.calc_loop_triangles()
    loops = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    uv = np.empty(2 * len(mesh.loops), np.float32)
    mesh.uv_layers[uv_layer].uv.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2).astype(np.float64)
    loop_vert = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loop_vert)
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world, dtype=np.float64)
    co = co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    ys, xs = np.mgrid[0:height, 0:width]
    centres = np.stack([(xs + 0.5) / width, (ys + 0.5) / height], -1).reshape(-1, 2)
    pos = np.full((height * width, 3), np.nan)
    for tri in loops:  # few triangles in these scenes; vectorised over texels
        a, b, c = uv[tri]
        basis = np.array([b - a, c - a]).T
        if abs(np.linalg.det(basis)) < 1e-14:
            continue
        l1, l2 = np.linalg.solve(basis, (centres - a).T)
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1.0 + 1e-9)
        p = co[loop_vert[tri]]
        pos[inside] = p[0] + l1[inside, None] * (p[1] - p[0]) + l2[inside, None] * (p[2] - p[0])
    return pos.reshape(height, width, 3)


def save_maps(out: dict, path: str, masks: dict) -> None:
    """Our images (still in bpy.data after ``compare``), the cached Cycles bakes and the
    compared-texel masks, to ``path``."""
    with open(out["blend"], "rb") as f:
        scene_key = hashlib.sha256(f.read()).hexdigest()[:12] + "_"
    names = sorted(out["per_object"])
    ours = {}
    for name in names:
        img = bpy.data.objects[name].radiosity.image
        ours[name] = cycles_compare.image_array(img)
    res_of = {n: (a.shape[1], a.shape[0]) for n, a in ours.items()}
    arrays = {f"{n}__ours": a for n, a in ours.items()}
    arrays.update({f"{n}__mask": np.asarray(masks[n]) for n in names})
    arrays.update({f"{n}__pos": texel_positions(bpy.data.objects[n], *res_of[n]) for n in names})
    for tag, seed in (("a", 1), ("b", 2)):
        imgs, _ = cycles_compare.cached_cycles(names, out["cycles_samples"], seed, res_of,
                                               scene_key)
        arrays.update({f"{n}__{tag}": imgs[n] for n in names})
    np.savez_compressed(path, **arrays)


def table(results: dict, args) -> str:
    lines = [
        f"Relative RMSE against Cycles on our Lightmap UVs: {args.resolution} x {args.resolution} "
        f"texels per object, preset `{args.preset}`, Cycles 2 x {args.samples} samples "
        "(seeds 1, 2). Pooled over all covered texels except emitting ones and those our baker "
        "found enclosed by geometry, with Cycles' noise subtracted from the squared error "
        "(0 when the error is below what the noise resolves); \"upper bound\" is "
        "sqrt(err2 + 2 stderr) / RMS, \"Cycles noise\" the relative RMS noise of the two-seed "
        "mean. Target <= 2 %.",
        "",
        "| scene | ours: rel. RMSE | upper bound | Cycles noise | worst object (rel. RMSE) | "
        "our bake | Cycles per bake |",
        "|---|---:|---:|---:|---|---:|---:|",
    ]
    for stem, out in results.items():
        p = out["pooled"]
        scored = {k: v for k, v in out["per_object"].items() if v["n_texels"] > 0}
        worst = max(scored.items(), key=lambda kv: kv[1]["relative_rmse"])
        cyc = np.mean(out["cycles_seconds_per_bake"])
        flag = "" if p["relative_rmse"] <= TARGET else " **(> 2 %)**"
        upper = np.sqrt(max(p["err2"] + 2.0 * p["err2_stderr"], 0.0)) / p["ref_rms"]
        lines.append(
            f"| {stem} | {100 * p['relative_rmse']:.2f} %{flag} | {100 * upper:.2f} % | "
            f"{100 * p['ref_noise_relative']:.2f} % | {worst[0]} "
            f"({100 * worst[1]['relative_rmse']:.2f} %) | {out['ours_seconds']:.1f} s | "
            f"{cyc:.1f} s |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--scenes", nargs="*", default=list(ACCURACY_SCENES))
    ap.add_argument("--no-maps", action="store_true")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    maps_dir = os.path.join(args.out, "accuracy_maps")
    results = {}
    t0 = time.perf_counter()
    run(args, results, maps_dir, t0)
    print(table(results, args))
    return 0


def run(args, results: dict, maps_dir: str, t0: float) -> None:
    for stem in args.scenes:
        blend = os.path.join(ROOT, "sample_blends", f"{stem}.blend")
        out = cycles_compare.compare(blend, args.resolution, args.preset, args.samples)
        masks = out.pop("masks")
        out["blend"] = os.path.relpath(blend, ROOT)
        results[stem] = out
        p = out["pooled"]
        print(f"{stem:<16} rel RMSE {p['relative_rmse']:.4f}  noise {p['ref_noise_relative']:.4f}"
              f"  ours {out['ours_seconds']:.1f} s  Cycles {out['cycles_seconds_per_bake']} s"
              f"  [{time.perf_counter() - t0:.0f} s]", flush=True)
        for name, r in out["per_object"].items():
            if r["n_texels"] == 0:
                continue
            print(f"    {name:<12} {r['relative_rmse']:.4f} (noise {r['ref_noise_relative']:.4f},"
                  f" mean ratio {np.round(out['mean_ratio'][name], 4).tolist()})", flush=True)
        if not args.no_maps:
            os.makedirs(maps_dir, exist_ok=True)
            out_blend = dict(out, blend=blend)
            save_maps(out_blend, os.path.join(maps_dir, f"{stem}.npz"), masks)
        # write as we go: a partial run still leaves a table
        with open(os.path.join(args.out, "accuracy.json"), "w") as f:
            json.dump({"resolution": args.resolution, "samples": args.samples,
                       "preset": args.preset, "scenes": results}, f, indent=1, default=float)
        with open(os.path.join(args.out, "accuracy.md"), "w") as f:
            f.write(table(results, args))


if __name__ == "__main__":
    sys.exit(main())
