"""FFHQ-style alignment of a render to the generator's canonical crop, from its 68 landmarks.

Coordinates: continuous pixel coordinates (x right, y down) in which pixel (col i, row j) has
its centre at (i + 0.5, j + 0.5) — the convention of the renderer's exact landmarks.

Crop quad (the FFHQ recipe): eye centres = means of landmarks 36–41 and 42–47, mouth corners =
landmarks 48 and 54; e2e = right eye − left eye, e2m = mouth centre − eye centre;
x = e2e − rot90(e2m), normalised and scaled to max(2|e2e|, 1.8|e2m|); y = rot90(x);
centre c = eye_avg + 0.1 e2m; quad = [c − x − y, c − x + y, c + x + y, c + x − y] = the crop's
top-left, bottom-left, bottom-right, top-right corners in the image. The crop is the square
the quad spans, resampled to ``size``² (a similarity transform), bilinear. When the quad is
larger than the crop (a 256² render into a 64² generator: 3-4 source pixels per crop pixel),
bilinear taps alone alias; the source is first low-passed, as FFHQ's recipe shrinks the image
before its final transform: a Gaussian of σ = 0.5·sqrt(s² − 1) source pixels for a scale of s
source pixels per crop pixel (the width that turns the bilinear tent into an s-wide footprint;
no filter when s <= 1).

Pixels outside the source image have no render and pixels of the image outside the crop have
no projection. Choice: **they are marked invalid**, not filled. ``warp_to_crop`` returns a
validity mask (crop pixels whose bilinear footprint lies inside the source image); the
projection excludes them from the targets and from the inpainting area, and ``warp_from_crop``
returns a validity mask of image pixels the crop covers — outside it the composite keeps the
render and the sample records that it was not completed there (``neural_valid`` = 0).
(Framing the camera so that the crop covers the image is the alternative the issue offers; the
pipeline can add it later by adjusting the intrinsics, and these functions still apply.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["ffhq_crop_quad", "crop_matrix", "map_points", "warp_to_crop", "warp_from_crop", "bilinear_sample",
           "antialias_sigma"]


def _rot90(v: np.ndarray) -> np.ndarray:
    """(x, y) -> (-y, x): the FFHQ ``flipud(v) * [-1, 1]``."""
    return np.array([-v[1], v[0]], np.float64)


def ffhq_crop_quad(lm68_xy) -> np.ndarray:
    """(68, 2) landmarks -> (4, 2) quad [top-left, bottom-left, bottom-right, top-right]."""
    lm = np.asarray(lm68_xy, np.float64)
    if lm.shape != (68, 2):
        raise ValueError(f"expected (68, 2) landmarks, got {lm.shape}")
    eye_l = lm[36:42].mean(0)
    eye_r = lm[42:48].mean(0)
    eye_avg = (eye_l + eye_r) * 0.5
    e2e = eye_r - eye_l
    mouth_avg = (lm[48] + lm[54]) * 0.5
    e2m = mouth_avg - eye_avg
    x = e2e - _rot90(e2m)
    n = np.hypot(*x)
    if not np.isfinite(n) or n <= 0:
        raise ValueError("degenerate landmarks: cannot orient the crop")
    x = x / n * max(np.hypot(*e2e) * 2.0, np.hypot(*e2m) * 1.8)
    y = _rot90(x)
    c = eye_avg + e2m * 0.1
    return np.stack([c - x - y, c - x + y, c + x + y, c + x - y])


def crop_matrix(quad, size: int) -> np.ndarray:
    """3x3 matrix A mapping image coordinates to crop coordinates (both continuous, pixel
    centres at +0.5): quad[0] -> (0, 0), quad[1] -> (0, size), quad[3] -> (size, 0)."""
    q = np.asarray(quad, np.float64)
    o = q[0]
    ex = (q[3] - q[0]) / size  # image displacement of one crop pixel along crop x
    ey = (q[1] - q[0]) / size  # ... along crop y
    to_img = np.array([[ex[0], ey[0], o[0]], [ex[1], ey[1], o[1]], [0, 0, 1]], np.float64)
    return np.linalg.inv(to_img)


def map_points(points_xy, quad, size: int, inverse: bool = False) -> np.ndarray:
    """(P, 2) image points -> crop points (or crop -> image with ``inverse``)."""
    A = crop_matrix(quad, size)
    if inverse:
        A = np.linalg.inv(A)
    p = np.asarray(points_xy, np.float64)
    return p @ A[:2, :2].T + A[:2, 2]


def bilinear_sample(img: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample (H, W[, C]) at continuous coordinates (pixel centres at +0.5).

    Returns (values (..., C) or (...), valid (...) bool: all four taps inside the image)."""
    a = np.asarray(img)
    H, W = a.shape[:2]
    u = xs - 0.5
    v = ys - 0.5
    valid = (u >= -1e-6) & (u <= W - 1 + 1e-6) & (v >= -1e-6) & (v <= H - 1 + 1e-6)
    u = np.clip(u, 0, W - 1)
    v = np.clip(v, 0, H - 1)
    x0 = np.minimum(np.floor(u).astype(np.int64), max(W - 2, 0))
    y0 = np.minimum(np.floor(v).astype(np.int64), max(H - 2, 0))
    x1 = np.minimum(x0 + 1, W - 1)
    y1 = np.minimum(y0 + 1, H - 1)
    fx = u - x0
    fy = v - y0
    if a.ndim == 3:
        fx = fx[..., None]
        fy = fy[..., None]
    a = a.astype(np.float64, copy=False)
    top = a[y0, x0] * (1 - fx) + a[y0, x1] * fx
    bot = a[y1, x0] * (1 - fx) + a[y1, x1] * fx
    out = top * (1 - fy) + bot * fy
    return out, valid


