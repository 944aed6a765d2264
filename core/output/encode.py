"""Engine-ready lightmap encodings (RGBM, LogLuv, RGBE) and byte-exact PNG / Radiance HDR files.

Everything here is pure numpy (no bpy) and works on whole images at once. Arrays follow the
add-on's convention: ``(h, w, c)`` with row 0 at the *bottom* (Blender's ``Image.pixels``
order); the file writers flip to the top-first row order of PNG and Radiance HDR.

Encodings (8 bits per channel, linear radiance in, linear radiance out):

RGBM (range ``R``, default :data:`RGBM_RANGE` = 8)
    Brian Karis, "RGBM color encoding" (graphicrants.blogspot.com, 2009) and three.js
    ``LinearToRGBM`` / ``RGBMToLinear`` (src/renderers/shaders/ShaderChunk/encodings_pars_
    fragment.glsl.js, r100-r135; RGBM7/RGBM16 there use R = 7 / 16, PlayCanvas uses 8), applied
    to *linear* values::

        c = clip(rgb, 0, R)
        M = ceil(255 * max(c) / R) / 255          (quantised up: M * R >= max(c))
        M = max(M, 1 / 255)                       (black keeps a defined alpha; rgb = 0 there)
        rgb8 = round(255 * c / (M * R)),   a8 = 255 * M
        decode: rgb = R * (a8 / 255) * (rgb8 / 255)

    Values above ``R`` are clipped. Error per channel <= 0.5/255 * M * R, i.e. <= 1/255 of the
    largest channel when that is >= R / 255, and an absolute 0.5 * R / 255^2 below that.

LogLuv (RGBA8, "LogLuv in RGBA8")
    Marco Salvi's NAO32 (Heavenly Sword) in Christer Ericson's optimised form ("Converting RGB
    to LogLuv in a fragment shader", realtimecollisiondetection.net/blog/?p=15, 2007), as in
    three.js ``LinearToLogLuv`` / ``LogLuvToLinear`` (``THREE.LogLuvEncoding``, same file)::

        (X', Y, XYZ') = M @ rgb, each >= 1e-6,  M = [[0.2209, 0.1138, 0.0102],
                                                     [0.3390, 0.6780, 0.1130],
                                                     [0.4184, 0.7319, 0.2969]]
        u = X' / XYZ',  v = Y / XYZ',  Le = 2 log2(Y) + 127
        w = fract(Le),  z = (Le - floor(255 w) / 255) / 255
        bytes = round(255 * (u, v, z, w))         (UNORM8 conversion)
        decode: Le = 255 z + w, Y = 2^((Le - 127) / 2), XYZ' = Y / v, X' = u XYZ',
                rgb = max(M^-1 @ (X', Y, XYZ'), 0) with three.js' 4-digit M^-1

    Luminance is stored in 16 bits (8 integer + 8 fraction bits of Le): relative error
    <= 2^(0.5 / 510) - 1 = 0.068 % over Y in [2^-63.5, 2^64]; colour in 8 + 8 bits of (u, v).

RGBE (Radiance HDR)
    Greg Ward, "Real Pixels", Graphics Gems II (1991); the shared exponent of Radiance's
    ``setcolr`` (src/common/color.c), with the mantissas rounded to the nearest step::

        v = max(rgb);  v < 1e-32 -> (0, 0, 0, 0)
        e = frexp(v)[1] (v = m 2^e, 0.5 <= m < 1);  rgb8 = round(rgb * 2^(8 - e)),  E = e + 128
        (e + 1 instead where the largest mantissa would round to 256)
        decode: rgb = rgb8 * 2^(E - 136)  (0 where E = 0)

    The decoder is the one of Blender's imbuf (radiance_hdr.cc ``RGBE2FLOAT``) and of
    stb_image (``stbi__hdr_convert``), which add nothing to the mantissa; Radiance itself
    truncates on writing and adds half a step on reading. Rounding on writing keeps the error
    of the first two at half a step: <= 1/255 of the largest channel (0.39 %).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

RGBM_RANGE = 8.0
"""Default RGBM range ``R``: decoded values lie in [0, R] (PlayCanvas' 8; three.js has 7, 16)."""

LOGLUV_M = np.array(
    [[0.2209, 0.1138, 0.0102],
     [0.3390, 0.6780, 0.1130],
     [0.4184, 0.7319, 0.2969]]
)
"""(X', Y, XYZ') = LOGLUV_M @ rgb (Ericson 2007; three.js ``cLogLuvM`` read column-major)."""
LOGLUV_INVERSE_M = np.array(
    [[6.0014, -1.3320, 0.3008],
     [-2.7008, 3.1029, -1.0882],
     [-1.7996, -5.7721, 5.6268]]
)
"""rgb = LOGLUV_INVERSE_M @ (X', Y, XYZ') (three.js ``cLogLuvInverseM`` read column-major)."""
LOGLUV_FLOOR = 1e-6
LOGLUV_MAX_Y = 2.0 ** 64.0
"""Largest luminance LogLuv holds: Le = 2 log2(Y) + 127 must stay below 256."""

RGBE_MIN = 1e-32
"""Largest channels below this are stored as black (Radiance's threshold)."""

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HDR_HEADER = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n"


def _rgb(rgb) -> np.ndarray:
    """``rgb[..., :3]`` as finite, non-negative float64 (NaN -> 0, +inf -> largest float)."""
    a = np.asarray(rgb, dtype=np.float64)[..., :3]
    return np.clip(np.nan_to_num(a, nan=0.0, posinf=np.finfo(np.float64).max, neginf=0.0),
                   0.0, None)


def _unorm8(x) -> np.ndarray:
    """Round-to-nearest UNORM8 conversion of values in [0, 1] (clamped), as a GPU stores them."""
    return np.rint(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# RGBM


def rgbm_encode(rgb, max_range: float = RGBM_RANGE) -> np.ndarray:
    """Linear colours to RGBM bytes.

    Parameters
    ----------
    rgb : (..., 3) or (..., 4) float
        Linear colours (alpha, if any, is ignored); clipped to [0, max_range].
    max_range : float
        The range ``R``; the decoder must use the same.

    Returns
    -------
    (..., 4) uint8
        ``(r8, g8, b8, m8)``, see the module docstring.
    """
    r = float(max_range)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"the RGBM range must be a positive number, not {max_range!r}")
    c = np.minimum(_rgb(rgb), r)
    m8 = np.ceil(c.max(axis=-1) / r * 255.0)
    m8 = np.clip(m8, 1.0, 255.0)
    scale = m8[..., None] / 255.0 * r
    out = np.empty(c.shape[:-1] + (4,), dtype=np.uint8)
    out[..., :3] = _unorm8(c / scale)
    out[..., 3] = m8.astype(np.uint8)
    return out


def rgbm_decode(rgbm, max_range: float = RGBM_RANGE) -> np.ndarray:
    """RGBM bytes to linear colours: ``R * (a / 255) * (rgb / 255)``.

    Parameters
    ----------
    rgbm : (..., 4) uint8
    max_range : float

    Returns
    -------
    (..., 3) float32
    """
    b = np.asarray(rgbm, dtype=np.float64)
    return (float(max_range) * (b[..., 3:4] / 255.0) * (b[..., :3] / 255.0)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# LogLuv


def logluv_encode(rgb) -> np.ndarray:
    """Linear colours to LogLuv RGBA8 bytes (three.js ``LinearToLogLuv`` + UNORM8 rounding).

    Parameters
    ----------
    rgb : (..., 3) or (..., 4) float
        Linear colours (alpha ignored); luminance is clipped to [1e-6, 2^64).

    Returns
    -------
    (..., 4) uint8
        ``(u, v, Le high, Le low)``, see the module docstring.
    """
    c = np.minimum(_rgb(rgb), 1e300)  # no overflow in the matrix product
    xyz = c @ LOGLUV_M.T
    # too bright: scaled down to the largest luminance, keeping the chromaticity
    top = np.nextafter(LOGLUV_MAX_Y, 0.0)
    with np.errstate(divide="ignore"):
        xyz *= np.minimum(1.0, top / xyz[..., 1:2])
    xyz = np.maximum(xyz, LOGLUV_FLOOR)
    le = 2.0 * np.log2(xyz[..., 1]) + 127.0
    w = le - np.floor(le)
    z = (le - np.floor(w * 255.0) / 255.0) / 255.0
    out = np.empty(c.shape[:-1] + (4,), dtype=np.uint8)
    out[..., 0] = _unorm8(xyz[..., 0] / xyz[..., 2])
    out[..., 1] = _unorm8(xyz[..., 1] / xyz[..., 2])
    out[..., 2] = _unorm8(z)
    out[..., 3] = _unorm8(w)
    return out


def logluv_decode(logluv) -> np.ndarray:
    """LogLuv RGBA8 bytes to linear colours (three.js ``LogLuvToLinear``).

    Parameters
    ----------
    logluv : (..., 4) uint8

    Returns
    -------
    (..., 3) float32
    """
    b = np.asarray(logluv, dtype=np.float64) / 255.0
    le = b[..., 2] * 255.0 + b[..., 3]
    y = np.exp2((le - 127.0) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xyzp = y / b[..., 1]
        xp = b[..., 0] * xyzp
        rgb = np.stack([xp, y, xyzp], axis=-1) @ LOGLUV_INVERSE_M.T
    rgb = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)  # v = 0: not an encoded colour
    return np.maximum(rgb, 0.0).astype(np.float32)


# --------------------------------------------------------------------------------------------
# RGBE


def rgbe_encode(rgb) -> np.ndarray:
    """Linear colours to Radiance RGBE bytes (Ward's shared exponent, mantissas rounded).

    Parameters
    ----------
    rgb : (..., 3) or (..., 4) float
        Linear colours (alpha ignored); clipped to [0, 2^127).

    Returns
    -------
    (..., 4) uint8
    """
    c = _rgb(rgb)
    c = np.minimum(c, np.nextafter(2.0 ** 127, 0.0))
    v = c.max(axis=-1)
    _, e = np.frexp(v)
    black = (v < RGBE_MIN) | (e < -127)
    e = np.where(black, 0, e)
    q = np.floor(c * np.ldexp(1.0, 8 - e)[..., None] + 0.5)
    over = q.max(axis=-1) >= 256.0  # 256 m rounded up to 256: one exponent more
    e = np.where(over, e + 1, e)
    q = np.where(over[..., None], np.floor(c * np.ldexp(1.0, 8 - e)[..., None] + 0.5), q)
    out = np.zeros(c.shape[:-1] + (4,), dtype=np.uint8)
    out[..., :3] = np.where(black[..., None], 0, np.clip(q, 0, 255)).astype(np.uint8)
    out[..., 3] = np.where(black, 0, np.minimum(e + 128, 255)).astype(np.uint8)
    return out


def rgbe_decode(rgbe) -> np.ndarray:
    """Radiance RGBE bytes to linear colours: ``byte * 2^(E - 136)``, 0 where E = 0 (as
    Blender and stb_image read them).

    Parameters
    ----------
    rgbe : (..., 4) uint8

    Returns
    -------
    (..., 3) float32
    """
    b = np.asarray(rgbe)
    e = b[..., 3].astype(np.int64)
    f = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return (b[..., :3].astype(np.float64) * f[..., None]).astype(np.float32)


# --------------------------------------------------------------------------------------------
# scaled sRGB (the glTF export's lightmaps)


SRGB_SCALE_QUANTILE = 0.999
"""The scaled-sRGB scale is this quantile of the covered texels' largest channel: at most
0.1 % of them clip, so a few hot texels do not cost the rest of the map its dark steps."""


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded) -> np.ndarray:
    """Linear values of sRGB-encoded values in [0, 1] (what a GPU's sRGB texture returns)."""
    y = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4))


