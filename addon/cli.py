"""Command line: ``python -m radiosity_baker bake SCENE.blend [...] --out DIR [options]``.

The same command is registered with Blender (4.2+) as ``blender -c radiosity_bake SCENE.blend
[...] --out DIR [options]``. Per input it writes ``DIR/<stem>/``: one float EXR per baked
object, ``<stem>.blend`` (a copy of the scene with the Lightmap UVs and the images, linked by
relative paths) and ``report.json``. The input files are never written. Inputs are baked in
turn; a failed one does not stop the others.

Output: progress bars on stderr (when stderr is a terminal, or with ``--progress``), one result
line per baked file on stdout and, for several inputs, a summary. ``--quiet`` prints only
errors; ``--json-progress`` prints JSON lines on stdout (see :class:`_Run`). Errors are one line
each on stderr. Exit code: 0 when every input was baked, else the largest per-file code
(2 bad arguments or input file, 1 the bake itself failed); 130 when interrupted (Ctrl+C).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time

import bpy

from ..core.model.errors import RadiosityError
from ..core.model.progress import Progress, eta_seconds
from ..core.model.settings import DEFAULT_TEXEL_BUDGET, MIN_TEXEL_BUDGET, MODES, PRESETS, SOLVERS

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.output.encode import CLI_NAMES as FORMAT_NAMES
from . import paths, pipeline
from .blender.images import ATLAS_RECTS, output_options

PROG = "radiosity_baker"
BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")
"""Uncompressed, gzip- and zstd-compressed .blend files start with one of these."""
MIN_RESOLUTION, MAX_RESOLUTION = 8, 8192
REPORT_KEYS = ("objects", "timings", "rays", "patches", "solver", "energy", "cache",
               "settings", "warnings")


class UsageError(Exception):
    """Bad arguments or input files (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def _resolution(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not MIN_RESOLUTION <= value <= MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(
            f"{value} is outside {MIN_RESOLUTION}..{MAX_RESOLUTION}"
        )
    return value


def _budget(text: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and MIN_TEXEL_BUDGET <= value <= 2**31 - 1):
        raise argparse.ArgumentTypeError(
            f"must be a number of texels from {MIN_TEXEL_BUDGET} to {2**31 - 1}, not {text!r}"
        )
    return int(value)


def _density(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text!r}")
    return value


EXIT_CODES = """exit codes:
  0    every input was baked
  1    a bake failed (for example no emitters, or the lightmap does not fit)
  2    bad arguments, or an input file is missing or not a .blend file
  130  interrupted (Ctrl+C); the interrupted file's outputs are not written
with several inputs the exit code is the largest of the failed files' codes."""

OUTPUT_HELP = """output:
  stdout  one line per baked file ("NAME: N lightmaps -> DIR/<stem> (T s)"); with several
          inputs a summary of every file's result at the end
  stderr  progress bars (when stderr is a terminal, or with --progress) and errors, one line
          each ("radiosity_baker: error: ..."); with several inputs and a failure a last line
          "radiosity_baker: error: K of N files failed: ..."
--quiet prints only the errors; --json-progress prints only JSON lines on stdout (events
"start", "progress", "done", "error", "summary") and the errors on stderr."""


def _add_bake_arguments(bake: argparse.ArgumentParser) -> None:
    bake.add_argument("inputs", nargs="+", metavar="SCENE.blend",
                      help="input .blend files, baked in turn; a failed one does not stop the "
                           "others (each writes its own DIR/<stem>/, never the input)")
    bake.add_argument("--out", required=True, metavar="DIR",
                      help="output folder; each input gets DIR/<stem>/ with one EXR per object, "
                           "<stem>.blend (a copy with the Lightmap UVs) and report.json")
    bake.add_argument("--preset", choices=PRESETS,
                      help="quality preset (default: the file's setting)")
    size = bake.add_mutually_exclusive_group()
    size.add_argument("--resolution", type=_resolution, metavar="N",
                      help=f"every baked object's lightmap is N x N texels "
                           f"({MIN_RESOLUTION}..{MAX_RESOLUTION}; overrides per-object sizes)")
    size.add_argument("--texels-per-meter", type=_density, metavar="T",
                      help="size each lightmap from the object's surface area at T texels per "
                           "metre, with no texel budget (default: the file's setting, "
                           "automatic: its density within its texel budget)")
    bake.add_argument("--texel-budget", type=_budget, metavar="N",
                      help="automatic size: texel density lowered where needed so that all "
                           "lightmaps together hold at most about N texels (default: the "
                           f"file's setting, {DEFAULT_TEXEL_BUDGET:,} in a new file)")
    bake.add_argument("--objects", nargs="+", metavar="NAME",
                      help="bake only these mesh objects (all others still occlude and "
                           "reflect); every input must have them")
    bake.add_argument("--solver", choices=SOLVERS,
                      help="dense form factors, hierarchical links between clusters (large "
                           "scenes: memory and time about N log N), or auto: dense up to "
                           "12,000 patches within the memory budget (default: the file's "
                           "setting, else auto)")
    bake.add_argument("--memory-budget", type=_density, metavar="GIB",
                      help="memory in GiB the patch interactions may use (default: the file's "
                           "setting, else half of the free memory)")
    bake.add_argument("--mode", choices=MODES,
                      help="what the texels store: outgoing radiance, or irradiance / pi "
                           "without albedo and emission (default: the file's setting)")
    bake.add_argument("--format", choices=tuple(FORMAT_NAMES), metavar="FORMAT",
                      help="file format of the lightmaps: exr (32-bit float RGBA), exr-half "
                           "(16-bit half RGBA), hdr (Radiance RGBE, no alpha), png-rgbm (8-bit "
                           "RGBM, rgb = 8 * a * rgb, linear) or png-logluv (8-bit LogLuv as "
                           "three.js LogLuvEncoding); the PNGs hold the encoded bytes exactly "
                           "(default: the file's setting, else exr)")
    bake.add_argument("--atlas", action="store_true",
                      help="pack all baked objects' lightmaps into one texture atlas.<ext>; "
                           "the Lightmap UVs of the copy point into it and report.json gives "
                           "each object's atlas_rect [x0, y0, w, h] (texels, y from the bottom)")
    bake.add_argument("--cache", action="store_true",
                      help="keep geometry terms in DIR/.cache: a re-bake whose geometry, UVs "
                           "and light layout did not change (only light colours / powers, "
                           "emission, albedo, world colour) casts no rays")
    shown = bake.add_mutually_exclusive_group()
    shown.add_argument("--quiet", "-q", action="store_true",
                       help="print nothing but errors (and, with several inputs, a last "
                            "summary line on stderr when any failed)")
    shown.add_argument("--json-progress", action="store_true",
                       help="print one JSON object per line on stdout (events start, progress, "
                            "done, error, summary) for build machines, and nothing else there; "
                            "errors still go to stderr, one line each")
    shown.add_argument("--progress", action="store_true",
                       help="show the progress bars on stderr even when it is not a terminal "
                            "(by default they are shown on a terminal only)")


def _bake_parser(prog: str, sub=None) -> argparse.ArgumentParser:
    kwargs = dict(
        description="Bake diffuse global illumination (emissive materials, lights, world) "
                    "into one float lightmap per object.",
        epilog=EXIT_CODES + "\n\n" + OUTPUT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if sub is None:
        bake = _Parser(prog=prog, **kwargs)
    else:
        bake = sub.add_parser("bake", help="bake the lightmaps of one or more .blend files",
                              **kwargs)
    _add_bake_arguments(bake)
    return bake


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The ``python -m radiosity_baker`` parser (one command, ``bake``)."""
    parser = _Parser(prog=prog, description="Bake diffuse global illumination into lightmaps.",
                     epilog=f"run '{prog} bake --help' for the options")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=_Parser)
    _bake_parser(prog, sub=sub)
    return parser


def _fail(message: str, code: int) -> int:
    text = " ".join(str(message).split())
    print(f"{PROG}: error: {text}", file=sys.stderr)
    return code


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


def _clean_json(value):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean_json(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalar or array
        return _clean_json(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_json(path: str, data: dict) -> None:
    tmp = path + ".tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(_clean_json(data), f, indent=2, ensure_ascii=False)
            f.write("\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _ensure_registered() -> None:
    from . import is_registered, register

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


def _bake_one(args, path: str, stem: str, out: str, progress: _FileProgress) -> dict:
    t0 = time.perf_counter()
    progress.step("open", 0.0)
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
    except RuntimeError as e:
        raise UsageError(f"{path}: cannot open ({e})") from None
    scene = bpy.context.scene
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
    progress.step("prepare", _FileProgress.PREPARE)  # Lightmap UVs and reading the scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    cache = None
    if args.cache:
        from ..core.pipeline.cache import GeometryCache

        cache = GeometryCache(directory=paths.child_path(out, ".cache"))
    lo, hi = _FileProgress.PREPARE, _FileProgress.CORE[0]
    result, images, report = pipeline.bake_scene(
        scene, depsgraph, objects, sub, progress=progress, cache=cache,
        prepare_step=lambda f: progress.step("prepare", lo + (hi - lo) * f))

    progress.step("save", _FileProgress.CORE[1])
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


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class _Run:
    """Where the command line's output goes: progress, results, errors and the summary.

    ``mode`` is ``"bars"`` (tqdm bars on stderr, results on stdout), ``"plain"`` (results on
    stdout, no progress: the default when stderr is not a terminal), ``"quiet"`` (errors
    only) or ``"json"``: one JSON object per line on stdout, nothing else there (Blender's own
    messages are sent to stderr meanwhile)::

        {"event": "start", "file": F, "index": i, "count": n}           # i = 1..n
        {"event": "progress", "file": F, "stage": S, "fraction": x, "elapsed": s}
        {"event": "done", "file": F, "seconds": s, "lightmaps": k, "out": DIR/<stem>,
         "report": DIR/<stem>/report.json, "warnings": [...]}
        {"event": "error", "file": F, "message": M, "code": c}  # F null: not one file's
        {"event": "summary", "files": n, "baked": [F...], "failed": [F...],
         "skipped": [F...], "exit_code": c}

    ``F`` is the input as given on the command line; ``x`` rises monotonically from 0 to 1 per
    file (stages open, prepare, the core's patches / rays / visibility / solve / texels, save);
    ``elapsed`` and ``seconds`` count from the file's start. Errors are also written to
    stderr, one line each, in every mode.
    """

    def __init__(self, mode: str):
        self.mode = mode
        self._lock = threading.Lock()
        self._json_fd = None
        self._saved_stdout = None
        self._stdout = None

    # Blender prints "Read blend: ..." and "Info: Saved copy ..." on file descriptor 1: in the
    # quiet modes that goes to /dev/null (quiet) or to stderr (json) while the bakes run
    # (from C, and through Python's sys.stdout for operator reports): in the quiet modes that
    # goes to /dev/null (quiet) or to stderr (json) while the bakes run
    def __enter__(self):
        if self.mode not in ("quiet", "json"):
            return self
        self._stdout = sys.stdout
        sys.stdout = sys.stderr if self.mode == "json" else open(os.devnull, "w")
        try:
            self._stdout.flush()
            saved = os.dup(1)
        except (AttributeError, ValueError, OSError):
            return self  # no file descriptor 1: nothing more to silence
        try:
            os.dup2(2 if self.mode == "json" else _devnull(), 1)
        except OSError:
            os.dup2(_devnull(), 1)
        self._saved_stdout = saved
        if self.mode == "json" and _fd(self._stdout) == 1:
            self._json_fd = saved  # JSON lines go to the real stdout
        return self

    def __exit__(self, *exc):
        if self._stdout is None:
            return False
        quiet_file, sys.stdout, self._stdout = sys.stdout, self._stdout, None
        if quiet_file is not sys.stderr:
            quiet_file.close()
        if self._saved_stdout is not None:
            os.dup2(self._saved_stdout, 1)
            os.close(self._saved_stdout)
            self._saved_stdout = self._json_fd = None
        return False

    def event(self, **fields) -> None:
        if self.mode != "json":
            return
        line = json.dumps(_clean_json(fields), ensure_ascii=False) + "\n"
        with self._lock:
            if self._json_fd is not None:
                data = line.encode("utf-8")
                while data:
                    data = data[os.write(self._json_fd, data):]
            else:
                stream = self._stdout or sys.stdout
                stream.write(line)
                stream.flush()

    def result(self, text: str) -> None:
        if self.mode in ("bars", "plain"):
            print(text, flush=True)

    def error(self, file, message: str, code: int) -> int:
        text = " ".join(str(message).split()) if file is None else _reason(message, file)
        self.event(event="error", file=file, message=text, code=code)
        return _fail(message, code)


def _fd(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, ValueError, OSError):
        return None


_DEVNULL = None


def _devnull() -> int:
    global _DEVNULL
    if _DEVNULL is None:
        _DEVNULL = os.open(os.devnull, os.O_WRONLY)
    return _DEVNULL


class _FileProgress(Progress):
    """The progress of one input: a tqdm bar, JSON progress events, or nothing.

    The core's fractions (0..1) are mapped into ``CORE``; the command line's own stages
    (open, prepare, save) fill the rest, so the fraction rises from 0 to 1 once per file and
    never goes back.
    """

    PREPARE = 0.02
    # (unwrapping and reading took 8-13 % of the corpus bakes, saving under 1 %)
    CORE = (0.10, 0.99)
    MIN_STEP = 0.01
    """JSON progress events are sent when the stage changes or the fraction rose this much,"""
    MAX_QUIET = 2.0
    """or it rose at all and the last event is this many seconds old (a stage whose checks
    come every 3 s then still shows a line within 5 s)."""

    def __init__(self, run: _Run, file: str, label: str):
        self.run = run
        self.file = file
        self.label = label
        self.t0 = time.perf_counter()
        self.fraction = 0.0
        self.stage = None
        self._sent = (None, -1.0, 0.0)
        self._bar = None
        self._lock = threading.Lock()

    def update(self, stage: str, fraction: float) -> None:
        lo, hi = self.CORE
        f = float(fraction)
        f = 0.0 if not math.isfinite(f) else min(1.0, max(0.0, f))
        self.step(stage, lo + (hi - lo) * f)

    def step(self, stage: str, fraction: float) -> None:
        with self._lock:
            fraction = max(self.fraction, min(1.0, float(fraction)))
            changed = stage != self.stage
            self.fraction, self.stage = fraction, stage
            if self.run.mode == "json":
                _, last, when = self._sent
                now = time.perf_counter() - self.t0
                finished = fraction == 1.0 and last < 1.0
                quiet = now - when >= self.MAX_QUIET and fraction > last
                if changed or finished or quiet or fraction - last >= self.MIN_STEP:
                    self._sent = (stage, fraction, now)
                    eta = eta_seconds(now, fraction)
                    self.run.event(event="progress", file=self.file, stage=stage,
                                   fraction=round(fraction, 4), elapsed=round(now, 3),
                                   eta=None if eta is None else round(eta, 1))
            elif self.run.mode == "bars" and stage != "open":
                # not during "open": Blender prints "Read blend: ..." on stdout meanwhile
                self._draw(stage, fraction, changed)

    def _draw(self, stage: str, fraction: float, changed: bool) -> None:
        ticks = int(round(fraction * 1000))
        if self._bar is None:
            self._bar = _make_bar(f"{self.label}: {stage}", self.t0, ticks)
            return
        if changed:
            self._bar.set_description_str(f"{self.label}: {stage}", refresh=False)
        if changed or ticks == 1000:
            self._bar.n = ticks
            self._bar.refresh()
        else:
            self._bar.update(ticks - self._bar.n)  # drawn at most every mininterval

    def close(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()  # leave=False: the result or error line takes its place
                self._bar = None


def _make_bar(desc: str, t0: float, ticks: int):
    try:
        from tqdm import tqdm
    except ImportError:  # a Blender without the tqdm wheel: one line per stage instead
        return _StageLines(desc, ticks)
    try:  # tqdm draws nothing on a terminal of size 0 x 0 (some pseudo-terminals): fix it
        size = os.get_terminal_size(sys.stderr.fileno())
        sized = size.columns > 0 and size.lines > 0
    except (AttributeError, ValueError, OSError):
        sized = False
    fixed = {} if sized else {"ncols": 100, "nrows": 20}
    bar = tqdm(total=1000, initial=ticks, desc=desc, file=sys.stderr, leave=False,
               dynamic_ncols=sized,
               mininterval=0.2, **fixed,
               bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")
    bar.start_t -= time.perf_counter() - t0  # elapsed counts from the file's start
    return bar


class _StageLines:
    """Stand-in for a tqdm bar: prints ``LABEL: STAGE NN%`` on stderr when the stage changes."""

    def __init__(self, desc: str, ticks: int):
        self.n = ticks
        self.desc = desc
        self.refresh()

    def set_description_str(self, desc, refresh=True):
        self.desc = desc

    def update(self, k):
        self.n += k

    def refresh(self):
        print(f"{self.desc} {self.n / 10:3.0f}%", file=sys.stderr, flush=True)

    def close(self):
        pass


# --------------------------------------------------------------------------------------------
# entry points


def _mode(args) -> str:
    if args.json_progress:
        return "json"
    if args.quiet:
        return "quiet"
    if args.progress or _isatty(sys.stderr):
        return "bars"
    return "plain"


def main(argv=None, prog: str | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 bake failed, 2 bad input,
    130 interrupted; with several inputs the largest code of the failed files).

    ``prog`` set: ``argv`` holds the bake command's arguments only (``blender -c``).
    """
    try:
        parser = build_parser() if prog is None else _bake_parser(prog)
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help
            return e.code if isinstance(e.code, int) else 0
        run = _Run(_mode(args))
    except UsageError as e:
        return _fail(str(e), 2)
    with run:
        try:
            return _run(args, run)
        except UsageError as e:
            return run.error(None, str(e), 2)
        except KeyboardInterrupt:
            return run.error(None, "interrupted (Ctrl+C)", 130)


def _run(args, run: _Run) -> int:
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
        progress = _FileProgress(run, given, name)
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


def _summary(inputs, results, run: _Run) -> int:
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
                lines.append(f"  FAILED  {given} (exit {c}): {_reason(info, given)}")
        lines += [f"  skipped {given}" for given in skipped]
        print("\n".join(lines), flush=True)
    if failed:
        names = ", ".join(failed)
        _fail(f"{len(failed)} of {len(inputs)} files failed: {names}", code)
    return code


def _reason(message: str, given: str) -> str:
    """``message`` on one line without a leading ``<file>: `` (the summary names the file)."""
    text = " ".join(str(message).split())
    path = os.path.abspath(given)
    for prefix in (given, path, os.path.basename(path)):
        if text.startswith(prefix + ": "):
            return text[len(prefix) + 2:]
    return text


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


def is_cli_registered() -> bool:
    """True while the ``radiosity_bake`` command is registered by :func:`register_cli`."""
    return _cli_handle is not None
