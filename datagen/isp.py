"""A camera's sensor and image pipeline, applied to a clean linear render (numpy + Pillow).

The steps and their order follow Brooks et al. 2019 ("Unprocessing images for learned raw
denoising"), run forwards as a camera runs them:

    linear Rec.709 render
      0. natural vignetting (optics): times (1 - s) + s cos^4(theta) of each pixel's chief ray
      1. exposure: scale so the metered luminance lands at the metering target, times 2^EV error
      2. inverse colour matrix: Rec.709 -> camera RGB (cam_from_rgb, rows summing to 1)
      3. inverse white balance (the scene's cast the sensor sees: red / gain_r, blue / gain_b),
         clip to the sensor's [0, 1], Bayer mosaic (one colour per photosite)
      4. Poisson-Gaussian noise by ISO: y = lambda_shot * Poisson(x / lambda_shot) + N(0, lambda_read),
         so Var[y] = lambda_shot x + lambda_read (lambda_shot = shot_iso100 ISO/100,
         lambda_read = read_iso100 (ISO/100)^2); clip to [0, 1]
      5. white balance with the camera's estimate (true gains times exp(N(0, wb_error))), on the
         mosaic, clipped to [0, 1]
      6. bilinear demosaic
      7. colour matrix (the inverse of step 2), clip to [0, 1]
      8. tone curve: Brooks' smoothstep on gamma-encoded values, as a curve on linear values:
         T(x) = srgb_decode((1 - s) e + s smoothstep(e)), e = srgb_encode(x) (mid-grey of the
         encoding stays put; a smoothstep on linear values would crush the shadows)
      9. sharpening: unsharp mask, Gaussian sigma, amount
     10. sRGB transfer function (IEC 61966-2-1), clip
     11. optional down-scaling (a low-resolution face), chroma subsampling and JPEG at a quality,
         decoded, and the up-scaling back to the frame size
    -> 8-bit sRGB image (returned as floats k / 255)

Every parameter is drawn by the caller and passed in as a plain dict (`process(linear, params)`),
so a record reproduces its image exactly, and each step can be undone or redone.
"""

from __future__ import annotations

import io

import numpy as np

from .colour import REC709_LUMA, srgb_decode, srgb_encode

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
SUBSAMPLING = {"4:4:4": 0, "4:2:2": 1, "4:2:0": 2}  # Pillow's JPEG subsampling codes


def meter(linear: np.ndarray, mask: np.ndarray | None) -> float:
    """Mean luminance of the metering region (the mask where it covers anything, else a
    centre-weighted mean of the frame): what an auto-exposure meter reads."""
    lum = np.asarray(linear, np.float64) @ REC709_LUMA
    if mask is not None and np.any(mask > 0.5):
        sel = lum[mask > 0.5]
        return float(np.mean(sel)) if sel.size else 1.0
    h, w = lum.shape
    yy, xx = np.mgrid[0:h, 0:w]
    wgt = np.exp(-(((xx + 0.5) / w - 0.5) ** 2 + ((yy + 0.5) / h - 0.5) ** 2) / (2 * 0.25**2))
    return float(np.sum(lum * wgt) / np.sum(wgt))


def vignetting_gain(cam, strength: float) -> np.ndarray:
    """(H, W) (1 - s) + s cos^4(theta), theta the angle of each pixel centre's chief ray (through
    the lens centre, undistorted: CameraSpec.pixel_directions) to the optical axis."""
    gx, gy = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = cam.pixel_directions(gx.ravel(), gy.ravel())
    cos = d[:, 2] / np.linalg.norm(d, axis=1)
    return ((1.0 - strength) + strength * cos**4).reshape(cam.height, cam.width)


def cam_from_rgb(crosstalk: np.ndarray) -> np.ndarray:
    """3x3 Rec.709 -> camera RGB with off-diagonal crosstalk (6 values, row-major off-diagonals):
    camera filters overlap, so camera RGB is a desaturated mix; rows sum to 1 (white stays white)."""
    m = np.eye(3)
    m[~np.eye(3, dtype=bool)] = np.asarray(crosstalk, np.float64)
    return m / m.sum(axis=1, keepdims=True)