def antialias_sigma(quad, size: int) -> float:
    """σ (source pixels) of the low-pass applied before resampling the quad to size² pixels."""
    q = np.asarray(quad, np.float64)
    s = float(np.linalg.norm(q[3] - q[0])) / size  # source pixels per crop pixel
    return 0.5 * float(np.sqrt(s * s - 1.0)) if s > 1.0 else 0.0


def warp_to_crop(img: np.ndarray, quad, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Image (H, W[, C]) -> (crop (size, size[, C]) float32, valid (size, size) bool)."""
    sigma = antialias_sigma(quad, size)
    if sigma > 0:
        from scipy import ndimage

        a = np.asarray(img, np.float64)
        sig = (sigma, sigma) + (0,) * (a.ndim - 2)
        img = ndimage.gaussian_filter(a, sigma=sig, mode="nearest")
    A_inv = np.linalg.inv(crop_matrix(quad, size))
    c = np.arange(size, dtype=np.float64) + 0.5
    cx, cy = np.meshgrid(c, c)
    xs = A_inv[0, 0] * cx + A_inv[0, 1] * cy + A_inv[0, 2]
    ys = A_inv[1, 0] * cx + A_inv[1, 1] * cy + A_inv[1, 2]
    out, valid = bilinear_sample(img, xs, ys)
    out = np.where(valid[..., None] if out.ndim == 3 else valid, out, 0.0)
    return out.astype(np.float32), valid


def warp_from_crop(crop: np.ndarray, quad, image_shape) -> tuple[np.ndarray, np.ndarray]:
    """Crop (S, S[, C]) -> (image (H, W[, C]) float32, valid (H, W) bool: pixels the crop
    covers). Invalid pixels are 0."""
    H, W = int(image_shape[0]), int(image_shape[1])
    size = crop.shape[0]
    A = crop_matrix(quad, size)
    px, py = np.meshgrid(np.arange(W, dtype=np.float64) + 0.5, np.arange(H, dtype=np.float64) + 0.5)
    cx = A[0, 0] * px + A[0, 1] * py + A[0, 2]
    cy = A[1, 0] * px + A[1, 1] * py + A[1, 2]
    out, valid = bilinear_sample(crop, cx, cy)
    out = np.where(valid[..., None] if out.ndim == 3 else valid, out, 0.0)
    return out.astype(np.float32), valid
