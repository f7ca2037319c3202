"""Screen-space subsurface scattering for skin (d'Eon & Luebke 2007; Jimenez et al. 2009).

The path tracer renders the skin's diffuse layer as if light left where it entered. Real skin
spreads it: the diffuse irradiance E is convolved with a diffusion profile R(r), which d'Eon
fits by a sum of six Gaussians with per-channel weights (red travels furthest). We render E in a
second, cheaper pass (skin albedo 1, no specular), blur it inside the skin in screen space with
the profile scaled from millimetres to pixels at the skin's median depth, and replace the
diffuse term:   I_sss = I - A * E + A * (R * E)   on skin pixels (A: albedo at the pixel).

The blur is a normalised convolution over the skin mask, so background and other parts never
bleed into skin. One kernel width per frame (median depth) is the approximation: a face spans
a few percent in depth at portrait distances.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

# (variance in mm^2, RGB weight) of the six-Gaussian skin profile (GPU Gems 3, ch. 14).
SKIN_PROFILE = (
    (0.0064, (0.233, 0.455, 0.649)),
    (0.0484, (0.100, 0.336, 0.344)),
    (0.187, (0.118, 0.198, 0.000)),
    (0.567, (0.113, 0.007, 0.007)),
    (1.99, (0.358, 0.004, 0.000)),
    (7.41, (0.078, 0.000, 0.000)),
)


def diffuse_irradiance_blur(irradiance: np.ndarray, mask: np.ndarray, px_per_mm: float,
                            scale: float = 1.0) -> np.ndarray:
    """Convolve (H, W, 3) irradiance with the skin profile inside `mask` (H, W) in [0, 1]."""
    m = mask.astype(np.float32)
    e = irradiance.astype(np.float32) * m[..., None]
    weights = np.array([w for _, w in SKIN_PROFILE])
    weights = weights / weights.sum(axis=0, keepdims=True)  # each channel's profile integrates to 1
    out = np.zeros_like(e)
    for (var, _), w in zip(SKIN_PROFILE, weights):
        sigma = np.sqrt(var) * scale * px_per_mm
        if sigma < 0.25:  # narrower than a pixel: the blur is the identity
            out += e * w
            continue
        num = gaussian_filter(e, sigma=(sigma, sigma, 0), mode="constant", truncate=3.0)
        den = gaussian_filter(m, sigma=sigma, mode="constant", truncate=3.0)[..., None]
        out += np.where(den > 1e-6, num / np.maximum(den, 1e-6), e) * w
    return (out * (m[..., None] > 0)).astype(np.float32)


def apply_subsurface(beauty_rgb: np.ndarray, irradiance: np.ndarray, albedo: np.ndarray, skin: np.ndarray,
                     px_per_mm: float, scale: float = 1.0) -> np.ndarray:
    """Replace the diffuse term on skin pixels by albedo times the diffused irradiance."""
    blurred = diffuse_irradiance_blur(irradiance, skin, px_per_mm, scale)
    s = skin[..., None].astype(np.float32)
    out = beauty_rgb + s * albedo * (blurred - irradiance)
    return np.maximum(out, 0.0).astype(np.float32)
