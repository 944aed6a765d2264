"""Command line polish: --quiet, --json-progress, progress bars, several inputs, blender -c."""

import fcntl
import json
import os
import pty
import shutil
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import bpy
import pytest
import radiosity_baker
from radiosity_baker.addon import cli, is_registered

from .conftest import plane_mesh
from .test_cli import _building, _save, run_cli

SAMPLES = Path(radiosity_baker.__file__).parent / "sample_blends"
FAST = ("--preset", "draft", "--resolution", 8)
STAGES = {"open", "prepare", "patches", "rays", "visibility", "links", "solve", "texels", "save"}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Two tiny good scenes, a file that is not a .blend and a scene without emitters."""
    root = tmp_path_factory.mktemp("polish")
    for name in ("parallel_squares", "perpendicular_squares"):
        shutil.copy(SAMPLES / f"{name}.blend", root / f"{name}.blend")
    (root / "broken.blend").write_text("not a blend file")
    with _building():
        obj = bpy.data.objects.new("Floor", plane_mesh("F", 1.0))
        bpy.context.scene.collection.objects.link(obj)
        _save(root / "dark.blend")
    return root


def _exrs(folder):
    return sorted(p.name for p in Path(folder).glob("*.exr"))


def _events(stdout):
    return [json.loads(line) for line in stdout.splitlines()]


def test_quiet_prints_nothing_on_success(scenes, tmp_path):
    out = tmp_path / "o"
    proc = run_cli("bake", scenes / "parallel_squares.blend", "--out", out, *FAST, "--quiet",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""  # Blender's "Read blend" chatter too
    assert len(_exrs(out / "parallel_squares")) == 2
    assert (out / "parallel_squares" / "report.json").is_file()


def test_quiet_failure_prints_errors_and_one_summary_line(scenes, tmp_path):
    proc = run_cli("bake", scenes / "broken.blend", scenes / "parallel_squares.blend",
                   "--out", tmp_path / "o", *FAST, "-q", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 2, proc.stderr
    assert lines[0].startswith("radiosity_baker: error: ") and "broken.blend" in lines[0]
    assert lines[1] == f"radiosity_baker: error: 1 of 2 files failed: {scenes / 'broken.blend'}"


def test_json_progress_lines(scenes, tmp_path):
    out = tmp_path / "o"
    files = [str(scenes / "parallel_squares.blend"), str(scenes / "perpendicular_squares.blend")]
    proc = run_cli("bake", *files, "--out", out, *FAST, "--json-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    events = _events(proc.stdout)  # every stdout line is one JSON object
    assert "%|" not in proc.stderr and "\r" not in proc.stderr  # no tqdm in this mode
    assert [e["event"] for e in events if e["event"] != "progress"] == [
        "start", "done", "start", "done", "summary"]
    for index, file in enumerate(files, 1):
        mine = [e for e in events if e.get("file") == file]
        assert mine[0] == {"event": "start", "file": file, "index": index, "count": 2}
        progress = [e for e in mine if e["event"] == "progress"]
        fractions = [e["fraction"] for e in progress]
        assert fractions[0] == 0.0 and fractions[-1] == 1.0
        assert all(b >= a for a, b in zip(fractions, fractions[1:], strict=False))
        elapsed = [e["elapsed"] for e in progress]
        assert all(b >= a for a, b in zip(elapsed, elapsed[1:], strict=False))
        # the ETA extrapolates the fraction: elapsed (1 - f) / f, none before any progress
        for e in progress:
            if e["fraction"] == 0.0:
                assert e["eta"] is None
            else:
                f, t = e["fraction"], e["elapsed"]
                want = t * (1 - f) / f
                # the line's rounding: eta to 0.1, elapsed to 1e-3, the fraction to 1e-4
                # (elapsed / f^2 of it: at small fractions the largest part)
                tol = 0.05 + 5e-4 * (1 - f) / f + 5e-5 * (t + 5e-4) / f**2 + 1e-9
                assert abs(e["eta"] - want) <= tol, (e, want, tol)
        assert progress[-1]["eta"] == 0.0
        stages = [e["stage"] for e in progress]
        assert set(stages) <= STAGES and stages[0] == "open" and stages[-1] == "save"
        assert {"patches", "solve", "texels"} <= set(stages)  # the core's stages
        done = [e for e in mine if e["event"] == "done"]
        assert len(done) == 1 and mine[-1] == done[0]
        done = done[0]
        stem = Path(file).stem
        assert done["out"] == str(out / stem)
        assert done["lightmaps"] == len(_exrs(out / stem)) == 2
        assert Path(done["report"]) == out / stem / "report.json"
        assert done["seconds"] >= elapsed[-1] > 0 and done["warnings"] == []
    assert events[-1] == {"event": "summary", "files": 2, "baked": files, "failed": [],
                          "skipped": [], "exit_code": 0}


def test_json_progress_bake_failure_then_next_file(scenes, tmp_path):
    dark, good = str(scenes / "dark.blend"), str(scenes / "parallel_squares.blend")
    out = tmp_path / "o"
    proc = run_cli("bake", dark, good, "--out", out, *FAST, "--json-progress", cwd=tmp_path)
    assert proc.returncode == 1  # the bake failed (no emitters): exit 1, not 2
    events = _events(proc.stdout)
    errors = [e for e in events if e["event"] == "error"]
    assert len(errors) == 1 and errors[0]["file"] == dark and errors[0]["code"] == 1
    assert "emitter" in errors[0]["message"]
    assert [e["file"] for e in events if e["event"] == "done"] == [good]
    assert events[-1]["failed"] == [dark] and events[-1]["baked"] == [good]
    assert events[-1]["exit_code"] == 1
    assert not (out / "dark").exists() and len(_exrs(out / "parallel_squares")) == 2
    # stderr: the error lines (and Blender's own messages, kept off stdout in this mode)
    lines = proc.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("radiosity_baker: error: ")]
    assert len(errors) == 2 and errors[1] == lines[-1]
    assert errors[0].startswith("radiosity_baker: error: dark.blend: ") and "emitter" in errors[0]
    assert lines[-1] == f"radiosity_baker: error: 1 of 2 files failed: {dark}"


def test_one_broken_of_two_all_attempted_with_summary(scenes, tmp_path):
    broken, good = scenes / "broken.blend", scenes / "perpendicular_squares.blend"
    out = tmp_path / "o"
    proc = run_cli("bake", broken, good, "--out", out, *FAST, cwd=tmp_path)
    assert proc.returncode == 2  # the broken one is bad input
    assert "Traceback" not in proc.stderr + proc.stdout
    # the good one was baked after the broken one failed, into its own folder
    assert sorted(os.listdir(out)) == ["perpendicular_squares"]
    assert len(_exrs(out / "perpendicular_squares")) == 2
    assert (out / "perpendicular_squares" / "perpendicular_squares.blend").is_file()
    # stderr is not a terminal: no bars, only the error lines
    assert proc.stderr.splitlines() == [
        f"radiosity_baker: error: {broken}: not a .blend file (unknown header)",
        f"radiosity_baker: error: 1 of 2 files failed: {broken}",
    ]
    stdout = proc.stdout.splitlines()
    assert any(ln.startswith("perpendicular_squares.blend: 2 lightmaps -> ") for ln in stdout)
    summary = stdout[stdout.index("summary: 2 files, 1 baked, 1 failed"):]
    assert len(summary) == 3
    assert summary[1] == f"  FAILED  {broken} (exit 2): not a .blend file (unknown header)"
    assert summary[2].startswith(f"  ok      {good} (2 lightmaps, ")


def test_progress_bars_on_stderr_with_progress_flag(scenes, tmp_path):
    proc = run_cli("bake", scenes / "parallel_squares.blend", "--out", tmp_path / "o", *FAST,
                   "--progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    bars = proc.stderr.replace("\r", "\n")
    for stage in ("prepare", "patches", "texels", "save"):
        assert f"parallel_squares.blend: {stage}" in bars
    assert "100%|" in bars and "%|" not in proc.stdout
    assert "parallel_squares.blend: 2 lightmaps -> " in proc.stdout


@pytest.mark.parametrize("size", [(30, 120), (0, 0)], ids=["120x30", "unsized"])
def test_progress_bars_by_default_on_a_terminal(scenes, tmp_path, size):
    """tqdm bars are the default when stderr is a terminal (a pseudo-terminal here; some
    report the size 0 x 0, on which tqdm draws nothing unless given a width)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", *size, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "radiosity_baker", "bake", str(scenes / "parallel_squares.blend"),
         "--out", str(tmp_path / "o"), *map(str, FAST)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=slave, text=True,
    )
    os.close(slave)
    chunks = []

    def drain():
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO once the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    stdout, _ = proc.communicate(timeout=600)
    reader.join(timeout=60)
    os.close(master)
    stderr = b"".join(chunks).decode("utf-8", "replace")
    assert proc.returncode == 0, stderr
    bars = stderr.split("\r")
    drawn = [b for b in bars if b.startswith("parallel_squares.blend: texels ")]
    assert drawn and "%|" in drawn[-1]
    width = size[1] or 100
    assert all(len(b) <= width for b in bars if "%|" in b)
    # at the end the bar is erased (blanks between two carriage returns): the result line on
    # stdout takes its place
    assert bars[-1] == "" and bars[-2].strip() == "" and len(bars[-2]) > 0
    assert "parallel_squares.blend: 2 lightmaps -> " in stdout


