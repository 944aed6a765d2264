"""How close can four coefficients get? The directional lightmaps' decode on the Cornell box
walls against the exact irradiance at tilted normals, next to the best any decode of its kind
could do on the same texels.

    .venv/bin/python bench/directional_bound.py [--texels 12] [--rays 131072]

The reference is ``tests/support/tilted_ref``: per texel centre (two texels from the wall's
edges, not hidden, as ``tests/core/test_directional.py`` picks them) ``--rays`` uniform rays
over the wall's hemisphere reading the bake's own radiance images; ``E(n) / pi`` at any normal
from the same rays (rays below the wall's plane count zero), a second seed for its noise.
Each column is the relative RMSE over the wall's texels, the 24 azimuths of the ring and RGB
(``sqrt(mean err^2) / sqrt(mean ref^2)``, the test's measure):

- ``ours``: the baked coefficients' decode (``Y00 L00 + (2/3) Y1 L1 . n``);
- ``L1 ring bound``: the best linear law in ``n`` fitted to that ring alone (on a ring a linear
  law is ``a + b cos(phi) + c sin(phi)``: the ring's first Fourier terms). No L1 coefficients
  decoded linearly, however they are chosen, do better on that ring: a lower bound;
- ``L1 best``: one linear law fitted to the rings at 0, 15, 30, 45 and 60 degrees together;
- ``L1 Geomerics``: Hazel's non-linear L1 decode (Bakery's "non-linear SH"), its 4
  coefficients a colour fitted to the same rings;
- ``lamp + sky``: ``a (1 + n . n0) / 2 + I max(0, n . d)`` (an even hemisphere and one small
  source; 4 numbers a colour), fitted;
- ``L2 best``: 9 coefficients a colour (a quadratic law in n), fitted.

Writes ``bench/out/directional_bound.md`` / ``.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from radiosity_baker.core import preset
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.texels.directional import sh_irradiance
from radiosity_baker.tests.core.test_directional import cornell_wall_samples
from radiosity_baker.tests.support.scenes import cornell_scene
from radiosity_baker.tests.support.tilted_ref import hemisphere_radiance, irradiance_at
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
RINGS = (0.0, 15.0, 30.0, 45.0, 60.0)
REPORTED = (30.0, 60.0)
AZIMUTHS = 24
COLUMNS = ("ours", "L1 ring bound", "L1 best", "L1 Geomerics", "lamp + sky", "L2 best")


def _ring(frame: np.ndarray, deg: float) -> np.ndarray:
    """(AZIMUTHS, 3) unit normals ``deg`` from ``frame[2]`` (rows t, b, n)."""
    a = np.radians(deg)
    phi = 2 * np.pi * (np.arange(AZIMUTHS) + 0.5) / AZIMUTHS
    local = np.stack([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi),
                      np.full(AZIMUTHS, np.cos(a))], axis=1)
    return local @ frame


def _quadratic(n: np.ndarray) -> np.ndarray:
    x, y, z = n.T
    return np.stack([np.ones_like(x), x, y, z, x * y, y * z, x * z, 3 * z * z - 1,
                     x * x - y * y], axis=1)


def _geomerics(x: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Hazel's non-linear L1 decode of one colour channel, ``x = (R0, R1)``."""
    r0, r1 = x[0], x[1:4]
    length = np.linalg.norm(r1)
    if r0 <= 0 or length < 1e-12:
        return np.full(len(n), r0)
    ratio = min(length / r0, 0.999)
    q = 0.5 * (1 + n @ (r1 / length))
    p = 1 + 2 * ratio
    a = (1 - ratio) / (1 + ratio)
    return r0 * (a + (1 - a) * (p + 1) * q ** p)


def _unit(theta, phi):
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _lamp_sky(x: np.ndarray, n: np.ndarray, n0: np.ndarray) -> np.ndarray:
    return x[0] * (1 + n @ n0) / 2 + x[1] * np.maximum(0.0, n @ _unit(x[2], x[3]))


def _fit(model, dense, ref, start) -> np.ndarray:
    """Least squares of ``model(x, dense)`` to ``ref`` (one channel), relative to its mean."""
    scale = max(float(np.abs(ref).mean()), 1e-12)
    return least_squares(lambda x: (model(x, dense) - ref) / scale, start).x