def srgb8_scaled_encode(rgba, quantile: float = SRGB_SCALE_QUANTILE) -> tuple[np.ndarray, float]:
    """8-bit sRGB bytes of ``rgb / scale`` and the ``scale``: an ordinary colour texture that
    any glTF viewer reads, the range carried by one number (the glTF export's
    ``MOZ_lightmap.intensity``).

    Parameters
    ----------
    rgba : (h, w, 3 or 4) float
        Linear values; with alpha, the texels of alpha > 0 set the scale (all where none is).
    quantile : float
        The scale is this quantile of those texels' largest channel (1 where it is 0); values
        above it clip to 255.

    Returns
    -------
    rgba8 : (h, w, 4) uint8
        ``round(255 * srgb(clip(rgb / scale, 0, 1)))``, alpha 255.
    scale : float
        decode: ``rgb = scale * srgb_decode(rgb8 / 255)``. Error: half an sRGB code, at most
        0.45 % of the value near the scale, 1.2 % at a tenth of it, 3 % at a hundredth.
    """
    a = np.asarray(rgba)
    rgb = _rgb(a)
    peak = rgb.max(axis=-1)
    covered = a[..., 3] > 0 if a.shape[-1] == 4 else np.ones(peak.shape, dtype=bool)
    pool = peak[covered] if covered.any() else peak.ravel()
    scale = float(np.quantile(pool, quantile)) if pool.size else 0.0
    if not (np.isfinite(scale) and scale > 0.0):
        scale = 1.0
    out = np.full(a.shape[:-1] + (4,), 255, dtype=np.uint8)
    out[..., :3] = _unorm8(srgb_encode(rgb / scale))
    return out, scale


