"""The glTF export seen by an engine: three.js (viewer/, headless Chromium) against Cycles
rendering the same camera with each material's lightmap times its albedo.

    .venv/bin/python bench/gltf_view.py [--size 256] [--out bench/out/gltf_view] [--docs]

For the Cornell box, its textured variant (``tests/support/engine_view.textured_cornell``)
and the corpus' ``truck_town_sun`` (``make real-scenes``; the defaults' sizing, the camera
pointed at its meshes by ``engine_view.frame_meshes``): bakes with ``--gltf --mode
irradiance`` (``--resolution 64`` for the Cornell boxes), renders the .glb's camera in
three.js (as loaded, and with ``?diffuse=1``: no specular lobe, which three.js takes from the
diffuse term) and the output .blend's camera in Cycles, and writes ``gltf_view.md`` /
``.json`` (mean relative difference over the lit interior pixels, as
``tests/addon/test_gltf.py`` measures it) and the frames as PNG; ``--docs`` copies the
Cornell frames to ``docs/gltf_<scene>_threejs.png`` / ``_cycles.png`` for the README.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import bpy
import radiosity_baker
from radiosity_baker.addon import cli
from radiosity_baker.tests.support import engine_view

ROOT = Path(__file__).resolve().parents[1]

CORNELL = str(ROOT / "sample_blends" / "cornell_box.blend")
REAL = {p.stem: p for p in sorted((ROOT / "bench" / "real_scenes").glob("*.blend"))}


def run(scene: str, out: Path, size: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    src, sizing, height = CORNELL, ["--resolution", "64"], size
    if scene == "textured":
        src = str(out / "textured.blend")
        engine_view.textured_cornell(CORNELL, src)
    elif scene in REAL:
        # a corpus scene (make real-scenes), with the defaults' sizing, the camera on its
        # meshes
        height = size * 3 // 4
        bpy.ops.wm.open_mainfile(filepath=str(REAL[scene]))
        engine_view.frame_meshes(size, height)
        src, sizing = str(out / f"{scene}.blend"), []
        bpy.ops.wm.save_as_mainfile(filepath=src)
    t0 = time.perf_counter()
    rc = cli.main(["bake", src, "--out", str(out), "--gltf", "--mode", "irradiance", *sizing,
                   "-q"])
    if rc != 0:
        raise SystemExit(f"{scene}: bake failed ({rc})")
    bake_s = time.perf_counter() - t0
    stem = Path(src).stem
    glb = out / stem / f"{stem}.glb"
    three = out / f"{scene}_threejs.png"
    t0 = time.perf_counter()
    stats = engine_view.render_three(str(glb), str(three), size, height)
    three_s = time.perf_counter() - t0
    engine_view.render_three(str(glb), str(out / f"{scene}_threejs_diffuse.png"), size, height,
                             "diffuse=1")
    bpy.ops.wm.open_mainfile(filepath=str(out / stem / f"{stem}.blend"))
    ref, ids = engine_view.cycles_lightmap_frame(str(out), size, height, samples=64)
    engine_view.write_png_srgb(ref, str(out / f"{scene}_cycles.png"))
    got = engine_view.compare_frames(engine_view.read_png_linear(str(three)), ref, ids)
    plain = engine_view.compare_frames(
        engine_view.read_png_linear(str(out / f"{scene}_threejs_diffuse.png")), ref, ids)
    return {"scene": scene, "glb_bytes": glb.stat().st_size, "bake_seconds": bake_s,
            "threejs_seconds": three_s, "viewer": stats, **got,
            "diffuse_only": {k: plain[k] for k in ("mean_relative", "mean_ratio")}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "gltf_view"))
    ap.add_argument("--docs", action="store_true")
    ap.add_argument("--scenes", nargs="+", default=["cornell", "textured", "truck_town_sun"],
                    help="cornell, textured, and corpus scenes of bench/real_scenes (left "
                         "out when not built)")
    args = ap.parse_args()
    why = engine_view.viewer_missing()
    if why:
        raise SystemExit(f"gltf_view: {why}")
    radiosity_baker.register()
    out = Path(args.out)
    scenes = [s for s in args.scenes if s not in REAL or REAL[s].exists()]
    rows = [run(s, out / s, args.size) for s in scenes]
    lines = ["| scene | lit interior pixels | mean relative difference | p95 | engine / Cycles "
             "(sum) | no specular lobe: difference, sum | .glb |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        d = r["diffuse_only"]
        lines.append(f"| {r['scene']} | {r['pixels']:,} | {100 * r['mean_relative']:.2f} % | "
                     f"{100 * r['p95_relative']:.2f} % | {r['mean_ratio']:.4f} | "
                     f"{100 * d['mean_relative']:.2f} %, {d['mean_ratio']:.4f} | "
                     f"{r['glb_bytes'] / 1024:.0f} KiB |")
    (out / "gltf_view.md").write_text("\n".join(lines) + "\n")
    (out / "gltf_view.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(lines))
    if args.docs:
        for r in rows:
            if r["scene"] in REAL:
                continue
            for kind in ("threejs", "cycles"):
                shutil.copy(out / r["scene"] / f"{r['scene']}_{kind}.png",
                            ROOT / "docs" / f"gltf_{r['scene']}_{kind}.png")
    return 0


if __name__ == "__main__":
    os.chdir(ROOT)
    raise SystemExit(main())
