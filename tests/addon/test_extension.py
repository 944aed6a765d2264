"""The linux-x64 extension zip installs into a bare Blender and bakes a closed-form scene.

"Bare": a separate venv under build/ holding only ``bpy`` from PyPI (and the numpy it needs),
run as a fresh ``python -I`` process from a temporary folder, with BLENDER_USER_RESOURCES
pointing at an empty temporary folder, so nothing of ours (and no scipy, embreex or xatlas) is
importable until Blender's extension system installs the zip with its bundled wheels. The
process runs without network (``unshare -rn`` where allowed; socket connections are refused in
the process in any case): the wheels must come from the zip.

Done on bpy 5.0.1 / Python 3.11 (Blender 4.2-5.0 ship Python 3.11) and on bpy 5.3.0, the
newest bpy for Python 3.13 (Blender 5.1+), when a Python 3.13 interpreter is found (PATH or
pyenv). Cold (first run: bpy downloads, venvs, wheel downloads) it takes a few minutes; warm
(build/ cached) well under a minute. The venvs are cached in build/bare-py3.X (git-ignored;
delete them to start over). Set RADIOSITY_SKIP_EXTENSION_TEST=1 to skip it.

The scene: a floor (unit square, Diffuse 0.5) at distance 1 below an emissive unit square
(Emission, L_e = 2, albedo 0). Configuration factor F = 0.19982 (Howell C-11), so the floor's
mean outgoing radiance is 0.5 * F * L_e = 0.19982 and the emitter's is exactly L_e.
"""

from __future__ import annotations

import glob
import json
import os
import platform
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build"
F_PARALLEL = 0.19982  # unit squares, distance 1 (Howell C-11)
L_E = 2.0
ALBEDO = 0.5

#: (Python, bpy, numpy): numpy 1.26.4 is what Blender 4.2-5.0 ship (bpy 5.0.1 wants
#: numpy>=1.26,<2); 2.3.5 is within bpy 5.3.0's numpy>=2.2,<3 (Blender 5.1+ ship numpy 2).
#: scipy 1.17.1 needs numpy>=1.26.4,<2.7: both satisfy it.
BARE = {
    "3.11": ("bpy==5.0.1", "numpy==1.26.4"),
    "3.13": ("bpy==5.3.0", "numpy==2.3.5"),
}

pytestmark = [
    pytest.mark.skipif(
        not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")),
        reason="installs the linux-x64 zip"),
    pytest.mark.skipif(os.environ.get("RADIOSITY_SKIP_EXTENSION_TEST") == "1",
                       reason="RADIOSITY_SKIP_EXTENSION_TEST=1"),
]


def _interpreter(version: str) -> str | None:
    """A python<version> executable: PATH first, then pyenv's versions folder."""
    exe = shutil.which(f"python{version}")
    if exe:
        try:
            subprocess.run([exe, "-c", "pass"], check=True, capture_output=True, timeout=60)
            return exe
        except (OSError, subprocess.SubprocessError):  # e.g. a pyenv shim without that version
            pass
    roots = [os.environ.get("PYENV_ROOT", ""), os.path.expanduser("~/.pyenv")]
    for root in filter(None, roots):
        hits = sorted(glob.glob(os.path.join(root, "versions", f"{version}.*", "bin",
                                             f"python{version}")))
        if hits:
            return hits[-1]
    return None


