"""Real-scene benchmark (issue 15 item 8): the corpus baked with the defaults and a density.

Usage::

    .venv/bin/python bench/real.py [--corpus bench/real_scenes] [--scenes zdm2_sun ...]
        [--density 2] [--rows defaults density] [--samples 16 64] [--ref-samples 256]
        [--timeout 1200] [--cycles-timeout 1200] [--no-cycles] [--keep] [--out bench/out/real]
    .venv/bin/python bench/real.py --combine A/real.json B/real.json [--out bench/out/real]

The corpus is built first by ``bench/real_scenes.py`` (see there and the README: the scenes
come from fetched snapshots and are never committed). ``--scenes`` takes the stems of the
corpus .blend files (default: every ``*.blend`` in ``--corpus``).

For each scene, two rows:

* ``defaults``: ``python -m radiosity_baker bake SCENE.blend --out DIR`` with no option at
  all (the file's settings: default preset, 32 texels per metre);
* ``density T``: the same with ``--texels-per-meter T`` (``--density``).

Each bake is one child process (``bench/speed.py`` ``run_ours``): wall time of the whole
process, peak RSS (``ru_maxrss``), and from ``report.json`` the texels (sum of the
lightmaps' w x h), the rays (``rays.total``), patches and triangles. A bake that exits
non-zero is a row with its error line; one still running after ``--timeout`` seconds is
killed and recorded as a timeout.

Against Cycles (unless ``--no-cycles``), on the row's own Lightmap UVs (each row has its own
unwrap): the masks of emitting texels, texels inside geometry and texels on coincident faces
(z-fighting, where Cycles' value is its tie-break) are computed as ``bench/speed.py`` does
(``baker_masks``; cached with the Cycles bakes of the same UVs, so other code on those UVs is
scored on the same texels: ``cached_masks``), and the ring of texels around hidden ones
(``HIDDEN_RING``, straddling the contact edge: see ``hidden_ring``) is left out too (the error
with the ring in is reported beside it), Cycles bakes COMBINED twice at ``--ref-samples`` (seeds
1, 2) as the reference and once per ``--samples`` (seed 3) as its time-versus-error ladder, one
child process each (``speed.cycles_bake``, cached in ``<out>/cycles_cache``, killed after
``--cycles-timeout``). The error is ``cycles_ref.relative_rmse``: relative RMSE against the mean
of the two references with their noise subtracted, pooled over every covered texel that is
neither emitting, hidden, in the ring nor coincident; the Cycles time at our error is read off
the fit ``error = a t^-0.5`` to the ladder (``speed.cycles_fit`` / ``speed.crossover``).

``--keep`` keeps our outputs (EXRs, the baked copy, report.json, logs) in
``<out>/runs/<scene>/`` (e.g. for ``scripts/render_preview.py``); ``--keep --reuse`` then
takes a kept row's bake and figures instead of baking again (to redo only the Cycles part
with other sample counts; the row is marked ``reused``). Writes ``<out>/real.md``,
``<out>/real.json`` and ``<out>/real.png`` after every row (a partial run still leaves a
table). Exit code 0 even when rows fail: failures are results here.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import speed  # noqa: E402

CORPUS = os.path.join(HERE, "real_scenes")
OUT = os.path.join(HERE, "out", "real")
KIB = 1024.0
OBJECT_ROWS = 8  # objects listed per row in real.md's per-object table
# texels around hidden ones left out of the error (issue 15: "hidden texels and the ring
# around them left out"); the error with them in is reported beside it
HIDDEN_RING = 1


def report_summary(report: dict) -> dict:
    """The figures a row takes from our ``report.json``."""
    objects = report.get("objects", {})
    texels = sum(int(o["resolution"][0]) * int(o["resolution"][1]) for o in objects.values())
    tris = report.get("triangles")
    if tris is None:
        tris = sum(int(o.get("triangles", 0)) for o in objects.values())
    rays = report.get("rays", {})
    solver = report.get("solver") or {}
    return {"lightmaps": len(objects), "texels": texels,
            "max_resolution": max((max(o["resolution"]) for o in objects.values()), default=0),
            "rays": rays.get("total") if isinstance(rays, dict) else rays,
            "patches": report.get("patches"), "triangles": tris,
            "solver": solver.get("method") if isinstance(solver, dict) else solver,
            "pipeline_seconds": (report.get("timings") or {}).get("pipeline"),
            "warnings": len(report.get("warnings") or [])}


def log_progress(path: str) -> dict:
    """The last ``progress`` event (stage, fraction, elapsed) and the ``error`` event's message
    in a ``--json-progress`` log of our CLI; None where there is none."""
    last, error = None, None
    try:
        with open(path, errors="replace") as f:
            lines = f.readlines()
    except OSError:
        lines = []
    for line in lines:
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if ev.get("event") == "progress":
            last = {k: ev.get(k) for k in ("stage", "fraction", "elapsed")}
        elif ev.get("event") == "error":
            error = ev.get("message")
    return {"last_progress": last, "error_message": error}


def row_args(row: str, density: float) -> list[str]:
    """CLI arguments of a row: none for ``defaults``, ``--texels-per-meter T`` for density."""
    if row == "defaults":
        return []
    if row == "density":
        return ["--texels-per-meter", f"{density:g}"]
    raise ValueError(f"unknown row {row!r}")


def cached_masks(names, res_of, cache: str, key: str, hidden_counts=None):
    """:func:`speed.baker_masks` of the open output copy, kept in ``cache`` beside the Cycles
    bakes of the same UVs (``key``): a bake of other code on the same UVs is scored on the
    same texels, and the draft bake behind the masks (minutes on a real scene) runs once.
    ``hidden_counts`` (object -> the bake's ``report.json`` ``hidden_texels``): cached masks
    whose hidden texels number otherwise were made by another hidden test and are made again
    (scored with stale masks, texels the bake fills from their neighbours count as baked:
    zdm2's 627 of them moved its error 2.47 % -> 2.41 %)."""
    path = os.path.join(cache, f"masks_{key}.npz")
    kinds = ("emitting", "hidden", "coincident")
    if os.path.exists(path):
        with np.load(path) as d:
            masks = tuple({n: d[f"{k}|{n}"] for n in names} for k in kinds)
        stale = [n for n in names if hidden_counts is not None and n in hidden_counts
                 and int(masks[1][n].sum()) != int(hidden_counts[n])]
        if not stale:
            return masks
        print(f"    masks made again: hidden texels of {stale[0]} {int(masks[1][stale[0]].sum())}"
              f" in the cache, {hidden_counts[stale[0]]} in the bake's report", flush=True)
    masks = speed.baker_masks(names, res_of)
    os.makedirs(cache, exist_ok=True)
    np.savez_compressed(path + ".tmp.npz", **{f"{k}|{n}": m[n] for k, m in zip(kinds, masks,
                                                                             strict=True)
                                              for n in names})
    os.replace(path + ".tmp.npz", path)
    return masks


def versus_cycles(run: dict, source: str, args, tmp: str) -> dict:
    """Our row's error against Cycles on its own UVs, and the Cycles ladder.

    Cycles bakes our output copy, which is the ``source`` scene with the Lightmap UV layer
    added (materials untouched), so the cache is keyed by the source file, the UVs (their
    hash and sizes) and the reference version: a bake of other code on the same UVs reuses
    the Cycles bakes."""
    import bpy
    from radiosity_baker.tests.support import cycles_ref

    with open(source, "rb") as f:
        scene_key = hashlib.sha256(f.read()).hexdigest()[:12]
    uv_hash, ours = speed.load_output(run)
    names = sorted(run["report"]["objects"])
    res_of = {n: tuple(run["report"]["objects"][n]["resolution"]) for n in names}
    bpy.ops.wm.open_mainfile(filepath=run["blend"], load_ui=False, use_scripts=False)
    key = hashlib.sha256(
        f"real|{scene_key}|{uv_hash}|{sorted(res_of.items())}|{cycles_ref.REFERENCE_VERSION}"
        .encode()).hexdigest()[:20]
    cache = os.path.join(args.out, "cycles_cache")
    t0 = time.perf_counter()
    emitting, hidden, coincident = cached_masks(names, res_of, cache, key,
                                                run["report"].get("hidden_texels"))
    mask_seconds = time.perf_counter() - t0

    def cycles(samples, seed):
        c = speed.cycles_bake(run["blend"], names, res_of, samples, seed, key, uv_hash, cache,
                              tmp, args.cycles_timeout)
        print(f"    Cycles {samples} samples seed {seed}: {c['seconds']:.1f} s"
              + (" (cached)" if c["cached"] else ""), flush=True)
        return c

    refs = [cycles(args.ref_samples, seed) for seed in speed.REF_SEEDS]
    ladder = {s: cycles(s, speed.LADDER_SEED) for s in args.samples}
    mask, with_ring = {}, {}
    ring = {n: hidden_ring(hidden[n], HIDDEN_RING) for n in names}
    for n in names:
        m = ~emitting[n] & ~hidden[n] & ~coincident[n] & (ours[n][..., 3] >= 1.0 - 1e-6)
        for c in ladder.values():
            m &= c["images"][n][..., 3] >= 1.0 - 1e-6
        with_ring[n] = m
        mask[n] = m & ~ring[n]
    ref_a, ref_b = refs[0]["images"], refs[1]["images"]
    pooled, per_object = speed.score({"ours": ours},
                                     {f"Cycles {s}": c["images"] for s, c in ladder.items()},
                                     ref_a, ref_b, mask)
    ours_err = pooled["ours"]
    # (the same with the ring's texels in: what every visible texel shows)
    ring_err = cycles_ref.relative_rmse(ours, ref_a, ref_b, with_ring)
    objects = object_errors(ours, ref_a, ref_b, mask, per_object["ours"], ours_err)
    cyc = [{"samples": s, "seconds": c["seconds"], "peak_mib": c["peak_kib"] / KIB,
            "relative_rmse": pooled[f"Cycles {s}"]["relative_rmse"]}
           for s, c in ladder.items()]
    fit = speed.cycles_fit([r["seconds"] for r in cyc], [r["relative_rmse"] for r in cyc])
    cross = speed.crossover(fit, {"preset": "row", "relative_rmse": ours_err["relative_rmse"],
                                  "error": ours_err, "seconds": run["seconds"]})
    return {"status": "ok", "relative_rmse": ours_err["relative_rmse"],
            "upper_bound": speed.upper_bound(ours_err), "error": ours_err,
            "n_texels": ours_err["n_texels"], "ref_noise_relative": ours_err["ref_noise_relative"],
            "with_ring": {"relative_rmse": ring_err["relative_rmse"],
                          "n_texels": ring_err["n_texels"]},
            "masked": {"emitting": int(sum(m.sum() for m in emitting.values())),
                       "hidden": int(sum(m.sum() for m in hidden.values())),
                       "ring": int(sum((ring[n] & with_ring[n]).sum() for n in names)),
                       "coincident": int(sum(m.sum() for m in coincident.values()))},
            "mask_seconds": mask_seconds,
            "reference": {"samples": args.ref_samples, "seeds": list(speed.REF_SEEDS),
                          "seconds": [r["seconds"] for r in refs],
                          "peak_mib": [r["peak_kib"] / KIB for r in refs]},
            "ladder": cyc, "fit": fit, "crossover": cross, "objects": objects}


def hidden_ring(hidden, width: int):
    """Texels within ``width`` texels (8-neighbourhood) of a hidden texel, not hidden
    themselves: they straddle the contact edge, where Cycles averages its samples over the
    part of the texel inside the other geometry (black) and ours fills from the visible part
    (``core.pipeline.bake``'s hidden-texel fill), so neither value is the other's to compare."""
    from scipy.ndimage import binary_dilation

    if width <= 0 or not hidden.any():
        return np.zeros_like(hidden, dtype=bool)
    return binary_dilation(hidden, structure=np.ones((3, 3), bool), iterations=width) & ~hidden


def object_errors(ours, ref_a, ref_b, mask, per_object, pooled) -> dict:
    """Per object: its texels compared, its own relative RMSE, the share of the pooled squared
    error it holds (``err2 x texels`` over the pooled sum) and the ratio of its mean to the
    reference's (a bias shows there; texel-scale error does not)."""

    total = max(pooled["err2"] * pooled["n_texels"], 1e-300)
    out = {}
    for n, e in per_object.items():
        if not e["n_texels"]:
            continue
        m = mask[n] & (ref_a[n][..., 3] >= 1.0 - 1e-6) & (ref_b[n][..., 3] >= 1.0 - 1e-6)
        ref = 0.5 * (ref_a[n][..., :3][m] + ref_b[n][..., :3][m])
        out[n] = {"n_texels": int(e["n_texels"]), "relative_rmse": e["relative_rmse"],
                  "share_err2": e["err2"] * e["n_texels"] / total,
                  "mean_ratio": float(ours[n][..., :3][m].mean() / max(ref.mean(), 1e-300))}
    return out


def bench_row(blend: str, row: str, args, tmp: str) -> dict:
    """One row: our bake (timed, in a child) and, if it worked, the comparison with Cycles."""
    stem = os.path.splitext(os.path.basename(blend))[0]
    extra = row_args(row, args.density)
    label = row if row == "defaults" else f"tpm{args.density:g}"
    out = {"scene": stem, "row": row if row == "defaults" else f"density {args.density:g}",
           "cli_args": extra}
    saved = os.path.join(tmp, label, "row.json")
    if getattr(args, "reuse", False) and os.path.isfile(saved):
        with open(saved) as f:
            done = json.load(f)  # an earlier --keep run of this row: its bake and figures
        run, figures = done["run"], done["row"]
        out.update(figures, reused=True)
        if figures["status"] != "ok":
            return out
    else:
        # --json-progress only adds progress lines to the log (the stage a killed bake was in)
        log = os.path.join(tmp, f"ours_{label}.log")
        try:
            run = speed.run_ours(blend, None, None, tmp, solver=None,
                                 extra=extra + ["--json-progress"], label=label,
                                 timeout=args.timeout)
        except speed.BenchTimeout as e:
            prog = log_progress(log)
            out.update(status="timeout", seconds=e.seconds, peak_mib=e.peak_kib / KIB,
                       message=str(e), last_progress=prog["last_progress"])
            return out
        except speed.BenchError as e:
            prog = log_progress(log)
            out.update(status="failed", message=prog["error_message"] or str(e),
                       last_progress=prog["last_progress"])
            return out
        out.update(status="ok", seconds=run["seconds"], peak_mib=run["peak_kib"] / KIB,
                   **report_summary(run["report"]))
        if getattr(args, "keep", False):
            with open(saved, "w") as f:
                json.dump({"run": run, "row": {k: v for k, v in out.items()
                                               if k not in ("scene", "row", "cli_args")}}, f)
    if args.no_cycles:
        return out
    try:
        out["cycles"] = versus_cycles(run, blend, args, tmp)
    except speed.BenchTimeout as e:
        out["cycles"] = {"status": "timeout", "message": str(e)}
    except speed.BenchError as e:
        out["cycles"] = {"status": "failed", "message": str(e)}
    return out


# --------------------------------------------------------------------------------------------
# output


def _pct(x) -> str:
    return speed._pct(x)


def _num(x, fmt="{:,}") -> str:
    return "" if x is None else fmt.format(x)


def _run_line(st: dict) -> str:
    cyc = (f"Cycles reference 2 x {st['ref_samples']} samples (seeds 1, 2), ladder (seed 3) "
           + ", ".join(str(x) for x in st["samples"]) + " samples, each Cycles bake limited to "
           f"{st['cycles_timeout']:.0f} s" if st.get("cycles") else "no Cycles comparison")
    rows = st.get("rows") or []
    return (f"rows {', '.join(rows)}" + (f" (T = {st['density']:g})" if "density" in rows
                                          else "")
            + f"; our bakes limited to {st['timeout']:.0f} s; {cyc}; {st.get('date', '')}")


def markdown(rows: list[dict], settings: dict) -> str:
    runs = settings.get("runs") or [settings]
    lines = [
        "# Real scenes: Radiosity Baker with the defaults and a chosen density, against Cycles",
        "",
        "Ours: `python -m radiosity_baker bake SCENE --out DIR` with no options (`defaults`) "
        "or the row's `--texels-per-meter T` (`density T`), a child process each, time = the "
        "whole process (a timeout row: the limit it was killed at), memory = its peak RSS; "
        "texels = sum of the lightmaps' w x h, rays = report.json `rays.total`. Error: "
        "relative RMSE against the mean of two Cycles COMBINED bakes on the row's own "
        "Lightmap UVs, their noise subtracted (`cycles_ref.relative_rmse`), emitting texels, "
        "texels inside geometry, the ring of texels around those (in brackets: the error "
        "with the ring in) and texels on coincident faces (z-fighting) left out; Cycles "
        "time = the bake call; \"Cycles at equal "
        "error\": the fit error = a t^-0.5 to its ladder. "
        f"Machine: {settings['machine']}.",
        "",
        "Runs:",
        "",
    ] + [f"- {_run_line(st)}" for st in runs] + [
        "",
        "| scene | row | status | time (s) | peak (MiB) | lightmaps / texels | rays | "
        "error vs Cycles (%) | Cycles noise (%) | Cycles ladder: samples, s, error % | "
        "Cycles at equal error (s) | speed-up |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    notes = []
    for r in rows:
        status = r["status"]
        if status != "ok":
            lp = r.get("last_progress") or {}
            where = (f" (last progress: stage `{lp.get('stage')}`, "
                     f"{100 * (lp.get('fraction') or 0):.0f} % at {lp.get('elapsed') or 0:.0f} s)"
                     if lp else "")
            notes.append(f"- {r['scene']} / {r['row']}: {status}: {r.get('message', '')}{where}")
        c = r.get("cycles") or {}
        if c and c.get("status") != "ok":
            notes.append(f"- {r['scene']} / {r['row']}: Cycles comparison {c['status']}: "
                         f"{c.get('message', '')}")
        err = noise = ladder = eq = sp = ""
        if c.get("status") == "ok":
            err = _pct(c["relative_rmse"])
            if c["relative_rmse"] <= 0:
                err += f" (<= {_pct(c['upper_bound'])})"
            if c.get("with_ring"):
                err += f" ({_pct(c['with_ring']['relative_rmse'])} with the ring in)"
            noise = _pct(c["ref_noise_relative"])
            ladder = "; ".join(f"{x['samples']}: {x['seconds']:.3g} s, "
                               f"{_pct(x['relative_rmse'])}" for x in c["ladder"])
            cr = c["crossover"]
            more = ">" if cr["lower_bound"] else ""
            eq = f"{more}{cr['cycles_seconds']:.3g}"
            sp = f"{more}{cr['speedup']:.2g}x"
        tex = (f"{r['lightmaps']} / {r['texels']:,}" if r.get("texels") is not None else "")
        secs = f"{r['seconds']:.0f}" if r.get("seconds") is not None else ""
        peak = f"{r['peak_mib']:.0f}" if r.get("peak_mib") is not None else ""
        lines.append(f"| {r['scene']} | {r['row']} | {status} | {secs} | {peak} | {tex} | "
                     f"{_num(r.get('rays'))} | {err} | {noise} | {ladder} | {eq} | {sp} |")
    per = [r for r in rows if (r.get("cycles") or {}).get("objects")]
    if per:
        lines += ["", f"Per object (the {OBJECT_ROWS} largest shares of each row's squared "
                  "error; mean = the object's mean over the reference's):", "",
                  "| scene | row | object | texels | error (%) | share of err^2 | mean |",
                  "|---|---|---|---:|---:|---:|---:|"]
        for r in per:
            objs = sorted(r["cycles"]["objects"].items(), key=lambda kv: -kv[1]["share_err2"])
            for n, o in objs[:OBJECT_ROWS]:
                lines.append(f"| {r['scene']} | {r['row']} | {n} | {o['n_texels']:,} | "
                             f"{_pct(o['relative_rmse'])} | {100 * o['share_err2']:.1f} % | "
                             f"{o['mean_ratio']:.3f} |")
    if notes:
        lines += ["", "Failures:", ""] + notes
    return "\n".join(lines).rstrip() + "\n"


def plot(rows: list[dict], path: str) -> None:
    """Error (%) versus time (s), log-log: ours per row, and each row's Cycles ladder."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    drawn = False
    for i, r in enumerate(rows):
        c = r.get("cycles") or {}
        if c.get("status") != "ok":
            continue
        colour = f"C{i % 10}"
        tag = f"{r['scene']} {r['row']}"
        e = c["relative_rmse"] if c["relative_rmse"] > 0 else c["upper_bound"]
        ax.plot([r["seconds"]], [100 * e], "o", color=colour, label=f"ours: {tag}")
        t = np.array([x["seconds"] for x in c["ladder"]])
        y = np.array([100 * x["relative_rmse"] for x in c["ladder"]])
        ok = (t > 0) & (y > 0)
        if ok.any():
            ax.plot(t[ok], y[ok], "s--", color=colour, alpha=0.7, label=f"Cycles: {tag}")
        drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "no row compared with Cycles", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("time (s): ours whole process, Cycles bake call")
    ax.set_ylabel("relative RMSE vs Cycles reference (%)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(rows: list[dict], settings: dict, out: str) -> None:
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "real.json"), "w") as f:
        json.dump(speed._clean({"settings": settings, "rows": rows}), f, indent=1)
    with open(os.path.join(out, "real.md"), "w") as f:
        f.write(markdown(rows, settings))
    plot(rows, os.path.join(out, "real.png"))


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", default=CORPUS)
    ap.add_argument("--scenes", nargs="+", metavar="STEM")
    ap.add_argument("--rows", nargs="+", default=["defaults", "density"],
                    choices=["defaults", "density"])
    ap.add_argument("--density", type=float, default=2.0,
                    help="texels per metre of the density row (default 2)")
    ap.add_argument("--samples", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--ref-samples", type=int, default=256)
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per bake of ours")
    ap.add_argument("--cycles-timeout", type=float, default=1200.0,
                    help="seconds per Cycles bake")
    ap.add_argument("--no-cycles", action="store_true")
    ap.add_argument("--keep", action="store_true",
                    help="keep our outputs in <out>/runs/<scene>/ instead of a temporary folder")
    ap.add_argument("--reuse", action="store_true",
                    help="with --keep: a row whose bake an earlier --keep run saved is not baked "
                         "again (its time, memory and outputs are reused; Cycles still runs)")
    ap.add_argument("--combine", nargs="+", metavar="JSON",
                    help="only merge the rows of earlier runs' real.json files into <out>")
    ap.add_argument("--out", default=OUT)
    return ap.parse_args(argv)


def combine(paths: list[str], out: str) -> int:
    """Merge the rows of several ``real.json`` files (later files win for the same scene and
    row) and write the outputs; the settings are the first file's, with each file's own
    settings kept under ``"runs"``."""
    rows, settings, runs = {}, None, []
    for path in paths:
        with open(path) as f:
            data = json.load(f)
        settings = settings or dict(data["settings"])
        runs.append({"file": path, **data["settings"]})
        for r in data["rows"]:
            rows[(r["scene"], r["row"])] = r
    settings["runs"] = runs
    write_outputs(list(rows.values()), settings, out)
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out = os.path.abspath(args.out)
    if args.combine:
        return combine(args.combine, args.out)
    if args.scenes:
        blends = [os.path.join(args.corpus, f"{s}.blend") for s in args.scenes]
    else:
        blends = sorted(glob.glob(os.path.join(args.corpus, "*.blend")))
    if not blends:
        print(f"no corpus .blend files in {args.corpus}: run bench/real_scenes.py first",
              file=sys.stderr)
        return 2
    settings = {"density": args.density, "rows": args.rows, "samples": args.samples,
                "ref_samples": args.ref_samples, "timeout": args.timeout,
                "cycles_timeout": args.cycles_timeout, "cycles": not args.no_cycles,
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                           f"{platform.python_version()}",
                "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    rows = []
    for blend in blends:
        if not os.path.isfile(blend):
            rows.append({"scene": os.path.basename(blend), "row": "-", "status": "failed",
                         "message": f"{blend}: no such file"})
            continue
        stem = os.path.splitext(os.path.basename(blend))[0]
        for row in args.rows:
            print(f"{stem} {row} ...", flush=True)
            if args.keep:
                tmp = os.path.join(args.out, "runs", stem)
                os.makedirs(tmp, exist_ok=True)
                r = bench_row(blend, row, args, tmp)
            else:
                with tempfile.TemporaryDirectory(prefix="real_") as tmp:
                    r = bench_row(blend, row, args, tmp)
            rows.append(r)
            c = r.get("cycles") or {}
            print(f"  {r['status']}: " + (f"{r['seconds']:.0f} s, {r['peak_mib']:.0f} MiB"
                                           if r.get("seconds") is not None else "")
                  + (f", {r['texels']:,} texels, {r['rays']:,} rays" if r.get("texels") else "")
                  + (f", error {100 * c['relative_rmse']:.2f} %" if c.get("status") == "ok"
                     else "") + (f" -- {r['message']}" if r.get("message") else ""), flush=True)
            write_outputs(rows, settings, args.out)
    write_outputs(rows, settings, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
