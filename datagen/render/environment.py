"""Environment maps: procedural sky and studio, or the user's own HDR files.

Images are equirectangular (latitude-longitude), linear Rec.709, row 0 = straight up (+Y),
column 0 = azimuth -180 deg, in Mitsuba's `envmap` layout. The light record's rotation_deg
turns the map about +Y; it is applied by the emitter transform, not baked into the pixels.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import AssetError


def _directions(width: int, height: int) -> np.ndarray:
    """Unit direction of each texel centre, (H, W, 3), matching Mitsuba's envmap mapping."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = u * 2 * np.pi
    theta = v * np.pi
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    sp, cp = np.sin(phi)[None, :], np.cos(phi)[None, :]
    return np.stack(np.broadcast_arrays(sp * st, ct * np.ones_like(sp), -cp * st), axis=-1)


def sky_image(width: int, height: int, sun_elevation_deg: float, sun_azimuth_deg: float,
              sun_strength: float) -> np.ndarray:
    """A clear-sky gradient (blue zenith, bright horizon, grey-brown ground) plus a soft sun."""
    d = _directions(width, height)
    up = d[..., 1:2]
    zenith, horizon, ground = np.array([0.25, 0.45, 0.9]), np.array([0.9, 0.9, 0.95]), np.array([0.18, 0.15, 0.12])
    t = np.clip(up, 0, 1) ** 0.5
    sky = horizon * (1 - t) + zenith * t
    img = np.where(up >= 0, sky, ground * (0.6 + 0.4 * np.exp(up * 4)))
    el, az = np.radians(sun_elevation_deg), np.radians(sun_azimuth_deg)
    sun = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    cosang = np.clip(d @ sun, -1, 1)
    # A disc blurred to a few texels so a coarse map still integrates to the right power.
    width_rad = max(np.radians(3.0), 2.5 * np.pi / height)
    glow = np.exp(-((np.arccos(cosang) / width_rad) ** 2))[..., None]
    return (img + sun_strength * glow * np.array([1.0, 0.95, 0.85])).astype(np.float32)


def studio_image(width: int, height: int) -> np.ndarray:
    """Soft grey surround with a large bright key overhead-front and a dim floor."""
    d = _directions(width, height)
    base = 0.35 + 0.15 * d[..., 1:2]
    key_dir = np.array([0.0, 0.6, 0.8]) / 1.0
    key = 4.0 * np.clip((d @ key_dir - 0.8) / 0.2, 0, 1)[..., None]
    return (np.broadcast_to(base, d.shape) + key).astype(np.float32)


@lru_cache(maxsize=16)
def _load_hdr(path: str, width: int, height: int) -> np.ndarray:
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    try:
        bmp = mi.Bitmap(path).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except Exception as exc:  # Mitsuba raises RuntimeError with its own message
        raise AssetError(f"lights.environment.hdr_dir: cannot read environment map {path!r}: {exc}") from exc
    img = np.asarray(bmp, dtype=np.float32)
    if not np.all(np.isfinite(img)):
        raise AssetError(f"lights.environment.hdr_dir: {path!r} holds NaN or Inf texels")
    # Area-average down (or nearest up) to the working resolution so every map shares one shape.
    h, w = img.shape[:2]
    rows = (np.arange(height + 1) * h // height)
    cols = (np.arange(width + 1) * w // width)
    out = np.empty((height, width, 3), np.float32)
    for r in range(height):
        r0, r1 = rows[r], max(rows[r + 1], rows[r] + 1)
        band = img[r0:r1].mean(axis=0)
        c0, c1 = cols[:-1], np.maximum(cols[1:], cols[:-1] + 1)
        csum = np.concatenate([np.zeros((1, 3)), np.cumsum(band, axis=0)])
        out[r] = (csum[c1] - csum[c0]) / (c1 - c0)[:, None]
    return out


def environment_image(light: dict, width: int, height: int) -> np.ndarray:
    """Radiance image for an environment light record, tint and scale applied."""
    src = light["source"]
    if src == "sky":
        img = sky_image(width, height, light["sun_elevation_deg"], light["sun_azimuth_deg"], light["sun_strength"])
    elif src == "studio":
        img = studio_image(width, height)
    elif src == "hdr":
        img = _load_hdr(light["hdr_path"], width, height)
    elif src == "backplate_sh":  # a backplate's own low-order fill (render/backplate.py)
        from .backplate import sh_environment

        img = sh_environment(light, width, height)
    else:
        raise ValueError(f"unknown environment source {src!r}")
    return (img * np.asarray(light["tint_rgb"], np.float32) * np.float32(light["radiance_scale"])).astype(np.float32)
