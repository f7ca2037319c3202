"""Colour science shared by lights and skin: CIE 1931 matching functions, blackbody, Rec.709.

All RGB here is linear Rec.709 / sRGB primaries, D65 white. The sRGB transfer function is only
applied for previews (PNG); every EXR channel stays linear unless its name says otherwise.
"""

from __future__ import annotations

import numpy as np

XYZ_TO_REC709 = np.array(
    [[3.2404542, -1.5371385, -0.4985314],
     [-0.9692660, 1.8760108, 0.0415560],
     [0.0556434, -0.2040259, 1.0572252]]
)
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _lobe(wl, mu, s_lo, s_hi):
    s = np.where(wl < mu, s_lo, s_hi)
    return np.exp(-0.5 * ((wl - mu) / s) ** 2)


def cie1931_cmf(wl_nm: np.ndarray) -> np.ndarray:
    """(N, 3) x̄ ȳ z̄ from the multi-lobe analytic fit of Wyman, Sloan & Shirley (JCGT 2013)."""
    wl = np.asarray(wl_nm, dtype=np.float64)
    x = 1.056 * _lobe(wl, 599.8, 37.9, 31.0) + 0.362 * _lobe(wl, 442.0, 16.0, 26.7) - 0.065 * _lobe(wl, 501.1, 20.4, 26.2)
    y = 0.821 * _lobe(wl, 568.8, 46.9, 40.5) + 0.286 * _lobe(wl, 530.9, 16.3, 31.1)
    z = 1.217 * _lobe(wl, 437.0, 11.8, 36.0) + 0.681 * _lobe(wl, 459.0, 26.0, 13.8)
    return np.stack([x, y, z], axis=-1)


WAVELENGTHS_NM = np.arange(380.0, 781.0, 5.0)


def spectrum_to_rec709(spectrum: np.ndarray, wl_nm: np.ndarray = WAVELENGTHS_NM) -> np.ndarray:
    """Integrate an emission spectrum (..., N) to linear Rec.709 (..., 3)."""
    xyz = np.asarray(spectrum) @ cie1931_cmf(wl_nm)
    return xyz @ XYZ_TO_REC709.T


def blackbody_rgb(temperature_k: float) -> np.ndarray:
    """Linear Rec.709 colour of a blackbody at temperature_k, scaled to luminance 1."""
    wl = WAVELENGTHS_NM * 1e-9
    h, c, k = 6.62607015e-34, 2.99792458e8, 1.380649e-23
    radiance = 1.0 / (wl**5 * (np.expm1(h * c / (wl * k * float(temperature_k)))))
    rgb = spectrum_to_rec709(radiance)
    rgb = np.maximum(rgb, 0.0)  # very warm or cold sources fall slightly outside the gamut
    return rgb / float(rgb @ REC709_LUMA)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function; input clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Inverse of srgb_encode on [0, 1]."""
    x = np.clip(encoded, 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))
