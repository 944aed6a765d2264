"""xatlas in a helper process, because destroying an ``xatlas.Atlas`` can hang forever.

xatlas 0.0.11 (the pinned wheel) joins its worker threads when an atlas is destroyed, and a
worker can miss the shutdown wake-up (it is signalled without the worker's mutex held): the
join then never returns. We reproduced it in about 1 of 500 unwraps on 2 busy cores, as a
process stuck in ``xatlas::Destroy -> TaskScheduler::~TaskScheduler -> std::thread::join``
with every thread asleep. ``generate`` also holds the GIL, so no watchdog thread can notice.

So the atlases live in a helper process that never destroys them: it serves charting and
packing requests over a pipe, keeps every atlas it made, and leaves with ``os._exit`` (no
destructors). The parent restarts it after :data:`RECYCLE_ATLASES` atlases (bounding the
worker threads it holds) and whenever it dies. Where a helper process cannot be started the
requests run in-process (:func:`run`), with the hang risk described above.

Run as a script (``python xatlas_worker.py``) this module is the helper; it needs only numpy
and xatlas, found through the parent's ``sys.path``.
"""

from __future__ import annotations

import atexit
import os
import pickle
import struct
import subprocess
import sys
import threading
import time

import numpy as np

#: The helper is replaced after this many atlases (each holds idle xatlas worker threads).
RECYCLE_ATLASES = 64
#: Seconds between calls of a request's ``wait`` callback while the helper works on it.
WAIT_TICK = 0.5


def chart(positions, tri_vertices, texels_per_unit, max_boundary_length) -> dict:
    """xatlas charting + parametrisation; plain arrays of the result."""
    import xatlas  # noqa: PLC0415 - loaded in the helper only

    atlas = xatlas.Atlas()
    atlas.add_mesh(
        np.ascontiguousarray(positions, dtype=np.float32),
        np.ascontiguousarray(tri_vertices, dtype=np.uint32),
    )
    pack = xatlas.PackOptions()
    pack.resolution = 0
    pack.texels_per_unit = float(texels_per_unit)
    pack.padding = 1
    options = xatlas.ChartOptions()
    options.max_boundary_length = float(max_boundary_length)
    atlas.generate(options, pack)
    return _result(atlas), atlas


def pack(uv, tri, material, texels_per_unit, padding) -> dict:
    """xatlas packing (bilinear margins) of a UV mesh; plain arrays of the result."""
    import xatlas  # noqa: PLC0415 - loaded in the helper only

    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(
        np.ascontiguousarray(uv, dtype=np.float32),
        np.ascontiguousarray(tri, dtype=np.uint32),
        np.ascontiguousarray(material, dtype=np.uint32).reshape(-1, 1),
    )
    options = xatlas.PackOptions()
    options.resolution = 0
    options.texels_per_unit = float(texels_per_unit)
    options.padding = int(padding)
    options.bilinear = True
    atlas.generate(xatlas.ChartOptions(), options)
    return _result(atlas), atlas


def _result(atlas) -> dict:
    _, ind, uv = atlas[0]
    _, chart_of_vertex = atlas.get_mesh_vertex_assignment(0)
    return {
        "indices": np.asarray(ind),
        "uv": np.asarray(uv),
        "chart_of_vertex": np.asarray(chart_of_vertex),
        "width": int(atlas.width),
        "height": int(atlas.height),
        "atlas_count": int(atlas.atlas_count),
        "chart_count": int(atlas.chart_count),
        "texels_per_unit": float(atlas.texels_per_unit),
    }


_FUNCS = {"chart": chart, "pack": pack}


# -------------------------------------------------------------------------------------------
# the parent side


