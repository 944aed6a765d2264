"""Test markers: ``slow`` marks the test files that bake with Cycles, build and install the
extension, or run the benchmarks' harness. ``make test`` runs everything (CI); ``make
test-fast`` leaves the slow files out for the inner loop."""

import pathlib

import pytest

SLOW_FILES = frozenset({
    "test_accuracy_cycles.py", "test_ambient_occlusion.py", "test_contact_footprint.py",
    "test_cornell_cycles.py",
    "test_cycles_jitter.py", "test_cycles_ref.py", "test_extension.py", "test_light_units.py",
    "test_many_lights_bench.py", "test_path_ref.py", "test_real_bench.py",
    "test_real_surfaces.py", "test_speed_bench.py",
})


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: bakes with Cycles, installs the extension or runs a benchmark's "
        "harness (left out by make test-fast)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if pathlib.Path(str(item.fspath)).name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)

