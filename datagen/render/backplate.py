"""Backplates: the user's photos as the background the camera sees, and the light they imply.

Decoding: Mitsuba's own JPEG/PNG reader, sRGB decoded to linear Rec.709 (8-bit photos are
display-referred; we take them as scene-referred up to a scale). A photo that fails to decode
raises `SampleAssetError`: the render stage quarantines that one sample with the reason.

Frame: the largest crop of the frame's aspect ratio, divided by the record's zoom and placed at
its (x, y) fraction of the free room, resampled to `SUPERSAMPLE` x the film (Mitsuba's
Lanczos-windowed resampler): each camera ray that misses the subject takes the plate texel
under its own film position (render/scene.py), so antialiased edges and single hair strands
blend with the plate exactly as they would with a visible environment.

Exposure: the plate is radiance = its linear pixels x the sample's environment radiance_scale
(lights.environment.intensity), the same scale as the light it implies, so one display exposure
(metered on the skin) shows subject and plate as one photograph would. With a paired HDR map
the plate is scaled instead so its mean luminance equals the map's mean luminance over the
directions the camera sees (the map lights the subject at its own scale).

Fill without an HDR map (source "backplate_sh"): no network can estimate HDR here, so the
light is a low-order estimate from the photo itself. The photo is spread over the sphere in the
camera's frame: the hemisphere in front of the camera (behind the subject) maps its angles
(azimuth and elevation in [-90, 90] deg) linearly onto the photo, the hemisphere behind the
camera sees the photo mirrored (the room behind the photographer, unknown, is assumed to look
like the room in front). That spherical image is projected onto real spherical harmonics up to
degree 2 (9 coefficients per channel, solid-angle weighted over the environment texels) and
the environment map is their reconstruction, clamped at 0, divided by GREY_WORLD = 0.18: a
smooth fill with the photo's overall colour and its up/down and left/right gradients, no sharp
sources. Its level follows the grey-world assumption light meters make (a scene reflects 18 %
of the light that reaches it on average): the photo shows light reflected by the room, and its
sources (windows, lamps) are clipped in 8 bits, so the light is brighter than the plate's mean.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import SampleAssetError
from .jit_arrays import jit_array

SUPERSAMPLE = 2  # plate pixels per film pixel along each axis
MAX_DECODED_SIDE = 2048  # larger photos are area-averaged down once when decoded
SH_FIT_RES = (64, 32)  # environment texels the SH projection integrates over
# Grey world: the scene in a photo reflects on average this fraction of the light reaching it,
# so the fill is the plate's SH estimate divided by it (see the module docstring).
GREY_WORLD = 0.18


@lru_cache(maxsize=2)
def load_plate(path: str) -> np.ndarray:
    """(H, W, 3) float32 linear Rec.709 of a JPEG/PNG; SampleAssetError when it cannot be read."""
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    try:
        bmp = mi.Bitmap(path)
        if bmp.pixel_format() not in (mi.Bitmap.PixelFormat.RGB, mi.Bitmap.PixelFormat.RGBA,
                                      mi.Bitmap.PixelFormat.Y, mi.Bitmap.PixelFormat.YA):
            raise RuntimeError(f"unsupported pixel format {bmp.pixel_format()}")
        w, h = bmp.size()
        if max(w, h) > MAX_DECODED_SIDE:
            s = MAX_DECODED_SIDE / max(w, h)
            bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
            bmp = bmp.resample([max(1, int(round(w * s))), max(1, int(round(h * s)))])
        img = np.array(bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False), np.float32)
    except Exception as exc:  # noqa: BLE001 - Mitsuba raises RuntimeError with its own message
        raise SampleAssetError(f"background.backplate_dir: cannot decode backplate {path!r}: {exc}") from exc
    if img.ndim != 3 or img.shape[2] != 3 or min(img.shape[:2]) < 2 or not np.all(np.isfinite(img)):
        raise SampleAssetError(f"background.backplate_dir: backplate {path!r} decoded to an unusable image "
                               f"{img.shape}")
    return np.clip(img, 0.0, None)


def crop_box(plate_hw: tuple, frame_wh: tuple, crop: dict) -> tuple[float, float, float, float]:
    """(x0, y0, width, height) in plate pixels of the frame's crop (see the module docstring)."""
    ph, pw = plate_hw
    fw, fh = frame_wh
    aspect = fw / fh
    cw, ch = (pw, pw / aspect) if pw / ph <= aspect else (ph * aspect, ph)
    cw, ch = cw / crop["zoom"], ch / crop["zoom"]
    return (pw - cw) * crop["x"], (ph - ch) * crop["y"], cw, ch


