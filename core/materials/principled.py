"""Cycles' Principled BSDF as a lightmap sees it: the diffuse weight under its specular layer.

The Principled BSDF (Blender 4.0+) puts a dielectric specular layer over the diffuse base and
takes the energy that layer reflects away from the diffuse: its diffuse lobe is the Base Color
times ``1 - E``, ``E`` the layer's directional albedo towards the viewer. A lightmap holds the
diffuse light seen along the normal (Cycles' bake looks along it), so the albedo that matches
Cycles is ``Base Color x diffuse_weight``: 0.96 at the default IOR 1.5 and roughness 0.5,
0.976 at roughness 0.8 (measured: truck_town's grass skirt came out 2.4 % too bright with the
Base Color alone).

``E`` at normal incidence is ``F0 x g(F0, roughness)``: ``F0 = ((ior - 1) / (ior + 1))^2
x 2 x Specular IOR Level`` (Cycles' reflectance at normal incidence) and ``g`` falling from 1
(smooth) to 0.34-0.6 (roughness 1) as the rough layer spreads its reflection. ``g`` is a
table measured in Cycles (bpy 5.0.1: DIFFUSE COLOR bakes of a white Principled BSDF at
F0 = 0.01 ... 0.64 and roughness 0, 0.05, ..., 1), interpolated bilinearly in (log F0,
roughness); ``tests/addon/test_principled.py`` checks it against Cycles away from the table's
points.

The light the surface passes on to others is more than its lightmap shows. The layer's
directional albedo ``E(mu)`` grows towards grazing directions (0.038 along the normal, 0.145
at grazing, for roughness 0.5 and F0 0.04), so over the hemisphere the layer reflects the
cosine-weighted mean ``E_mean = 2 int E(mu) mu dmu`` (0.060 there) of an isotropic irradiance
and the diffuse lobe sends out ``Base Color x (1 - E_mean)``. Patches are Lambertian, so the
transport takes both as diffuse reflection: the albedo a patch passes light on with is
``Base Color x (1 - E_mean) + E_mean`` (:func:`specular_mean` gives ``E_mean``; the add-on's
material reader builds it), the specular energy spread over the hemisphere rather than
around the mirror direction. ``E_mean`` is a second table measured in Cycles (GLOSSY COLOR
bakes viewed from a camera at 8 Gauss-Legendre angles; GLOSSY + DIFFUSE COLOR is 1 at every
angle, and the bakes along the normal agree with the first table to 5e-7).
"""

from __future__ import annotations

import numpy as np

from ..model.numeric import TINY

_ROUGHNESS = np.linspace(0.0, 1.0, 21)
_F0 = np.array([0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64])
# Cycles' DIFFUSE COLOR of a white Principled BSDF (Specular IOR Level 0.5, the IOR giving
# each F0) at those roughness values, one row per F0
_WHITE = np.array([
    # F0 = 0.01
    [
      0.990000, 0.990000, 0.990000, 0.990002, 0.990008, 0.990019, 0.990046, 0.990099, 0.990197,
      0.990346, 0.990588, 0.990921, 0.991369, 0.991917, 0.992558, 0.993256, 0.993981, 0.994704,
      0.995397, 0.996034, 0.996614,
    ],
    # F0 = 0.02
    [
      0.980000, 0.980000, 0.980001, 0.980005, 0.980019, 0.980047, 0.980108, 0.980224, 0.980432,
      0.980749, 0.981247, 0.981925, 0.982829, 0.983926, 0.985197, 0.986578, 0.988011, 0.989435,
      0.990799, 0.992054, 0.993198,
    ],
    # F0 = 0.04
    [
      0.960000, 0.960000, 0.960002, 0.960012, 0.960043, 0.960110, 0.960247, 0.960497, 0.960936,
      0.961598, 0.962615, 0.963986, 0.965795, 0.967971, 0.970481, 0.973199, 0.976013, 0.978807,
      0.981486, 0.983957, 0.986214,
    ],
    # F0 = 0.08
    [
      0.920000, 0.920001, 0.920005, 0.920029, 0.920097, 0.920244, 0.920539, 0.921065, 0.921966,
      0.923315, 0.925353, 0.928073, 0.931634, 0.935895, 0.940793, 0.946091, 0.951578, 0.957031,
      0.962277, 0.967135, 0.971595,
    ],
    # F0 = 0.16
    [
      0.840000, 0.840001, 0.840012, 0.840063, 0.840203, 0.840509, 0.841112, 0.842164, 0.843936,
      0.846575, 0.850510, 0.855729, 0.862530, 0.870651, 0.879984, 0.890104, 0.900632, 0.911148,
      0.921341, 0.930864, 0.939688,
    ],
    # F0 = 0.32
    [
      0.680000, 0.680002, 0.680022, 0.680116, 0.680368, 0.680926, 0.682009, 0.683881, 0.687009,
      0.691666, 0.698580, 0.707760, 0.719761, 0.734176, 0.750885, 0.769210, 0.788540, 0.808139,
      0.827475, 0.845889, 0.863291,
    ],
    # F0 = 0.64
    [
      0.360000, 0.360002, 0.360025, 0.360128, 0.360405, 0.361022, 0.362223, 0.364311, 0.367827,
      0.373127, 0.381112, 0.391924, 0.406393, 0.424286, 0.445741, 0.470225, 0.497238, 0.526040,
      0.556051, 0.586370, 0.616817,
    ],
])
# Cycles' GLOSSY COLOR of the same BSDFs, cosine-weighted over the view directions (8-point
# Gauss-Legendre in mu): the hemispherical mean E_mean of the layer's directional albedo
_MEAN = np.array([
    # F0 = 0.01
    [
      0.042111, 0.042098, 0.041965, 0.041528, 0.040587, 0.038687, 0.036238, 0.033489, 0.030600,
      0.027727, 0.024966, 0.022331, 0.019834, 0.017577, 0.015486, 0.013570, 0.011833, 0.010316,
      0.008959, 0.007759, 0.006705,
    ],
    # F0 = 0.02
    [
      0.059793, 0.059776, 0.059609, 0.059076, 0.057933, 0.055648, 0.052676, 0.049293, 0.045678,
      0.042003, 0.038389, 0.034868, 0.031454, 0.028284, 0.025282, 0.022474, 0.019875, 0.017548,
      0.015428, 0.013523, 0.011819,
    ],
    # F0 = 0.04
    [
      0.085915, 0.085894, 0.085704, 0.085094, 0.083787, 0.081176, 0.077729, 0.073730, 0.069359,
      0.064796, 0.060176, 0.055556, 0.050946, 0.046525, 0.042226, 0.038101, 0.034189, 0.030585,
      0.027232, 0.024159, 0.021358,
    ],
    # F0 = 0.08
    [
      0.127311, 0.127290, 0.127093, 0.126451, 0.125057, 0.122259, 0.118476, 0.113964, 0.108871,
      0.103375, 0.097585, 0.091596, 0.085399, 0.079219, 0.073011, 0.066873, 0.060882, 0.055180,
      0.049749, 0.044663, 0.039927,
    ],
    # F0 = 0.16
    [
      0.196810, 0.196793, 0.196626, 0.196051, 0.194749, 0.192100, 0.188360, 0.183696, 0.178158,
      0.171900, 0.164920, 0.157352, 0.149138, 0.140541, 0.131545, 0.122318, 0.113001, 0.103803,
      0.094795, 0.086144, 0.077893,
    ],
    # F0 = 0.32
    [
      0.330609, 0.330603, 0.330521, 0.330152, 0.329200, 0.327186, 0.324043, 0.319762, 0.314218,
      0.307486, 0.299333, 0.289919, 0.279062, 0.267028, 0.253820, 0.239686, 0.224837, 0.209577,
      0.194131, 0.178843, 0.163837,
    ],
    # F0 = 0.64
    [
      0.640000, 0.639994, 0.639932, 0.639639, 0.638856, 0.637241, 0.634577, 0.630748, 0.625517,
      0.618837, 0.610316, 0.600025, 0.587598, 0.573152, 0.556534, 0.537862, 0.517220, 0.494831,
      0.470912, 0.445902, 0.419958,
    ],
])
_G = (1.0 - _WHITE) / _F0[:, None]  # E / F0 at normal incidence, (F0, roughness)
# the grazing gain (E_mean - E_1) / (1 - E_1), E_1 = E at normal incidence: it interpolates
# between the F0 rows 10x better than E_mean / F0 (measured leaving rows out)
_GAIN = (_MEAN - (1.0 - _WHITE)) / _WHITE


