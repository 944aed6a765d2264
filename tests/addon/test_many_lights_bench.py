"""bench/many_lights.py's rounds: medians and ranges of paired per-round ratios."""

from __future__ import annotations

import pytest

from .conftest import REPO, load_script

many_lights = load_script("many_lights", REPO / "bench" / "many_lights.py")


def _row(rnd, panels, seconds, texels=100, cpu=None):
    return {"code": ".", "round": rnd, "panels": panels, "seconds": seconds,
            "cpu": seconds if cpu is None else cpu, "texels": texels, "rays": {},
            "timings": {}, "footprint_texels": 0}


def test_rounds_pair_each_count_with_the_first_of_its_round():
    # round 2 ran on a machine twice as slow: its ratio is the same, paired
    rows = [_row(0, 4, 10.0), _row(0, 100, 16.0), _row(1, 4, 20.0), _row(1, 100, 32.0),
            _row(2, 4, 10.0), _row(2, 100, 13.0)]
    table = many_lights.summarise(rows)
    assert [r["panels"] for r in table] == [4, 100]
    assert table[0]["ratio"] == [1.0, 1.0, 1.0]
    med, lo, hi = table[1]["ratio"]
    assert (med, lo, hi) == pytest.approx((1.6, 1.3, 1.6))
    assert table[1]["seconds"] == 16.0 and table[1]["rounds"] == 3
    assert many_lights.ratio_text(table[1]["ratio"]) == "1.60x (1.30-1.60)"
    assert many_lights.ratio_text(table[0]["ratio"]) == "1.00x"
