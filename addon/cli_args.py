"""The command line's arguments: the parser, its checks of values and its help."""

from __future__ import annotations

import argparse
import math

from ..core.model.settings import DEFAULT_TEXEL_BUDGET, MIN_TEXEL_BUDGET, MODES, PRESETS, SOLVERS
from ..core.output.encode import CLI_NAMES as FORMAT_NAMES

PROG = "radiosity_baker"
MIN_RESOLUTION, MAX_RESOLUTION = 8, 8192


class UsageError(Exception):
    """Bad arguments or input files (exit code 2)."""


class CliParser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def resolution_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not MIN_RESOLUTION <= value <= MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(
            f"{value} is outside {MIN_RESOLUTION}..{MAX_RESOLUTION}"
        )
    return value


def budget_arg(text: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and MIN_TEXEL_BUDGET <= value <= 2**31 - 1):
        raise argparse.ArgumentTypeError(
            f"must be a number of texels from {MIN_TEXEL_BUDGET} to {2**31 - 1}, not {text!r}"
        )
    return int(value)


def density_arg(text: str) -> float:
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


def add_bake_arguments(bake: argparse.ArgumentParser) -> None:
    bake.add_argument("inputs", nargs="+", metavar="SCENE.blend",
                      help="input .blend files, baked in turn; a failed one does not stop the "
                           "others (each writes its own DIR/<stem>/, never the input)")
    bake.add_argument("--out", required=True, metavar="DIR",
                      help="output folder; each input gets DIR/<stem>/ with one EXR per object, "
                           "<stem>.blend (a copy with the Lightmap UVs) and report.json")
    bake.add_argument("--preset", choices=PRESETS,
                      help="quality preset (default: the file's setting)")
    size = bake.add_mutually_exclusive_group()
    size.add_argument("--resolution", type=resolution_arg, metavar="N",
                      help=f"every baked object's lightmap is N x N texels "
                           f"({MIN_RESOLUTION}..{MAX_RESOLUTION}; overrides per-object sizes)")
    size.add_argument("--texels-per-meter", type=density_arg, metavar="T",
                      help="size each lightmap from the object's surface area at T texels per "
                           "metre, with no texel budget (default: the file's setting, "
                           "automatic: its density within its texel budget)")
    bake.add_argument("--texel-budget", type=budget_arg, metavar="N",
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
    bake.add_argument("--memory-budget", type=density_arg, metavar="GIB",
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
    bake.add_argument("--gltf", action="store_true",
                      help="also write DIR/<stem>/<stem>.glb (Blender's glTF exporter): the "
                           "Lightmap UVs as TEXCOORD_1, each baked object's irradiance as an "
                           "8-bit sRGB PNG in MOZ_lightmap {index, texCoord 1, intensity} on "
                           "its own copy of each material (engine radiance = texel * "
                           "intensity * albedo / pi, three.js lightMap / lightMapIntensity)")
    bake.add_argument("--directional", action="store_true",
                      help="also write directional lightmaps: per object <name>_sh_l0, _sh_l1x, "
                           "_sh_l1y, _sh_l1z.exr, the L1 spherical-harmonic coefficients of the "
                           "irradiance (E(n)/pi = 0.282095 L00 + 0.325735 L1 . n, world axes)")
    bake.add_argument("--ao", action="store_true",
                      help="also write an ambient-occlusion map per object, <name>_ao.png "
                           "(8-bit linear grey: the share of the cosine-weighted hemisphere "
                           "open within --ao-distance, as Cycles' AO bake)")
    bake.add_argument("--ao-distance", type=density_arg, metavar="D",
                      help="occlusion distance of --ao in scene units (default: the world's "
                           "AO distance, 10 without a world)")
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


def bake_parser(prog: str, sub=None) -> argparse.ArgumentParser:
    kwargs = dict(
        description="Bake diffuse global illumination (emissive materials, lights, world) "
                    "into one float lightmap per object.",
        epilog=EXIT_CODES + "\n\n" + OUTPUT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if sub is None:
        bake = CliParser(prog=prog, **kwargs)
    else:
        bake = sub.add_parser("bake", help="bake the lightmaps of one or more .blend files",
                              **kwargs)
    add_bake_arguments(bake)
    return bake


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The ``python -m radiosity_baker`` parser (one command, ``bake``)."""
    parser = CliParser(prog=prog, description="Bake diffuse global illumination into lightmaps.",
                     epilog=f"run '{prog} bake --help' for the options")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=CliParser)
    bake_parser(prog, sub=sub)
    return parser
