"""Preview images: a tone mapper for linear halo maps and a dependency-free PNG writer.

The PNG writer uses only :mod:`zlib` and :mod:`struct` (8-bit RGB, no interlace, filter 0 on
every row), so previews work in Blender, in CI and anywhere numpy runs.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np

#: Rec.709 luminance weights (ITU-R BT.709), for scene-linear RGB.
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722])
#: Auto exposure: this percentile of the non-zero pixels' luminance ...
AUTO_EXPOSURE_PERCENTILE = 99.0
#: ... is scaled to this value before the shoulder x/(1+x) (2 → 2/3 linear, sRGB 0.84).
AUTO_EXPOSURE_TARGET = 2.0

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def srgb_encode(linear):
    """sRGB transfer function (IEC 61966-2-1) of values in [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=float), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def auto_exposure(rgb_linear):
    """Exposure that puts the 99th percentile of the non-zero luminances at 2 (see module)."""
    rgb = np.nan_to_num(np.asarray(rgb_linear, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    lum = np.maximum(rgb @ REC709_LUMA, 0.0)
    nonzero = lum[lum > 0.0]
    if nonzero.size == 0:
        return 1.0
    level = np.percentile(nonzero, AUTO_EXPOSURE_PERCENTILE)
    return float(AUTO_EXPOSURE_TARGET / level)


def tonemap_preview(rgb_linear, exposure=None):
    """Tone-map a scene-linear RGB image (e.g. a halo map in 1/sr) to 8-bit sRGB.

    Parameters
    ----------
    rgb_linear : array_like, shape (H, W, 3)
        Scene-linear Rec.709 values; NaN, ±Inf and negative values are shown as black.
    exposure : float, optional
        Multiplier applied before the shoulder; default :func:`auto_exposure`.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8

    Notes
    -----
    With ``x = exposure · rgb`` and luminance ``L = 0.2126 R + 0.7152 G + 0.0722 B`` the
    shoulder is Reinhard's on luminance, ``x / (1 + L)``, which keeps hues (a channel that
    still exceeds 1 is clipped), followed by the sRGB transfer function.
    """
    rgb = np.asarray(rgb_linear, dtype=float)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb_linear must have shape (H, W, 3), got {rgb.shape}")
    if exposure is None:
        exposure = auto_exposure(rgb)
    exposure = float(exposure)
    if not np.isfinite(exposure) or exposure <= 0.0:
        raise ValueError(f"exposure must be a finite number > 0, got {exposure!r}")
    x = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
    x = np.maximum(x, 0.0) * exposure
    lum = x @ REC709_LUMA
    y = x / (1.0 + lum)[..., None]
    out = np.round(srgb_encode(y) * 255.0)
    return out.astype(np.uint8)


def _chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(rgb8):
    """PNG file bytes of an (H, W, 3) uint8 image (8-bit RGB, filter 0, zlib level 6)."""
    a = np.asarray(rgb8)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"rgb8 must be a non-empty (H, W, 3) uint8 array, got {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # each row: filter byte 0, then RGB
    raw[:, 1:] = a.reshape(h, 3 * w)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, colour type 2 (RGB)
    return PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + _chunk(b"IEND", b"")


def write_png(path, rgb8):
    """Write an (H, W, 3) uint8 image as PNG (atomically: temp file, then rename)."""
    data = encode_png(rgb8)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".png", prefix=".tmp-", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_preview_png(path, rgb_linear, exposure=None):
    """Tone-map (:func:`tonemap_preview`) and write a PNG; returns the exposure used."""
    if exposure is None:
        exposure = auto_exposure(rgb_linear)
    write_png(path, tonemap_preview(rgb_linear, exposure))
    return exposure
