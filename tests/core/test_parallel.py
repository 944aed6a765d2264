"""Blocks on threads: results in order, errors raised, the same bake whatever the threads."""

import threading
import time

import numpy as np
import pytest
from radiosity_baker.core import preset
from radiosity_baker.core.model.parallel import block_rngs, ordered_map, progress_parts
from radiosity_baker.core.pipeline.bake import bake

from ..support.scenes import cornell_scene


def test_results_come_in_the_items_order_whatever_finishes_first():
    # later items finish first: the results still follow the items
    def slow(i):
        time.sleep(0.002 * (10 - i))
        return i, threading.get_ident()

    out = list(ordered_map(slow, range(10), 3))
    assert [i for i, _ in out] == list(range(10))
    assert len({t for _, t in out}) > 1  # they ran on more than one thread
    assert [i for i, _ in ordered_map(slow, range(10), 1)] == list(range(10))


def test_at_most_threads_plus_one_blocks_are_held():
    # memory: the consumer holds one result while at most `threads` more are in flight
    running, peak, lock = [0], [0], threading.Lock()

    def work(i):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.003)
        with lock:
            running[0] -= 1
        return i

    for _ in ordered_map(work, range(20), 2):
        time.sleep(0.005)  # a slow consumer
    assert peak[0] <= 2


def test_an_error_in_a_block_reaches_the_caller():
    def fail(i):
        if i == 3:
            raise ValueError("block 3")
        return i

    with pytest.raises(ValueError, match="block 3"):
        list(ordered_map(fail, range(8), 2))


def test_block_streams_are_fixed_by_the_parent_seed():
    a = [g.random(3) for g in block_rngs(np.random.default_rng(7), 4)]
    b = [g.random(3) for g in block_rngs(np.random.default_rng(7), 4)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert len({tuple(x) for x in a}) == 4  # independent streams


def test_a_bake_is_the_same_on_one_thread_and_on_two():
    # the refinement's probe blocks, the hidden test, the final gather and the texture means
    # run settings.threads blocks at once; each block draws its own random stream, so the
    # result cannot depend on the thread count (the large-scene path: rays solver)
    from dataclasses import replace

    scene = cornell_scene(res=16, n=2)
    s1 = replace(preset("draft"), threads=1, solver="rays")
    s2 = replace(s1, threads=2)
    r1, r2 = bake(scene, s1), bake(scene, s2)
    assert r1.report.patches == r2.report.patches and r1.report.patches_refined > 0
    assert r1.images.keys() == r2.images.keys()
    for k in r1.images:
        np.testing.assert_array_equal(r1.images[k], r2.images[k])


def test_blocks_running_at_once_report_one_progress_that_never_goes_back():
    # two blocks of 3 and 1 units report their own fractions from two threads: the stage sees
    # the share of the whole work done, rising, ending at 1
    seen = []
    parts = progress_parts(seen.append, [3, 1])

    def work(i):
        for f in (0.25, 0.5, 0.5, 1.0):
            parts[i](f)
            time.sleep(0.001)
        return i

    assert list(ordered_map(work, range(2), 2)) == [0, 1]
    assert np.all(np.diff(seen) >= 0) and seen[-1] == 1.0
    parts[0](0.1)  # a late, lower report of a block takes nothing back
    assert seen[-1] == 1.0
    assert len(progress_parts(None, [1])) == 1 and progress_parts(None, [1])[0](0.5) is None


def test_blas_runs_one_thread_per_caller_while_our_blocks_run():
    # two of our threads calling OpenBLAS at once queue for its one pool: inside the blocks
    # BLAS has one thread, and the count outside comes back when the last caller leaves
    from radiosity_baker.core.model.parallel import single_blas
    from threadpoolctl import ThreadpoolController

    ctl = ThreadpoolController()
    blas = [lib for lib in ctl.info() if lib["user_api"] == "blas"]
    assert blas, "numpy's BLAS must be visible to threadpoolctl"
    before = [lib["num_threads"] for lib in blas]

    def counts(_):
        return [lib["num_threads"] for lib in ThreadpoolController().info()
                if lib["user_api"] == "blas"]

    inside = list(ordered_map(counts, range(4), 2))
    assert all(c == [1] * len(blas) for c in inside)
    assert counts(None) == before
    # nested calls and calls from other threads: the limit holds until the outermost call of
    # the thread that set it ends (OpenBLAS takes a count back only from that thread)
    seen = []

    def other():
        with single_blas():
            seen.append(counts(None))
        seen.append(counts(None))

    with single_blas():
        with single_blas():
            t = threading.Thread(target=other)
            t.start()
            t.join()
        seen.append(counts(None))
    assert seen == [[1] * len(blas)] * 3
    assert counts(None) == before