def frame_plate(path: str, frame_wh: tuple, crop: dict) -> np.ndarray:
    """(SUPERSAMPLE*H, SUPERSAMPLE*W, 3) linear plate for the frame (before exposure)."""
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    img = load_plate(path)
    x0, y0, cw, ch = crop_box(img.shape[:2], frame_wh, crop)
    c0, r0 = int(np.floor(x0)), int(np.floor(y0))
    c1, r1 = min(img.shape[1], int(np.ceil(x0 + cw))), min(img.shape[0], int(np.ceil(y0 + ch)))
    sub = np.ascontiguousarray(img[r0:r1, c0:c1])
    out = np.array(mi.Bitmap(sub).resample([frame_wh[0] * SUPERSAMPLE, frame_wh[1] * SUPERSAMPLE]), np.float32)
    return np.clip(out, 0.0, None)


def texel_counts(plate_shape: tuple, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(Hp*Wp,) how many film positions (x, y) (pixels) fall in each plate texel."""
    hp, wp = plate_shape[:2]
    c = np.clip((np.asarray(x) * SUPERSAMPLE).astype(np.int64), 0, wp - 1)
    r = np.clip((np.asarray(y) * SUPERSAMPLE).astype(np.int64), 0, hp - 1)
    return np.bincount(r * wp + c, minlength=hp * wp)


def plate_behind(plate: np.ndarray, counts: np.ndarray, spp: int) -> np.ndarray:
    """(H, W, 3) per film pixel: the plate radiance its missed samples saw, over all spp samples
    (a box filter over the pixel, as the render's own)."""
    hp, wp = plate.shape[:2]
    s = SUPERSAMPLE
    v = plate.astype(np.float64) * counts.reshape(hp, wp, 1)
    return (v.reshape(hp // s, s, wp // s, s, 3).sum(axis=(1, 3)) / spp).astype(np.float32)


def lookup(plate: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, 3) bilinear plate values at film positions (x, y) in pixels (pixel centres at i + 0.5)."""
    s = SUPERSAMPLE
    h, w = plate.shape[:2]
    u = np.clip(x * s - 0.5, 0, w - 1)
    v = np.clip(y * s - 0.5, 0, h - 1)
    c0, r0 = np.minimum(u.astype(np.int64), w - 2), np.minimum(v.astype(np.int64), h - 2)
    a, b = (u - c0)[:, None], (v - r0)[:, None]
    return ((plate[r0, c0] * (1 - a) + plate[r0, c0 + 1] * a) * (1 - b)
            + (plate[r0 + 1, c0] * (1 - a) + plate[r0 + 1, c0 + 1] * a) * b)


# ------------------------------------------------------------------------------ SH fill
def sh_basis(d: np.ndarray) -> np.ndarray:
    """(N, 9) real spherical harmonics Y_lm, l <= 2, of unit directions (N, 3)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x,
                     1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z,
                     0.546274 * (x * x - y * y)], axis=1)


def _env_directions(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (H*W, 3) of the environment texels (render/environment.py's mapping) and
    each texel's solid angle."""
    from .environment import _directions

    d = _directions(width, height).reshape(-1, 3)
    theta = (np.arange(height) + 0.5) / height * np.pi
    dw = (2 * np.pi / width) * (np.pi / height) * np.sin(theta)
    return d, np.repeat(dw, width)


def spherical_extension(plate: np.ndarray, d_cam: np.ndarray) -> np.ndarray:
    """(N, 3) the photo spread over the sphere, at directions in OpenCV camera axes (z forward,
    y down); the rear hemisphere mirrors the front one."""
    z = np.abs(d_cam[:, 2])
    az = np.arctan2(d_cam[:, 0], z)  # [-pi/2, pi/2]
    el = np.arctan2(d_cam[:, 1], np.hypot(d_cam[:, 0], z))
    h, w = plate.shape[:2]
    return lookup(plate, (az / np.pi + 0.5) * w / SUPERSAMPLE, (el / np.pi + 0.5) * h / SUPERSAMPLE)


@lru_cache(maxsize=8)
def _sh_coefficients(path: str, view_rotation: tuple) -> np.ndarray:
    """(9, 3) SH coefficients of the plate's spherical extension in world axes."""
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    small = np.array(mi.Bitmap(np.ascontiguousarray(load_plate(path))).resample([64 * SUPERSAMPLE, 64 * SUPERSAMPLE]),
                     np.float32)
    d, dw = _env_directions(*SH_FIT_RES)
    R = np.asarray(view_rotation, np.float64).reshape(3, 3)  # world_from_camera rotation
    f = spherical_extension(np.clip(small, 0, None), d @ R)  # world -> camera: R^T d
    return sh_basis(d).T @ (f * dw[:, None])


def sh_environment(light: dict, width: int, height: int) -> np.ndarray:
    """(height, width, 3) the SH fill of a "backplate_sh" light record, before tint and scale."""
    c = _sh_coefficients(light["plate_path"], tuple(np.asarray(light["view_rotation"], np.float64).ravel()))
    d, _ = _env_directions(width, height)
    return (np.clip(sh_basis(d) @ c, 0.0, None) / GREY_WORLD).reshape(height, width, 3).astype(np.float32)


def view_mean_luminance(env_img: np.ndarray, rotation_deg: float, camera) -> float:
    """Mean luminance of an environment image over the directions inside the camera's view
    (its rotation about +Y applied), for a paired-HDR plate's exposure."""
    from ..colour import REC709_LUMA

    h, w = env_img.shape[:2]
    d, dw = _env_directions(w, h)
    a = np.radians(rotation_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    d_world = d @ rot.T  # texel direction once the map is turned
    wfc = np.asarray(camera.world_from_camera, np.float64)
    dc = d_world @ wfc[:3, :3]  # camera axes
    half_fov = np.arctan(max(camera.width / (2 * camera.fx), camera.height / (2 * camera.fy)))
    inside = dc[:, 2] > np.cos(max(half_fov, np.radians(12.0))) * np.linalg.norm(dc, axis=1)
    lum = env_img.reshape(-1, 3) @ REC709_LUMA
    if not inside.any():
        inside = dc[:, 2] > 0
    return float(np.sum(lum[inside] * dw[inside]) / np.sum(dw[inside]))


def missed_pixels(renderer) -> np.ndarray:
    """(H, W) bool: pixel-centre rays that reach no surface (they see the plate)."""
    import drjit as dr

    from .passes import pixel_rays

    mi = renderer.mi
    o, d = pixel_rays(renderer.camera, renderer.width, renderer.height)
    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    hit = renderer.scene.ray_test(ray)
    dr.eval(hit)
    return ~np.array(hit, dtype=bool).reshape(renderer.height, renderer.width)


def plate_card(camera, depth_cm: float, radiance: np.ndarray) -> dict:
    """The plate as a DCC can show it: a rectangle at camera depth `depth_cm` that the pinhole
    camera sees as exactly the frame (its corners are the film corners unprojected to that
    depth), textured with the radiance the renderer gave the camera rays that missed (already
    exposed: emission, not a lit surface). Film (x, y) maps linearly to texture (s, 1 - t).
    {"points" (4, 3) world cm, "faces" (2, 3), "st" (4, 2), "radiance" (2H, 2W, 3), "depth_cm"}."""
    w, h = float(camera.width), float(camera.height)
    film = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    d = float(depth_cm)
    pc = np.stack([(film[:, 0] - camera.cx) / camera.fx * d, (film[:, 1] - camera.cy) / camera.fy * d,
                   np.full(4, d)], axis=1)
    wfc = np.asarray(camera.world_from_camera, np.float64)
    points = pc @ wfc[:3, :3].T + wfc[:3, 3]
    st = np.stack([film[:, 0] / w, 1.0 - film[:, 1] / h], axis=1)
    return {"points": points.astype(np.float64), "faces": np.array([[0, 2, 1], [0, 3, 2]], np.int32),
            "st": st.astype(np.float32), "radiance": np.asarray(radiance, np.float32), "depth_cm": d}


def defocus_radius_px(camera, depth_cm: float) -> float:
    """The circle of confusion's radius in film pixels of a plane at camera depth `depth_cm`
    through the camera's thin lens (0 for a pinhole): a ray from aperture point o aimed at the
    focus plane (distance s) meets the plane z = D at normalised position chief + o (1/D - 1/s),
    so the plane's points spread over a disk of radius fx r |1/D - 1/s| on the film."""
    a = getattr(camera, "aperture", None)
    if a is None:
        return 0.0
    return float(camera.fx) * float(a["aperture_radius_cm"]) * abs(1.0 / float(depth_cm) - 1.0 / float(a["focus_distance_cm"]))


def disk_kernel(radius: float) -> np.ndarray:
    """(2R+1, 2R+1) normalised uniform disk of `radius` texels, each cell weighted by the share
    of it inside the disk (4x4 sub-cells: a soft rim instead of a stair-stepped one)."""
    r = int(np.ceil(radius))
    off = np.arange(-r, r + 1, dtype=np.float64)
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    x = (off[:, None] + sub[None, :]).ravel()
    inside = (x[:, None] ** 2 + x[None, :] ** 2) <= radius * radius
    k = inside.reshape(2 * r + 1, 4, 2 * r + 1, 4).mean(axis=(1, 3))
    return k / k.sum()


def defocus_plate(plate: np.ndarray, radius_px: float) -> np.ndarray:
    """The framed plate (SUPERSAMPLE x the film) as a thin lens sees a plane whose circle of
    confusion has `radius_px` film pixels: convolved with that disk (FFT, edges extended: the
    photo holds nothing beyond its crop). The expectation of every camera sample's view through
    the aperture, so the plate stays noise-free (it is added after the denoiser); it leaves out
    only how the subject's edge hides part of the aperture from the plate behind it."""
    radius = float(radius_px) * SUPERSAMPLE
    if radius < 0.5 / SUPERSAMPLE:
        return plate
    from scipy.signal import fftconvolve

    k = disk_kernel(radius)
    r = k.shape[0] // 2
    padded = np.pad(plate.astype(np.float64), ((r, r), (r, r), (0, 0)), mode="edge")
    out = np.stack([fftconvolve(padded[..., c], k, mode="valid") for c in range(plate.shape[2])], axis=-1)
    return np.clip(out, 0.0, None).astype(np.float32)
