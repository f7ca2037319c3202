"""The one display transform: linear HDR render -> display-referred sRGB.

  1. exposure: scale so that the median luminance of the metering mask (the kept skin) lands at
     SKIN_MIDTONE in linear terms (about 0.6 after sRGB encoding) -- or, for the contact sheet,
     meter the light on the skin (`meter_light_exposure`: a reference skin albedo lands there, so
     each skin keeps its own lightness);
  2. clip to [0, 1];
  3. sRGB transfer function (IEC 61966-2-1).

Used for PNG previews and contact sheets now, and for the neural stage's projection and
composite later, so both see the same pixels. EXR files always keep the linear render.
"""

from __future__ import annotations

import numpy as np

from .colour import REC709_LUMA, srgb_encode

SKIN_MIDTONE = 0.3


def meter_exposure(linear_rgb: np.ndarray, mask: np.ndarray | None) -> float:
    lum = np.asarray(linear_rgb, np.float64) @ REC709_LUMA
    sel = lum[mask > 0.5] if mask is not None and np.any(mask > 0.5) else lum.ravel()
    sel = sel[np.isfinite(sel) & (sel > 0)]
    if sel.size == 0:
        return 1.0
    return float(SKIN_MIDTONE / np.median(sel))


# Albedo luminance of the skin that the contact sheet's light metering puts at SKIN_MIDTONE:
# a type II-III skin (the middles of those bands have albedo luminance 0.39 and 0.32).
SKIN_REFERENCE_ALBEDO = 0.35


def meter_light_exposure(linear_rgb: np.ndarray, mask: np.ndarray | None, albedo: np.ndarray | None) -> float:
    """Exposure from the light falling on the skin, not from the skin: the median skin luminance
    over the median skin albedo luminance estimates the irradiance, and a skin of albedo
    SKIN_REFERENCE_ALBEDO under it lands at SKIN_MIDTONE. So a type VI face shows darker than a
    type II one does in a photograph under the same light. `meter_exposure` gives every face the
    same median luminance: it exposed the quickstart's type VI identity (albedo luminance 0.07)
    5x more than a reference skin under that light, showing it at a light skin's lightness. Without
    an albedo (or skin) this is `meter_exposure`."""
    if albedo is None or mask is None or not np.any(mask > 0.5):
        return meter_exposure(linear_rgb, mask)
    sel = (mask[..., 0] if mask.ndim == 3 else mask) > 0.5
    lum = np.asarray(linear_rgb, np.float64)[sel] @ REC709_LUMA
    alb = np.asarray(albedo, np.float64)[sel] @ REC709_LUMA
    ok = np.isfinite(lum) & np.isfinite(alb) & (lum > 0) & (alb > 1e-3)
    if not np.any(ok):
        return meter_exposure(linear_rgb, mask)
    irradiance = float(np.median(lum[ok]) / np.median(alb[ok]))
    return float(SKIN_MIDTONE / (irradiance * SKIN_REFERENCE_ALBEDO))


def to_display(linear_rgb: np.ndarray, exposure: float) -> np.ndarray:
    """Float sRGB-encoded image in [0, 1]."""
    return srgb_encode(np.asarray(linear_rgb, np.float64) * exposure).astype(np.float32)


def to_uint8(display: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(display * 255.0), 0, 255).astype(np.uint8)


def write_png(path, image_u8: np.ndarray) -> None:
    """Minimal PNG writer (8-bit grey or RGB), so previews need no imaging library."""
    import struct
    import zlib

    a = np.ascontiguousarray(image_u8, np.uint8)
    if a.ndim == 2:
        a = a[..., None]
    h, w, c = a.shape
    color_type = {1: 0, 3: 2, 4: 6}[c]
    raw = b"".join(b"\x00" + a[r].tobytes() for r in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def contact_sheet(images: list[np.ndarray], columns: int = 4, pad: int = 4) -> np.ndarray:
    """Tile uint8 RGB images (same size) on a dark grid."""
    if not images:
        return np.zeros((8, 8, 3), np.uint8)
    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    cols = min(columns, len(images))
    sheet = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 24, np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        sheet[pad + r * (h + pad): pad + r * (h + pad) + h, pad + c * (w + pad): pad + c * (w + pad) + w] = img[..., :3]
    return sheet
