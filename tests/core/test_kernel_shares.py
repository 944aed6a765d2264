"""A large source seen from near, partly hidden: its visible irradiance is the share of its
kernel that is visible, not the share of its area (``core.transport.gather_visibility``
``kernel_weights``). Checked against Lambert's formula on the visible part of the source."""

import numpy as np
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.transport.gather import gather_irradiance


def _lambert(x, n, poly):
    """Form factor from the point ``x`` (unit normal ``n``) to the polygon ``poly`` (k, 3), the
    polygon wholly above the point's plane (Lambert's irradiance vector, divided by pi)."""
    v = poly - x
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    w = np.roll(v, -1, axis=0)
    cross = np.cross(v, w)
    gamma = np.arccos(np.clip((v * w).sum(axis=1), -1, 1))
    u = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    return abs(0.5 * (gamma[:, None] * u).sum(axis=0) @ n) / np.pi


def _square(x0, x1, y0, y1, z):
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)


def test_a_half_hidden_near_emitter_takes_its_kernel_share():
    # a 2 m square emitter 0.5 m over the point (0.5, 0, 0), facing down; an opaque sheet at
    # z = 0.25 over x < 0 hides the emitter's part x < -0.5 from the point (its shadow line
    # seen from the point), three quarters of its area but more of its light stay visible
    x = np.array([[0.5, 0.0, 0.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    e = _square(-1, 1, -1, 1, 0.5)
    emitter = np.array([[e[0], e[3], e[2]], [e[0], e[2], e[1]]])  # front face down
    s = _square(-6, 0, -6, 6, 0.25)
    sheet = np.array([[s[0], s[1], s[2]], [s[0], s[2], s[3]]])
    tracer = make_tracer(np.concatenate([emitter, sheet]))
    exact = _lambert(x[0], n[0], _square(-0.5, 1, -1, 1, 0.5))
    whole = _lambert(x[0], n[0], e)
    got = {}
    for kernel in (True, False):
        H, st = gather_irradiance(x, n, emitter, np.ones((2, 1)), tracer, 1e-6, 4096,
                                  np.random.default_rng(3), near=None, refine_factor=1,
                                  kernel_shares=kernel)
        got[kernel] = float(H[0, 0])  # radiosity 1: the irradiance is the visible factor
    print(exact, whole, got)
    # measured: exact 0.7503 of the whole 0.7699 (0.975: the hidden quarter lies far off to
    # the side); kernel shares 0.7501 (-0.03 %); area shares 0.6641 (-11.5 %)
    assert abs(got[True] / exact - 1) < 0.01
    assert got[False] / exact < 0.9
