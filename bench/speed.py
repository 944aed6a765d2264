"""Time versus error: Radiosity Baker's presets against Cycles' sample counts (issue 4).

Usage::

    .venv/bin/python bench/speed.py [--scenes cornell_box light_point ...] [--resolution 64]
        [--presets draft default high] [--samples 16 64 256 1024 4096] [--ref-samples 4096]
        [--out bench/out] [--solver auto] [--cycles-cache DIR] [--quick]

``--solver`` picks our solver (``--solver hierarchical`` measures the hierarchical path on
the small scenes against the same Cycles references; ``--cycles-cache bench/out/cycles_cache``
reuses the references of a full run).

``--quick`` (smoke test) means ``--resolution 16 --samples 16 64 --ref-samples 256 --presets
draft default``; options given explicitly win over it.

Scenes (``--scenes``, stems): ``sample_blends/<stem>.blend``, plus two that this script builds
with bpy into ``<out>/scenes/`` when missing (:func:`build_furnace`, :func:`build_midsize`):
``furnace`` (a closed box of six inward-facing walls, Diffuse albedo 0.9, the ceiling quad
emitting too: many bounces) and ``midsize`` (a floor with 30 boxes, cylinders and spheres inside
four walls, ~2800 triangles, lit by an emissive ceiling panel and a point light). A path to a
``.blend`` file works as well.

Per scene, every lightmap ``--resolution`` x ``--resolution`` texels:

1. **Ours**: ``python -m radiosity_baker bake SCENE --out TMP/<preset> --resolution R --preset
   P`` as a child process per preset. Time = the child's whole wall time (interpreter and bpy
   start-up, file I/O included); memory = its peak resident set (``ru_maxrss`` from
   ``os.wait4``); rays = ``report.json`` ``rays.total``. The per-object EXRs are read back with
   ``bpy.data.images.load``.
2. **UVs**: our unwrap depends on the mesh and the resolution only, so the three presets' output
   copies (``<stem>.blend``) must hold identical ``Lightmap`` UVs (and object matrices); they are
   hashed and compared. If they differ, the scene fails with an error naming the presets: one
   shared Cycles ladder and one texel mask for every row is the point of the table, and a
   preset-dependent unwrap would be a bug of the baker, not something to average over.
3. **Cycles** on the same UVs: :func:`cycles_ref.bake_cycles` (COMBINED, 128 bounces, no
   clamping, denoising or adaptive sampling) on one output copy, one child process per bake so
   its peak memory is measurable; its time is the bake calls alone (what ``bake_cycles``
   returns). The ladder is ``--samples`` with seed 3; the reference is two bakes at
   ``--ref-samples`` with seeds 1 and 2. Bakes are cached in ``<out>/cycles_cache`` (key: the
   input .blend's bytes, the UVs and matrices, the resolutions, samples and seed), with their
   seconds and peak memory, so re-runs only bake what is new.
4. **Error**: :func:`cycles_ref.relative_rmse` pooled over all baked objects: relative RMSE
   against the mean of the two reference bakes, with the reference's own noise (from their
   difference) subtracted. A Cycles rung's figure so includes its own noise (its error against
   the noise-free Cycles result), ours our bias.

**Mask** (identical for every row of a scene): texels covered in every one of our outputs and
every Cycles bake (alpha 1), minus the *emitting* texels (sampled on an emissive triangle: the
emission is copied, not computed, and would dominate the pooled figure) and the *hidden* texels
(inside other geometry, e.g. the floor under a box: never visible, ours fills them from their
visible neighbours on purpose) and the *coincident* texels (on a face lying on another face
that faces the same way, z-fighting: Cycles' value there is its ray tie-break, about half of
them black, see ``core/texels/coincident.py``). The CLI does not write those masks, so they are
recomputed exactly as the baker computes them (``BakeResult.emitting`` / ``.hidden`` /
``.coincident``, the masks
``bench/compare_cycles.py`` uses): this process opens an output copy and runs the core once more on
it, ``addon.blender.scene.read_scene`` (the copy's Lightmap UVs as they are, no re-unwrap) and
``core.pipeline.bake.bake`` with the draft preset (untimed). The masks depend only on the geometry,
the
materials and the UVs, not on the preset: the emitting mask is the rasterised triangle's
emission, the hidden test uses fixed stratified ray directions and no random numbers, the
coincident one is geometry alone. As a
check, each preset's ``report.json`` ``hidden_texels`` counts must equal the mask's (a
mismatch is printed and stored in the JSON).

Writes, after every scene (a partial run still leaves a table):

* ``<out>/speed.md``: a table per scene (method; time: ours whole process, Cycles bake call;
  relative RMSE vs the reference; peak memory; rays) and the time Cycles needs to reach our
  default preset's error, from a fit ``error = a * t^-0.5`` to the Cycles rungs (Monte Carlo
  convergence), with the speed-up ``X / our time``;
* ``<out>/speed.json``: every number, per-object errors included;
* ``<out>/speed.png``: error versus time on log-log axes, a panel per scene.

A noise-corrected error of 0 means below what the reference resolves; the table then adds the
upper bound ``sqrt(err2 + 2 stderr) / RMS`` and the plot draws that bound (open marker). A
failed row (e.g. our memory check refusing a preset) is listed with its error message and the
rest of the scene is still measured; the exit code is then 1.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import bpy
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "sample_blends"))

from radiosity_baker.tests.support import cycles_compare, cycles_ref  # noqa: E402

OUT = os.path.join(HERE, "out")
SAMPLE_SCENES = ("cornell_box", "light_point", "light_spot", "light_sun", "light_area", "world")
GENERATED = ("furnace", "midsize")
DEFAULT_SCENES = SAMPLE_SCENES + GENERATED
FULL = {"resolution": 64, "samples": [16, 64, 256, 1024, 4096], "ref_samples": 4096,
        "presets": ["draft", "default", "high"]}
QUICK = {"resolution": 16, "samples": [16, 64], "ref_samples": 256,
         "presets": ["draft", "default"]}
REF_SEEDS = (1, 2)
LADDER_SEED = 3
MASK_PRESET = "draft"  # masks do not depend on the preset; the cheapest one recomputes them
MIDSIZE_SEED = 4
KIB = 1024.0


class BenchError(Exception):
    """A scene (or one of its rows) could not be measured; the message says why."""


# --------------------------------------------------------------------------------------------
# generated scenes (built in a child process: make_samples.reset() reloads factory settings)


def _quad(corners, normal):
    import make_samples

    return make_samples.oriented(list(corners), normal)


def build_furnace():
    """Closed 2 x 2 x 2 m box of six inward-facing walls, Diffuse albedo 0.9; the ceiling quad
    is Diffuse 0.9 plus an Emission of strength 1 (white), so it reflects like the rest."""
    import make_samples

    scene = make_samples.reset()
    wall = _diffuse_node_material("Wall", 0.9)
    lamp = _diffuse_node_material("CeilingLight", 0.9, emission=1.0)
    h = 1.0
    walls = {
        "Floor": ([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], (0, 0, 1)),
        "Ceiling": ([(-h, -h, 2 * h), (h, -h, 2 * h), (h, h, 2 * h), (-h, h, 2 * h)], (0, 0, -1)),
        "WallXNeg": ([(-h, -h, 0), (-h, h, 0), (-h, h, 2 * h), (-h, -h, 2 * h)], (1, 0, 0)),
        "WallXPos": ([(h, -h, 0), (h, h, 0), (h, h, 2 * h), (h, -h, 2 * h)], (-1, 0, 0)),
        "WallYNeg": ([(-h, -h, 0), (h, -h, 0), (h, -h, 2 * h), (-h, -h, 2 * h)], (0, 1, 0)),
        "WallYPos": ([(-h, h, 0), (h, h, 0), (h, h, 2 * h), (-h, h, 2 * h)], (0, -1, 0)),
    }
    for name, (corners, normal) in walls.items():
        mat = lamp if name == "Ceiling" else wall
        make_samples.mesh_object(scene, name, [_quad(corners, normal)], [mat])
    return scene


def _diffuse_node_material(name, albedo, emission=0.0):
    """A Diffuse BSDF of grey ``albedo`` (plus, if ``emission`` > 0, an Emission shader of that
    strength joined by an Add Shader): L = L_e + rho H / pi in Cycles and in ours."""
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (albedo, albedo, albedo, 1.0)
    tree = mat.node_tree
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0
    surface = diffuse.outputs["BSDF"]
    if emission > 0.0:
        emit = tree.nodes.new("ShaderNodeEmission")
        emit.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        emit.inputs["Strength"].default_value = float(emission)
        add = tree.nodes.new("ShaderNodeAddShader")
        tree.links.new(surface, add.inputs[0])
        tree.links.new(emit.outputs["Emission"], add.inputs[1])
        surface = add.outputs["Shader"]
    tree.links.new(surface, out.inputs["Surface"])
    return mat


def cylinder_faces(x, y, radius, height, segments=16):
    """Side quads and the top cap (no bottom: it stands on the floor) of a vertical cylinder,
    outward normals."""
    phi = 2.0 * np.pi * np.arange(segments) / segments
    ring = [(x + radius * math.cos(p), y + radius * math.sin(p)) for p in phi]
    faces = []
    for j in range(segments):
        (x0, y0), (x1, y1) = ring[j], ring[(j + 1) % segments]
        mid = (0.5 * (x0 + x1) - x, 0.5 * (y0 + y1) - y, 0.0)
        faces.append(_quad([(x0, y0, 0.0), (x1, y1, 0.0), (x1, y1, height), (x0, y0, height)],
                           mid))
    faces.append(_quad([(px, py, height) for px, py in ring], (0.0, 0.0, 1.0)))
    return faces


def build_midsize():
    """8 x 8 m floor, four 3 m inward-facing walls, 30 props (10 boxes, 10 cylinders, 10 UV
    spheres, placed on a jittered 6 x 5 grid by a seeded generator), an emissive 2 x 1 m ceiling
    panel at 2.9 m facing down (L_e = 8) and a 600 W point light: ~2800 triangles."""
    import make_samples

    scene = make_samples.reset()
    rng = np.random.default_rng(MIDSIZE_SEED)
    floor = make_samples.diffuse_material("Floor", (0.7, 0.7, 0.7))
    wall = make_samples.diffuse_material("Wall", (0.65, 0.63, 0.6))
    panel = make_samples.diffuse_material("Panel", (0.5, 0.5, 0.5), (8.0, 8.0, 7.5))
    colours = [(0.8, 0.3, 0.2), (0.25, 0.6, 0.3), (0.3, 0.4, 0.8), (0.8, 0.75, 0.3),
               (0.75, 0.75, 0.75)]
    props = [make_samples.diffuse_material(f"Prop{i}", c) for i, c in enumerate(colours)]
    s, top = 4.0, 3.0
    make_samples.mesh_object(scene, "Floor", [make_samples.quad_xy(-s, s, -s, s)], [floor])
    walls = [
        _quad([(-s, s, 0), (s, s, 0), (s, s, top), (-s, s, top)], (0, -1, 0)),
        _quad([(-s, -s, 0), (s, -s, 0), (s, -s, top), (-s, -s, top)], (0, 1, 0)),
        _quad([(s, -s, 0), (s, s, 0), (s, s, top), (s, -s, top)], (-1, 0, 0)),
        _quad([(-s, -s, 0), (-s, s, 0), (-s, s, top), (-s, -s, top)], (1, 0, 0)),
    ]
    make_samples.mesh_object(scene, "Walls", walls, [wall])
    make_samples.mesh_object(
        scene, "Panel", [_quad([(-1.0, -0.5, 2.9), (1.0, -0.5, 2.9), (1.0, 0.5, 2.9),
                                (-1.0, 0.5, 2.9)], (0, 0, -1))], [panel])
    make_samples.add_light(scene, "Point", "POINT", (2.2, -2.0, 2.4), energy=600.0,
                           shadow_soft_size=0.1, use_soft_falloff=True)
    kinds = rng.permutation(["box"] * 10 + ["cylinder"] * 10 + ["sphere"] * 10)
    xs, ys = np.linspace(-3.0, 3.0, 6), np.linspace(-2.8, 2.8, 5)
    for i, (kind, (gx, gy)) in enumerate(zip(kinds, [(x, y) for y in ys for x in xs],
                                             strict=True)):
        x, y = gx + rng.uniform(-0.15, 0.15), gy + rng.uniform(-0.15, 0.15)
        size = rng.uniform(0.35, 0.7)
        mat = [props[i % len(props)]]
        if kind == "box":
            h = size * rng.uniform(0.6, 1.8)
            faces = make_samples.box_faces((x, y, 0.5 * h), (size, size * rng.uniform(0.6, 1.0),
                                                             h), rng.uniform(0.0, np.pi))
        elif kind == "cylinder":
            faces = cylinder_faces(x, y, 0.5 * size, size * rng.uniform(0.8, 2.0))
        else:
            r = 0.5 * size
            faces = make_samples.uv_sphere_faces((x, y, r), r, segments=16, rings=8)
        make_samples.mesh_object(scene, f"{kind.capitalize()}{i:02d}", faces, mat)
    return scene


BUILDERS = {"furnace": build_furnace, "midsize": build_midsize}


def _make_scene_worker(argv) -> int:
    """Child process: ``speed.py _make_scene STEM PATH`` builds a generated scene and saves it."""
    import make_samples

    stem, path = argv
    BUILDERS[stem]()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    make_samples.save(path)
    return 0


def scene_blend(stem: str, out: str, tmp: str) -> str:
    """Path of a benchmark scene: a .blend path as given, ``sample_blends/<stem>.blend``, or a
    generated scene in ``<out>/scenes/`` (built in a child process if missing)."""
    if stem.endswith(".blend"):
        if not os.path.isfile(stem):
            raise BenchError(f"{stem}: no such file")
        return os.path.abspath(stem)
    if stem in BUILDERS:
        path = os.path.join(os.path.abspath(out), "scenes", f"{stem}.blend")
        if not os.path.exists(path):
            print(f"  building {stem} -> {path}", flush=True)
            run_child([sys.executable, os.path.abspath(__file__), "_make_scene", stem, path],
                      os.path.join(tmp, f"make_{stem}.log"))
        return path
    path = os.path.join(ROOT, "sample_blends", f"{stem}.blend")
    if not os.path.isfile(path):
        raise BenchError(f"unknown scene {stem!r}: no {path} (generated: {', '.join(BUILDERS)})")
    return path


# --------------------------------------------------------------------------------------------
# child processes


class BenchTimeout(BenchError):
    """A child process ran past its time limit and was killed; ``seconds`` is the limit."""

    def __init__(self, message: str, seconds: float, peak_kib: float):
        super().__init__(message)
        self.seconds, self.peak_kib = seconds, peak_kib


def run_child(cmd: list[str], log: str, timeout: float | None = None) -> tuple[float, float]:
    """Run ``cmd`` (cwd = the repository) to completion; stdout and stderr go to ``log``.

    With ``timeout`` (seconds), a child still running then is killed (its whole process
    group) and :class:`BenchTimeout` is raised.

    Returns
    -------
    seconds : float
        Whole wall time from start to exit.
    peak_kib : float
        The child's peak resident set size (``ru_maxrss``, KiB on Linux), from ``os.wait4``.
    """
    import signal
    import threading

    killed = []

    def kill(pid):
        killed.append(True)
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    with open(log, "w") as f:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=timeout is not None)
        timer = None
        if timeout is not None:
            timer = threading.Timer(timeout, kill, (proc.pid,))
            timer.daemon = True
            timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            if timer is not None:
                timer.cancel()
        seconds = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    what = " ".join(os.path.basename(c) for c in cmd[1:4])
    if killed:
        raise BenchTimeout(f"{what} ... timed out after {timeout:.0f} s (killed)", timeout,
                           float(usage.ru_maxrss))
    if proc.returncode != 0:
        with open(log) as f:
            lines = [ln.strip() for ln in f if ln.strip()]
        last = lines[-1] if lines else "(no output)"
        raise BenchError(f"{what} ... exited with {proc.returncode}: {last}")
    return seconds, float(usage.ru_maxrss)


def _bake_flags(resolution: int | None, preset: str | None, solver: str | None) -> list[str]:
    """The command line's options for these settings (None: the option left out)."""
    flags = []
    for name, value in (("--resolution", resolution), ("--preset", preset),
                        ("--solver", solver)):
        if value is not None:
            flags += [name, str(value)]
    return flags


