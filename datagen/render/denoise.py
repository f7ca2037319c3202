"""Intel Open Image Denoise (CPU, via pyoidn) guided by albedo and normal images.

The guides are noise-free by construction (`clean_aux=True`): the render stage passes
passes.denoise_guides (averaged over a sub-pixel grid where strands or edges cross a pixel, the
pixel-centre ground truth elsewhere); with `hit` given, the pixel-centre passes themselves.
Background pixels get albedo 1 so the denoiser treats the visible environment as its own colour
rather than as a black surface.
"""

from __future__ import annotations

import numpy as np


def denoise(beauty: np.ndarray, albedo: np.ndarray, normal: np.ndarray, hit: np.ndarray | None = None) -> np.ndarray:
    """hit given: albedo/normal are pixel-centre passes (misses become albedo 1, normal 0);
    hit None: they are already the guides (passes.denoise_guides)."""
    import pyoidn

    if hit is None:
        alb, nrm = np.clip(albedo, 0.0, 1.0).astype(np.float32), np.asarray(normal, np.float32)
    else:
        alb = np.where(hit[..., None], np.clip(albedo, 0.0, 1.0), 1.0).astype(np.float32)
        nrm = np.where(hit[..., None], normal, 0.0).astype(np.float32)
    out = pyoidn.denoise(np.ascontiguousarray(beauty, np.float32), np.ascontiguousarray(alb),
                         np.ascontiguousarray(nrm), hdr=True, clean_aux=True, quality="high")
    return np.maximum(np.asarray(out, np.float32), 0.0)
