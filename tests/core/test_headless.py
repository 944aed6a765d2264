"""core/ must never import bpy: checked by import and by source scan."""

import pathlib
import re
import subprocess
import sys

CORE = pathlib.Path(__file__).resolve().parents[2] / "core"


def test_importing_core_does_not_import_bpy():
    modules = sorted(".".join(p.relative_to(CORE).with_suffix("").parts)
                     for p in CORE.rglob("*.py") if p.stem != "__init__")
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module('radiosity_baker.core.' + m)\n"
        "assert 'bpy' not in sys.modules, 'bpy imported'\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_core_sources_have_no_bpy_or_absolute_package_imports():
    for path in CORE.rglob("*.py"):
        text = path.read_text()
        assert "import bpy" not in text and "from bpy" not in text, path
        absolute = re.search(r"^\s*(from|import)\s+radiosity_baker", text, re.M)
        assert absolute is None, f"absolute package import in {path}"
