"""The layout of core/ is its data flow: each stage package imports only the packages below it.

model -> geometry -> materials -> transport -> sources -> texels -> uv, output -> pipeline.
Checked over every module's imports (those inside functions included; ``TYPE_CHECKING`` blocks,
annotations only, excepted), with the private names (``_x``) no module may take from another.
"""

import ast
import pathlib

CORE = pathlib.Path(__file__).resolve().parents[2] / "core"
# each package's rank: a module may import from packages of a lower rank or its own
LAYERS = {"model": 0, "geometry": 1, "materials": 2, "transport": 3, "sources": 4,
          "texels": 5, "uv": 6, "output": 6, "pipeline": 7}


def _imports(path: pathlib.Path):
    """``(lineno, target package, names)`` of the package-relative imports of a module."""
    tree = ast.parse(path.read_text())
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    here = path.relative_to(CORE).parts[:-1]
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom) or node.level == 0 or id(node) in skip:
            continue
        base = list(here[: len(here) - (node.level - 1)]) if node.level > 1 else list(here)
        target = base + (node.module.split(".") if node.module else [])
        names = [a.name for a in node.names]
        if not target:  # from . import x (core/__init__): x is the package
            target = names[:1]
        yield node.lineno, target[0], target, names


def test_every_module_lives_in_a_stage_package():
    loose = [p.name for p in CORE.glob("*.py") if p.name != "__init__.py"]
    assert loose == []
    assert {p.name for p in CORE.iterdir() if (p / "__init__.py").exists()} == set(LAYERS)


def test_stage_packages_import_downward_only():
    bad = []
    for path in CORE.rglob("*.py"):
        rel = path.relative_to(CORE)
        if len(rel.parts) < 2:
            continue
        mine = LAYERS[rel.parts[0]]
        for line, pkg, _, _ in _imports(path):
            if pkg in LAYERS and LAYERS[pkg] > mine:
                bad.append(f"{rel}:{line} imports core/{pkg}/")
    assert bad == []


def test_no_private_names_across_modules():
    bad = []
    for path in CORE.rglob("*.py"):
        rel = path.relative_to(CORE)
        for line, _, target, names in _imports(path):
            if target[-1] == rel.stem and len(target) > 1 and target[-2] == rel.parts[-2]:
                continue
            private = [n for n in names if n.startswith("_")]
            if private:
                bad.append(f"{rel}:{line} takes {', '.join(private)} from {'.'.join(target)}")
    assert bad == []


# the house rules on size (issue 16): a module holds one concept, a function one step
MODULE_LINES = 600
FUNCTION_LINES = 80  # past the docstring


def _sources():
    root = CORE.parent
    return sorted(p for d in ("core", "addon") for p in (root / d).rglob("*.py"))


def test_modules_and_functions_stay_small():
    long_modules, long_functions = [], []
    for path in _sources():
        text = path.read_text()
        name = path.relative_to(CORE.parent)
        if text.count("\n") > MODULE_LINES:
            long_modules.append(f"{name} ({text.count(chr(10))} lines)")
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            body = node.body
            first = body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                first = body[1] if len(body) > 1 else first
            lines = node.end_lineno - first.lineno + 1
            if lines > FUNCTION_LINES:
                long_functions.append(f"{name}:{node.lineno} {node.name} ({lines} lines)")
    assert long_modules == []
    assert long_functions == []


def test_tests_use_public_names():
    # the tests read the package through its public names: no ``from radiosity_baker.x import
    # _y`` and no ``module._y`` on a module imported from it (monkeypatching included)
    root = CORE.parent / "tests"
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        modules = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "radiosity_baker"):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        found.append(f"{path.name}:{node.lineno} {a.name}")
                    modules.add(a.asname or a.name)
            elif isinstance(node, ast.Import):
                modules |= {(a.asname or a.name).split(".")[0] for a in node.names
                            if a.name.startswith("radiosity_baker")}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in modules and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                found.append(f"{path.name}:{node.lineno} {node.value.id}.{node.attr}")
            if (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "setattr"
                    and len(node.args) >= 2 and isinstance(node.args[0], ast.Name)
                    and node.args[0].id in modules and isinstance(node.args[1], ast.Constant)
                    and str(node.args[1].value).startswith("_")):
                found.append(f"{path.name}:{node.lineno} setattr {node.args[1].value}")
    assert found == [], found
