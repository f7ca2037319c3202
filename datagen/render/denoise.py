"""Intel Open Image Denoise (CPU, via pyoidn) guided by the exact albedo and normal passes.

The guides are the pixel-centre ground-truth passes, noise-free by construction
(`clean_aux=True`). Background pixels get albedo 1 so the denoiser treats the visible
environment as its own colour rather than as a black surface.
"""

from __future__ import annotations

import numpy as np


def denoise(beauty: np.ndarray, albedo: np.ndarray, normal: np.ndarray, hit: np.ndarray) -> np.ndarray:
    import pyoidn

    alb = np.where(hit[..., None], np.clip(albedo, 0.0, 1.0), 1.0).astype(np.float32)
    nrm = np.where(hit[..., None], normal, 0.0).astype(np.float32)
    out = pyoidn.denoise(np.ascontiguousarray(beauty, np.float32), np.ascontiguousarray(alb),
                         np.ascontiguousarray(nrm), hdr=True, clean_aux=True, quality="high")
    return np.maximum(np.asarray(out, np.float32), 0.0)
