"""Command line: ``python -m radiosity_baker bake SCENE.blend [...] --out DIR [options]``.

The same command is registered with Blender (4.2+) as ``blender -c radiosity_bake SCENE.blend
[...] --out DIR [options]``. Per input it writes ``DIR/<stem>/``: one float EXR per baked
object, ``<stem>.blend`` (a copy of the scene with the Lightmap UVs and the images, linked by
relative paths) and ``report.json``. The input files are never written. Inputs are baked in
turn; a failed one does not stop the others.

Output: progress bars on stderr (when stderr is a terminal, or with ``--progress``), one result
line per baked file on stdout and, for several inputs, a summary. ``--quiet`` prints only
errors; ``--json-progress`` prints JSON lines on stdout (see :class:`Run`). Errors are one line
each on stderr. Exit code: 0 when every input was baked, else the largest per-file code
(2 bad arguments or input file, 1 the bake itself failed); 130 when interrupted (Ctrl+C).
"""

from __future__ import annotations

import json
import os
import sys
import time

import bpy

from ..core.model.errors import RadiosityError

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.output.encode import CLI_NAMES as FORMAT_NAMES
from . import paths, pipeline
from .blender.images import ATLAS_RECTS, output_options
from .cli_args import UsageError, bake_parser, build_parser
from .cli_progress import FileProgress, Run, clean_json, fail, isatty, reason_text

BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")
"""Uncompressed, gzip- and zstd-compressed .blend files start with one of these."""
REPORT_KEYS = ("objects", "timings", "rays", "patches", "solver", "energy", "cache",
               "settings", "warnings")


def _stem(given: str) -> str:
    path = os.path.abspath(given)
    return paths.sanitize_stem(os.path.splitext(os.path.basename(path))[0], "scene")


def _check_stems(inputs: list[str]) -> list[str]:
    """The sanitised stem of every input; two inputs with one DIR/<stem> are a usage error."""
    out = []
    stems: dict[str, str] = {}
    for given in inputs:
        stem = _stem(given)
        if stem.casefold() in stems:
            raise UsageError(
                f"{given} and {stems[stem.casefold()]} would both write to DIR/{stem}: "
                "bake them in separate runs"
            )
        stems[stem.casefold()] = given
        out.append(stem)
    return out


def _check_input(given: str) -> str:
    """The absolute path of ``given`` after checking it is a readable .blend file."""
    path = os.path.abspath(given)
    if not os.path.exists(path):
        raise UsageError(f"{given}: no such file")
    if not os.path.isfile(path):
        raise UsageError(f"{given}: not a file")
    if not path.lower().endswith(".blend"):
        raise UsageError(f"{given}: not a .blend file")
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as e:
        raise UsageError(f"{given}: cannot read ({e.strerror})") from None
    if not head.startswith(BLEND_MAGIC):
        raise UsageError(f"{given}: not a .blend file (unknown header)")
    return path