def test_help_documents_the_options():
    proc = run_cli("bake", "--help", cwd=SAMPLES)
    assert proc.returncode == 0 and proc.stderr == ""
    for option in ("--out", "--preset", "--resolution", "--texels-per-meter", "--objects",
                   "--mode", "--cache", "--quiet", "--json-progress", "--progress",
                   "exit codes:", "130"):
        assert option in proc.stdout, option


def test_blender_command_registered_with_the_addon(blank, scenes, tmp_path, capfd):
    assert not cli.is_cli_registered()
    radiosity_baker.register()
    try:
        assert cli.is_cli_registered()
        handle = cli.cli_handle()
        radiosity_baker.register()  # twice: no second registration, no failure
        cli.register_cli()
        assert cli.cli_handle() is handle
        out = tmp_path / "o"
        code = cli.blender_command([str(scenes / "parallel_squares.blend"), "--out", str(out),
                                    *map(str, FAST), "--quiet"])
        assert code == 0
        assert len(_exrs(out / "parallel_squares")) == 2
        assert (out / "parallel_squares" / "report.json").is_file()
        captured = capfd.readouterr()
        assert captured.out == "" and captured.err == ""
        # bad input: one line, exit 2; "--help" names the Blender command
        code = cli.blender_command(["bake", str(scenes / "broken.blend"), "--out", str(out)])
        assert code == 2
        assert capfd.readouterr().err.count("\n") == 1
        assert cli.blender_command(["--help"]) == 0
        assert "usage: blender -c radiosity_bake" in capfd.readouterr().out
    finally:
        radiosity_baker.unregister()
        bpy.ops.wm.read_factory_settings(use_empty=True)
    assert not cli.is_cli_registered() and not is_registered()
    radiosity_baker.register()  # and again after an unregister
    try:
        assert cli.is_cli_registered() and cli.cli_handle() is not handle
    finally:
        radiosity_baker.unregister()
    assert not cli.is_cli_registered()
