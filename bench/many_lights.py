"""Emitter-count sweep (issue 15 item 5): time and rays per texel against the number of panels.

Usage::

    .venv/bin/python bench/many_lights.py [--panels 2 5 10] [--triangles 12000]
        [--texels-per-meter 12] [--preset default] [--solver auto]
        [--save DIR] [--compare DIR] [--code DIR ...] [--repeat N]
        [--out bench/out/many_lights]

The hall of ``tests/support/hall.py`` with the same boxes (``--triangles``) under a ``p x p``
grid of emissive panels for each ``p`` of ``--panels`` (4, 25, 100 emitters for 2, 5, 10), every
lightmap sized by its area at ``--texels-per-meter``. Each bake runs in its own child process
(time from the ``bake`` call; the scene is built before). The table gives the time and the
rays per covered texel, the main stages per texel, and with ``--compare DIR`` the difference
from images saved earlier by ``--save DIR`` (another version of the code, e.g. the exact
per-emitter path): relative L1 over covered texels and the total. ``--code DIR ...`` bakes
each panel count with each given copy of the package (a directory holding a
``radiosity_baker`` package, put first on the child's ``PYTHONPATH``; ``.`` = this tree), in
turn for each panel count, so that versions are timed back to back under the same load; the
table then has one row per version and count. CPU seconds (user + system of the child) are
given beside the wall time: on a shared machine they move less with the load. ``--repeat N``
runs the whole sweep N times in rounds (every count and version once a round), so a slow
spell of the machine falls on all counts alike: each row then gives the median time and the
median of its per-round ratios to the first count of the same round, with their range, and
the stages of its median round.
Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = ("direct", "footprint", "indirect", "links", "lights", "hidden_texels", "raster")


def worker(panels: int, triangles: int, tpm: float, preset_name: str, solver: str,
           save: str, compare: str) -> int:
    import numpy as np
    from radiosity_baker.core import preset
    from radiosity_baker.core.pipeline.bake import bake
    from radiosity_baker.tests.support.hall import hall

    scene = hall(triangles, panels=panels, texels_per_meter=tpm)
    t0 = time.perf_counter()
    result = bake(scene, preset(preset_name, solver=solver))
    seconds = time.perf_counter() - t0
    rep = result.report
    texels = int(sum((img[..., 3] > 0).sum() for img in result.images.values()))
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out = {"panels": panels * panels, "cpu": ru.ru_utime + ru.ru_stime,
           "triangles": int(len(scene.triangles)),
           "texels": texels, "seconds": seconds, "rays": dict(rep.rays),
           "timings": {k: round(v, 3) for k, v in rep.timings.items()},
           "footprint_texels": int(rep.texels.get("footprint", 0))}
    name = f"p{panels}.npz"
    if save:
        os.makedirs(save, exist_ok=True)
        np.savez_compressed(os.path.join(save, name),
                            **{str(k): v for k, v in result.images.items()})
    if compare and os.path.exists(os.path.join(compare, name)):
        ref = np.load(os.path.join(compare, name))
        l1 = tot_a = tot_b = 0.0
        worst = 0.0
        for k, img in result.images.items():
            a = ref[str(k)]
            cov = (a[..., 3] > 0) & (img[..., 3] > 0)
            ya, yb = a[..., :3][cov].sum(axis=1), img[..., :3][cov].sum(axis=1)
            if ya.sum() <= 0:
                continue
            l1 += np.abs(yb - ya).sum()
            tot_a, tot_b = tot_a + ya.sum(), tot_b + yb.sum()
            worst = max(worst, abs(yb.mean() / ya.mean() - 1.0))
        out["vs"] = {"texel_l1": l1 / tot_a, "total": tot_b / tot_a - 1.0,
                     "object_worst": worst}
    print(json.dumps(out), flush=True)
    return 0


def summarise(rows: list) -> list:
    """One row per (version, emitter count): the median round's measurements, with the
    medians and ranges over the rounds of the time per texel and the CPU time per texel
    relative to the version's first count in the same round."""
    import numpy as np

    first = {}
    for r in rows:
        first.setdefault((r["code"], r["round"]), r)
    out = []
    keys = list(dict.fromkeys((r["code"], r["panels"]) for r in rows))
    for code, panels in keys:
        runs = [r for r in rows if r["code"] == code and r["panels"] == panels]
        ratio, cpu_ratio = [], []
        for r in runs:
            f0 = first[(code, r["round"])]
            ratio.append(r["seconds"] / r["texels"] / (f0["seconds"] / f0["texels"]))
            cpu_ratio.append(r["cpu"] / r["texels"] / (f0["cpu"] / f0["texels"]))
        mid = sorted(runs, key=lambda r: r["seconds"])[(len(runs) - 1) // 2]
        out.append({**mid, "seconds": float(np.median([r["seconds"] for r in runs])),
                    "cpu": float(np.median([r["cpu"] for r in runs])),
                    "ratio": [float(np.median(ratio)), min(ratio), max(ratio)],
                    "cpu_ratio": [float(np.median(cpu_ratio)), min(cpu_ratio),
                                  max(cpu_ratio)],
                    "rounds": len(runs)})
    return out


def ratio_text(r) -> str:
    """``median`` or ``median (min-max)`` of a row's ratios."""
    med, lo, hi = r
    return f"{med:.2f}x" if hi - lo < 1e-9 else f"{med:.2f}x ({lo:.2f}-{hi:.2f})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--panels", type=int, nargs="+", default=[2, 5, 10],
                    help="panels per side (p x p emitters)")
    ap.add_argument("--triangles", type=int, default=12000)
    ap.add_argument("--texels-per-meter", type=float, default=12.0)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--solver", default="auto")
    ap.add_argument("--save", default="")
    ap.add_argument("--compare", default="")
    ap.add_argument("--label", default="")
    ap.add_argument("--code", nargs="+", default=["."])
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds of the whole sweep (medians and ranges of the ratios)")
    ap.add_argument("--out", default=os.path.join(HERE, "out", "many_lights"))
    args = ap.parse_args(argv)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    rows = []
    for rnd in range(max(1, args.repeat)):
        for p in args.panels:
            for code in args.code:
                env = dict(os.environ)
                if code != ".":
                    env["PYTHONPATH"] = (os.path.abspath(code) + os.pathsep
                                         + env.get("PYTHONPATH", ""))
                save = args.save if code == args.code[-1] and rnd == 0 else ""
                cmd = [sys.executable, os.path.abspath(__file__), "--worker", str(p),
                       str(args.triangles), str(args.texels_per_meter), args.preset,
                       args.solver, save, args.compare]
                proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
                lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
                if proc.returncode or not lines:
                    print(proc.stderr[-3000:], file=sys.stderr)
                    return 1
                rows.append({"code": code, "round": rnd, **json.loads(lines[-1])})
                r = rows[-1]
                print(f"{code} (round {rnd + 1}): {r['panels']:>4} emitters: "
                      f"{r['seconds']:.1f} s (cpu {r['cpu']:.1f} s), {r['texels']:,} texels",
                      flush=True)
    table = summarise(rows)
    lines = [
        f"Emitter-count sweep {args.label}: hall of {rows[0]['triangles']:,} triangles "
        f"(`--triangles {args.triangles}`), {args.texels_per_meter:g} texels/m, preset "
        f"`{args.preset}`, solver `{args.solver}`. Command: `.venv/bin/python "
        f"bench/many_lights.py {' '.join(argv if argv is not None else sys.argv[1:])}`",
        "",
        "| code | emitters | texels | bake (s) | us / texel | vs first | CPU us / texel "
        "| vs first | direct rays / texel | all rays / texel "
        "| direct, footprint, indirect, links (us / texel) "
        "| footprint texels | vs saved: texel L1, total, worst object |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---|",
    ]
    for r in table:
        n = r["texels"]
        tm = r["timings"]
        per = ", ".join(f"{1e6 * tm.get(s, 0) / n:.0f}" for s in STAGES[:4])
        vs = r.get("vs")
        cmp_ = (f"{100 * vs['texel_l1']:.2f} %, {100 * vs['total']:+.2f} %, "
                f"{100 * vs['object_worst']:.2f} %" if vs else "")
        lines.append(
            f"| {r['code']} | {r['panels']} | {n:,} | {r['seconds']:.1f} | "
            f"{1e6 * r['seconds'] / n:.0f} | {ratio_text(r['ratio'])} | "
            f"{1e6 * r['cpu'] / n:.0f} | {ratio_text(r['cpu_ratio'])} | "
            f"{r['rays'].get('direct', 0) / n:.1f} | "
            f"{r['rays'].get('total', 0) / n:.1f} | {per} | {r['footprint_texels']:,} | "
            f"{cmp_} |")
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump({"args": vars(args), "rows": rows, "table": table}, f, indent=1)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 9 and sys.argv[1] == "--worker":
        sys.exit(worker(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), sys.argv[5],
                        sys.argv[6], sys.argv[7], sys.argv[8]))
    sys.exit(main())