class _Helper:
    def __init__(self):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        flags = getattr(subprocess, "CREATE_NO_WINDOW", 0)
        self.proc = subprocess.Popen(
            # -P: the script's folder (core/uv/) must not go first on sys.path, where a
            # module of ours could hide a standard library one of the same name
            [sys.executable, "-P", "-u", os.path.abspath(__file__)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            creationflags=flags,
        )
        self.atlases = 0

    def call(self, name: str, kwargs: dict, wait=None) -> dict:
        data = pickle.dumps((name, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.write(struct.pack("<Q", len(data)) + data)
        self.proc.stdin.flush()
        reply = self._reply() if wait is None else self._reply_waiting(wait)
        ok, value = pickle.loads(reply)
        self.atlases += 1
        if not ok:
            from ..model.errors import RadiosityError  # noqa: PLC0415 - not in the helper

            raise RadiosityError(value)
        return value

    def _reply(self) -> bytes:
        head = self.proc.stdout.read(8)
        if len(head) < 8:
            raise OSError("xatlas helper process ended")
        (size,) = struct.unpack("<Q", head)
        return self.proc.stdout.read(size)

    def _reply_waiting(self, wait) -> bytes:
        """The reply, read on a thread while this one calls ``wait(seconds so far)`` every
        :data:`WAIT_TICK` (an xatlas call reports no progress of its own and may take
        seconds). Whatever ``wait`` raises (a cancel) kills the helper and is raised here."""
        box: dict = {}

        def read():
            try:
                box["reply"] = self._reply()
            except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
                box["error"] = exc

        reader = threading.Thread(target=read, name="xatlas-reply", daemon=True)
        t0 = time.perf_counter()
        reader.start()
        while True:
            reader.join(WAIT_TICK)
            if not reader.is_alive():
                break
            try:
                wait(time.perf_counter() - t0)
            except BaseException:
                self.proc.kill()  # the reader then sees the pipe end
                self.proc.wait()
                reader.join()
                raise
        if "error" in box:
            raise box["error"]
        return box["reply"]

    def close(self):
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=2.0)
        except Exception:  # noqa: BLE001 - a helper that does not leave is killed
            self.proc.kill()
            self.proc.wait()


_lock = threading.Lock()
_helper: _Helper | None = None
_served = 0  # requests any helper answered
_in_process = os.environ.get("RADIOSITY_XATLAS_IN_PROCESS") == "1"


def run(name: str, wait=None, **kwargs) -> dict:
    """Run ``chart`` or ``pack`` in the helper process (started or replaced as needed).

    ``wait(seconds)``, if given, is called about every :data:`WAIT_TICK` seconds while the
    helper works (progress); what it raises cancels the request, the helper process with it.
    In-process xatlas (no helper possible) holds the GIL: ``wait`` is then never called.
    """
    global _helper, _in_process, _served
    if _in_process:
        return _FUNCS[name](**kwargs)[0]
    with _lock:
        for _ in range(2):
            try:
                if _helper is not None and _helper.atlases >= RECYCLE_ATLASES:
                    _helper.close()
                    _helper = None
                if _helper is None or _helper.proc.poll() is not None:
                    _helper = _Helper()
            except OSError:  # no helper process possible here (no Python executable)
                _in_process = True
                break
            try:
                value = _helper.call(name, kwargs, wait)
                _served += 1
                return value
            except OSError:  # the helper died: start a new one and try once more
                _helper.close()
                _helper = None
            except BaseException:
                if _helper.proc.poll() is not None:  # cancelled by ``wait``: helper killed
                    _helper.close()
                    _helper = None
                raise
        else:
            if _served:
                from ..model.errors import RadiosityError  # noqa: PLC0415 - not in the helper

                raise RadiosityError(f"xatlas failed twice on a mesh ({name} pass)")
            _in_process = True  # a helper never answered: run xatlas here
    return _FUNCS[name](**kwargs)[0]


def helper_process():
    """The helper's process (``subprocess.Popen``) while one runs, or None."""
    return _helper.proc if _helper is not None else None


def shutdown() -> None:
    """Stop the helper process (also at interpreter exit)."""
    global _helper
    with _lock:
        if _helper is not None:
            _helper.close()
            _helper = None


atexit.register(shutdown)


# -------------------------------------------------------------------------------------------
# the helper side


def _serve() -> None:
    keep = []  # never destroyed: destroying is what hangs
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        head = inp.read(8)
        if len(head) < 8:
            break
        (size,) = struct.unpack("<Q", head)
        name, kwargs = pickle.loads(inp.read(size))
        try:
            value, atlas = _FUNCS[name](**kwargs)
            keep.append(atlas)
            reply = (True, value)
        except Exception as exc:  # noqa: BLE001 - reported to the parent
            reply = (False, f"xatlas {name} failed: {exc}")
        data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        out.write(struct.pack("<Q", len(data)) + data)
        out.flush()
    out.flush()
    os._exit(0)  # no destructors


if __name__ == "__main__":
    _serve()
