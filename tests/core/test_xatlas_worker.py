"""xatlas runs in a helper process that never destroys an atlas (destroying can hang)."""

import numpy as np
import pytest
from radiosity_baker.core.uv import xatlas_worker

from ..support.scenes import closed_cube


def _mesh():
    tris = np.concatenate(closed_cube(2))  # (t, 3, 3)
    pos, inv = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    return pos, inv.reshape(-1, 3)


def _chart(pos, tv):
    return xatlas_worker.run(
        "chart", positions=pos, tri_vertices=tv, texels_per_unit=8.0, max_boundary_length=10.0
    )


@pytest.fixture
def helper():
    xatlas_worker.shutdown()
    yield
    xatlas_worker.shutdown()


def test_helper_results_equal_in_process_results(helper):
    pos, tv = _mesh()
    remote = _chart(pos, tv)
    assert xatlas_worker.helper_process() is not None  # it really ran in the helper
    local, atlas = xatlas_worker.chart(pos, tv, 8.0, 10.0)
    for key, value in local.items():
        np.testing.assert_array_equal(remote[key], value, err_msg=key)
    assert remote["chart_count"] >= 6 and remote["atlas_count"] == 1
    packed = xatlas_worker.run(
        "pack",
        uv=remote["uv"][:, :2] * 10.0,
        tri=remote["indices"],
        material=np.zeros(len(remote["indices"]), np.uint32),
        texels_per_unit=4.0,
        padding=2,
    )
    assert packed["atlas_count"] == 1 and packed["width"] > 0


def test_a_dead_helper_is_replaced_and_a_full_one_recycled(helper, monkeypatch):
    pos, tv = _mesh()
    first = _chart(pos, tv)
    pid = xatlas_worker.helper_process().pid
    xatlas_worker.helper_process().kill()
    xatlas_worker.helper_process().wait()
    again = _chart(pos, tv)
    np.testing.assert_array_equal(first["uv"], again["uv"])
    assert xatlas_worker.helper_process().pid != pid
    monkeypatch.setattr(xatlas_worker, "RECYCLE_ATLASES", 1)
    pid = xatlas_worker.helper_process().pid
    old = xatlas_worker.helper_process()
    _chart(pos, tv)
    assert xatlas_worker.helper_process().pid != pid
    assert old.poll() == 0  # the replaced helper left cleanly (os._exit, no destructors)


def test_a_cancel_while_the_helper_works_kills_it_and_the_next_request_gets_a_new_one(
        helper, monkeypatch):
    # ``wait`` is called while the helper works; what it raises (the user's cancel) stops the
    # request at once: the helper is killed (xatlas cannot be interrupted) and replaced later
    monkeypatch.setattr(xatlas_worker, "WAIT_TICK", 0.0005)
    pos, tv = _mesh()
    _chart(pos, tv)
    old = xatlas_worker.helper_process()
    # a mesh large enough that its charting outlasts a tick
    grid = np.stack(np.meshgrid(np.arange(120.0), np.arange(120.0), indexing="ij"), -1)
    gpos = np.concatenate([grid.reshape(-1, 2), np.sin(grid.reshape(-1, 2)[:, :1])], 1)
    i = np.arange(119)[:, None] * 120 + np.arange(119)[None, :]
    gtv = np.concatenate([np.stack([i, i + 120, i + 1], -1).reshape(-1, 3),
                          np.stack([i + 1, i + 120, i + 121], -1).reshape(-1, 3)])
    waited = []

    class Cancelled(Exception):
        pass

    def wait(seconds):
        waited.append(seconds)
        raise Cancelled

    with pytest.raises(Cancelled):
        xatlas_worker.run("chart", positions=gpos, tri_vertices=gtv, texels_per_unit=8.0,
                          max_boundary_length=1e3, wait=wait)
    assert len(waited) == 1 and waited[0] > 0
    assert old.poll() is not None and xatlas_worker.helper_process() is None  # killed, forgotten
    again = _chart(pos, tv)
    assert again["atlas_count"] == 1 and xatlas_worker.helper_process() is not old