def run_ours(blend: str, preset: str | None, resolution: int | None, tmp: str,
             solver: str | None = "auto", extra: list[str] | None = None,
             label: str | None = None,
             timeout: float | None = None) -> dict:
    """Our CLI on ``blend`` with ``preset``; returns timings, memory, report and output paths.

    ``preset`` / ``resolution`` / ``solver`` None leave those options out (the file's
    settings: what a bake "with no options" does); ``extra`` are further CLI arguments;
    ``label`` names the output folder and log (default: the preset); ``timeout`` see
    :func:`run_child`.
    """
    stem = os.path.splitext(os.path.basename(blend))[0]
    label = label or preset or "defaults"
    out = os.path.join(tmp, label)
    os.makedirs(out, exist_ok=True)
    cmd = [sys.executable, "-m", "radiosity_baker", "bake", blend, "--out", out,
           *_bake_flags(resolution, preset, solver), *(extra or [])]
    seconds, peak = run_child(cmd, os.path.join(tmp, f"ours_{label}.log"), timeout)
    sub = os.path.join(out, stem)
    with open(os.path.join(sub, "report.json")) as f:
        report = json.load(f)
    return {"seconds": seconds, "peak_kib": peak, "report": report, "dir": sub,
            "blend": os.path.join(sub, report["blend"])}


