"""Analytic irradiance of Blender lights as Cycles (bpy 5.0) defines them -- numpy only, no bpy.

An independent reference for the core's light code and the tests that check it against Cycles.
Every function returns the irradiance H (W/m^2) at receiver points with unit normals; a
Lambertian receiver of albedo rho then bakes to L = rho * H / pi.

What Cycles does (intern/cycles, Blender 5.0; see the tests in tests/addon/test_light_units.py):

* ``blender/light.cpp``: strength = color [x temperature_color] x energy x 2**exposure;
  point / spot ``size`` = ``shadow_soft_size``, ``is_sphere = !use_soft_falloff``; area
  ``sizeu = size``, ``sizev = size`` (SQUARE, DISK) or ``size_y``; sun ``angle``.
* ``scene/light.cpp`` (``device_update_lights`` and ``Light::area``):
  point / spot: ``area = 4 pi r^2`` (``4`` if r = 0), ``eval_fac = invarea / pi`` -- a sphere
  (or soft-falloff disk) of radiance P / (4 pi^2 r^2), or for r = 0 an intensity P / (4 pi);
  spot: ``cos_half_spot_angle = cos(spot_size / 2)``,
  ``spot_smooth = 1 / ((1 - cos_half_spot_angle) * spot_blend)``;
  area: ``area = |X| size_u * |Y| size_v`` (x pi/4 for DISK / ELLIPSE: sizes are diameters),
  radiance ``eval_fac = invarea / pi`` (``kernel/light/area.h``), one-sided;
  sun: ``eval_fac = 1 / (pi sin^2(angle / 2))`` over a cone of half-angle ``angle / 2``;
  with ``normalize`` off the ``invarea`` factors are 1.
* ``kernel/light/spot.h``: ``smoothstepf((cos_theta - cos_half_spot_angle) * spot_smooth)`` per
  ray direction (light to receiver), no extra cosine; ``smoothstepf`` clamps to [0, 1] and is
  ``3 x^2 - 2 x^3``.
* ``kernel/light/point.h``: radius > 0 with soft falloff (the default): a disk of radius r
  facing each shading point; without: a sphere of radius r.
"""

from __future__ import annotations

import numpy as np

POINT, SPOT, SUN, AREA = 0, 1, 2, 3
SQUARE, RECTANGLE, DISK, ELLIPSE = 0, 1, 2, 3


