"""RGBM, LogLuv and RGBE round trips, known values, and the PNG / HDR files byte for byte.

The PNG and HDR readers below are written independently of core/output/encode.py (from the PNG and
Radiance specifications) so the files are checked, not the writer against itself.
"""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from radiosity_baker.core.output import encode as E

R = E.RGBM_RANGE


# --------------------------------------------------------------------------------------------
# independent file readers (also used by tests/addon/test_output_formats.py)


def read_png(data: bytes) -> tuple[np.ndarray, list]:
    """Minimal PNG reader: 8-bit RGBA, non-interlaced, filter types 0-4. Returns the pixels
    bottom row first (Blender's order) and the chunk names in file order; checks every CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    i, chunks, idat, ihdr = 8, [], b"", None
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        (crc,) = struct.unpack(">I", data[i + 8 + n:i + 12 + n])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, f"bad CRC in {kind}"
        chunks.append(kind.decode())
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        i += 12 + n
    w, h, depth, ctype, _, _, interlace = ihdr
    assert (depth, ctype, interlace) == (8, 6, 0), ihdr
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 4 * w)
    out = np.zeros((h, 4 * w), np.int64)
    prev = np.zeros(4 * w, np.int64)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int64)
        cur = np.zeros(4 * w, np.int64)
        for x in range(4 * w):
            a = cur[x - 4] if x >= 4 else 0
            b = prev[x]
            c = prev[x - 4] if x >= 4 else 0
            if f == 0:
                p = 0
            elif f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            else:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[x] = (line[x] + p) % 256
        out[y] = prev = cur
    return out.reshape(h, w, 4)[::-1].astype(np.uint8), chunks


def read_hdr(data: bytes) -> tuple[np.ndarray, list]:
    """Minimal Radiance HDR reader (flat and new-style run-length scanlines). Returns the RGBE
    bytes bottom row first and the header lines."""
    end = data.index(b"\n\n")
    header = data[:end].decode("ascii").split("\n")
    j = data.index(b"\n", end + 2)
    res = data[end + 2:j].decode("ascii").split()
    assert res[0] == "-Y" and res[2] == "+X", res
    h, w = int(res[1]), int(res[3])
    buf, i = data[j + 1:], 0
    rows = np.zeros((h, w, 4), np.uint8)
    for y in range(h):
        marker = buf[i] == 2 and buf[i + 1] == 2 and (buf[i + 2] << 8 | buf[i + 3]) == w
        if 8 <= w < 32768 and marker:
            i += 4
            for ch in range(4):
                x = 0
                while x < w:
                    n = buf[i]
                    if n > 128:  # a run
                        rows[y, x:x + n - 128, ch] = buf[i + 1]
                        x, i = x + n - 128, i + 2
                    else:
                        rows[y, x:x + n, ch] = np.frombuffer(buf[i + 1:i + 1 + n], np.uint8)
                        x, i = x + n, i + 1 + n
        else:
            rows[y] = np.frombuffer(buf[i:i + 4 * w], np.uint8).reshape(w, 4)
            i += 4 * w
    assert i == len(buf), "trailing bytes"
    return rows[::-1], header


# --------------------------------------------------------------------------------------------
# helpers


def _colours(n=100_000, lo=1e-3, hi=1e3, seed=0):
    """Random colours whose largest channel is log-uniform in [lo, hi]."""
    rng = np.random.default_rng(seed)
    c = rng.random((n, 3))
    c /= c.max(axis=1, keepdims=True)
    return c * np.exp(rng.uniform(math.log(lo), math.log(hi), n))[:, None]


def _rel_to_max(decoded, rgb):
    """Largest channel error of each colour relative to its largest channel."""
    return np.abs(decoded.astype(np.float64) - rgb).max(axis=1) / rgb.max(axis=1)


CORNERS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1],
                    [1, 1, 1]], np.float64)


# --------------------------------------------------------------------------------------------
# RGBM


def test_rgbm_known_values():
    # M = ceil(255 * 1 / 8) / 255 = 32 / 255; rgb8 = round(255 * c * 255 / (32 * 8))
    out = E.rgbm_encode(np.array([1.0, 0.5, 0.125]))
    assert out.tolist() == [254, 127, 32, 32]  # 254.004, 127.002, 31.75
    assert np.allclose(E.rgbm_decode(out), 8 * 32 / 255 * np.array([254, 127, 32]) / 255)
    assert E.rgbm_encode(np.full(3, R)).tolist() == [255, 255, 255, 255]
    assert E.rgbm_encode(np.array([2 * R, R / 2, 0.0])).tolist() == [255, 128, 0, 255]  # clipped
    assert E.rgbm_encode(np.array([1.0, 0, 0]), max_range=16).tolist() == [254, 0, 0, 16]


def test_rgbm_round_trip_bound_within_its_range():
    rgb = _colours(lo=R / 255, hi=R)
    enc = E.rgbm_encode(rgb)
    dec = E.rgbm_decode(enc).astype(np.float64)
    # the bound of the formula: half a step of M * R / 255 per channel ...
    step = enc[:, 3:4] / 255.0 * R / 255.0
    assert (np.abs(dec - rgb) <= 0.5 * step * (1 + 1e-6)).all()
    # ... which is <= 1/255 of the largest channel when that is >= R / 255 (measured 0.3916 %)
    assert _rel_to_max(dec, rgb).max() <= 1 / 255
    # below R / 255, M is its smallest step and the error an absolute 0.5 R / 255^2
    dark = _colours(lo=1e-4, hi=R / 255, seed=1)
    err = np.abs(E.rgbm_decode(E.rgbm_encode(dark)) - dark).max()
    assert err <= 0.5 * R / 255**2 * (1 + 1e-6)


def test_rgbm_black_corners_and_monotonic_up_to_one_step():
    assert E.rgbm_encode(np.zeros(3)).tolist() == [0, 0, 0, 1]  # alpha stays defined
    assert E.rgbm_decode(E.rgbm_encode(np.zeros((1, 3)))).tolist() == [[0, 0, 0]]
    for scale in (R / 255, 1.0, R):
        c = CORNERS * scale
        assert _rel_to_max(E.rgbm_decode(E.rgbm_encode(c)), c).max() <= 1 / 255
        assert (E.rgbm_decode(E.rgbm_encode(c))[c == 0] == 0).all()  # no colour leaks
    grey = np.geomspace(1e-3, R, 20001)[:, None] * np.ones(3)
    y = E.rgbm_decode(E.rgbm_encode(grey))[:, 0].astype(np.float64)
    # RGBM is monotonic only up to its quantisation: a step never goes back more than one
    # quantum (M R / 255^2 at the larger M)
    back = np.maximum(0.0, y[:-1] - y[1:])
    assert back.max() <= (np.ceil(grey[1:, 0] / R * 255) / 255 * R / 255).max()
    assert y[-1] == pytest.approx(R) and y[0] < 2e-3


def test_rgbm_rejects_a_bad_range():
    with pytest.raises(ValueError, match="positive"):
        E.rgbm_encode(np.ones(3), max_range=0)


# --------------------------------------------------------------------------------------------
# LogLuv


def _logluv_by_hand(r, g, b):
    """The three.js LinearToLogLuv steps written out for one colour."""
    xp = 0.2209 * r + 0.1138 * g + 0.0102 * b
    y = 0.3390 * r + 0.6780 * g + 0.1130 * b
    xyzp = 0.4184 * r + 0.7319 * g + 0.2969 * b
    xp, y, xyzp = (max(t, 1e-6) for t in (xp, y, xyzp))
    le = 2 * math.log2(y) + 127
    w = le - math.floor(le)
    z = (le - math.floor(w * 255) / 255) / 255
    return [round(t * 255) for t in (xp / xyzp, y / xyzp, z, w)]


def test_logluv_known_values():
    # white: X' = 0.3449, Y = 1.13, XYZ' = 1.4472 -> u = 0.2383, v = 0.7808, Le = 127.3526
    assert E.logluv_encode(np.ones(3)).tolist() == [61, 199, 127, 90]
    for c in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 3.0, 40.0], [1e-3, 2e-3, 5e-4]):
        assert E.logluv_encode(np.array(c, float)).tolist() == _logluv_by_hand(*c), c
    # decoding white: Le = 127 + 90/255 -> Y = 2^((Le - 127) / 2)
    y = 2 ** ((127 + 90 / 255 - 127) / 2)
    xyzp = y / (199 / 255)
    xp = 61 / 255 * xyzp
    inv = np.array([[6.0014, -1.3320, 0.3008], [-2.7008, 3.1029, -1.0882],
                    [-1.7996, -5.7721, 5.6268]])
    assert np.allclose(E.logluv_decode(np.array([61, 199, 127, 90], np.uint8)),
                       np.maximum(inv @ [xp, y, xyzp], 0), rtol=1e-6)


def test_logluv_round_trip_bound_over_six_decades():
    rgb = _colours(lo=1e-3, hi=1e3)
    enc = E.logluv_encode(rgb)
    dec = E.logluv_decode(enc).astype(np.float64)
    # every channel within 2.5 % of the colour's largest channel (measured 2.35 %): 8-bit u, v
    assert _rel_to_max(dec, rgb).max() < 0.025
    # the luminance Y of the encoding in 16 bits: 2^(0.5 / 510) - 1 = 0.068 %
    le = enc[:, 2].astype(np.float64) + enc[:, 3] / 255.0
    y_true = np.maximum(rgb @ E.LOGLUV_M[1], 1e-6)
    assert np.abs(np.exp2((le - 127) / 2) / y_true - 1).max() <= 2 ** (0.5 / 510) - 1 + 1e-9
    grey = np.geomspace(1e-3, 1e3, 1001)[:, None] * np.ones(3)
    assert _rel_to_max(E.logluv_decode(E.logluv_encode(grey)), grey).max() < 0.01  # 0.98 %


def test_logluv_black_corners_and_monotonic():
    black = E.logluv_decode(E.logluv_encode(np.zeros((1, 3))))
    assert (black >= 0).all() and black.max() < 1e-5  # the 1e-6 floor of the encoding
    for scale in (1e-3, 1.0, 1e3):
        c = CORNERS * scale
        dec = E.logluv_decode(E.logluv_encode(c))
        assert _rel_to_max(dec, c).max() < 0.015  # yellow is the worst corner (1.33 %)
    grey = np.geomspace(1e-3, 1e3, 20001)[:, None] * np.ones(3)
    enc = E.logluv_encode(grey)
    le16 = enc[:, 2].astype(np.int64) * 256 + enc[:, 3]
    assert (np.diff(le16) >= 0).all()
    y = E.logluv_decode(enc).astype(np.float64) @ E.LOGLUV_M[1]
    assert (np.diff(y) >= 0).all()


def test_logluv_range_ends():
    huge = E.logluv_decode(E.logluv_encode(np.full((1, 3), 1e30)))
    assert np.isfinite(huge).all() and huge.max() > 1e18  # clipped at Y = 2^64, not wrapped
    assert E.logluv_encode(np.full(3, np.inf)).tolist() == E.logluv_encode(
        np.full(3, 1e300)).tolist()


# --------------------------------------------------------------------------------------------
# RGBE


def test_rgbe_known_values():
    assert E.rgbe_encode(np.ones(3)).tolist() == [128, 128, 128, 129]  # 1 = 0.5 * 2^1
    assert E.rgbe_encode(np.array([0.5, 0.25, 0.0])).tolist() == [128, 64, 0, 128]
    # 3 = 0.75 * 2^2: steps of 2^-6; 0.1 * 64 = 6.4 -> 6
    assert E.rgbe_encode(np.array([3.0, 1.0, 0.1])).tolist() == [192, 64, 6, 130]
    # 255.6 / 256 * 2^0 rounds to 256: stored as 128 * 2^-7 with the next exponent
    assert E.rgbe_encode(np.array([255.6 / 256, 0.5, 0])).tolist() == [128, 64, 0, 129]
    assert E.rgbe_decode(np.array([128, 64, 1, 128], np.uint8)).tolist() == [0.5, 0.25,
                                                                             1 / 256]
    assert E.rgbe_encode(np.zeros(3)).tolist() == [0, 0, 0, 0]
    assert E.rgbe_decode(np.zeros(4, np.uint8)).tolist() == [0, 0, 0]
    assert E.rgbe_encode(np.full(3, 1e-40)).tolist() == [0, 0, 0, 0]  # below Radiance's 1e-32


def test_rgbe_round_trip_bound():
    rgb = _colours(lo=1e-6, hi=1e6)
    enc = E.rgbe_encode(rgb)
    dec = E.rgbe_decode(enc).astype(np.float64)
    # half a step of the shared exponent per channel ...
    step = np.ldexp(1.0, enc[:, 3:4].astype(np.int64) - 136)
    assert (np.abs(dec - rgb) <= 0.5 * step * (1 + 1e-9)).all()
    assert _rel_to_max(dec, rgb).max() <= 1 / 255  # ... 0.39 % of the largest channel
    for scale in (1e-3, 1.0, 1e3):
        c = CORNERS * scale
        assert _rel_to_max(E.rgbe_decode(E.rgbe_encode(c)), c).max() <= 1 / 255
    grey = np.geomspace(1e-3, 1e3, 20001)[:, None] * np.ones(3)
    assert (np.diff(E.rgbe_decode(E.rgbe_encode(grey))[:, 0]) >= 0).all()


def test_bad_values_are_cleaned():
    bad = np.array([[np.nan, -1.0, np.inf]])
    for enc, dec in ((E.rgbm_encode, E.rgbm_decode), (E.logluv_encode, E.logluv_decode),
                     (E.rgbe_encode, E.rgbe_decode)):
        out = dec(enc(bad))
        assert np.isfinite(out).all() and (out >= 0).all()
        assert out[0, 2] == out.max() and out[0, 0] <= 1e-2 * out[0, 2]


# --------------------------------------------------------------------------------------------
# files


def test_png_holds_the_bytes_exactly_bottom_row_last():
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (5, 7, 4), dtype=np.uint8)
    data = E.png_bytes(a)
    back, chunks = read_png(data)
    assert np.array_equal(back, a)
    assert chunks == ["IHDR", "IDAT", "IEND"]  # no gAMA / sRGB / iCCP: nothing to convert
    raw = zlib.decompress(data[data.index(b"IDAT") + 4:-12 - 4])
    assert raw[1 + 4 * 6:1 + 4 * 7] == a[-1, -1].tobytes()  # the file's first row is the top
    with pytest.raises(ValueError, match="uint8"):
        E.png_bytes(a.astype(np.float32))


def test_hdr_file_rle_and_flat():
    rng = np.random.default_rng(6)
    for w in (7, 8, 130, 300):  # flat below 8, run-length with literal runs from 8
        a = (rng.random((3, w, 4)) * 10).astype(np.float32)
        a[1, :5] = (2 / 256 * 4, 2 / 256 * 4, 0, 1)  # pixels that look like an RLE marker
        data = E.hdr_bytes(a)
        rgbe, header = read_hdr(data)
        assert header[:2] == ["#?RADIANCE", "FORMAT=32-bit_rle_rgbe"]
        assert np.array_equal(rgbe, E.rgbe_encode(a))
        assert _rel_to_max(E.rgbe_decode(rgbe).reshape(-1, 3),
                           a[..., :3].reshape(-1, 3).astype(np.float64)).max() <= 1 / 255


def test_encode_file_and_format_tables():
    a = np.zeros((2, 8, 4), np.float32)
    a[..., 0] = 1.0
    assert E.encode_file(a, "HDR").startswith(b"#?RADIANCE\n")
    for fmt in ("PNG_RGBM", "PNG_LOGLUV"):
        px, _ = read_png(E.encode_file(a, fmt))
        assert np.allclose(E.decode(px, fmt)[..., 0], 1.0, rtol=0.01)
    assert set(E.CLI_NAMES.values()) == set(E.FORMATS)
    assert {E.FORMATS[f][0] for f in E.FORMATS} == {".exr", ".hdr", ".png"}
    with pytest.raises(ValueError, match="unknown output format"):
        E.check_format("JPEG")
    with pytest.raises(ValueError):
        E.encode_file(a, "EXR")


def test_srgb_transfer_known_values_and_inverse():
    # IEC 61966-2-1: the linear segment's end, mid-grey 0.5 -> 0.7354, 0.18 -> 0.4614
    np.testing.assert_allclose(E.srgb_encode([0.0, 0.0031308, 0.18, 0.5, 1.0]),
                               [0.0, 0.040449936, 0.46135613, 0.73535698, 1.0], rtol=1e-6)
    x = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(E.srgb_decode(E.srgb_encode(x)), x, atol=1e-12)


def test_srgb8_scaled_round_trip_and_scale():
    rng = np.random.default_rng(5)
    rgb = rng.uniform(0.0, 30.0, size=(64, 64, 3)) * rng.uniform(0.01, 1.0, size=(64, 64, 1))
    rgba = np.concatenate([rgb, np.ones((64, 64, 1))], axis=2)
    rgba[:4, :, 3] = 0.0  # padding does not set the scale
    rgba[:4, :, :3] = 1e6
    enc, scale = E.srgb8_scaled_encode(rgba)
    assert enc.dtype == np.uint8 and enc.shape == (64, 64, 4) and (enc[..., 3] == 255).all()
    covered = rgba[..., 3] > 0
    peak = rgb[covered].max(axis=1)
    assert scale == pytest.approx(np.quantile(peak, E.SRGB_SCALE_QUANTILE))
    assert (peak > scale).sum() <= np.ceil((1.0 - E.SRGB_SCALE_QUANTILE) * len(peak))
    dec = E.srgb8_scaled_decode(enc, scale)
    peak = rgb.max(axis=2)
    inside = covered & (peak <= scale)
    # each value lies within half a code of the code stored: between the decoded
    # neighbours' midpoints
    code = enc[inside][:, :3].astype(np.float64)
    lo = scale * E.srgb_decode((code - 0.5) / 255.0)
    hi = scale * E.srgb_decode((code + 0.5) / 255.0)
    x = rgb[inside]
    assert ((x >= lo - 1e-9) & (x <= hi + 1e-9)).all()
    assert (np.abs(dec[inside] - x) <= (hi - lo) + 1e-5 * x).all()
    # above 1/10 of the scale within 1.25 % (half a code there: 2.4 / (c + 14) / 2, c >= 89)
    mid = x > 0.1 * scale
    assert (np.abs(dec[inside][mid] - x[mid]) <= 0.0125 * x[mid]).all()
    np.testing.assert_allclose(dec[covered & (peak > scale)].max(axis=1), scale, rtol=1e-6)


def test_srgb8_scaled_black_and_empty():
    enc, scale = E.srgb8_scaled_encode(np.zeros((4, 4, 4)))
    assert scale == 1.0 and (enc[..., :3] == 0).all()