def _in_blender_worker(argv) -> int:
    """Child process: ``speed.py _in_blender SPEC.json``: the bake as a Blender user starts
    it. Untimed: the add-on registered, the file opened, the options set as the command line
    sets them (``addon.cli.apply_options``); timed: ``bpy.ops.radiosity.bake()`` alone (the
    operator's execute: unwrap, read, bake, images into the file and the output folder).
    Writes ``{"seconds", "result"}`` to the spec's ``out``; with the spec's ``profile`` also a
    pyinstrument text profile of that call there."""
    (spec_path,) = argv
    with open(spec_path) as f:
        spec = json.load(f)
    import radiosity_baker
    from radiosity_baker.addon import cli, cli_args, is_registered

    if not is_registered():
        radiosity_baker.register()
    bpy.ops.wm.open_mainfile(filepath=spec["blend"], load_ui=False, use_scripts=False)
    args = cli_args.build_parser().parse_args(
        ["bake", spec["blend"], "--out", spec["dir"], *spec["flags"]])
    scene = bpy.context.scene
    cli.apply_options(args, scene)
    scene.radiosity.output_dir = spec["dir"]
    profiler = None
    if spec.get("profile"):
        from pyinstrument import Profiler

        profiler = Profiler(interval=0.002)
        profiler.start()
    t0 = time.perf_counter()
    result = bpy.ops.radiosity.bake()
    seconds = time.perf_counter() - t0
    if profiler is not None:
        profiler.stop()
        with open(spec["profile"], "w") as f:
            f.write(profiler.output_text(unicode=False, color=False, show_all=False))
    with open(spec["out"], "w") as f:
        json.dump({"seconds": seconds, "result": sorted(result)}, f)
    return 0