def _write_json(path: str, data: dict) -> None:
    tmp = path + ".tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(clean_json(data), f, indent=2, ensure_ascii=False)
            f.write("\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _ensure_registered() -> None:
    from . import is_registered, register  # noqa: PLC0415 - the package imports cli

    if not is_registered():
        register()


def _select_objects(names, view_layer, given: str):
    if not names:
        return None
    objects = []
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise UsageError(f"{given}: no object named {name!r}")
        if obj.type != "MESH":
            raise UsageError(f"{given}: object {name!r} is a {obj.type.lower()}, not a mesh")
        if view_layer.objects.get(name) is None:
            raise UsageError(f"{given}: object {name!r} is not in the scene's view layer")
        if obj not in objects:
            objects.append(obj)
    return objects


def apply_options(args, scene) -> None:
    """Set the open file's bake settings (``scene.radiosity``, and with ``--resolution`` every
    local object's own size) from the parsed command line, as a bake with those options does
    (the file itself is never saved: the CLI bakes into a copy)."""
    props = scene.radiosity
    if args.preset is not None:
        props.preset = args.preset
    if args.mode is not None:
        props.mode = args.mode
    if getattr(args, "solver", None) is not None:
        props.solver = args.solver.upper()
    if getattr(args, "memory_budget", None) is not None:
        props.memory_budget_gib = args.memory_budget
    if getattr(args, "format", None) is not None:
        props.output_format = FORMAT_NAMES[args.format]
    if getattr(args, "atlas", False):
        props.atlas = True
    if args.resolution is not None:
        props.resolution_mode = "FIXED"
        props.resolution = args.resolution
        for obj in bpy.data.objects:  # --resolution beats per-object sizes (in the copy only)
            if obj.library is None:
                obj.radiosity.resolution = 0
    elif getattr(args, "texel_budget", None) is not None:
        props.resolution_mode = "AUTO"
        props.texel_budget = args.texel_budget
        if args.texels_per_meter is not None:
            props.texels_per_meter = args.texels_per_meter
    elif args.texels_per_meter is not None:
        props.resolution_mode = "DENSITY"
        props.texels_per_meter = args.texels_per_meter


def _bake_one(args, path: str, stem: str, out: str, progress: FileProgress) -> dict:
    t0 = time.perf_counter()
    progress.step("open", 0.0)
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
    except RuntimeError as e:
        raise UsageError(f"{path}: cannot open ({e})") from None
    scene = bpy.context.scene
    apply_options(args, scene)
    view_layer = bpy.context.view_layer
    objects = _select_objects(args.objects, view_layer, path)

    try:
        sub = paths.child_path(out, stem)
        blend_out = paths.child_path(sub, stem + ".blend")
        report_out = paths.child_path(sub, "report.json")
    except ValueError as e:
        raise UsageError(str(e)) from None
    if os.path.realpath(blend_out) == os.path.realpath(path):
        raise UsageError(f"{path}: the output {blend_out} would overwrite the input")
    created = paths.ensure_writable_dir(sub)
    try:
        if not paths.is_inside(out, sub):
            raise UsageError(f"refusing to write {sub!r} outside {out!r}")
        return _bake_into(args, path, scene, objects, out, sub, blend_out, report_out, t0,
                          progress)
    except BaseException:
        paths.remove_empty_dirs(created)  # a failed first bake leaves no empty DIR/<stem>
        raise


def _bake_into(args, path, scene, objects, out, sub, blend_out, report_out, t0,
               progress) -> dict:
    progress.step("prepare", FileProgress.PREPARE)  # Lightmap UVs and reading the scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    cache = None
    if args.cache:
        from ..core.pipeline.cache import GeometryCache  # noqa: PLC0415 - the core on first use

        cache = GeometryCache(directory=paths.child_path(out, ".cache"))
    lo, hi = FileProgress.PREPARE, FileProgress.CORE[0]
    gltf = bool(getattr(args, "gltf", False))
    result, images, report = pipeline.bake_scene(
        scene, depsgraph, objects, sub, progress=progress, cache=cache,
        prepare_step=lambda f: progress.step("prepare", lo + (hi - lo) * f),
        keep_irradiance=gltf, directional=bool(getattr(args, "directional", False)),
        ao=bool(getattr(args, "ao", False)), ao_distance=getattr(args, "ao_distance", None))

    progress.step("save", FileProgress.CORE[1])
    for name, entry in report["objects"].items():
        image = entry["image"]
        if image is None or not paths.is_inside(sub, os.path.join(sub, image)):
            raise RadiosityError(f"the image of {name!r} was not written inside {sub}")
    try:
        bpy.ops.wm.save_as_mainfile(filepath=blend_out, copy=True, relative_remap=True,
                                    compress=True)
    except RuntimeError as e:
        raise RadiosityError(f"cannot save {blend_out} ({e})") from None
    _output_report(report, images, scene.radiosity)
    if gltf:
        glb = paths.child_path(sub, os.path.splitext(os.path.basename(blend_out))[0] + ".glb")
        report["gltf"] = pipeline.export_gltf(scene, glb)
    ordered = {k: report[k] for k in REPORT_KEYS if k in report}
    ordered.update({k: v for k, v in report.items() if k not in ordered})
    ordered["input"] = os.path.basename(path)
    ordered["blend"] = os.path.basename(blend_out)
    _write_json(report_out, ordered)
    progress.step("save", 1.0)
    return {"seconds": time.perf_counter() - t0, "lightmaps": len(images), "out": sub,
            "report": report_out, "warnings": list(report.get("warnings", []))}


def _output_report(report: dict, images: dict, props) -> None:
    """Add ``format`` (the --format name), ``atlas`` (its image and size, or None) and, for
    an atlas, each object's ``atlas_rect`` ``[x0, y0, w, h]`` to the report."""
    key = output_options(props)["output_format"]
    report["format"] = next((n for n, k in FORMAT_NAMES.items() if k == key), key)
    report["atlas"] = None
    for name, entry in report["objects"].items():
        img = images.get(name)
        rects = img.get(ATLAS_RECTS) if img is not None else None
        if rects is None or name not in rects:
            continue
        entry["atlas_rect"] = [int(v) for v in rects[name]]
        report["atlas"] = {"image": entry["image"], "resolution": [int(v) for v in img.size]}


# --------------------------------------------------------------------------------------------
# what the command line shows


# --------------------------------------------------------------------------------------------
# entry points


def _mode(args) -> str:
    if args.json_progress:
        return "json"
    if args.quiet:
        return "quiet"
    if args.progress or isatty(sys.stderr):
        return "bars"
    return "plain"


def main(argv=None, prog: str | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 bake failed, 2 bad input,
    130 interrupted; with several inputs the largest code of the failed files).

    ``prog`` set: ``argv`` holds the bake command's arguments only (``blender -c``).
    """
    try:
        parser = build_parser() if prog is None else bake_parser(prog)
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help
            return e.code if isinstance(e.code, int) else 0
        run = Run(_mode(args))
    except UsageError as e:
        return fail(str(e), 2)
    with run:
        try:
            return _run(args, run)
        except UsageError as e:
            return run.error(None, str(e), 2)
        except KeyboardInterrupt:
            return run.error(None, "interrupted (Ctrl+C)", 130)


def _run(args, run: Run) -> int:
    stems = _check_stems(args.inputs)  # an argument problem: nothing is baked
    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    checked = []
    for given in args.inputs:
        try:
            checked.append((_check_input(given), None))
        except UsageError as e:
            checked.append((None, e))
    if any(path is not None for path, _ in checked):
        try:
            paths.ensure_writable_dir(out)
        except RadiosityError as e:
            raise UsageError(f"--out {args.out}: {e}") from None
        except OSError as e:
            raise UsageError(f"--out {args.out}: {e.strerror or e}") from None
        _ensure_registered()

    count = len(args.inputs)
    results: list[tuple[str, int, dict | str]] = []  # (input, code, done info or message)
    interrupted = False
    for index, (given, stem, (path, problem)) in enumerate(
            zip(args.inputs, stems, checked, strict=True), 1):
        name = os.path.basename(path or os.path.abspath(given))
        run.event(event="start", file=given, index=index, count=count)
        if problem is not None:
            run.error(given, str(problem), 2)
            results.append((given, 2, str(problem)))
            continue
        progress = FileProgress(run, given, name)
        code, message = 0, None
        try:
            info = _bake_one(args, path, stem, out, progress)
        except UsageError as e:
            code, message = 2, str(e)
        except RadiosityError as e:
            code, message = 1, f"{name}: {e}"
        except OSError as e:
            where = f"{e.filename}: " if e.filename else f"{name}: "
            code, message = 2, f"{where}{e.strerror or e}"
        except KeyboardInterrupt:
            # the open file is a throwaway copy of the input; files are written under
            # temporary names and renamed, so an interrupt leaves no half-written output
            code, message = 130, ("interrupted (Ctrl+C): the outputs of the interrupted bake "
                                  "were not written")
            interrupted = True
        except Exception as e:  # a bug: report it on one line and go on with the next file
            code, message = 1, f"{name}: internal error ({type(e).__name__}: {e})"
        finally:
            progress.close()
        if code:
            run.error(given, message, code)
            results.append((given, code, message))
            if interrupted:
                break
            continue
        results.append((given, 0, info))
        run.event(event="done", file=given, seconds=round(info["seconds"], 3),
                  lightmaps=info["lightmaps"], out=info["out"], report=info["report"],
                  warnings=info["warnings"])
        run.result(f"{name}: {info['lightmaps']} lightmaps -> {info['out']} "
                   f"({info['seconds']:.1f} s)")
    return _summary(args.inputs, results, run)


def _summary(inputs, results, run: Run) -> int:
    code = max((c for _, c, _ in results), default=0)
    if any(c == 130 for _, c, _ in results):
        code = 130
    baked = [g for g, c, _ in results if c == 0]
    failed = [g for g, c, _ in results if c != 0]
    skipped = list(inputs[len(results):])
    run.event(event="summary", files=len(inputs), baked=baked, failed=failed, skipped=skipped,
              exit_code=code)
    if len(inputs) < 2:
        return code  # the result or error line is the summary
    if run.mode in ("bars", "plain"):
        lines = [f"summary: {len(inputs)} files, {len(baked)} baked, {len(failed)} failed"
                 + (f", {len(skipped)} not started" if skipped else "")]
        for given, c, info in results:
            if c == 0:
                lines.append(f"  ok      {given} ({info['lightmaps']} lightmaps, "
                             f"{info['seconds']:.1f} s)")
            else:
                lines.append(f"  FAILED  {given} (exit {c}): {reason_text(info, given)}")
        lines += [f"  skipped {given}" for given in skipped]
        print("\n".join(lines), flush=True)
    if failed:
        names = ", ".join(failed)
        fail(f"{len(failed)} of {len(inputs)} files failed: {names}", code)
    return code


CLI_COMMAND = "radiosity_bake"
"""``blender -c radiosity_bake SCENE.blend [...] --out DIR [options]`` (Blender 4.2+)."""

_cli_handle = None


def blender_command(argv) -> int:
    """The ``blender -c radiosity_bake`` handler: ``argv`` are the arguments after the
    command name (the bake options; a leading ``bake`` is accepted too)."""
    argv = list(argv)
    if argv[:1] == ["bake"]:
        argv = argv[1:]
    return main(argv, prog=f"blender -c {CLI_COMMAND}")


def register_cli() -> None:
    """Register :func:`blender_command` as ``blender -c radiosity_bake`` (once; a no-op on a
    Blender without ``bpy.utils.register_cli_command``)."""
    global _cli_handle
    if _cli_handle is not None or not hasattr(bpy.utils, "register_cli_command"):
        return
    _cli_handle = bpy.utils.register_cli_command(CLI_COMMAND, blender_command)


def unregister_cli() -> None:
    """Undo :func:`register_cli`."""
    global _cli_handle
    if _cli_handle is None:
        return
    handle, _cli_handle = _cli_handle, None
    bpy.utils.unregister_cli_command(handle)


def cli_handle():
    """The handle of the ``radiosity_bake`` Blender command while it is registered, or None."""
    return _cli_handle


def is_cli_registered() -> bool:
    """True while the ``radiosity_bake`` command is registered by :func:`register_cli`."""
    return _cli_handle is not None
