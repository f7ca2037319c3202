"""Procedural eyes: a textured iris per identity, a pupil per sample, sclera with tint and veins.

Geometry. ICT's "iris" object is the whole eyeball. Every texel of its UV layout is rasterised
once (`EyeAtlas`) and mapped to its point on the neutral eyeball, then described around the
eye's axis, the one the gaze ground truth uses (centre of the eyeball's vertices -> centre of
its pupil aperture's rim, see facemodel.pupil_rim and WriterStage.gaze):
    rho    distance from the axis (cm), on the front half (axial > 0)
    theta  azimuth about the axis (radians, 0 = towards model +X, pi/2 = up)
The pupil is a disc of radius d/2 around the axis, the iris the annulus out to IRIS_RADIUS_CM,
so the pupil's centre is the gaze point by construction.

Identity (`make_eye_look`, pure numpy, seeded): a polar iris pattern per eye on a grid of
normalised radius s (0 = pupil edge, 1 = limbus) x azimuth: radial stroma fibres, a wavy
collarette separating a pupillary zone of its own colour, crypts (dark radial lenses),
contraction furrows, a dark limbal ring and pupillary ruff; colour families from
sampling.IRIS_PALETTE (the palette colour is the stroma's mean). The sclera gets a per-identity
tint and faint veins that thicken towards the corners.

Sample (`compose_eyeball`): the pattern is stretched between the sample's pupil edge and the
limbus (the stroma compresses as the pupil dilates, as a real iris does), giving the eyeball's
RGB texture. `pupil_diameter_mm` picks the pupil from the light reaching the eye (Moon &
Spencer's fit of pupil size to adapting luminance) times a seeded jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

EYE_MATERIALS = {"left": "M_IrisLeft", "right": "M_IrisRight"}
IRIS_RADIUS_CM = 0.58  # 11.6 mm iris (the ICT eyeball's iris rim, ~31 degrees off axis)
LIMBUS_WIDTH_CM = 0.05  # soft iris -> sclera transition
PUPIL_RGB = (0.006, 0.005, 0.005)
POLAR_SHAPE = (96, 720)  # (s, theta) samples of an iris pattern

# Per colour family: how much brown pigment the pupillary zone (inside the collarette) carries,
# and the fibre contrast. The stroma's mean colour is the palette's.
FAMILY = {
    "dark_brown": {"centre_pigment": 0.2, "fibres": 0.18, "crypts": 0.25},
    "brown": {"centre_pigment": 0.35, "fibres": 0.25, "crypts": 0.35},
    "hazel": {"centre_pigment": 0.75, "fibres": 0.3, "crypts": 0.45},
    "green": {"centre_pigment": 0.55, "fibres": 0.3, "crypts": 0.5},
    "blue": {"centre_pigment": 0.25, "fibres": 0.38, "crypts": 0.6},
    "grey": {"centre_pigment": 0.3, "fibres": 0.32, "crypts": 0.5},
}
CENTRE_BROWN = np.array([0.30, 0.15, 0.05])
SCLERA_BASE = np.array([0.74, 0.70, 0.64])
VEIN_RGB = np.array([0.55, 0.10, 0.08])


def _smoothstep(a, b, x):
    t = np.clip((np.asarray(x, np.float64) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


# ------------------------------------------------------------------------------ eyeball atlas


@dataclass(frozen=True)
class EyeTexels:
    """One eyeball's texels (R, R) in Mitsuba's texture layout (row 0 = v 1)."""

    rho: np.ndarray  # cm from the eye's axis
    theta: np.ndarray  # azimuth about the axis, radians
    front: np.ndarray  # bool: on the front half (axial component > 0)
    direction: np.ndarray  # (R, R, 3) unit direction from the eyeball centre (model space)
    angle_deg: np.ndarray  # angle from the axis, degrees
    axial: np.ndarray  # cm along the axis from the eyeball's centre


def eye_axes(neutral: np.ndarray, topology, material: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertex ids, centre, unit axis) of one eyeball: the definition the gaze GT uses."""
    from .facemodel import eye_axis

    verts, rim = topology.eye_rims[material]
    centre, axis = eye_axis(neutral, verts, rim)
    return verts, centre, axis