def run_in_blender(blend: str, preset: str | None, resolution: int | None, tmp: str,
                   solver: str | None = "auto", profile: str | None = None) -> float:
    """Seconds of ``bpy.ops.radiosity.bake()`` on ``blend`` already open in Blender
    (:func:`_in_blender_worker`, a child process), with the options of :func:`run_ours`."""
    label = f"blender_{preset or 'defaults'}"
    flags = _bake_flags(resolution, preset, solver)
    out_dir = os.path.join(tmp, label)
    os.makedirs(out_dir, exist_ok=True)
    spec = {"blend": blend, "flags": flags, "dir": out_dir, "profile": profile,
            "out": os.path.join(tmp, label + ".json")}
    spec_path = os.path.join(tmp, label + "_spec.json")
    with open(spec_path, "w") as f:
        json.dump(spec, f)
    run_child([sys.executable, os.path.abspath(__file__), "_in_blender", spec_path],
              os.path.join(tmp, label + ".log"))
    with open(spec["out"]) as f:
        done = json.load(f)
    if done["result"] != ["FINISHED"]:
        raise BenchError(f"{blend}: bpy.ops.radiosity.bake() returned {done['result']}")
    return float(done["seconds"])


def load_output(run: dict) -> tuple[str, dict]:
    """Open one of our output copies; return the hash of its Lightmap UVs and matrices and the
    per-object EXRs as (h, w, 4) float32 arrays (y = 0 the bottom row)."""
    bpy.ops.wm.open_mainfile(filepath=run["blend"], load_ui=False, use_scripts=False)
    names = sorted(run["report"]["objects"])
    uv_hash = cycles_compare._uv_hash(names)
    images = {}
    for name in names:
        path = os.path.join(run["dir"], run["report"]["objects"][name]["image"])
        img = bpy.data.images.load(path, check_existing=False)
        try:
            img.colorspace_settings.name = "Linear Rec.709"
            img.alpha_mode = "CHANNEL_PACKED"  # alpha is coverage: no premultiplication
            images[name] = cycles_compare.image_array(img).copy()
        finally:
            bpy.data.images.remove(img)
        w, h = run["report"]["objects"][name]["resolution"]
        if images[name].shape != (h, w, 4):
            raise BenchError(f"{path}: {images[name].shape}, report says {w} x {h}")
    return uv_hash, images


def baker_masks(names: list[str], res_of: dict | None = None) -> tuple[dict, dict, dict]:
    """Our baker's emitting, hidden and coincident texel masks of the open output copy (see the
    module docstring): ``addon.blender.scene.read_scene`` on the copy's UVs, then one draft
    ``core.pipeline.bake.bake``.
    ``res_of`` (name -> (w, h)): the resolutions of the bake being scored; without it the
    copy's settings decide (a scene sized by the texel budget would be read at the fixed
    density instead: truck_town at 32 texels/m took 24 GB and was killed).

    Returns
    -------
    emitting, hidden, coincident : dict str -> (h, w) bool
    """
    import radiosity_baker
    from radiosity_baker.addon import is_registered
    from radiosity_baker.addon.blender.scene import read_scene
    from radiosity_baker.core.model.settings import preset
    from radiosity_baker.core.pipeline.bake import bake

    if not is_registered():
        radiosity_baker.register()
    objects = [bpy.data.objects[n] for n in names]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    scene, _ = read_scene(depsgraph, objects, bpy.context.scene.radiosity)
    if res_of:
        for o in scene.objects:
            if o.bake and o.name in res_of:
                o.resolution = tuple(int(v) for v in res_of[o.name])
    result = bake(scene, preset(MASK_PRESET))
    emitting = {result.object_names[i]: m for i, m in result.emitting.items()}
    hidden = {result.object_names[i]: m for i, m in result.hidden.items()}
    coincident = {result.object_names[i]: m for i, m in result.coincident.items()}
    shape = {n: result.images[i].shape[:2] for i, n in enumerate(result.object_names)
             if i in result.images}
    for n in names:
        emitting.setdefault(n, np.zeros(shape[n], bool))
        hidden.setdefault(n, np.zeros(shape[n], bool))
        coincident.setdefault(n, np.zeros(shape[n], bool))
    return emitting, hidden, coincident