def _clean_env(**extra) -> dict:
    """The environment of a process that must not see our venv or package."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "VIRTUAL_ENV", "BLENDER_", "CONDA", "PIP_REQUIRE"))}
    env.update(extra)
    return env


def _bare_venv(version: str) -> Path:
    """build/bare-py<version>: a venv with only bpy (+ numpy), made once and then reused."""
    import fcntl

    interp = _interpreter(version)
    if interp is None:
        pytest.skip(f"no Python {version} interpreter (PATH or pyenv)")
    reqs = BARE[version]
    venv = BUILD / f"bare-py{version}"
    stamp = venv / "bare-requirements.txt"
    BUILD.mkdir(exist_ok=True)
    with open(BUILD / f"bare-py{version}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file() and stamp.read_text().split() == list(reqs):
            return venv
        shutil.rmtree(venv, ignore_errors=True)
        env = _clean_env()
        subprocess.run([interp, "-m", "venv", str(venv)], check=True, env=env, cwd=BUILD)
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet",
                        "--disable-pip-version-check", *reqs],
                       check=True, env=env, cwd=BUILD, timeout=1800)
        stamp.write_text("\n".join(reqs) + "\n")
    return venv


def _no_network_prefix() -> list[str]:
    """``unshare -rn`` (a process tree without network) where the system allows it; the
    driver refuses socket connections itself as well, for systems that do not."""
    for cmd in (["unshare", "-rn"], ["unshare", "-n"]):
        try:
            if subprocess.run([*cmd, "true"], capture_output=True, timeout=30).returncode == 0:
                return cmd
        except (OSError, subprocess.SubprocessError):
            pass
    return []


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory) -> Path:
    """The linux-x64 zip, built by scripts/build_extension.py (wheels cached in build/wheels)."""
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "build_extension.py"),
         "--platform", "linux-x64", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    (zip_path,) = out.glob("radiosity_baker-*-linux_x64.zip")
    return zip_path


# the script the bare Blender runs: install, enable, build the scene, bake, measure
DRIVER = r'''
import importlib, importlib.util, json, os, socket, sys

zip_path, user_dir, l_e, albedo = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
preinstalled = [m for m in ("radiosity_baker", "scipy", "embreex", "xatlas", "threadpoolctl")
                if importlib.util.find_spec(m) is not None]

_connect = socket.socket.connect


def _no_network(self, *args, **kwargs):
    if self.family in (socket.AF_INET, socket.AF_INET6):
        raise OSError("network disabled by the extension install test")
    return _connect(self, *args, **kwargs)


socket.socket.connect = _no_network

import bpy  # noqa: E402
import numpy as np  # noqa: E402

installed = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True)
pkg = "bl_ext.user_default.radiosity_baker"
addons = [a.module for a in bpy.context.preferences.addons]
modules = {m: importlib.import_module(m).__file__
           for m in ("scipy", "embreex", "xatlas", "threadpoolctl", pkg)}
ext_dir = os.path.join(user_dir, "extensions", "user_default", "radiosity_baker")
wheels = sorted(os.listdir(os.path.join(ext_dir, "wheels")))

scene = bpy.context.scene
for ob in list(bpy.data.objects):
    bpy.data.objects.remove(ob)
scene.world = None


def material(name, kind, **inputs):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    for node in list(nodes):
        if node.bl_idname != "ShaderNodeOutputMaterial":
            nodes.remove(node)
    node = nodes.new(kind)
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    mat.node_tree.links.new(node.outputs[0], nodes["Material Output"].inputs["Surface"])
    return mat


def square(name, z, facing_down, mat):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(0, 0, z), (1, 0, z), (1, 1, z), (0, 1, z)], [],
                     [(0, 3, 2, 1) if facing_down else (0, 1, 2, 3)])
    mesh.materials.append(mat)
    ob = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(ob)
    return ob


floor = square("Floor", 0.0, False,
               material("Grey", "ShaderNodeBsdfDiffuse", Color=(albedo, albedo, albedo, 1.0)))
lamp = square("Lamp", 1.0, True,
              material("Glow", "ShaderNodeEmission", Color=(1, 1, 1, 1), Strength=l_e))
props = scene.radiosity
props.preset, props.resolution_mode, props.resolution, props.output_dir = (
    "default", "FIXED", 32, "")
baked = bpy.ops.radiosity.bake()

means, sizes = {}, {}
for ob in (floor, lamp):
    img = ob.radiosity.image
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(h, w, 4)
    covered = px[..., 3] == 1
    means[ob.name] = px[covered, :3].mean(axis=0).tolist()
    sizes[ob.name] = [w, h, int(covered.sum())]

worker = sys.modules.get(pkg + ".core.uv.xatlas_worker")
print("RESULT " + json.dumps(dict(
    preinstalled=preinstalled, installed=sorted(installed), baked=sorted(baked),
    addons=addons, modules=modules, wheels=wheels, means=means, sizes=sizes,
    bpy=bpy.app.version_string, python=sys.version.split()[0], numpy=np.__version__,
    numpy_file=np.__file__,
    xatlas_helper_served=getattr(worker, "_served", None),
    xatlas_in_process=getattr(worker, "_in_process", None),
)), flush=True)
'''


@pytest.fixture(scope="module", params=sorted(BARE), ids=lambda v: f"py{v}")
def installed(request, linux_zip, tmp_path_factory):
    """Install + bake in a bare Blender of one Python version; the driver's RESULT dict."""
    version = request.param
    venv = _bare_venv(version)
    work = tmp_path_factory.mktemp(f"bare-{version}")
    user = work / "user"
    (work / "home").mkdir()
    driver = work / "driver.py"
    driver.write_text(DRIVER)
    env = _clean_env(HOME=str(work / "home"), BLENDER_USER_RESOURCES=str(user),
                     XDG_CONFIG_HOME=str(work / "home" / ".config"), TMPDIR=str(work))
    proc = subprocess.run(
        [*_no_network_prefix(), str(venv / "bin" / "python"), "-I", str(driver),
         str(linux_zip), str(user), str(L_E), str(ALBEDO)],
        capture_output=True, text=True, cwd=work, env=env, timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-4000:] + proc.stderr[-4000:]
    result = json.loads(lines[-1][len("RESULT "):])
    result.update(version=version, user=str(user), stderr=proc.stderr)
    return result