def normal_reflectance(ior, specular_ior_level) -> np.ndarray:
    """Cycles' dielectric F0: ``((ior - 1) / (ior + 1))^2 x 2 x level``, clipped to [0, 1]."""
    ior = np.asarray(ior, dtype=np.float64)
    f0 = ((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * np.asarray(specular_ior_level, np.float64)
    return np.clip(np.nan_to_num(f0), 0.0, 1.0)


def _table_value(g_table, roughness, f0) -> np.ndarray:
    """A table (F0 rows, roughness columns) at ``roughness`` and ``f0``, bilinear in
    (log F0, roughness); F0 outside the table takes its nearest row."""
    r, f0 = np.broadcast_arrays(np.clip(np.asarray(roughness, np.float64), 0.0, 1.0), f0)
    shape = r.shape
    r, f0 = r.reshape(-1), f0.reshape(-1)
    x = np.interp(np.log(np.maximum(f0, TINY)), np.log(_F0), np.arange(len(_F0)))
    i = np.minimum(np.floor(x).astype(np.int64), len(_F0) - 2)
    t = x - i
    g_rows = np.stack([np.interp(r, _ROUGHNESS, row) for row in g_table])  # (F0 rows, n)
    cols = np.arange(len(r))
    g = (1 - t) * g_rows[i, cols] + t * g_rows[i + 1, cols]
    return g.reshape(shape)


def diffuse_weight(roughness, ior, specular_ior_level) -> np.ndarray:
    """Share of the Base Color that the Principled BSDF's diffuse lobe keeps along the normal.

    Parameters
    ----------
    roughness, ior, specular_ior_level : float or array
        The BSDF's Roughness, IOR and Specular IOR Level inputs.

    Returns
    -------
    float array in [0, 1]: ``1 - F0 x g(roughness)``.
    """
    f0 = normal_reflectance(ior, specular_ior_level)
    return np.clip(1.0 - f0 * _table_value(_G, roughness, f0), 0.0, 1.0)


def specular_mean(roughness, ior, specular_ior_level) -> np.ndarray:
    """``E_mean``: the share of an isotropic irradiance the specular layer reflects (the
    cosine-weighted hemispherical mean of its directional albedo), in [0, 1]."""
    f0 = normal_reflectance(ior, specular_ior_level)
    e_1 = 1.0 - diffuse_weight(roughness, ior, specular_ior_level)
    e_mean = e_1 + (1.0 - e_1) * _table_value(_GAIN, roughness, f0)
    # below the table's first row, in proportion to F0 (no layer, F0 = 0, reflects nothing)
    return np.clip(e_mean * np.minimum(f0 / _F0[0], 1.0), 0.0, 1.0)