def _cycles_worker(argv) -> int:
    """Child process: ``speed.py _cycles SPEC.json`` bakes Cycles on the spec's output copy and
    saves the pixels, the bake seconds and the UV hash to the spec's ``out`` (.npz)."""
    (spec_path,) = argv
    with open(spec_path) as f:
        spec = json.load(f)
    bpy.ops.wm.open_mainfile(filepath=spec["blend"], load_ui=False, use_scripts=False)
    names = spec["names"]
    res_of = {n: tuple(v) for n, v in spec["res_of"].items()}
    uv_hash = cycles_compare._uv_hash(names)
    imgs, secs = cycles_ref.bake_cycles(names, spec["samples"], spec["seed"], res_of)
    np.savez(spec["out"], __seconds__=secs, __uv_hash__=uv_hash, **imgs)
    return 0


def cycles_bake(blend: str, names: list[str], res_of: dict, samples: int, seed: int,
                key: str, uv_hash: str, cache: str, tmp: str,
                timeout: float | None = None) -> dict:
    """One Cycles bake of ``names`` on ``blend`` in a child process, cached in ``cache``.

    Returns
    -------
    dict with ``images`` (name -> (h, w, 4) float32), ``seconds`` (bake calls), ``process_seconds``
    (the whole child), ``peak_kib`` (its peak RSS) and ``cached``.
    """
    path = os.path.join(cache, f"speed_{key}_{samples}_{seed}.npz")
    if os.path.exists(path):
        data = np.load(path)
        return {"images": {n: data[n] for n in names}, "seconds": float(data["__seconds__"]),
                "process_seconds": float(data["__process_seconds__"]),
                "peak_kib": float(data["__peak_kib__"]), "cached": True}
    spec = {"blend": blend, "names": names, "res_of": res_of, "samples": int(samples),
            "seed": int(seed), "out": os.path.join(tmp, f"cycles_{samples}_{seed}.npz")}
    spec_path = os.path.join(tmp, f"cycles_{samples}_{seed}.json")
    with open(spec_path, "w") as f:
        json.dump(spec, f)
    wall, peak = run_child([sys.executable, os.path.abspath(__file__), "_cycles", spec_path],
                           spec_path[:-5] + ".log", timeout)
    data = np.load(spec["out"])
    if str(data["__uv_hash__"]) != uv_hash:
        raise BenchError(f"{blend}: the Cycles child saw other UVs than this process")
    images = {n: data[n] for n in names}
    seconds = float(data["__seconds__"])
    os.makedirs(cache, exist_ok=True)
    np.savez_compressed(path, __seconds__=seconds, __process_seconds__=wall, __peak_kib__=peak,
                        **images)
    return {"images": images, "seconds": seconds, "process_seconds": wall, "peak_kib": peak,
            "cached": False}


# --------------------------------------------------------------------------------------------
# scoring


def cycles_fit(times, errors) -> dict:
    """Fits of the Cycles rungs on log-log axes: ``error = a t^-0.5`` (slope fixed, least
    squares in log space) and, with two or more rungs, a free slope (for reference)."""
    t, e = np.asarray(times, float), np.asarray(errors, float)
    ok = np.isfinite(t) & np.isfinite(e) & (t > 0) & (e > 0)
    if not ok.any():
        return {"a": float("nan"), "slope": float("nan"), "a_free": float("nan"), "points": 0}
    lt, le = np.log(t[ok]), np.log(e[ok])
    fit = {"a": float(np.exp(np.mean(le + 0.5 * lt))), "points": int(ok.sum())}
    if ok.sum() >= 2:
        slope, icpt = np.polyfit(lt, le, 1)
        fit.update(slope=float(slope), a_free=float(np.exp(icpt)))
    else:
        fit.update(slope=float("nan"), a_free=float("nan"))
    return fit


def upper_bound(err: dict) -> float:
    """sqrt(err2 + 2 stderr) / RMS: the error the noise-corrected estimate cannot rule out."""
    return float(np.sqrt(max(err["err2"] + 2.0 * err["err2_stderr"], 0.0)) / err["ref_rms"])


def crossover(fit: dict, ours_row: dict) -> dict:
    """Cycles' time to reach ``ours_row``'s error on the ``a t^-0.5`` fit, and the speed-up."""
    err = ours_row["relative_rmse"]
    bound = err <= 0.0  # below what the reference resolves: use the upper bound, "more than"
    target = upper_bound(ours_row["error"]) if bound else err
    x = (fit["a"] / target) ** 2 if target > 0 else float("inf")
    blender = ours_row.get("blender_seconds")
    return {"preset": ours_row["preset"], "target_error": target, "lower_bound": bool(bound),
            "cycles_seconds": x, "ours_seconds": ours_row["seconds"],
            "speedup": x / ours_row["seconds"], "ours_blender_seconds": blender,
            "blender_speedup": x / blender if blender else None}


def score(ours: dict, ladder: dict, ref_a: dict, ref_b: dict, mask: dict) -> tuple[dict, dict]:
    """Pooled and per-object :func:`cycles_ref.relative_rmse` of each image set.

    ``ours`` / ``ladder``: label -> {name: image}. Every set is scored with the same ``mask``
    (which already holds the common coverage, so every row compares the same texels).
    """
    pooled, per_object = {}, {}
    for label, imgs in list(ours.items()) + list(ladder.items()):
        pooled[label] = cycles_ref.relative_rmse(imgs, ref_a, ref_b, mask)
        per_object[label] = {
            n: cycles_compare.relative_rmse_or_empty(imgs[n], ref_a[n], ref_b[n], mask[n])
            for n in sorted(imgs)
        }
    counts = {p["n_texels"] for p in pooled.values()}
    if len(counts) != 1:
        raise BenchError(f"rows compare different texel counts {sorted(counts)}")
    return pooled, per_object


