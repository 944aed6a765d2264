"""The command line's progress: bars on a terminal, one line a stage otherwise, JSON lines
with --json, nothing with --quiet."""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time

from ..core.model.progress import Progress, eta_seconds
from .cli_args import PROG


def isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def stream_fd(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, ValueError, OSError):
        return None


_DEVNULL = None


def devnull() -> int:
    global _DEVNULL
    if _DEVNULL is None:
        _DEVNULL = os.open(os.devnull, os.O_WRONLY)
    return _DEVNULL


class FileProgress(Progress):
    """The progress of one input: a tqdm bar, JSON progress events, or nothing.

    The core's fractions (0..1) are mapped into ``CORE``; the command line's own stages
    (open, prepare, save) fill the rest, so the fraction rises from 0 to 1 once per file and
    never goes back.
    """

    PREPARE = 0.02
    # (unwrapping and reading took 8-13 % of the corpus bakes, saving under 1 %)
    CORE = (0.10, 0.99)
    MIN_STEP = 0.01
    """JSON progress events are sent when the stage changes or the fraction rose this much,"""
    MAX_QUIET = 2.0
    """or it rose at all and the last event is this many seconds old (a stage whose checks
    come every 3 s then still shows a line within 5 s)."""

    def __init__(self, run: Run, file: str, label: str):
        self.run = run
        self.file = file
        self.label = label
        self.t0 = time.perf_counter()
        self.fraction = 0.0
        self.stage = None
        self._sent = (None, -1.0, 0.0)
        self._bar = None
        self._lock = threading.Lock()

    def update(self, stage: str, fraction: float) -> None:
        lo, hi = self.CORE
        f = float(fraction)
        f = 0.0 if not math.isfinite(f) else min(1.0, max(0.0, f))
        self.step(stage, lo + (hi - lo) * f)

    def step(self, stage: str, fraction: float) -> None:
        with self._lock:
            fraction = max(self.fraction, min(1.0, float(fraction)))
            changed = stage != self.stage
            self.fraction, self.stage = fraction, stage
            if self.run.mode == "json":
                _, last, when = self._sent
                now = time.perf_counter() - self.t0
                finished = fraction == 1.0 and last < 1.0
                quiet = now - when >= self.MAX_QUIET and fraction > last
                if changed or finished or quiet or fraction - last >= self.MIN_STEP:
                    self._sent = (stage, fraction, now)
                    eta = eta_seconds(now, fraction)
                    self.run.event(event="progress", file=self.file, stage=stage,
                                   fraction=round(fraction, 4), elapsed=round(now, 3),
                                   eta=None if eta is None else round(eta, 1))
            elif self.run.mode == "bars" and stage != "open":
                # not during "open": Blender prints "Read blend: ..." on stdout meanwhile
                self._draw(stage, fraction, changed)

    def _draw(self, stage: str, fraction: float, changed: bool) -> None:
        ticks = int(round(fraction * 1000))
        if self._bar is None:
            self._bar = make_bar(f"{self.label}: {stage}", self.t0, ticks)
            return
        if changed:
            self._bar.set_description_str(f"{self.label}: {stage}", refresh=False)
        if changed or ticks == 1000:
            self._bar.n = ticks
            self._bar.refresh()
        else:
            self._bar.update(ticks - self._bar.n)  # drawn at most every mininterval

    def close(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()  # leave=False: the result or error line takes its place
                self._bar = None


def make_bar(desc: str, t0: float, ticks: int):
    try:
        from tqdm import tqdm  # noqa: PLC0415 - optional
    except ImportError:  # a Blender without the tqdm wheel: one line per stage instead
        return StageLines(desc, ticks)
    try:  # tqdm draws nothing on a terminal of size 0 x 0 (some pseudo-terminals): fix it
        size = os.get_terminal_size(sys.stderr.fileno())
        sized = size.columns > 0 and size.lines > 0
    except (AttributeError, ValueError, OSError):
        sized = False
    fixed = {} if sized else {"ncols": 100, "nrows": 20}
    bar = tqdm(total=1000, initial=ticks, desc=desc, file=sys.stderr, leave=False,
               dynamic_ncols=sized,
               mininterval=0.2, **fixed,
               bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")
    bar.start_t -= time.perf_counter() - t0  # elapsed counts from the file's start
    return bar


class StageLines:
    """Stand-in for a tqdm bar: prints ``LABEL: STAGE NN%`` on stderr when the stage changes."""

    def __init__(self, desc: str, ticks: int):
        self.n = ticks
        self.desc = desc
        self.refresh()

    def set_description_str(self, desc, refresh=True):
        self.desc = desc

    def update(self, k):
        self.n += k

    def refresh(self):
        print(f"{self.desc} {self.n / 10:3.0f}%", file=sys.stderr, flush=True)

    def close(self):
        pass


class Run:
    """Where the command line's output goes: progress, results, errors and the summary.

    ``mode`` is ``"bars"`` (tqdm bars on stderr, results on stdout), ``"plain"`` (results on
    stdout, no progress: the default when stderr is not a terminal), ``"quiet"`` (errors
    only) or ``"json"``: one JSON object per line on stdout, nothing else there (Blender's own
    messages are sent to stderr meanwhile)::

        {"event": "start", "file": F, "index": i, "count": n}           # i = 1..n
        {"event": "progress", "file": F, "stage": S, "fraction": x, "elapsed": s}
        {"event": "done", "file": F, "seconds": s, "lightmaps": k, "out": DIR/<stem>,
         "report": DIR/<stem>/report.json, "warnings": [...]}
        {"event": "error", "file": F, "message": M, "code": c}  # F null: not one file's
        {"event": "summary", "files": n, "baked": [F...], "failed": [F...],
         "skipped": [F...], "exit_code": c}

    ``F`` is the input as given on the command line; ``x`` rises monotonically from 0 to 1 per
    file (stages open, prepare, the core's patches / rays / visibility / solve / texels, save);
    ``elapsed`` and ``seconds`` count from the file's start. Errors are also written to
    stderr, one line each, in every mode.
    """

    def __init__(self, mode: str):
        self.mode = mode
        self._lock = threading.Lock()
        self._json_fd = None
        self._saved_stdout = None
        self._stdout = None

    # Blender prints "Read blend: ..." and "Info: Saved copy ..." on file descriptor 1: in the
    # quiet modes that goes to /dev/null (quiet) or to stderr (json) while the bakes run
    # (from C, and through Python's sys.stdout for operator reports): in the quiet modes that
    # goes to /dev/null (quiet) or to stderr (json) while the bakes run
    def __enter__(self):
        if self.mode not in ("quiet", "json"):
            return self
        self._stdout = sys.stdout
        sys.stdout = sys.stderr if self.mode == "json" else open(os.devnull, "w")
        try:
            self._stdout.flush()
            saved = os.dup(1)
        except (AttributeError, ValueError, OSError):
            return self  # no file descriptor 1: nothing more to silence
        try:
            os.dup2(2 if self.mode == "json" else devnull(), 1)
        except OSError:
            os.dup2(devnull(), 1)
        self._saved_stdout = saved
        if self.mode == "json" and stream_fd(self._stdout) == 1:
            self._json_fd = saved  # JSON lines go to the real stdout
        return self

    def __exit__(self, *exc):
        if self._stdout is None:
            return False
        quiet_file, sys.stdout, self._stdout = sys.stdout, self._stdout, None
        if quiet_file is not sys.stderr:
            quiet_file.close()
        if self._saved_stdout is not None:
            os.dup2(self._saved_stdout, 1)
            os.close(self._saved_stdout)
            self._saved_stdout = self._json_fd = None
        return False

    def event(self, **fields) -> None:
        if self.mode != "json":
            return
        line = json.dumps(clean_json(fields), ensure_ascii=False) + "\n"
        with self._lock:
            if self._json_fd is not None:
                data = line.encode("utf-8")
                while data:
                    data = data[os.write(self._json_fd, data):]
            else:
                stream = self._stdout or sys.stdout
                stream.write(line)
                stream.flush()

    def result(self, text: str) -> None:
        if self.mode in ("bars", "plain"):
            print(text, flush=True)

    def error(self, file, message: str, code: int) -> int:
        text = " ".join(str(message).split()) if file is None else reason_text(message, file)
        self.event(event="error", file=file, message=text, code=code)
        return fail(message, code)


def fail(message: str, code: int) -> int:
    text = " ".join(str(message).split())
    print(f"{PROG}: error: {text}", file=sys.stderr)
    return code


def clean_json(value):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean_json(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalar or array
        return clean_json(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def reason_text(message: str, given: str) -> str:
    """``message`` on one line without a leading ``<file>: `` (the summary names the file)."""
    text = " ".join(str(message).split())
    path = os.path.abspath(given)
    for prefix in (given, path, os.path.basename(path)):
        if text.startswith(prefix + ": "):
            return text[len(prefix) + 2:]
    return text