def eye_atlas(topology, neutral: np.ndarray, resolution: int) -> dict[str, EyeTexels]:
    """Texels of both eyeballs; UVs are the eyeball's own [0, 1] tile."""
    from .appearance import _rasterise

    R = int(resolution)
    out = {}
    for side, mat in EYE_MATERIALS.items():
        _, centre, axis = eye_axes(neutral, topology, mat)
        tri_ids = np.nonzero(topology.tri_material == topology.material_names.index(mat))[0]
        # The eyeball's UV islands overlap (its hidden inside shares texels with the front):
        # rasterise back to front so the most forward triangle owns a shared texel.
        fwd = (neutral[topology.triangles[tri_ids]].astype(np.float64).mean(axis=1) - centre) @ axis
        tri_ids = tri_ids[np.argsort(fwd, kind="stable")]
        uvs = topology.uvs.astype(np.float64) % 1.0
        tri_img, bary, _, fill, _ = _rasterise(uvs, topology.tri_uvs, tri_ids, R, 2)
        tri_img = tri_img.reshape(R, 2 * R)[:, :R].reshape(-1)
        fill2 = fill.reshape(R, 2 * R)[:, :R].reshape(-1)
        # Uncovered texels take the nearest covered texel (padding across UV seams).
        fcol = fill2 % (2 * R)
        src = np.where(tri_img >= 0, np.arange(R * R), (fill2 // (2 * R)) * R + np.minimum(fcol, R - 1))
        b = bary.reshape(R, 2 * R, 2)[:, :R].reshape(-1, 2)[src]
        t = tri_img[src]
        t = np.where(t >= 0, t, 0)
        corners = neutral[topology.triangles[tri_ids[t]]].astype(np.float64)  # (N, 3, 3)
        p = b[:, :1] * corners[:, 0] + b[:, 1:2] * corners[:, 1] + (1 - b[:, :1] - b[:, 1:2]) * corners[:, 2]
        d = p - centre
        ax = d @ axis
        perp = d - ax[:, None] * axis
        ref = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
        ref /= np.linalg.norm(ref)
        up = np.cross(axis, ref)
        n = np.linalg.norm(d, axis=1)
        out[side] = EyeTexels(
            rho=np.linalg.norm(perp, axis=1).reshape(R, R),
            theta=np.arctan2(perp @ up, perp @ ref).reshape(R, R),
            front=(ax > 0).reshape(R, R),
            direction=(d / np.maximum(n, 1e-9)[:, None]).reshape(R, R, 3),
            angle_deg=np.degrees(np.arccos(np.clip(ax / np.maximum(n, 1e-9), -1, 1))).reshape(R, R),
            axial=ax.reshape(R, R))
    return out


# ------------------------------------------------------------------------------ identity look


@dataclass(frozen=True)
class EyeLook:
    """An identity's eyes: per side a polar iris pattern and the sclera's texture."""

    family: str
    iris: dict  # side -> (S, T, 3) float32 linear RGB over (s, theta)
    sclera: dict  # side -> (R, R, 3) float32 linear RGB
    params: dict  # the drawn scalars (recorded)
    texels: dict  # side -> EyeTexels: the (shared) atlas the textures live in

    def texture(self, side: str, pupil_diameter_mm: float) -> np.ndarray:
        return compose_eyeball(self, self.texels[side], side, pupil_diameter_mm)


def _wrap_noise(rng, shape, sigma):
    """Gaussian-filtered white noise, unit std, periodic in theta (axis 1)."""
    n = ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode=("nearest", "wrap"))
    return n / (n.std() + 1e-12)


def iris_pattern(rng: np.random.Generator, base_rgb, family: str, p: dict) -> np.ndarray:
    S, T = POLAR_SHAPE
    f = FAMILY[family]
    s = (np.arange(S) + 0.5)[:, None] / S * np.ones((1, T))
    th = np.arange(T)[None, :] * (2 * np.pi / T) * np.ones((S, 1))
    base = np.asarray(base_rgb, np.float64)
    # Radial fibres: noise fine across theta, long along s, slightly wavy.
    fib = 0.6 * _wrap_noise(rng, (S, T), (6.0, 0.8)) + 0.4 * _wrap_noise(rng, (S, T), (3.0, 2.0))
    bright = 1.0 + p["fibres"] * np.tanh(fib)
    # Collarette: a wavy ring; inside it the pupillary zone has its own pigment.
    wav = _wrap_noise(rng, (1, T), (0.1, 12.0))[0]
    s_c = p["collarette"] + 0.035 * wav[None, :]
    inner = 1.0 - _smoothstep(s_c - 0.03, s_c + 0.03, s)
    ring = np.exp(-0.5 * ((s - s_c) / 0.025) ** 2)
    centre_col = base * (1 - p["centre_pigment"]) + CENTRE_BROWN * p["centre_pigment"] * (base.sum() / 0.45 + 0.4) / 1.4
    col = base[None, None, :] * (1 - inner[..., None]) + centre_col[None, None, :] * inner[..., None]
    col = col * (bright * (1 + 0.35 * ring))[..., None]
    # Crypts: dark lens-shaped openings in the ciliary zone, elongated radially.
    dark = np.zeros((S, T))
    for _ in range(int(p["n_crypts"])):
        sc = rng.uniform(p["collarette"] - 0.02, 0.8)
        tc = rng.uniform(0, 2 * np.pi)
        ls, lt = rng.uniform(0.04, 0.12), rng.uniform(0.02, 0.07)
        dth = (th - tc + np.pi) % (2 * np.pi) - np.pi
        dark = np.maximum(dark, np.exp(-0.5 * (((s - sc) / ls) ** 2 + (dth / lt) ** 2)) * rng.uniform(0.5, 1.0))
    col = col * (1 - p["crypts"] * dark[..., None])
    # Contraction furrows: faint concentric dark arcs in the outer iris.
    for r0 in np.sort(rng.uniform(0.6, 0.9, 3)):
        rr = r0 + 0.01 * _wrap_noise(rng, (1, T), (0.1, 20.0))[0][None, :]
        arc = np.exp(-0.5 * ((s - rr) / 0.01) ** 2) * (_wrap_noise(rng, (1, T), (0.1, 25.0))[0][None, :] > 0)
        col = col * (1 - 0.25 * arc[..., None])
    # Limbal ring and pupillary ruff.
    col = col * (1 - p["limbal_ring"] * _smoothstep(0.78, 1.0, s))[..., None]
    ruff = 1 - _smoothstep(0.0, 0.05, s)
    col = col * (1 - 0.6 * ruff[..., None]) + CENTRE_BROWN * 0.2 * ruff[..., None]
    return np.clip(col, 0.003, 0.9).astype(np.float32)


def sclera_texture(rng: np.random.Generator, texels: EyeTexels, p: dict) -> np.ndarray:
    from .appearance import _noise3d

    d = texels.direction.reshape(-1, 3)
    lo, hi = np.full(3, -1.2), np.full(3, 1.2)
    tint = SCLERA_BASE * np.array([1.0, 1.0 - 0.04 * p["yellow"], 1.0 - 0.12 * p["yellow"]])
    a = texels.angle_deg.reshape(-1)
    # Veins: thin ridges of 3D noise on the ball, only off the cornea, denser to the corners.
    ridge = np.abs(_noise3d(rng, d, 0.5, lo, hi)) + 0.5 * np.abs(_noise3d(rng, d, 0.25, lo, hi))
    vein = (1 - _smoothstep(0.0, 0.09, ridge)) * _smoothstep(45.0, 85.0, a) * p["veins"]
    pink = 0.12 * _smoothstep(55.0, 95.0, a) * p["redness"]
    col = tint[None, :] * (1 - pink[:, None]) + VEIN_RGB[None, :] * pink[:, None]
    col = col * (1 - 0.6 * vein[:, None]) + VEIN_RGB[None, :] * 0.6 * vein[:, None]
    # A little darker and greyer round the limbus (the sclera thins over the choroid).
    col = col * (1 - 0.12 * (1 - _smoothstep(32.0, 45.0, a)))[:, None]
    R = texels.rho.shape[0]
    return np.clip(col, 0.01, 0.95).reshape(R, R, 3).astype(np.float32)


def make_eye_look(rng: np.random.Generator, family: str, base_rgb, atlas: dict[str, EyeTexels]) -> EyeLook:
    """An identity's eyes. Draw order is fixed (scalars, then left, then right)."""
    f = FAMILY[family]
    u = rng.random(8)
    p = {"fibres": f["fibres"] * (0.7 + 0.6 * u[0]), "crypts": f["crypts"] * (0.5 + 0.8 * u[1]),
         "n_crypts": float(8 + int(30 * u[2])), "collarette": 0.28 + 0.14 * u[3],
         "centre_pigment": min(1.0, f["centre_pigment"] * (0.6 + 0.8 * u[4])), "limbal_ring": 0.35 + 0.5 * u[5],
         "veins": 0.25 + 0.75 * u[6], "yellow": u[7], "redness": rng.random()}
    jitter = np.exp(0.08 * rng.standard_normal(3))
    base = np.asarray(base_rgb, np.float64) * jitter
    iris, sclera = {}, {}
    for side in ("left", "right"):
        iris[side] = iris_pattern(rng, base, family, p)
        sclera[side] = sclera_texture(rng, atlas[side], p)
    return EyeLook(family=family, iris=iris, sclera=sclera, params={k: float(v) for k, v in p.items()}, texels=atlas)


# ------------------------------------------------------------------------------ per sample


def compose_eyeball(look: EyeLook, texels: EyeTexels, side: str, pupil_diameter_mm: float) -> np.ndarray:
    """(R, R, 3) eyeball texture: pupil, the iris pattern stretched to it, limbus, sclera."""
    r_p = 0.05 * float(pupil_diameter_mm)  # mm diameter -> cm radius
    rho, th = texels.rho, texels.theta
    pat = look.iris[side]
    S, T = pat.shape[:2]
    s = np.clip(np.clip((rho - r_p) / (IRIS_RADIUS_CM - r_p), 0.0, 1.0) * S - 0.5, 0, S - 1)
    tt = (th % (2 * np.pi)) / (2 * np.pi) * T - 0.5
    # Clamped along s, periodic in theta.
    iris = np.stack([ndimage.map_coordinates(pat[..., c], [s, tt], order=1, mode="grid-wrap") for c in range(3)], -1)
    pupil = _smoothstep(r_p - 0.006, r_p + 0.006, rho)[..., None]
    col = np.asarray(PUPIL_RGB)[None, None, :] * (1 - pupil) + iris * pupil
    lim = (_smoothstep(IRIS_RADIUS_CM - 0.5 * LIMBUS_WIDTH_CM, IRIS_RADIUS_CM + 0.5 * LIMBUS_WIDTH_CM, rho)
           * 1.0)[..., None]
    # By distance from the axis alone: what shows through the pupil aperture (the inside of the
    # eyeball's back) is painted pupil-dark as well.
    col = col * (1 - lim) + look.sclera[side] * lim
    return np.ascontiguousarray(col, np.float32)


# ------------------------------------------------------------------------------ pupil from light


def adapting_radiance(lights: list[dict], at) -> float:
    """Rough mean luminance (scene units) of the light reaching an eye at `at` (world cm):
    the environment's mean plus each panel's and point's share of the sphere."""
    tot = 0.0
    env = lights[0]
    lum = float(np.dot(env.get("tint_rgb", [1, 1, 1]), [0.2126, 0.7152, 0.0722]))
    mean = {"sky": 0.6 + 0.004 * float(env.get("sun_strength", 0.0)), "studio": 0.55}.get(env.get("source"), 0.6)
    tot += float(env.get("radiance_scale", 1.0)) * lum * mean
    for l in lights[1:]:
        if l["type"] == "area":
            pos = np.asarray(l["to_world"])[:3, 3] - at
            dist2 = max(float(pos @ pos), 1.0)
            sr = l["width"] * l["height"] / dist2
            tot += float(np.dot(l["radiance_rgb"], [0.2126, 0.7152, 0.0722])) * sr / (4 * np.pi)
        elif l["type"] == "point":
            pos = np.asarray(l["position"]) - at
            dist2 = max(float(pos @ pos), 1.0)
            tot += float(np.dot(l["intensity_rgb"], [0.2126, 0.7152, 0.0722])) / dist2 / np.pi
    return tot


def pupil_diameter_mm(lights: list[dict], at, rng: np.random.Generator, luminance_scale: float,
                      jitter: float, lo: float, hi: float) -> float:
    """Moon & Spencer (1944): D = 4.9 - 3 tanh(0.4 log10 L) mm for adapting luminance L cd/m^2,
    times exp(jitter * N(0, 1)) (people differ), clipped to [lo, hi]."""
    L = max(adapting_radiance(lights, np.asarray(at, np.float64)) * luminance_scale, 1e-4)
    d = 4.9 - 3.0 * math.tanh(0.4 * math.log10(L))
    d *= math.exp(jitter * float(rng.standard_normal()))
    return float(min(max(d, lo), hi))