def bench_scene(stem: str, args, tmp: str) -> dict:
    """Measure one scene: our presets, the Cycles ladder and reference, errors and fits."""
    blend = scene_blend(stem, args.out, tmp)
    with open(blend, "rb") as f:
        scene_key = hashlib.sha256(f.read()).hexdigest()[:12]
    res = {"blend": os.path.relpath(blend, ROOT), "resolution": args.resolution, "rows": [],
           "failures": [], "warnings": []}
    t0 = time.perf_counter()

    def log(text):
        print(f"  [{time.perf_counter() - t0:6.1f} s] {stem}: {text}", flush=True)

    runs = {}
    for preset in args.presets:
        try:
            runs[preset] = run_ours(blend, preset, args.resolution, tmp, args.solver)
            runs[preset]["blender_seconds"] = run_in_blender(blend, preset, args.resolution,
                                                             tmp, args.solver)
        except BenchError as e:
            log(f"ours {preset} FAILED: {e}")
            res["failures"].append({"method": f"ours {preset}", "error": str(e)})
            continue
        r = runs[preset]
        log(f"ours {preset}: {r['seconds']:.1f} s whole process, {r['blender_seconds']:.1f} s "
            f"in Blender, {r['peak_kib'] / KIB:.0f} MiB, "
            f"{r['report']['rays']['total']:,} rays")
    if not runs:
        raise BenchError("every preset failed: " + "; ".join(f["error"] for f in res["failures"]))

    outputs = {p: load_output(r) for p, r in runs.items()}
    hashes = {p: h for p, (h, _) in outputs.items()}
    if len(set(hashes.values())) > 1:
        raise BenchError(
            "the presets' Lightmap UVs differ (" + ", ".join(f"{p}: {h}" for p, h in
                                                             hashes.items())
            + "): our unwrap should depend on the mesh and resolution only; refusing to score "
            "the presets on different texels")
    uv_hash = next(iter(hashes.values()))
    base = "default" if "default" in runs else next(iter(runs))
    names = sorted(runs[base]["report"]["objects"])
    res_of = {n: tuple(runs[base]["report"]["objects"][n]["resolution"]) for n in names}
    res.update(objects=names, triangles=runs[base]["report"].get("triangles"),
               uv_hash=uv_hash, cycles_blend_from=base)

    bpy.ops.wm.open_mainfile(filepath=runs[base]["blend"], load_ui=False, use_scripts=False)
    emitting, hidden, coincident = baker_masks(names)
    for p, r in runs.items():
        counts = r["report"].get("hidden_texels", {})
        for n in names:
            if int(counts.get(n, 0)) != int(hidden[n].sum()):
                text = (f"hidden texels of {n}: report of {p} says {counts.get(n, 0)}, the "
                        f"recomputed mask {int(hidden[n].sum())}")
                log("WARNING " + text)
                res["warnings"].append(text)
    log(f"masks: {sum(int(m.sum()) for m in emitting.values())} emitting, "
        f"{sum(int(m.sum()) for m in hidden.values())} hidden, "
        f"{sum(int(m.sum()) for m in coincident.values())} coincident texels")

    key = hashlib.sha256(
        f"{scene_key}|{uv_hash}|{sorted(res_of.items())}|{cycles_ref.REFERENCE_VERSION}".encode()
    ).hexdigest()[:20]
    cache = args.cycles_cache or os.path.join(args.out, "cycles_cache")
    cyc_blend = runs[base]["blend"]

    def cycles(samples, seed):
        c = cycles_bake(cyc_blend, names, res_of, samples, seed, key, uv_hash, cache, tmp)
        log(f"Cycles {samples} samples, seed {seed}: {c['seconds']:.1f} s bake, "
            f"{c['peak_kib'] / KIB:.0f} MiB" + (" (cached)" if c["cached"] else ""))
        return c

    refs = [cycles(args.ref_samples, seed) for seed in REF_SEEDS]
    ladder = {s: cycles(s, LADDER_SEED) for s in args.samples}

    # one mask for every row: covered everywhere, neither emitting, hidden nor coincident
    mask = {}
    for n in names:
        m = ~emitting[n] & ~hidden[n] & ~coincident[n]
        for imgs in [o[1] for o in outputs.values()] + [c["images"] for c in ladder.values()]:
            m &= imgs[n][..., 3] >= 1.0 - 1e-6
        mask[n] = m
    ref_a, ref_b = refs[0]["images"], refs[1]["images"]
    ours_imgs = {f"ours {p}": outputs[p][1] for p in runs}
    ladder_imgs = {f"Cycles {s}": c["images"] for s, c in ladder.items()}
    pooled, per_object = score(ours_imgs, ladder_imgs, ref_a, ref_b, mask)
    n_texels = next(iter(pooled.values()))["n_texels"]
    ref_noise = next(iter(pooled.values()))["ref_noise_relative"]
    res.update(n_texels=n_texels, ref_noise_relative=ref_noise,
               masked={"emitting": sum(int(m.sum()) for m in emitting.values()),
                       "hidden": sum(int(m.sum()) for m in hidden.values()),
                       "coincident": sum(int(m.sum()) for m in coincident.values())},
               reference={"samples": args.ref_samples, "seeds": list(REF_SEEDS),
                          "seconds": [r["seconds"] for r in refs],
                          "peak_mib": [r["peak_kib"] / KIB for r in refs]})
    for p, r in runs.items():
        label = f"ours {p}"
        res["rows"].append({
            "method": label, "kind": "ours", "preset": p, "seconds": r["seconds"],
            "blender_seconds": r["blender_seconds"],
            "peak_mib": r["peak_kib"] / KIB, "rays": r["report"]["rays"].get("total"),
            "relative_rmse": pooled[label]["relative_rmse"], "error": pooled[label],
            "per_object": per_object[label],
            "pipeline_seconds": r["report"]["timings"].get("pipeline"),
            "timings": r["report"]["timings"], "rays_by_stage": r["report"]["rays"],
            "patches": r["report"].get("patches"),
        })
    for s, c in ladder.items():
        label = f"Cycles {s}"
        res["rows"].append({
            "method": label, "kind": "cycles", "samples": s, "seed": LADDER_SEED,
            "seconds": c["seconds"], "process_seconds": c["process_seconds"],
            "peak_mib": c["peak_kib"] / KIB, "rays": None,
            "relative_rmse": pooled[label]["relative_rmse"], "error": pooled[label],
            "per_object": per_object[label],
        })
    cyc_rows = [r for r in res["rows"] if r["kind"] == "cycles"]
    fit = cycles_fit([r["seconds"] for r in cyc_rows], [r["relative_rmse"] for r in cyc_rows])
    res["cycles_fit"] = fit
    res["crossover"] = {r["preset"]: crossover(fit, r) for r in res["rows"]
                        if r["kind"] == "ours"}
    for r in res["rows"]:
        log(f"{r['method']:<16} {r['seconds']:8.2f} s  {100 * r['relative_rmse']:7.3f} %  "
            f"{r['peak_mib']:7.0f} MiB")
    return res


