"""Bake a .blend with Radiosity Baker and with Cycles on the same Lightmap UVs; print the error.

Usage::

    .venv/bin/python bench/compare_cycles.py sample_blends/cornell_box.blend \
        --resolution 64 --preset default --samples 1024 [--json out.json]

See :mod:`radiosity_baker.tests.support.cycles_compare` (what is compared and how).
"""

from __future__ import annotations

import argparse
import json
import sys

from radiosity_baker.tests.support.cycles_compare import compare


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("blend")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    out = compare(args.blend, args.resolution, args.preset, args.samples)
    out.pop("masks")
    p = out["pooled"]
    print(f"{'object':<16} {'rel RMSE':>9} {'ref noise':>9} {'texels':>7}")
    for name, r in out["per_object"].items():
        print(f"{name:<16} {r['relative_rmse']:9.4f} {r['ref_noise_relative']:9.4f} "
              f"{r['n_texels']:7d}")
    print(f"{'pooled':<16} {p['relative_rmse']:9.4f} {p['ref_noise_relative']:9.4f} "
          f"{p['n_texels']:7d}")
    print(f"ours {out['ours_seconds']:.1f} s (pipeline), Cycles {out['cycles_seconds_per_bake']} s"
          f" per bake at {args.samples} samples")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