def bayer_masks(pattern: str, h: int, w: int) -> np.ndarray:
    """(H, W, 3) 0/1 masks of the colour each photosite records."""
    m = np.zeros((h, w, 3))
    for k, ch in enumerate(pattern):
        dy, dx = divmod(k, 2)
        m[dy::2, dx::2, "RGB".index(ch)] = 1.0
    return m


def _convolve(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    from scipy.ndimage import convolve

    return convolve(img, kernel, mode="mirror")


def demosaic_bilinear(raw: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of each colour plane from its photosites (normalised by the
    weights that reached each pixel, so borders stay unbiased)."""
    k = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]])
    out = np.empty(masks.shape)
    for c in range(3):
        num = _convolve(raw * masks[..., c], k)
        den = _convolve(masks[..., c], k)
        out[..., c] = np.where(masks[..., c] > 0, raw, num / den)
    return out


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    return np.stack([gaussian_filter(img[..., c], sigma, mode="mirror") for c in range(img.shape[-1])], axis=-1)


def noise_variance(x: np.ndarray | float, params: dict) -> np.ndarray | float:
    """Variance of a raw photosite of mean x under the recorded noise model."""
    return params["lambda_shot"] * x + params["lambda_read"]


def add_noise(raw: np.ndarray, params: dict, rng: np.random.Generator) -> np.ndarray:
    ls, lr = params["lambda_shot"], params["lambda_read"]
    shot = ls * rng.poisson(np.maximum(raw, 0.0) / ls) if ls > 0 else raw
    return shot + rng.normal(0.0, np.sqrt(lr), size=raw.shape)


def to_raw(linear: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-3: the noise-free Bayer raw (H, W) and the photosite masks."""
    x = np.asarray(linear, np.float64) * p["exposure"]
    x = x @ np.asarray(p["cam_from_rgb"]).T
    x = x / np.array([p["wb_true"][0], 1.0, p["wb_true"][1]])
    masks = bayer_masks(p["bayer"], *x.shape[:2])
    return np.clip(np.sum(np.clip(x, 0.0, 1.0) * masks, axis=-1), 0.0, 1.0), masks


def process(linear: np.ndarray, p: dict, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """The whole pipeline: (the decoded 8-bit sRGB image as float32 k / 255 (H, W, 3), the
    JPEG's size in bytes)."""
    raw, masks = to_raw(linear, p)
    raw = np.clip(add_noise(raw, p, rng), 0.0, 1.0) if p["noise"] else raw
    # White balance on the mosaic, clipped at the sensor's white (as Brooks et al. do): a
    # highlight clipped in one channel becomes white, not magenta, after the colour matrix.
    wb = np.array([p["wb_applied"][0], 1.0, p["wb_applied"][1]])
    raw = np.clip(raw * np.sum(masks * wb, axis=-1), 0.0, 1.0)
    rgb = demosaic_bilinear(raw, masks)
    rgb = np.clip(rgb @ np.linalg.inv(np.asarray(p["cam_from_rgb"])).T, 0.0, 1.0)
    s = p["tone_strength"]
    e = srgb_encode(rgb)
    rgb = srgb_decode((1 - s) * e + s * (3 * e**2 - 2 * e**3))
    if p["sharpen_amount"] > 0:
        rgb = rgb + p["sharpen_amount"] * (rgb - gaussian_blur(rgb, p["sharpen_sigma_px"]))
    disp = srgb_encode(np.clip(rgb, 0.0, 1.0))
    return encode_jpeg(disp, p)


def encode_jpeg(disp: np.ndarray, p: dict) -> tuple[np.ndarray, int]:
    """Step 11: (down-scale), chroma subsampling + JPEG, decode, (up-scale). Float32 k / 255."""
    from PIL import Image

    h, w = disp.shape[:2]
    img = Image.fromarray(np.clip(np.rint(disp * 255.0), 0, 255).astype(np.uint8), "RGB")
    small = p.get("downscale")
    if small:
        img = img.resize(tuple(small), Image.Resampling.BICUBIC)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=int(p["jpeg_quality"]), subsampling=SUBSAMPLING[p["chroma_subsampling"]],
             optimize=False, progressive=False)
    out = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    if small:
        out = out.resize((w, h), Image.Resampling.BICUBIC)
    return (np.asarray(out, np.float32) / 255.0), len(buf.getvalue())