# --------------------------------------------------------------------------------------------
# output


def _clean(value):
    """JSON-safe copy: numpy to Python, tuples to lists, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):
        return _clean(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def _crossover_line(res: dict) -> str:
    """The "Cycles needs X s" sentence for our default preset (else the middle one run)."""
    cross = res.get("crossover") or {}
    if not cross:
        return ""
    preset = "default" if "default" in cross else list(cross)[len(cross) // 2]
    c = cross[preset]
    fit = res["cycles_fit"]
    if not math.isfinite(c["cycles_seconds"]):
        return f"No Cycles rung has a positive error to fit (`{preset}` preset)."
    more = "more than " if c["lower_bound"] else ""
    note = (" (our error is below what the reference resolves: its upper bound "
            "sqrt(err2 + 2 stderr) / RMS is used)" if c["lower_bound"] else "")
    return (f"Cycles needs {more}{c['cycles_seconds']:.3g} s to reach our `{preset}` preset's "
            f"error of {100 * c['target_error']:.2f} %{note} (interpolated on the log-log Cycles "
            f"curve: error ~ a * t^-0.5 fit, a = {fit['a']:.3g}; free-slope fit: slope "
            f"{fit['slope']:.2f}); speed-up = X / our time = {c['cycles_seconds']:.3g} / "
            f"{c['ours_seconds']:.1f} s = {more}{c['speedup']:.3g}x"
            + (f"; in Blender (the operator alone, file open) {c['cycles_seconds']:.3g} / "
               f"{c['ours_blender_seconds']:.2f} s = {more}{c['blender_speedup']:.3g}x."
               if c.get("blender_speedup") else "."))


def markdown(results: dict, settings: dict) -> str:
    lines = [
        "# Time versus error: Radiosity Baker against Cycles",
        "",
        f"Every lightmap {settings['resolution']} x {settings['resolution']} texels. Ours: "
        "`python -m radiosity_baker bake` as a child process, **time = the whole process** "
        "(start-up and file I/O included); **in Blender** = `bpy.ops.radiosity.bake()` alone "
        "on the file already open with the add-on registered (another child process). "
        "Cycles: COMBINED bake on our Lightmap UVs (128 "
        f"bounces, no clamping / denoising / adaptive sampling), seed {LADDER_SEED}, **time = "
        "the bake call alone**. Error: relative RMSE against two Cycles bakes at "
        f"{settings['ref_samples']} samples (seeds 1, 2) with the reference's noise subtracted "
        "(tests/support/cycles_ref.py `relative_rmse`), pooled over all covered texels except "
        "emitting ones and those our baker finds inside geometry; the same texels for every "
        "row. Peak "
        "memory: the child process's peak RSS. Machine: "
        f"{settings['machine']}.",
        "",
    ]
    for stem, res in results.items():
        lines.append(f"## {stem}")
        lines.append("")
        if "error" in res:
            lines += [f"**Failed:** {res['error']}", ""]
            continue
        lines.append(
            f"{len(res['objects'])} objects, {res['triangles']} triangles, "
            f"{res['n_texels']} texels compared ({res['masked']['emitting']} emitting, "
            f"{res['masked']['hidden']} hidden and {res['masked'].get('coincident', 0)} "
            "coincident left out); reference noise "
            f"{_pct(res['ref_noise_relative'])} %.")
        lines += ["", "| method | time (s): ours whole process, Cycles bake call | "
                  "ours in Blender (s) | rel. RMSE vs reference (%) | peak memory (MiB) | "
                  "rays cast |", "|---|---:|---:|---:|---:|---:|"]
        for r in res["rows"]:
            rays = f"{r['rays']:,}" if r.get("rays") is not None else ""
            err = _pct(r["relative_rmse"])
            if r["relative_rmse"] <= 0:  # below what the reference resolves
                err += f" (<= {_pct(upper_bound(r['error']))})"
            blender = f"{r['blender_seconds']:.2f}" if r.get("blender_seconds") else ""
            lines.append(f"| {r['method']} | {r['seconds']:.2f} | {blender} | {err} | "
                         f"{r['peak_mib']:.0f} | {rays} |")
        for f in res["failures"]:
            lines.append(f"| {f['method']} | failed: {f['error']} | | | | |")
        lines += ["", _crossover_line(res), ""]
        for w in res["warnings"]:
            lines += [f"Warning: {w}", ""]
    return "\n".join(lines).rstrip() + "\n"


def plot(results: dict, path: str) -> None:
    """Error (%) versus time (s), log-log, one panel per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    # minor ticks: label 2, 3 and 5 x 10^k only, so the labels do not overlap
    some = FuncFormatter(
        lambda v, _: f"{v:g}" if v > 0 and round(v / 10 ** math.floor(math.log10(v))) in (2, 3, 5)
        else "")

    stems = list(results)
    ncols = min(3, max(1, len(stems)))
    nrows = math.ceil(len(stems) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 4.0 * nrows), squeeze=False)
    for ax in axes.ravel()[len(stems):]:
        ax.set_visible(False)
    for ax, stem in zip(axes.ravel(), stems, strict=False):
        res = results[stem]
        ax.set_title(stem)
        if "error" in res:
            ax.text(0.5, 0.5, "failed", ha="center", va="center", transform=ax.transAxes)
            continue
        for kind, style, colour, label in (("ours", "o-", "C0", "Radiosity Baker"),
                                           ("cycles", "s--", "C1", "Cycles")):
            rows = [r for r in res["rows"] if r["kind"] == kind and r["seconds"] > 0]
            # an error below what the reference resolves (0) is drawn at its upper bound,
            # as an open marker labelled "<="
            e = np.array([r["relative_rmse"] if r["relative_rmse"] > 0 else
                          upper_bound(r["error"]) for r in rows]) * 100
            t = np.array([r["seconds"] for r in rows])
            ok = np.isfinite(e) & (e > 0)
            if not ok.any():
                continue
            ax.plot(t[ok], e[ok], style, color=colour, label=label)
            bound = ok & np.array([r["relative_rmse"] <= 0 for r in rows])
            ax.plot(t[bound], e[bound], style[0], color="white", markeredgecolor=colour)
            for r, ti, ei, ok_i, b in zip(rows, t, e, ok, bound, strict=True):
                if ok_i:
                    tag = r["preset"] if kind == "ours" else str(r["samples"])
                    ax.annotate(("<= " if b else "") + tag, (ti, ei), textcoords="offset points",
                                xytext=(4, 4), fontsize=8)
        fit = res.get("cycles_fit", {})
        cyc = [r["seconds"] for r in res["rows"] if r["kind"] == "cycles" and r["seconds"] > 0]
        if cyc and math.isfinite(fit.get("a", float("nan"))):
            tt = np.geomspace(min(cyc) / 2, max(cyc) * 2, 50)
            ax.plot(tt, 100 * fit["a"] * tt**-0.5, ":", color="grey", lw=1,
                    label="Cycles fit a t^-0.5")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(some)
        ax.set_xlabel("time (s): ours whole process, Cycles bake call")
        ax.set_ylabel("relative RMSE vs reference (%)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(results: dict, settings: dict, out: str) -> None:
    with open(os.path.join(out, "speed.json"), "w") as f:
        json.dump(_clean({"settings": settings, "scenes": results}), f, indent=1)
    with open(os.path.join(out, "speed.md"), "w") as f:
        f.write(markdown(results, settings))
    plot(results, os.path.join(out, "speed.png"))


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=list(DEFAULT_SCENES), metavar="NAME")
    ap.add_argument("--resolution", type=int)
    ap.add_argument("--samples", type=int, nargs="+")
    ap.add_argument("--ref-samples", type=int)
    ap.add_argument("--presets", nargs="+", choices=("draft", "default", "high"))
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--solver", choices=("auto", "dense", "hierarchical", "rays"), default="auto",
                    help="our bakes' solver (passed to the command line)")
    ap.add_argument("--cycles-cache", default=None,
                    help="directory of cached Cycles bakes (default: <out>/cycles_cache)")
    ap.add_argument("--quick", action="store_true",
                    help="resolution 16, samples 16 64, reference 256, presets draft default")
    args = ap.parse_args(argv)
    for k, v in (QUICK if args.quick else FULL).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    args.out = os.path.abspath(args.out)
    return args