def test_zip_installs_into_bare_blender_and_bakes_the_closed_form(installed):
    r = installed
    bpy_req = BARE[r["version"]][0]
    assert r["bpy"] == bpy_req.split("==")[1] and r["python"].startswith(r["version"] + ".")
    assert r["preinstalled"] == [], "the bare venv must not have our package or wheels"
    assert r["installed"] == ["FINISHED"] and r["baked"] == ["FINISHED"]
    assert "bl_ext.user_default.radiosity_baker" in r["addons"]
    # the add-on and its three libraries come from the install, the libraries from the wheels
    # Blender unpacked for this Python into the extensions' site-packages
    ext = os.path.join(r["user"], "extensions")
    site = os.path.join(ext, ".local", "lib", f"python{r['version']}", "site-packages")
    for name, path in r["modules"].items():
        want = os.path.join(ext, "user_default") if name.startswith("bl_ext") else site
        assert os.path.commonpath([path, want]) == want, (name, path)
    assert not r["numpy_file"].startswith(ext), "numpy must be Blender's own, not bundled"
    tag = "cp" + r["version"].replace(".", "")
    assert sum(w.startswith(("scipy-", "embreex-", "xatlas-")) and f"-{tag}-" in w
               for w in r["wheels"]) == 3
    assert [w for w in r["wheels"] if w.startswith("threadpoolctl-")] == [
        "threadpoolctl-3.8.0-py3-none-any.whl"]
    # the numbers: floor = albedo * F * L_e (area mean = texel mean: affine lightmap UVs)
    floor, lamp = r["means"]["Floor"], r["means"]["Lamp"]
    assert r["sizes"]["Floor"][:2] == [32, 32] and r["sizes"]["Floor"][2] > 500
    expect = ALBEDO * F_PARALLEL * L_E
    for c in floor:
        assert c == pytest.approx(expect, rel=0.03), (floor, expect)
    for c in lamp:
        assert c == pytest.approx(L_E, rel=1e-4)


def test_installed_extension_runs_xatlas_in_its_helper_process(installed):
    assert installed["xatlas_helper_served"], installed["stderr"][-3000:]
    assert installed["xatlas_in_process"] is False


def test_committed_manifest_lists_the_zip_wheels(linux_zip):
    """blender_manifest.toml lists every platform's wheels (make extension writes it): at
    least the linux ones the build just picked: 3 compiled packages x 2 Pythons x 4 platforms
    and the one pure-Python wheel (threadpoolctl)."""
    with open(ROOT / "blender_manifest.toml", "rb") as fh:
        manifest = tomllib.load(fh)
    listed = set(manifest["wheels"])
    assert len(listed) == 25
    assert set(manifest["platforms"]) == {"linux-x64", "windows-x64", "macos-arm64", "macos-x64"}
    with zipfile.ZipFile(linux_zip) as zf:
        names = zf.namelist()
        inner = tomllib.loads(zf.read("blender_manifest.toml").decode())
    in_zip = {"./" + n for n in names if n.startswith("wheels/")}
    assert len(in_zip) == 7 and in_zip <= listed
    assert inner["build"]["generated"]["platforms"] == ["linux-x64"]
    assert inner["permissions"]["files"]
    assert not [n for n in names if n.split("/")[0] in
                ("tests", "bench", "sample_blends", "scripts", "docs", ".venv", ".git")]