def _rows(a, n=None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    a = a.reshape(-1, 3)
    if n is not None and len(a) == 1 and n > 1:
        a = np.repeat(a, n, axis=0)
    return a


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def smoothstep(x) -> np.ndarray:
    """Cycles' ``smoothstepf``: 0 below 0, 1 above 1, 3 x^2 - 2 x^3 between."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def spot_factor(cos_angle, spot_size: float, spot_blend: float) -> np.ndarray:
    """Spot cone mask at ``cos_angle`` = cosine between the spot axis and the ray (light to point).

    ``smoothstep((cos_angle - cos(spot_size / 2)) / ((1 - cos(spot_size / 2)) * spot_blend))``:
    0 outside the cone, rising over the outer ``spot_blend`` fraction of ``1 - cos``, 1 inside.
    A blend of 0 is a hard edge.
    """
    c = np.asarray(cos_angle, dtype=np.float64)
    cos_half = np.cos(0.5 * spot_size)
    if spot_blend <= 0:
        return (c > cos_half).astype(np.float64)
    return smoothstep((c - cos_half) / ((1.0 - cos_half) * spot_blend))


def _frame(a: np.ndarray):
    """Two unit vectors completing each row of unit ``a`` (m, 3) to an orthonormal frame."""
    helper = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = _unit(np.cross(a, helper))
    b = np.cross(a, t)
    return t, b


def cone_integral(normals, axis, half_angle, weight=None, rings: int = 48,
                  sectors: int = 96) -> np.ndarray:
    """``integral over the cone of max(n . w, 0) * weight(w) dw`` per point.

    Midpoint rule in (1 - cos, azimuth), which integrates every linear function of the
    direction exactly: without ``weight`` and with the cone above the horizon the result is
    ``pi sin^2(half_angle) (n . axis)`` to rounding.

    Parameters
    ----------
    normals, axis : (m, 3) float
        Unit receiver normals and unit cone axes (towards the light).
    half_angle : (m,) float
    weight : callable (m, k, 3) directions -> (m, k) float, optional
    """
    n = _rows(normals)
    a = _rows(axis, len(n))
    half = np.broadcast_to(np.asarray(half_angle, dtype=np.float64), (len(a),))
    umax = 1.0 - np.cos(half)  # (m,)
    t, b = _frame(a)
    s = (np.arange(rings) + 0.5) / rings
    phi = 2.0 * np.pi * (np.arange(sectors) + 0.5) / sectors
    u = s[None, :, None] * umax[:, None, None]  # (m, rings, 1)
    cos_t = 1.0 - u
    sin_t = np.sqrt(np.clip(u * (2.0 - u), 0.0, None))
    cp, sp = np.cos(phi)[None, None, :], np.sin(phi)[None, None, :]
    dirs = (cos_t[..., None] * a[:, None, None, :]
            + (sin_t * cp)[..., None] * t[:, None, None, :]
            + (sin_t * sp)[..., None] * b[:, None, None, :])  # (m, rings, sectors, 3)
    dirs = dirs.reshape(len(a), -1, 3)
    f = np.clip(np.einsum("mkj,mj->mk", dirs, n), 0.0, None)
    if weight is not None:
        f = f * weight(dirs)
    dw = umax * 2.0 * np.pi / (rings * sectors)  # solid angle per cell
    return f.sum(axis=1) * dw


def point_irradiance(points, normals, light_pos, power, radius: float = 0.0,
                     soft_falloff: bool = True) -> np.ndarray:
    """Irradiance from a Cycles point light of ``power`` watts (one channel).

    r = 0: ``P / (4 pi d^2) * max(cos, 0)``. r > 0: a uniform emitter of radiance
    ``P / (4 pi^2 r^2)`` seen under a cone of half-angle ``asin(r / d)`` (sphere,
    ``soft_falloff=False``) or ``atan(r / d)`` (the default soft falloff: a disk of radius r
    facing the point). A sphere above the horizon gives exactly the r = 0 value.
    """
    return spot_irradiance(points, normals, light_pos, (0.0, 0.0, -1.0), power, np.pi * 2, 1.0,
                           radius, soft_falloff, _mask=False)


def spot_irradiance(points, normals, light_pos, direction, power, spot_size: float,
                    spot_blend: float, radius: float = 0.0, soft_falloff: bool = True,
                    _mask: bool = True) -> np.ndarray:
    """Irradiance from a Cycles spot light: a point light masked by :func:`spot_factor`.

    The mask is evaluated per ray direction (light to receiver), so a spot of radius r > 0
    has a slightly softened edge.
    """
    x = _rows(points)
    n = _rows(normals, len(x))
    c = _rows(light_pos, len(x))
    axis = _unit(_rows(direction, len(x)))
    to_light = c - x
    d = np.linalg.norm(to_light, axis=1)
    w_c = to_light / d[:, None]

    def mask(dirs):
        if not _mask:
            return 1.0
        return spot_factor(-np.einsum("mkj,mj->mk", dirs, axis), spot_size, spot_blend)

    if radius <= 0:
        cos = np.clip(np.einsum("ij,ij->i", n, w_c), 0.0, None)
        m = spot_factor(-np.einsum("ij,ij->i", w_c, axis), spot_size, spot_blend) if _mask \
            else 1.0
        return power / (4.0 * np.pi * d * d) * cos * m
    radiance = power / (4.0 * np.pi**2 * radius**2)
    if soft_falloff:
        half = np.arctan2(radius, d)
    else:
        half = np.arcsin(np.clip(radius / d, 0.0, 1.0))
        half = np.where(d > radius, half, 0.5 * np.pi)  # inside: the whole hemisphere
    return radiance * cone_integral(n, w_c, half, mask)


def sun_irradiance(normals, direction, strength, angle: float = 0.0) -> np.ndarray:
    """Irradiance from a Cycles sun of ``strength`` W/m^2 travelling along ``direction``.

    A cone of half-angle ``angle / 2`` of radiance ``S / (pi sin^2(angle / 2))``: exactly
    ``S * cos`` while the whole disc is above the horizon.
    """
    n = _rows(normals)
    to_sun = -_unit(_rows(direction, len(n)))
    if angle <= 0:
        return strength * np.clip(np.einsum("ij,ij->i", n, to_sun), 0.0, None)
    half = 0.5 * angle
    radiance = strength / (np.pi * np.sin(half) ** 2)
    return radiance * cone_integral(n, to_sun, np.full(len(n), half))


def area_light_polygon(center, axis_u, axis_v, size_u: float, size_v: float, shape: int,
                       segments: int = 720) -> np.ndarray:
    """(k, 3) outline of an area light: rectangle corners, or an ellipse polygon with the area
    of the ellipse (``size_*`` are full widths / diameters, as in Blender)."""
    c = np.asarray(center, dtype=np.float64)
    u = np.asarray(axis_u, dtype=np.float64) * 0.5 * size_u
    v = np.asarray(axis_v, dtype=np.float64) * 0.5 * size_v
    if shape in (SQUARE, RECTANGLE):
        return np.array([c - u - v, c + u - v, c + u + v, c - u + v])
    phi = 2.0 * np.pi * np.arange(segments) / segments
    # scale the inscribed polygon so its area equals the ellipse's
    k = np.sqrt(2.0 * np.pi / (segments * np.sin(2.0 * np.pi / segments)))
    return c + k * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)


def polygon_irradiance(points, normals, polygon, radiance) -> np.ndarray:
    """Irradiance from a uniform Lambertian polygon (Lambert's contour formula, both sides).

    ``H = radiance * |sum_i gamma_i n . unit(r_i x r_(i+1))| / 2``; valid while the polygon
    is entirely above each receiver's horizon.
    """
    x = _rows(points)
    n = _rows(normals, len(x))
    r0 = polygon[None, :, :] - x[:, None, :]
    r1 = np.roll(r0, -1, axis=1)
    cross = np.cross(r0, r1)
    norm = np.linalg.norm(cross, axis=-1)
    cos = np.sum(r0 * r1, -1) / (np.linalg.norm(r0, axis=-1) * np.linalg.norm(r1, axis=-1))
    gamma = np.arccos(np.clip(cos, -1.0, 1.0))
    unit = cross / np.where(norm > 0, norm, 1.0)[..., None]
    return radiance * np.abs(np.sum(gamma * np.einsum("mkj,mj->mk", unit, n), axis=1)) / 2.0


def area_irradiance(points, normals, center, direction, axis_u, axis_v, power,
                    size_u: float, size_v: float, shape: int = SQUARE) -> np.ndarray:
    """Irradiance from a Cycles area light of ``power`` watts and world sizes ``size_u/v``.

    One-sided Lambertian emitter of radiance ``P / (pi A)`` on its ``direction`` side
    (``A = size_u size_v``, x pi/4 for DISK / ELLIPSE); points behind its plane get 0.
    Spread 180 degrees (the default) only.
    """
    x = _rows(points)
    area = size_u * size_v * (np.pi / 4.0 if shape in (DISK, ELLIPSE) else 1.0)
    radiance = power / (np.pi * area)
    poly = area_light_polygon(center, axis_u, axis_v, size_u, size_v, shape)
    h = polygon_irradiance(x, normals, poly, radiance)
    front = (x - np.asarray(center, dtype=np.float64)) @ np.asarray(direction, np.float64) > 0
    return np.where(front, h, 0.0)