def main(argv=None) -> int:
    """Run the benchmark; returns 0, or 1 if a scene (or a row) failed for another reason than
    the memory budget."""
    args = parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    settings = {"resolution": args.resolution, "samples": args.samples,
                "ref_samples": args.ref_samples, "presets": args.presets,
                "scenes": args.scenes, "quick": args.quick, "solver": args.solver,
                "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python "
                           f"{platform.python_version()}, bpy {bpy.app.version_string}"}
    from radiosity_baker.addon import is_registered

    registered_before = is_registered()
    results: dict = {}
    failed = False
    t0 = time.perf_counter()
    try:
        for stem in args.scenes:
            name = os.path.splitext(os.path.basename(stem))[0]
            print(f"[{time.perf_counter() - t0:6.0f} s] {name}", flush=True)
            with tempfile.TemporaryDirectory(prefix=f"speed_{name}_") as tmp:
                try:
                    results[name] = bench_scene(stem, args, tmp)
                except BenchError as e:
                    print(f"  {name}: FAILED: {e}", flush=True)
                    results[name] = {"error": str(e)}
            # a preset our memory check refuses is a measured outcome (listed in the table),
            # not a failure of the benchmark
            failed |= "error" in results[name] or any(
                "budget" not in f["error"] for f in results[name].get("failures", ())
            )
            write_outputs(results, settings, args.out)
            if "error" not in results[name]:
                print("  " + _crossover_line(results[name]), flush=True)
    finally:
        import radiosity_baker

        if not registered_before and is_registered():
            radiosity_baker.unregister()
    print(f"wrote {os.path.join(args.out, 'speed.md')}, speed.json, speed.png "
          f"({time.perf_counter() - t0:.0f} s)")
    return 1 if failed else 0


WORKERS = {"_cycles": _cycles_worker, "_make_scene": _make_scene_worker,
           "_in_blender": _in_blender_worker}

if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] in WORKERS:
        sys.exit(WORKERS[sys.argv[1]](sys.argv[2:]))
    sys.exit(main())
