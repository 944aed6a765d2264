"""The Cornell box baked by us and by Cycles on the same Lightmap UVs agree (noise-aware)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

import radiosity_baker  # noqa: E402

from ..support import cycles_compare  # noqa: E402


@pytest.fixture(scope="module")
def cornell():
    # 32 x 32 texels per object, our default preset; Cycles 2 x 128 samples, seeds 1 and 2
    out = cycles_compare.compare(
        str(ROOT / "sample_blends" / "cornell_box.blend"), 32, "default", 128, cache=False
    )
    yield out
    if hasattr(bpy.types.Scene, "radiosity"):
        radiosity_baker.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_cornell_matches_cycles_within_noise_aware_tolerance(cornell):
    pooled = cornell["pooled"]
    # noise-corrected relative RMSE over all non-emitting texels (measured: 0.028 here,
    # 0.018 at 64 x 64 against 2 x 1024 samples)
    assert pooled["relative_rmse"] < 0.05, pooled
    for name, r in cornell["per_object"].items():
        assert r["relative_rmse"] < 0.08, (name, r)


def test_cornell_object_means_match_cycles(cornell):
    # the mean radiance of each object is insensitive to texel-footprint effects at edges
    for name, ratio in cornell["mean_ratio"].items():
        np.testing.assert_allclose(ratio, 1.0, atol=0.03, err_msg=name)


def test_cornell_report_figures(cornell):
    rep = cornell["report"]
    assert rep["solver"]["converged"] and rep["solver"]["residual"] < 1e-4
    assert rep["energy"]["relative_error"] < 1e-3
    assert rep["rays"]["total"] > 0 and rep["patches"] > 100
