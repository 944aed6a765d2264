"""The slow marker names files that exist (a renamed file would silently turn fast)."""

import pathlib

from .conftest import SLOW_FILES


def test_every_slow_file_exists():
    here = pathlib.Path(__file__).parent
    assert SLOW_FILES <= {p.name for p in here.rglob("test_*.py")}
