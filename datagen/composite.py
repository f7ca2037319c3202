"""Final compositing (paper §3.4): I* = (G∗M̂)·I + (1 − G∗M̂)·P.

All images are display-referred (``datagen.display``: metered exposure, clip, sRGB encode),
the space the generator's projection lives in; the linear HDR render stays in the EXR.

Alpha: M̂ = the kept mask M (binarised at 0.5) eroded by r = round(30 · W / 1024) pixels
(r iterations of a 3x3 erosion, i.e. a (2r+1)² square; outside the image counts as not kept),
then blurred with a Gaussian of σ = r / 3 truncated at radius r (zero outside the image).
Since the blur never reaches further than the erosion removed, alpha is exactly 0 on every
pixel outside M: nothing outside the render (e.g. black background) leaks into the composite.
Values within 1e-6 of 0 or 1 are snapped, so alpha is exactly 1 deep inside M.

Feathered crop edge: where the generator's crop ends (``valid``), the render is kept outside and
the blend would stop abruptly inside. Alpha is therefore raised to 1 towards that edge:
alpha' = 1 − (1 − alpha)·smoothstep((d − 1) / r_f), d = distance (pixels) to the nearest pixel
outside the crop, r_f = max(4, W / 12): the pixels along the edge keep the render, and the
generator's image fades in over r_f pixels.

Seam ratio (``seam_ratio``): the mean absolute display-space step between 4-neighbour pixel
pairs that straddle the crop's validity edge, divided by the larger of (a) the median of the
same step over all other pairs and (b) the mean step the render itself shows across the same
pairs (both floored at 1/255, one 8-bit display step, so a flat image does not divide by 0).
1 = the edge is as smooth as the image is elsewhere, or as the render is there; ``validate``
fails a sample above 2. (b) is ours: with (a) alone an edge that crosses the head's silhouette
scores the render itself as a seam — measured 5.5 on a 64² paper-mode render before any
compositing.

Quality (per sample, display space, mean absolute difference over RGB):
  * skin-fit error: |P − I| on kept pixels (alpha == 1 region, or M if that is empty);
  * seam error: |P − I| on the transition band 0 < alpha < 1 — what the blend has to hide;
both checked against :class:`QualityThresholds` (a manifest setting); ``assess`` returns the
verdict and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["blend_radius", "composite_alpha", "composite", "QualityThresholds", "assess", "seam_ratio",
           "MAX_SEAM_RATIO"]

MAX_SEAM_RATIO = 2.0


def blend_radius(width: int) -> int:
    """r = round(30 · W / 1024)."""
    return int(round(30.0 * width / 1024.0))


def feather_width(width: int) -> float:
    """r_f = max(4, W / 12) pixels: how far the generator's image fades in from the crop's edge."""
    return max(4.0, width / 12.0)


def composite_alpha(mask: np.ndarray, radius: int | None = None) -> np.ndarray:
    """Kept mask (H, W) -> alpha (H, W) float32 in [0, 1]."""
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    m = m > 0.5
    r = blend_radius(m.shape[1]) if radius is None else int(radius)
    if r <= 0:
        return m.astype(np.float32)
    eroded = ndimage.binary_erosion(m, structure=np.ones((3, 3), bool), iterations=r, border_value=0)
    sigma = r / 3.0
    a = ndimage.gaussian_filter(eroded.astype(np.float64), sigma=sigma, truncate=r / sigma,
                                mode="constant", cval=0.0)
    a = np.clip(a, 0.0, 1.0)
    a[a < 1e-6] = 0.0
    a[a > 1 - 1e-6] = 1.0
    a[~m] = 0.0  # already exact; enforced against any rounding
    return a.astype(np.float32)


def composite(render: np.ndarray, projection: np.ndarray, mask: np.ndarray,
              radius: int | None = None, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """render I, projection P: (H, W, 3) display-referred; mask: kept pixels (H, W).

    valid (H, W) optional: where the projection exists (e.g. ``warp_from_crop``'s mask);
    elsewhere alpha is forced to 1 (the render is kept, nothing is completed there).
    Returns (composite (H, W, 3) float32, alpha (H, W) float32)."""
    I = np.asarray(render, np.float32)
    P = np.asarray(projection, np.float32)
    if I.shape != P.shape:
        raise ValueError(f"render {I.shape} and projection {P.shape} differ")
    a = composite_alpha(mask, radius)
    if valid is not None:
        v = np.asarray(valid, bool)
        if not v.all():
            d = ndimage.distance_transform_edt(v)
            t = np.clip((d - 1.0) / feather_width(a.shape[1]), 0.0, 1.0)
            ramp = t * t * (3.0 - 2.0 * t)  # smoothstep: no kink where the ramp starts or ends
            a = np.where(v, 1.0 - (1.0 - a) * ramp, 1.0)
            a[a > 1 - 1e-6] = 1.0
        a = a.astype(np.float32)
    a3 = a[..., None]
    out = a3 * I + (1.0 - a3) * P
    # exact copies where alpha is 0 or 1 (no rounding of either source)
    out = np.where(a3 == 1.0, I, np.where(a3 == 0.0, P, out))
    return out.astype(np.float32), a


def _neighbour_steps(img: np.ndarray, v: np.ndarray):
    steps, edge = [], []
    for axis in (0, 1):
        a = np.take(img, range(img.shape[axis] - 1), axis=axis)
        b = np.take(img, range(1, img.shape[axis]), axis=axis)
        steps.append(np.abs(a - b).mean(-1).ravel())
        edge.append((np.take(v, range(v.shape[axis] - 1), axis=axis)
                     != np.take(v, range(1, v.shape[axis]), axis=axis)).ravel())
    return np.concatenate(steps), np.concatenate(edge)


def seam_ratio(display: np.ndarray, valid: np.ndarray, render: np.ndarray | None = None) -> float:
    """Steps across the crop's validity edge relative to the image's typical step and to the
    render's own steps there (see above); 0.0 when there is no edge (the crop covers all or none)."""
    v = np.asarray(valid, bool)
    step, on_edge = _neighbour_steps(np.asarray(display, np.float64), v)
    if not on_edge.any() or on_edge.all():
        return 0.0
    ref = max(float(np.median(step[~on_edge])), 1.0 / 255.0)
    if render is not None:
        rstep, _ = _neighbour_steps(np.asarray(render, np.float64), v)
        ref = max(ref, float(rstep[on_edge].mean()))
    return float(step[on_edge].mean() / ref)


@dataclass
class QualityThresholds:
    """Reject a sample when either error exceeds its threshold (display units, 0..1)."""
    max_skin_fit: float = 0.08
    max_seam: float = 0.10


def assess(render: np.ndarray, projection: np.ndarray, mask: np.ndarray, alpha: np.ndarray,
           thresholds: QualityThresholds | None = None) -> dict:
    """{'skin_fit_error', 'seam_error', 'ok', 'reason'} for one sample."""
    th = thresholds or QualityThresholds()
    d = np.abs(np.asarray(projection, np.float64) - np.asarray(render, np.float64)).mean(-1)
    m = np.asarray(mask)
    m = (m[..., 0] if m.ndim == 3 else m) > 0.5
    core = alpha >= 1.0
    sel = core if core.any() else m
    skin = float(d[sel].mean()) if sel.any() else 0.0
    band = (alpha > 0) & (alpha < 1)
    seam = float(d[band].mean()) if band.any() else 0.0
    reasons = []
    if skin > th.max_skin_fit:
        reasons.append(f"skin-fit error {skin:.4f} > {th.max_skin_fit}")
    if seam > th.max_seam:
        reasons.append(f"seam error {seam:.4f} > {th.max_seam}")
    return {"skin_fit_error": skin, "seam_error": seam, "band_pixels": int(band.sum()),
            "ok": not reasons, "reason": "; ".join(reasons)}