def texel_fits(w, L, frame, coeffs) -> dict:
    """Per reported ring: (model values, reference) ``(AZIMUTHS, 3)`` of every column."""
    n0 = frame[2]
    dense = np.concatenate([_ring(frame, d) for d in RINGS])
    ref_dense = irradiance_at(w, L, dense)
    lin, *_ = np.linalg.lstsq(_quadratic(dense)[:, :4], ref_dense, rcond=None)
    quad, *_ = np.linalg.lstsq(_quadratic(dense), ref_dense, rcond=None)
    brightest = w[np.argmax(L.sum(axis=1))]
    start_dir = (np.arccos(np.clip(brightest[2], -1, 1)), np.arctan2(brightest[1], brightest[0]))
    geo, lamp = [], []
    for c in range(3):
        e0 = ref_dense[0, c]
        geo.append(_fit(_geomerics, dense, ref_dense[:, c],
                        np.r_[e0, 0.3 * e0 * n0]))
        lamp.append(_fit(lambda x, n: _lamp_sky(x, n, n0), dense, ref_dense[:, c],
                         np.r_[0.5 * e0, 0.5 * e0, start_dir]))
    out = {}
    for deg in REPORTED:
        ring = _ring(frame, deg)
        ref = irradiance_at(w, L, ring)
        phi = 2 * np.pi * (np.arange(AZIMUTHS) + 0.5) / AZIMUTHS
        fourier = np.stack([np.ones(AZIMUTHS), np.cos(phi), np.sin(phi)], axis=1)
        ring_fit, *_ = np.linalg.lstsq(fourier, ref, rcond=None)
        out[deg] = {
            "ours": sh_irradiance(coeffs[:, None, :], ring),
            "L1 ring bound": fourier @ ring_fit,
            "L1 best": _quadratic(ring)[:, :4] @ lin,
            "L1 Geomerics": np.stack([_geomerics(g, ring) for g in geo], axis=1),
            "lamp + sky": np.stack([_lamp_sky(x, ring, n0) for x in lamp], axis=1),
            "L2 best": _quadratic(ring) @ quad,
            "ref": ref,
        }
    return out


def run(texels: int, rays: int) -> dict:
    res = 24
    scene = cornell_scene(res=res, n=4)
    t0 = time.perf_counter()
    result = bake(scene, preset("default", directional=True))
    bake_s = time.perf_counter() - t0
    tracer = make_tracer(scene.triangles)
    rng = np.random.default_rng(11)
    rows = {}
    for name, oi, frame, j, i, pts in cornell_wall_samples(scene, result, res, texels, rng):
        n0 = frame[2]
        got = {deg: {k: [] for k in (*COLUMNS, "ref", "ref2")} for deg in REPORTED}
        for p, jj, ii in zip(pts, j, i, strict=True):
            w, L = hemisphere_radiance(scene, result.images, tracer, p, n0, rays, 1)
            w2, L2 = hemisphere_radiance(scene, result.images, tracer, p, n0, rays, 2)
            fits = texel_fits(w, L, frame, result.directional[oi][:, jj, ii, :3])
            for deg in REPORTED:
                for k, v in fits[deg].items():
                    got[deg][k].append(v)
                got[deg]["ref2"].append(irradiance_at(w2, L2, _ring(frame, deg)))
        for deg in REPORTED:
            ref = np.array(got[deg]["ref"])
            norm = np.sqrt(np.mean(ref ** 2))
            row = {k: float(np.sqrt(np.mean((np.array(got[deg][k]) - ref) ** 2)) / norm)
                   for k in COLUMNS}
            row["ref noise"] = float(np.sqrt(np.mean((np.array(got[deg]["ref2"]) - ref) ** 2)
                                             / 2) / norm)
            rows[f"{name} {deg:.0f}"] = row
    return {"bake_s": bake_s, "texels_per_wall": texels, "rays": rays, "rows": rows}


def markdown(data: dict) -> str:
    cols = (*COLUMNS, "ref noise")
    lines = [f"Cornell box walls, {data['texels_per_wall']} texels each, reference "
             f"{data['rays']} rays a texel; relative RMSE over the ring of {AZIMUTHS} tilted "
             "normals", "", "| wall, tilt | " + " | ".join(cols) + " |",
             "|---|" + "---:|" * len(cols)]
    for key, row in data["rows"].items():
        lines.append(f"| {key}° | " + " | ".join(f"{100 * row[c]:.1f} %" for c in cols) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--texels", type=int, default=12)
    ap.add_argument("--rays", type=int, default=131072)
    ap.add_argument("--out", default=str(ROOT / "bench" / "out"))
    args = ap.parse_args(argv)
    data = run(args.texels, args.rays)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "directional_bound.json").write_text(json.dumps(data, indent=1))
    md = markdown(data)
    (out / "directional_bound.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
