"""Blocks of array work on a few threads, results in order.

numpy releases the GIL in its array loops and Embree in its ray queries, so two blocks of
the same stage (one tracing while the other sets up its rays) keep both cores busy where
one block at a time leaves one idle: a real scene's stages spent most of their time in
single-threaded numpy between ray calls (truck_town: the main thread busy 121 s of a
165 s bake, sampled).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

import numpy as np

__all__ = ["ordered_map", "block_rngs", "progress_parts", "single_blas"]

T = TypeVar("T")
R = TypeVar("R")


_blas = {"owner": None, "depth": 0, "limit": None, "controller": None}
_blas_lock = threading.Lock()


@contextmanager
def single_blas():
    """One BLAS thread per caller while our own threads run array work.

    OpenBLAS keeps one pool of its own threads: two of our threads calling it at once (a
    matrix product on each) queue for that pool and spin while they wait. Measured on this
    2-core machine: two threads each running a (5000, 400) x (400, 1) product took 5x the
    time of one thread alone with 2 BLAS threads, 1.0-1.9x with 1 BLAS thread each; the
    100-panel hall's bake 24.2 -> 20.6 s wall, its system time 11.5 -> 2.9 s (3 runs each).

    BLAS thread counts are process-wide, and OpenBLAS takes the count back only from the
    thread that lowered it (measured: a restore from another thread left it at 1). So the
    first caller's thread owns the limit, nested calls on it included, and restores it when
    its outermost call ends; calls from other threads meanwhile run under that limit and
    change nothing. No-op without ``threadpoolctl``.
    """
    me = threading.get_ident()
    with _blas_lock:
        if _blas["owner"] is None:
            try:
                if _blas["controller"] is None:
                    from threadpoolctl import ThreadpoolController  # noqa: PLC0415 - optional

                    _blas["controller"] = ThreadpoolController()
                _blas["limit"] = _blas["controller"].limit(limits=1, user_api="blas")
                _blas["owner"] = me
            except ImportError:
                pass
        mine = _blas["owner"] == me
        if mine:
            _blas["depth"] += 1
    try:
        yield
    finally:
        if mine:
            with _blas_lock:
                _blas["depth"] -= 1
                if _blas["depth"] == 0:
                    _blas["limit"].restore_original_limits()
                    _blas["owner"] = _blas["limit"] = None


def ordered_map(fn: Callable[[T], R], items: Iterable[T], threads: int) -> Iterator[R]:
    """``fn`` over ``items``, ``threads`` at a time, yielding the results in the items' order.

    The caller consumes the results on its own thread (progress, cancel checks); at most
    ``threads`` blocks are in flight beyond the one being consumed, so memory stays that of
    ``threads + 1`` blocks. Serial for ``threads <= 1`` or a single item. ``fn`` must not
    share mutable state between items (draw random streams with :func:`block_rngs`).
    """
    items = list(items)
    if threads <= 1 or len(items) <= 1:
        for it in items:
            yield fn(it)
        return
    with single_blas(), ThreadPoolExecutor(int(threads)) as pool:
        pending = []
        nxt = 0
        while nxt < len(items) and len(pending) < threads:
            pending.append(pool.submit(fn, items[nxt]))
            nxt += 1
        try:
            while pending:
                res = pending.pop(0).result()
                if nxt < len(items):
                    pending.append(pool.submit(fn, items[nxt]))
                    nxt += 1
                yield res
        finally:
            for f in pending:
                f.cancel()


def block_rngs(rng: np.random.Generator, n: int) -> list[np.random.Generator]:
    """``n`` independent generators drawn from ``rng`` in order: the same streams whatever the
    number of threads that use them."""
    seeds = rng.integers(0, 2**63 - 1, size=n, dtype=np.int64)
    return [np.random.default_rng(int(s)) for s in seeds]


def progress_parts(check: Callable[[float], None] | None, sizes) -> list:
    """One progress callback per block of a stage whose blocks run at once: block ``i``'s
    ``part[i](f)`` (its own fraction ``f``, from any thread) reports to ``check`` the share of
    the whole work done (``sizes``), under a lock and never going back. ``check`` None: no-op
    callbacks."""
    sizes = np.asarray(list(sizes), dtype=np.float64)
    total = max(float(sizes.sum()), 1.0)
    done = np.zeros(len(sizes))
    lock = threading.Lock()
    last = [0.0]

    def part(i):
        def report(f: float | None = None) -> None:
            if check is None:
                return
            with lock:
                if f is not None:
                    done[i] = max(done[i], min(max(float(f), 0.0), 1.0) * sizes[i])
                last[0] = max(last[0], float(done.sum()) / total)
                check(last[0])
        return report

    return [part(i) for i in range(len(sizes))]
