"""Scale benchmark (issue 7): wall time and peak memory against triangle count.

Usage::

    .venv/bin/python bench/scale.py [--triangles 1000 3000 10000 30000 120000 1000000]
        [--preset default] [--solver auto] [--dense-up-to 3000] [--timeout 900]
        [--out bench/out/scale]

Each member of the generated hall family (``tests/support/hall.py``: boxes under emissive panels)
is baked by ``core.pipeline.bake.bake`` in its own child process, timed from the call (the scene is
built before), with the child's peak RSS. A bake the memory check refuses, or one that runs
past ``--timeout``, is a row of the table, not an error. The growth exponent ``t ~ N^p`` is
fitted over the members that completed (least squares on log-log) and printed with the
table. Members up to ``--dense-up-to`` triangles are baked with the dense solver as well, in
the same child, and the table gives the hierarchical result's difference from it: the total
(all baked texels) and the mean per-object difference of the mean luminance, and the texel
L1 difference. Writes ``<out>.md``, ``<out>.json`` and ``<out>.png``.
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


def worker(triangles: int, preset_name: str, solver: str, dense_up_to: int) -> int:
    """Child process: build, bake, print one JSON line."""
    import numpy as np
    from radiosity_baker.core import MemoryBudgetError, preset
    from radiosity_baker.core.pipeline.bake import bake
    from radiosity_baker.tests.support.hall import hall

    scene = hall(triangles)
    out = {"triangles": int(len(scene.triangles)), "objects": len(scene.objects)}
    t0 = time.perf_counter()
    try:
        result = bake(scene, preset(preset_name, solver=solver))
    except MemoryBudgetError as e:
        out.update(status="refused", message=str(e))
    else:
        rep = result.report
        out.update(status="ok", patches=rep.patches, rays=rep.rays.get("total", 0),
                   memory=rep.memory, solver=rep.memory.get("solver"),
                   hierarchy={k: v for k, v in rep.hierarchy.items()
                              if isinstance(v, (int, float))},
                   timings={k: round(v, 3) for k, v in rep.timings.items()})
    out["seconds"] = time.perf_counter() - t0
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if out["status"] == "ok" and out["solver"] == "hierarchical" and triangles <= dense_up_to:
        t1 = time.perf_counter()
        dense = bake(scene, preset(preset_name, solver="dense"))
        out["dense_seconds"] = time.perf_counter() - t1
        tot_a = tot_b = l1 = 0.0
        rel = []
        for oi, img in dense.images.items():
            cov = img[..., 3] > 0
            a = img[..., :3][cov].sum(axis=1)
            b = result.images[oi][..., :3][cov].sum(axis=1)
            if a.sum() <= 0:
                continue
            tot_a, tot_b, l1 = tot_a + a.sum(), tot_b + b.sum(), l1 + np.abs(b - a).sum()
            rel.append(abs(b.mean() / a.mean() - 1.0))
        out["vs_dense"] = {"total": tot_b / tot_a - 1.0, "objects_mean": float(np.mean(rel)),
                           "objects_max": float(np.max(rel)), "texel_l1": l1 / tot_a}
    print(json.dumps(out), flush=True)
    return 0


def run(triangles: int, preset_name: str, timeout: float, solver: str = "auto",
        dense_up_to: int = 0) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", str(triangles), preset_name,
           solver, str(dense_up_to)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"requested": triangles, "status": "timeout", "seconds": timeout}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"requested": triangles, "status": "failed", "message": tail}
    return {"requested": triangles, **json.loads(lines[-1])}


def growth_exponent(rows) -> float | None:
    import numpy as np

    ok = [r for r in rows if r.get("status") == "ok"]
    if len(ok) < 2:
        return None
    n = np.log([r["triangles"] for r in ok])
    t = np.log([max(r["seconds"], 1e-3) for r in ok])
    return float(np.polyfit(n, t, 1)[0])


def write(rows, args) -> None:
    p = growth_exponent(rows)
    lines = [
        f"Scale benchmark, preset `{args.preset}`: the hall family (`tests/support/hall.py`), each "
        "member baked by `core.pipeline.bake.bake` in a child process (time from the call, "
        "peak RSS of the child). Command: `.venv/bin/python bench/scale.py`.",
        "",
        "| triangles | objects | patches | solver | status | bake time (s) | peak memory (MiB) "
        "| links (node + exact) | error bound | links, solve, indirect (s) | rays "
        "| vs dense: total, objects mean / max, texel L1 |",
        "|---:|---:|---:|---|---|---:|---:|---:|---:|---|---:|---|",
    ]
    for r in rows:
        status = r["status"] if r["status"] == "ok" else f"{r['status']}: {r.get('message', '')}"
        hz = r.get("hierarchy") or {}
        links = (f"{hz['node_links']:,} + {hz['exact_links']:,}" if "node_links" in hz else "")
        bound = f"{hz['error_bound']:.4f}" if "error_bound" in hz else ""
        if hz.get("forced_links"):
            bound += f" ({hz['forced_links']:,} links forced by the budget)"
        tm = r.get("timings") or {}
        stages = (f"{tm.get('links', 0):.0f}, {tm.get('solve', 0):.0f}, "
                  f"{tm.get('indirect', 0):.0f}" if tm else "")
        vd = r.get("vs_dense")
        cmp_ = (f"{100 * vd['total']:+.2f} %, {100 * vd['objects_mean']:.2f} / "
                f"{100 * vd['objects_max']:.2f} %, {100 * vd['texel_l1']:.2f} % "
                f"(dense {r['dense_seconds']:.0f} s)" if vd else "")
        lines.append(
            f"| {r.get('triangles', r['requested']):,} | {r.get('objects', '')} | "
            f"{r.get('patches', '')} | {r.get('solver', '')} | {status} | "
            f"{r.get('seconds', 0):.1f} | {r.get('peak_rss_mib', 0):.0f} | {links} | {bound} | "
            f"{stages} | {r.get('rays', '')} | {cmp_} |"
        )
    lines += ["", "Growth exponent of time against triangles (members that completed): "
              + (f"t ~ N^{p:.2f}" if p is not None else "fewer than two completed")]
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump({"preset": args.preset, "solver": args.solver, "rows": rows, "exponent": p},
                  f, indent=1)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ok = [r for r in rows if r["status"] == "ok"]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        if ok:
            ax.loglog([r["triangles"] for r in ok], [r["seconds"] for r in ok], "o-",
                      label=f"{args.solver} solver (t ~ N^{p:.2f})" if p else args.solver)
        for r in rows:
            if r["status"] != "ok":
                ax.axvline(r.get("triangles", r["requested"]), color="grey", ls=":", lw=1)
        ax.set_xlabel("triangles")
        ax.set_ylabel("bake time (s)")
        ax.set_title("hall family; dotted: refused or timed out")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.out + ".png", dpi=120)
    except ImportError:  # pragma: no cover - matplotlib is in the lock
        pass
    print("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, nargs="+",
                    default=[1000, 3000, 10000, 30000, 120000, 1000000])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--solver", default="auto", choices=["auto", "dense", "hierarchical"])
    ap.add_argument("--dense-up-to", type=int, default=3000,
                    help="also bake members up to this many triangles densely, to compare")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--out", default=os.path.join(HERE, "out", "scale"))
    args = ap.parse_args(argv)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    rows = []
    for n in args.triangles:
        rows.append(run(n, args.preset, args.timeout, args.solver, args.dense_up_to))
        r = rows[-1]
        print(f"{n:>9}: {r['status']} {r.get('seconds', 0):.1f} s "
              f"{r.get('peak_rss_mib', 0):.0f} MiB {r.get('message', '')}", flush=True)
        write(rows, args)
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 6 and sys.argv[1] == "--worker":
        sys.exit(worker(int(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])))
    sys.exit(main())