def srgb8_scaled_decode(rgba8, scale: float) -> np.ndarray:
    """(..., 3) float32 linear values of :func:`srgb8_scaled_encode`'s bytes."""
    b = np.asarray(rgba8, dtype=np.float64)[..., :3] / 255.0
    return (scale * srgb_decode(b)).astype(np.float32)


def gradient_encode(g) -> np.ndarray:
    """8-bit bytes of values in [-1, 1] (clamped): ``round(255 (g / 2 + 1 / 2))``, linear
    (read as data, not colour), alpha 255; ``g`` ``(h, w, 3)``."""
    a = np.asarray(g, dtype=np.float64)[..., :3]
    out = np.full(a.shape[:-1] + (4,), 255, dtype=np.uint8)
    out[..., :3] = _unorm8(0.5 * np.clip(np.nan_to_num(a), -1.0, 1.0) + 0.5)
    return out


def gradient_decode(rgba8) -> np.ndarray:
    """(..., 3) float32 values of :func:`gradient_encode`'s bytes: ``2 b / 255 - 1``."""
    return (np.asarray(rgba8, dtype=np.float64)[..., :3] * (2.0 / 255.0) - 1.0).astype(
        np.float32)


# --------------------------------------------------------------------------------------------
# files


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(kind + data) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def png_bytes(rgba8, level: int = 6) -> bytes:
    """An 8-bit RGBA PNG holding exactly ``rgba8`` (no gamma, colour profile or sRGB chunk).

    Parameters
    ----------
    rgba8 : (h, w, 4) uint8
        Row 0 at the bottom (it becomes the last row of the file).
    level : int
        zlib compression level.

    Returns
    -------
    bytes
        The whole file: signature, IHDR (colour type 6, 8 bits, no interlace), one IDAT with
        every scanline filtered with filter type 0 (None), IEND.
    """
    a = np.asarray(rgba8)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 4 or min(a.shape[:2]) < 1:
        raise ValueError(f"a PNG needs an (h, w, 4) uint8 array, not {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    rows = np.empty((h, 1 + 4 * w), dtype=np.uint8)
    rows[:, 0] = 0  # filter type None
    rows[:, 1:] = a[::-1].reshape(h, 4 * w)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return (PNG_SIGNATURE + _png_chunk(b"IHDR", ihdr)
            + _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
            + _png_chunk(b"IEND", b""))


def hdr_bytes(rgb) -> bytes:
    """A Radiance HDR file (``#?RADIANCE``, ``FORMAT=32-bit_rle_rgbe``) of linear ``rgb``.

    Parameters
    ----------
    rgb : (h, w, 3) or (h, w, 4) float
        Linear colours, row 0 at the bottom; alpha is dropped (the format has none).

    Returns
    -------
    bytes
        Header, resolution line ``-Y h +X w`` (top row first) and the scanlines: for widths
        8..32767 in the "new" run-length form with literal runs only (so no scanline can be
        mistaken for another form), otherwise flat RGBE.
    """
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or min(a.shape[:2]) < 1:
        raise ValueError(f"an HDR image needs an (h, w, 3 or 4) array, not {a.shape}")
    h, w = a.shape[:2]
    px = rgbe_encode(a[::-1])  # (h, w, 4), top row first
    head = HDR_HEADER + f"-Y {h} +X {w}\n".encode("ascii")
    if not 8 <= w < 32768:
        return head + px.tobytes()
    # per scanline: 2, 2, w >> 8, w & 255, then per channel runs of <= 128 literal bytes
    blocks = [np.broadcast_to(np.array([2, 2, w >> 8, w & 255], np.uint8), (h, 4))]
    for ch in range(4):
        for start in range(0, w, 128):
            part = px[:, start:start + 128, ch]
            blocks.append(np.full((h, 1), part.shape[1], np.uint8))
            blocks.append(part)
    return head + np.concatenate(blocks, axis=1).tobytes()


# --------------------------------------------------------------------------------------------
# formats


FORMATS = {
    # key: (file extension, description)
    "EXR": (".exr", "OpenEXR, 32-bit float RGBA (linear, alpha = coverage)"),
    "EXR_HALF": (".exr", "OpenEXR, 16-bit half float RGBA (linear, alpha = coverage)"),
    "HDR": (".hdr", "Radiance HDR, RGBE (linear RGB, no alpha)"),
    "PNG_RGBM": (".png", f"8-bit PNG, RGBM (range {RGBM_RANGE:g}) in RGBA, linear"),
    "PNG_LOGLUV": (".png", "8-bit PNG, LogLuv in RGBA8"),
}
"""Output formats: key -> (extension, one-line description)."""

CLI_NAMES = {"exr": "EXR", "exr-half": "EXR_HALF", "hdr": "HDR", "png-rgbm": "PNG_RGBM",
             "png-logluv": "PNG_LOGLUV"}
"""Command-line spelling -> format key."""

ENCODINGS = {"PNG_RGBM": "RGBM", "PNG_LOGLUV": "LOGLUV"}
"""Formats whose file holds encoded bytes (decode before use) -> encoding name."""


def check_format(fmt: str) -> str:
    """``fmt`` if it is a key of :data:`FORMATS`, else a one-line ``ValueError``."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown output format {fmt!r} (one of {', '.join(FORMATS)})")
    return fmt


def encode_file(rgba, fmt: str) -> bytes:
    """The file bytes of ``rgba`` in ``fmt`` for the formats written without Blender.

    Parameters
    ----------
    rgba : (h, w, 4) float
        Linear RGBA, row 0 at the bottom.
    fmt : {"HDR", "PNG_RGBM", "PNG_LOGLUV"}

    Returns
    -------
    bytes
    """
    if fmt == "HDR":
        return hdr_bytes(rgba)
    if fmt == "PNG_RGBM":
        return png_bytes(rgbm_encode(rgba))
    if fmt == "PNG_LOGLUV":
        return png_bytes(logluv_encode(rgba))
    raise ValueError(f"format {fmt!r} is not written by encode_file")


def decode(encoded8, fmt: str) -> np.ndarray:
    """Linear RGB from the bytes of an encoded format (``PNG_RGBM``, ``PNG_LOGLUV``, ``HDR``).

    Parameters
    ----------
    encoded8 : (..., 4) uint8
    fmt : str

    Returns
    -------
    (..., 3) float32
    """
    if fmt == "PNG_RGBM":
        return rgbm_decode(encoded8)
    if fmt == "PNG_LOGLUV":
        return logluv_decode(encoded8)
    if fmt == "HDR":
        return rgbe_decode(encoded8)
    raise ValueError(f"format {fmt!r} has no byte decoder")
