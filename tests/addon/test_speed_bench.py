"""Smoke test of the time-versus-error benchmark (bench/speed.py) on its quick settings."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import speed  # noqa: E402


def test_speed_quick_light_point(tmp_path):
    """One quick scene end to end: our CLI per preset, Cycles in child processes, the outputs."""
    try:
        code = speed.main(["--quick", "--scenes", "light_point", "--out", str(tmp_path)])
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    assert code == 0
    for name in ("speed.md", "speed.json", "speed.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "speed.json").read_text())
    scene = data["scenes"]["light_point"]
    assert "error" not in scene and not scene["failures"], scene
    rows = scene["rows"]
    assert [r["method"] for r in rows] == ["ours draft", "ours default", "Cycles 16", "Cycles 64"]
    for r in rows:
        assert r["relative_rmse"] is not None and math.isfinite(r["relative_rmse"]), r["method"]
        assert r["error"]["n_texels"] == scene["n_texels"] > 0
        assert r["peak_mib"] > 0
    for r in rows:
        if r["kind"] == "ours":
            assert r["seconds"] > 0 and r["rays"] > 0
    # Cycles at 64 samples is less noisy than at 16 (sanity of the error ladder)
    assert rows[3]["relative_rmse"] < rows[2]["relative_rmse"]
    assert "## light_point" in (tmp_path / "speed.md").read_text()
