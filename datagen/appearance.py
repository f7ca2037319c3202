"""Procedural, physically motivated skin appearance maps for the ICT head.

One identity gets one set of texture maps: diffuse albedo, a Principled-BSDF specular amount,
perceptual roughness, a displacement (height) field in millimetres and the tangent-space normal
map derived from it. Everything is seeded and deterministic bit for bit.

Texture atlas convention
------------------------
The ICT UVs are UDIM-like: the face part uses u in [0, 1), the head/neck part u in [1, 2). The
skin atlas covers u in [0, 2), v in [0, 1] and is an image of shape (R, 2R) (R = resolution):

* row 0 is the TOP of the image, i.e. v near 1 (the usual texture-image convention);
  texel row r covers v in [1 - (r+1)/R, 1 - r/R], its centre is v = 1 - (r + 0.5)/R;
* texel column c (0 <= c < 2R) covers u in [c/R, (c+1)/R], its centre is u = (c + 0.5)/R.

So a UV (u, v) falls in texel (row, col) = (floor((1 - v) R), floor(u R)); a renderer that reads
the image with the usual "row 0 = v 1" flip (Mitsuba's bitmap texture does) needs no extra flip,
only the u scale of 1/2 (the atlas is two tiles wide: texture coordinate s = u / 2).

Maps (see `AppearanceMaps`): albedo is linear Rec.709; the normal map is tangent space with +Z
out of the surface, +X along +u and +Y along +v (OpenGL-style "Y up" normal maps), unit length.

Model
-----
`skin_albedo_rgb` is a two-layer spectral model evaluated at 31 wavelengths (400-700 nm):
an epidermis (Kubelka-Munk layer of 0.04 mm effective melanin-bearing thickness) absorbing with
eumelanin / pheomelanin power laws, a baseline tissue term and a little carotene (its scattering
is the tissue's, scaled by the volume the melanosomes leave to it), over a
semi-infinite dermis whose diffuse reflectance comes from the dipole diffusion approximation
with oxy/deoxy haemoglobin absorption (coarse molar extinction tables, 150 g/L haemoglobin in
whole blood). Reflectance spectra are integrated with the multi-lobe Gaussian fit of the CIE
1931 colour matching functions (Wyman, Sloan & Shirley 2013), converted XYZ -> linear Rec.709
and white-normalised so a flat 100 % spectrum maps to (1, 1, 1).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from scipy import ndimage

from .colour import XYZ_TO_REC709, cie1931_cmf
from .colour import srgb_encode as linear_to_srgb
from .display import write_png
from .facemodel import PART_ID, SKIN_PARTS

# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AppearanceParams:
    """Per-identity skin parameters (all plain floats, JSON friendly).

    melanin           : epidermal melanin volume fraction (0.01 very light .. 0.45 very dark)
    haemoglobin       : dermal blood (haemoglobin) volume fraction
    eumelanin_ratio   : eumelanin share of the melanin (rest pheomelanin, more yellow-red)
    oxygenation       : oxy-haemoglobin share of the blood
    oiliness          : T-zone specular boost / roughness drop, 0..1
    roughness         : base perceptual roughness of the skin
    pore_strength     : pore depth scale, 0..1
    wrinkle_strength  : fine wrinkle depth scale, 0..1
    beard_density     : beard shadow / stubble density, 0..1 (0 = none)
    lip_redness       : the lips' blood fraction within LIP_BLOOD, 0..1
    cheek_flush       : cheek blood boost, 0..1
    brow_darkness     : eyebrow hair darkening, 0..1
    mottling          : amplitude of the low-frequency pigment / blood variation, 0..1
    periorbital       : under-eye darkening and eyelid tint (PERIORBITAL_*), 0..1 (0 = none)
    """

    melanin: float = 0.08
    haemoglobin: float = 0.012
    eumelanin_ratio: float = 0.7
    oxygenation: float = 0.75
    oiliness: float = 0.4
    roughness: float = 0.45
    pore_strength: float = 0.5
    wrinkle_strength: float = 0.4
    beard_density: float = 0.0
    lip_redness: float = 0.5
    cheek_flush: float = 0.3
    brow_darkness: float = 0.6
    mottling: float = 0.5
    periorbital: float = 0.0  # last: drawn after the others, so adding it moved none of them

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "melanin": (0.01, 0.45),
    "haemoglobin": (0.004, 0.03),
    "eumelanin_ratio": (0.5, 0.95),
    "oxygenation": (0.7, 0.95),
    "oiliness": (0.0, 1.0),
    "roughness": (0.35, 0.55),
    "pore_strength": (0.2, 1.0),
    "wrinkle_strength": (0.1, 0.9),
    "beard_density": (0.0, 1.0),
    "lip_redness": (0.2, 1.0),
    "cheek_flush": (0.0, 1.0),
    "brow_darkness": (0.3, 1.0),
    "mottling": (0.2, 0.9),
    "periorbital": (0.0, 1.0),
}
PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(AppearanceParams))
assert set(DEFAULT_RANGES) == set(PARAM_NAMES)


def sample_appearance_params(rng: np.random.Generator, ranges: dict | None = None) -> AppearanceParams:
    """Draw every parameter uniformly from its range; `ranges` overrides defaults by name.

    Draws happen in the fixed field order, so the same generator state gives the same params
    whatever `ranges` contains. A degenerate range (lo == hi) pins the value.
    """
    merged = dict(DEFAULT_RANGES)
    for name, rng_ in (ranges or {}).items():
        if name not in DEFAULT_RANGES:
            raise ValueError(
                f"appearance range {name!r} is not a known parameter (known: {', '.join(PARAM_NAMES)})"
            )
        try:
            lo, hi = (float(x) for x in rng_)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"appearance range {name!r} must be a (lo, hi) pair, got {rng_!r}") from exc
        if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
            raise ValueError(f"appearance range {name!r} must have finite lo <= hi, got {rng_!r}")
        merged[name] = (lo, hi)
    u = rng.random(len(PARAM_NAMES))
    vals = {n: float(merged[n][0] + (merged[n][1] - merged[n][0]) * u[i]) for i, n in enumerate(PARAM_NAMES)}
    return AppearanceParams(**vals)


# Epidermal melanin volume fraction by Fitzpatrick skin type I..VI (bands after Jacques' skin
# optics figures: 1.3-6.3 % light, 11-16 % medium, 18-43 % dark), drawn type first so every type
# is equally likely: a uniform draw over 0.01-0.45 put half the identities in types V-VI and
# almost none in I-II. Each band's geometric middle lands in its type's ITA° class (Del Bino's
# > 55, 41-55, 28-41, 10-28, -30-10, < -30; tests/test_skin_tone.py); III reaches 10 % because at
# 9 % its middle was still "light" (ITA 42°).
# Eumelanin share: the fair types I-II carry relatively more pheomelanin (the red/freckling
# phenotype); from III on the ratio stays at about 70 % as Del Bino et al. (2015) measured on
# epidermis of every ITA class. A share rising to 0.9 in V-VI flattened the melanin spectrum
# (eumelanin falls as lambda^-3.3, pheomelanin as lambda^-4.8) and greyed the darkest skin.
FITZPATRICK_MELANIN = ((0.010, 0.025), (0.025, 0.050), (0.050, 0.100), (0.100, 0.170), (0.170, 0.280),
                       (0.280, 0.450))
FITZPATRICK_EUMELANIN = ((0.50, 0.70), (0.55, 0.75), (0.60, 0.80), (0.60, 0.80), (0.60, 0.80), (0.60, 0.80))


def fitzpatrick_skin_tone(rng: np.random.Generator) -> dict:
    """{melanin, eumelanin_ratio}: a Fitzpatrick type uniformly, then a log-uniform melanin and a
    uniform eumelanin share within that type's band (three draws, in this order)."""
    k = int(rng.integers(len(FITZPATRICK_MELANIN)))
    lo, hi = FITZPATRICK_MELANIN[k]
    melanin = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    elo, ehi = FITZPATRICK_EUMELANIN[k]
    return {"melanin": melanin, "eumelanin_ratio": float(rng.uniform(elo, ehi))}


# The vermilion's epidermis is thin and its capillary bed dense and arterial, so lips show their
# blood far more than the face does: a blood fraction of their own (LIP_BLOOD, by lip_redness),
# never under LIP_BLOOD_OVER_SKIN times the face's, capped at LIP_BLOOD_CAP (the face: SKIN_BLOOD_CAP),
# with LIP_OXYGENATION_PULL of the face's deoxygenated share made oxygenated. Scaling the face's
# blood by 1.8-4x (before) left fair lips paler and bluer than a flushed cheek: a lavender look.
LIP_BLOOD = (0.06, 0.20)
LIP_BLOOD_OVER_SKIN = 5.0
LIP_BLOOD_CAP = 0.25
SKIN_BLOOD_CAP = 0.08
LIP_OXYGENATION_PULL = 0.6
# The vermilion's epidermis is thin and clear (a few cell layers, almost no horny layer), so the
# face's epidermal backscatter, which veils the blood under it, is weaker there: the lips' layer is
# LIP_EPIDERMIS of the face's, with the same melanin per unit area (skin_reflectance_spectrum).
# With the face's layer the blood never got past a* ~16 however dense: lips as light as the cheek
# with the chroma of it, a pale mauve on medium skin; at 0.6 the lips of types III-VI are 4-14 L*
# darker and 6-12 a* redder than a fully flushed cheek (tests/test_skin_tone.py).
LIP_EPIDERMIS = 0.6
# Periorbital darkening at full strength (AppearanceParams.periorbital = 1) and region weight 1:
# melanin x (1 + PERIORBITAL_MELANIN), the face's blood x (1 + PERIORBITAL_BLOOD), and that texel's
# albedo at PERIORBITAL_OXYGENATION: under the eye about 4 L* darker and bluer on type I, 9 L*
# darker on type VI (tests/test_skin_tone.py), within the 3-10 L* of measured dark circles.
PERIORBITAL_MELANIN = 0.4
PERIORBITAL_BLOOD = 1.0
PERIORBITAL_OXYGENATION = 0.5


def lip_blood(haemoglobin: float, lip_redness: float) -> float:
    """Blood fraction of the lips (before the per-texel mottling) for a face of `haemoglobin`."""
    lo, hi = LIP_BLOOD
    r = float(np.clip(lip_redness, 0.0, 1.0))
    return float(min(max(lo + r * (hi - lo), LIP_BLOOD_OVER_SKIN * haemoglobin), LIP_BLOOD_CAP))


def lip_oxygenation(oxygenation: float) -> float:
    """Oxygenated share of the lips' blood for a face of `oxygenation`."""
    return float(oxygenation + LIP_OXYGENATION_PULL * (1.0 - oxygenation))


def lip_melanin_drop(melanin: float) -> float:
    """Fraction of the skin's melanin the lips lack. Fair lips (types I-II) have about half the
    face's melanin and read redder and darker than it. Darker lips keep most of it: with a fixed
    half, a type VI face got lips 12 L* paler than its skin, a painted-on look; from half at 5 %
    melanin to a tenth at 20 % (log-linear), lips stay as dark as the face or darker, and redder,
    on every type (tests/test_skin_tone.py)."""
    t = (np.log(max(melanin, 1e-6)) - np.log(0.05)) / (np.log(0.20) - np.log(0.05))
    return float(0.5 - 0.4 * np.clip(t, 0.0, 1.0))


# --------------------------------------------------------------------------------------------
# Spectral skin albedo
# --------------------------------------------------------------------------------------------

WAVELENGTHS = np.arange(400.0, 701.0, 10.0)  # nm
# Molar extinction coefficients of haemoglobin, cm^-1 / M, 400..700 nm every 10 nm (coarse values).
_EPS_HBO2 = np.array([
    266232, 466840, 480360, 246072, 102580, 62816, 44480, 33209, 26629, 23684, 20932,
    20035, 24202, 39956, 53236, 43016, 32613, 44496, 50104, 14400, 3200, 1506, 942, 610,
    442, 368, 320, 294, 277, 276, 290], float)
_EPS_HB = np.array([
    223296, 303956, 407560, 528600, 413280, 103292, 23388, 16156, 14550, 16684, 20862,
    25773, 31589, 39036, 46592, 53412, 53788, 45072, 37020, 28324, 14677, 9443, 6509, 5148,
    4345, 3750, 3226, 2795, 2407, 2051, 1794], float)
_HB_GRAMS_PER_L = 150.0
_HB_MOLAR_MASS = 64500.0


def _mu_from_eps(eps):  # whole blood absorption, mm^-1
    return np.log(10.0) * eps * _HB_GRAMS_PER_L / _HB_MOLAR_MASS / 10.0


_MU_OXY = _mu_from_eps(_EPS_HBO2)
_MU_DEOXY = _mu_from_eps(_EPS_HB)
_MU_EU = 6.6e11 * WAVELENGTHS ** -3.33 / 10.0  # eumelanin, mm^-1
_MU_PHEO = 2.9e15 * WAVELENGTHS ** -4.75 / 10.0  # pheomelanin, mm^-1
_MU_BASE = 0.0244 + 8.53 * np.exp(-(WAVELENGTHS - 154.0) / 66.2)  # melanin/blood-free tissue
_MU_CAROTENE = 3.0 * np.exp(-0.5 * ((WAVELENGTHS - 470.0) / 35.0) ** 2)  # small epidermal term
_MUS_DERMIS = (2e5 * WAVELENGTHS ** -1.5 + 2e12 * WAVELENGTHS ** -4.0) / 10.0  # reduced scattering
_EPI_THICKNESS_MM = 0.04
_EPI_SCATTER = 1.6 * _MUS_DERMIS  # Kubelka-Munk S of the epidermis
_DERMIS_SCATTER = 2.0 * _MUS_DERMIS
_ETA = 1.4
_FDR = -1.440 / _ETA**2 + 0.710 / _ETA + 0.668 + 0.0636 * _ETA
_A_BOUNDARY = (1 + _FDR) / (1 - _FDR)


_RGB_WEIGHTS = cie1931_cmf(WAVELENGTHS) @ XYZ_TO_REC709.T  # (L, 3)
_RGB_WEIGHTS = _RGB_WEIGHTS / _RGB_WEIGHTS.sum(axis=0)  # flat spectrum -> (1, 1, 1)


def skin_reflectance_spectrum(melanin, haemoglobin, eumelanin_ratio=0.7, oxygenation=0.75, epidermis=1.0):
    """Diffuse reflectance spectrum (..., 31) at `WAVELENGTHS` of the two-layer skin model.

    epidermis: the epidermal layer's thickness in units of the face's (_EPI_THICKNESS_MM), with
    the melanin per unit area kept: `melanin` is what the face's layer would hold, and a thinner
    layer holds it at a higher volume fraction. What thinning changes is the layer's backscatter,
    the whitish veil over the dermis's blood (the lips: LIP_EPIDERMIS)."""
    thickness = _EPI_THICKNESS_MM * float(epidermis)
    cm = np.clip(np.asarray(melanin, np.float64) / float(epidermis), 0.0, 1.0)[..., None]
    ch = np.clip(np.asarray(haemoglobin, np.float64), 0.0, 1.0)[..., None]
    beta = np.clip(np.asarray(eumelanin_ratio, np.float64), 0.0, 1.0)[..., None]
    gam = np.clip(np.asarray(oxygenation, np.float64), 0.0, 1.0)[..., None]
    # Epidermis: Kubelka-Munk finite layer (K = 2 mu_a for diffuse light).
    mua_e = cm * (beta * _MU_EU + (1 - beta) * _MU_PHEO) + (1 - cm) * (_MU_BASE + _MU_CAROTENE)
    k = 2.0 * mua_e
    # Melanosomes displace the keratinocyte tissue that does the backscattering, as they displace
    # its baseline absorption above; they scatter mostly forward themselves. Without the (1 - cm)
    # a dark epidermis kept the backscatter of a light one: its reflectance sat on a flat floor
    # S / 2K (S ~ lambda^-4 Rayleigh, K ~ lambda^-3.3) and type VI came out grey (B/R 0.42).
    s = _EPI_SCATTER * np.maximum(1.0 - cm, 1e-3)  # (finite at melanin 1)
    a = 1.0 + k / s
    b = np.sqrt(a * a - 1.0)
    x = np.minimum(b * s * thickness, 50.0)
    den = a * np.sinh(x) + b * np.cosh(x)
    r_e, t_e = np.sinh(x) / den, b / den
    # Dermis: semi-infinite, total diffuse reflectance of the dipole approximation.
    mua_d = ch * (gam * _MU_OXY + (1 - gam) * _MU_DEOXY) + (1 - ch) * _MU_BASE
    alb = _DERMIS_SCATTER / (_DERMIS_SCATTER + mua_d)
    sq = np.sqrt(3.0 * (1.0 - alb))
    r_d = 0.5 * alb * (1.0 + np.exp(-4.0 / 3.0 * _A_BOUNDARY * sq)) * np.exp(-sq)
    return r_e + t_e * t_e * r_d / (1.0 - r_e * r_d)


def skin_albedo_rgb(melanin, haemoglobin, eumelanin_ratio=0.7, oxygenation=0.75, epidermis=1.0) -> np.ndarray:
    """Linear Rec.709 diffuse albedo (..., 3) of skin; broadcasts over array arguments.

    melanin: epidermal melanin volume fraction; haemoglobin: dermal blood volume fraction.
    Light skin (0.01, 0.01) gives about (0.62, 0.45, 0.36); very dark (0.45) about (0.11, 0.05, 0.03),
    a deep brown (ITA about -48 deg, hue angle about 49 deg).
    """
    spec = skin_reflectance_spectrum(melanin, haemoglobin, eumelanin_ratio, oxygenation, epidermis)
    rgb = spec @ _RGB_WEIGHTS
    return np.clip(rgb, 1e-4, 0.999)


class _AlbedoLUT:
    """skin_albedo_rgb on a log-spaced (melanin, haemoglobin) grid, bilinearly interpolated."""

    def __init__(self, eumelanin_ratio, oxygenation, n=96, epidermis=1.0):
        self.lm = np.linspace(np.log(1e-3), np.log(0.7), n)
        self.lh = np.linspace(np.log(5e-4), np.log(0.3), n)
        m, h = np.meshgrid(np.exp(self.lm), np.exp(self.lh), indexing="ij")
        self.table = skin_albedo_rgb(m, h, eumelanin_ratio, oxygenation, epidermis)  # (n, n, 3)
        self.n = n

    def __call__(self, melanin, haemoglobin):
        n = self.n
        fm = (np.log(np.clip(melanin, 1e-3, 0.7)) - self.lm[0]) / (self.lm[1] - self.lm[0])
        fh = (np.log(np.clip(haemoglobin, 5e-4, 0.3)) - self.lh[0]) / (self.lh[1] - self.lh[0])
        i = np.clip(np.floor(fm).astype(np.int64), 0, n - 2)
        j = np.clip(np.floor(fh).astype(np.int64), 0, n - 2)
        a = (fm - i)[..., None]
        b = (fh - j)[..., None]
        t = self.table
        return ((1 - a) * (1 - b) * t[i, j] + a * (1 - b) * t[i + 1, j]
                + (1 - a) * b * t[i, j + 1] + a * b * t[i + 1, j + 1])


# --------------------------------------------------------------------------------------------
# UV atlas rasterisation
# --------------------------------------------------------------------------------------------

_RASTER_CACHE: dict = {}


def _rasterise(uvs, tri_uvs, tri_ids, R, pad):
    """Rasterise UV triangles into an (R, 2R) grid: texel centres inside (edge-inclusive)."""
    H, W = R, 2 * R
    uv = uvs[tri_uvs[tri_ids]].astype(np.float64)  # (T, 3, 2)
    px = uv[..., 0] * R - 0.5  # continuous column coordinate (texel centre at integer)
    py = (1.0 - uv[..., 1]) * R - 0.5  # continuous row coordinate
    c0 = np.clip(np.ceil(px.min(1) - 1e-9), 0, W - 1).astype(np.int64)
    c1 = np.clip(np.floor(px.max(1) + 1e-9), 0, W - 1).astype(np.int64)
    r0 = np.clip(np.ceil(py.min(1) - 1e-9), 0, H - 1).astype(np.int64)
    r1 = np.clip(np.floor(py.max(1) + 1e-9), 0, H - 1).astype(np.int64)
    w = np.maximum(c1 - c0 + 1, 0)
    h = np.maximum(r1 - r0 + 1, 0)
    ok = (px.max(1) >= c0 - 1e-9) & (py.max(1) >= r0 - 1e-9)
    n = np.where(ok, w * h, 0)
    x0, y0 = px[:, 0], py[:, 0]
    x1, y1 = px[:, 1], py[:, 1]
    x2, y2 = px[:, 2], py[:, 2]
    den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
    n = np.where(np.abs(den) > 1e-12, n, 0)
    tri_img = np.full(H * W, -1, np.int64)
    bary = np.zeros((H * W, 2), np.float32)
    # chunk the triangle list to bound the candidate count
    cum = np.cumsum(n)
    budget = 4_000_000
    start = 0
    T = len(tri_ids)
    eps = 1e-7
    while start < T:
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + budget, side="right"))
        stop = max(stop, start + 1)
        sl = slice(start, stop)
        cnt = n[sl]
        tot = int(cnt.sum())
        if tot:
            t_local = np.repeat(np.arange(start, stop), cnt)
            offs = np.arange(tot) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            ww = w[t_local]
            cc = c0[t_local] + offs % ww
            rr = r0[t_local] + offs // ww
            qx = cc.astype(np.float64)
            qy = rr.astype(np.float64)
            d = den[t_local]
            l0 = ((y1[t_local] - y2[t_local]) * (qx - x2[t_local]) + (x2[t_local] - x1[t_local]) * (qy - y2[t_local])) / d
            l1 = ((y2[t_local] - y0[t_local]) * (qx - x2[t_local]) + (x0[t_local] - x2[t_local]) * (qy - y2[t_local])) / d
            l2 = 1.0 - l0 - l1
            inside = (l0 >= -eps) & (l1 >= -eps) & (l2 >= -eps)
            idx = rr[inside] * W + cc[inside]
            tri_img[idx] = t_local[inside]
            bary[idx, 0] = l0[inside]
            bary[idx, 1] = l1[inside]
        start = stop
    coverage = tri_img >= 0
    cov2 = coverage.reshape(H, W)
    dist, nearest = ndimage.distance_transform_edt(~cov2, return_indices=True)
    fill_index = (nearest[0] * W + nearest[1]).reshape(-1)
    return tri_img, bary, cov2, fill_index, dist.astype(np.float32) <= pad


class UVAtlas:
    """Rasterised UV layout of the skin (parts face and head_neck) in the (R, 2R) atlas.

    Attributes (all (R, 2R) [+ channel] arrays):
      coverage   bool     texel centre inside a skin triangle
      triangle   int32    global triangle id (topology index) at each texel; uncovered texels
                          carry the id of the nearest covered texel (never -1)
      bary       float32 (…, 3) barycentrics in that triangle (extrapolated for filled texels)
      position   float32 (…, 3) canonical 3D position (cm), interpolated from `vertices`
      padded     bool     coverage dilated by `pad` texels (where seam padding is meaningful)
      texel_mm   float32 (…, 2) size of one texel along u and v in millimetres
      landmarks  (68, 3)  3D landmark positions of `vertices`
    """

    def __init__(self, topology, vertices, resolution: int = 512, pad: int = 4):
        R = int(resolution)
        if R < 8:
            raise ValueError(f"atlas resolution must be >= 8, got {R}")
        self.topology = topology
        self.resolution = R
        self.pad = int(pad)
        self.shape = (R, 2 * R)
        skin_ids = np.array([PART_ID[p] for p in SKIN_PARTS])
        tri_ids = np.nonzero(np.isin(topology.tri_part, skin_ids))[0]
        key = (R, self.pad, hashlib.sha1(np.ascontiguousarray(topology.tri_uvs).tobytes()
                                         + np.ascontiguousarray(topology.uvs).tobytes()
                                         + tri_ids.tobytes()).hexdigest())
        if key not in _RASTER_CACHE:
            _RASTER_CACHE.clear()  # keep only the latest layout: these are big
            tri_local, bary, cov, fill, padded = _rasterise(topology.uvs, topology.tri_uvs, tri_ids, R, self.pad)
            _RASTER_CACHE[key] = (tri_local, bary, cov, fill, padded)
        tri_local, bary2, cov, fill, padded = _RASTER_CACHE[key]
        self.coverage = cov
        self.padded = padded
        self.fill_index = fill  # flat index of the nearest covered texel, per texel
        tri_flat = tri_ids[tri_local[fill]]
        H, W = self.shape
        # barycentrics: covered texels use the raster's; filled ones extrapolate in the triangle
        # of their nearest covered texel (continuous across the seam padding).
        self.triangle = tri_flat.reshape(H, W).astype(np.int32)
        self.bary = self._extrapolated_bary(tri_flat).reshape(H, W, 3)
        inside = cov.reshape(-1)
        b = self.bary.reshape(-1, 3)
        b[inside, 0] = bary2[inside, 0]
        b[inside, 1] = bary2[inside, 1]
        b[inside, 2] = 1.0 - bary2[inside, 0] - bary2[inside, 1]
        self.set_vertices(vertices)

    def _extrapolated_bary(self, tri_flat):
        H, W = self.shape
        R = self.resolution
        rows, cols = np.divmod(np.arange(H * W), W)
        qx = cols.astype(np.float64)
        qy = rows.astype(np.float64)
        uv = self.topology.uvs[self.topology.tri_uvs[tri_flat]].astype(np.float64)
        px = uv[..., 0] * R - 0.5
        py = (1.0 - uv[..., 1]) * R - 0.5
        x0, x1, x2 = px[:, 0], px[:, 1], px[:, 2]
        y0, y1, y2 = py[:, 0], py[:, 1], py[:, 2]
        den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        den = np.where(np.abs(den) > 1e-12, den, 1e-12)
        l0 = ((y1 - y2) * (qx - x2) + (x2 - x1) * (qy - y2)) / den
        l1 = ((y2 - y0) * (qx - x2) + (x0 - x2) * (qy - y2)) / den
        # keep extrapolation mild far from the seam: clamp and renormalise
        b = np.stack([l0, l1, 1 - l0 - l1], -1)
        b = np.clip(b, -0.5, 1.5)
        b /= b.sum(-1, keepdims=True)
        return b.astype(np.float32)

    def set_vertices(self, vertices) -> None:
        """(Re)interpolate the position map, texel sizes and landmarks for a mesh (V, 3) cm."""
        V = np.asarray(vertices, np.float64)
        topo = self.topology
        H, W = self.shape
        R = self.resolution
        tri = self.triangle.reshape(-1)
        corners = V[topo.triangles[tri]]  # (N, 3, 3)
        b = self.bary.reshape(-1, 3).astype(np.float64)
        self.position = np.einsum("nk,nkd->nd", b, corners).astype(np.float32).reshape(H, W, 3)
        self.landmarks = V[topo.landmarks68].astype(np.float32)
        # per-triangle Jacobian of the UV -> 3D map, dP/du and dP/dv (cm per unit uv)
        uniq, inv = np.unique(tri, return_inverse=True)
        P = V[topo.triangles[uniq]]
        UV = topo.uvs[topo.tri_uvs[uniq]].astype(np.float64)
        e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        d1, d2 = UV[:, 1] - UV[:, 0], UV[:, 2] - UV[:, 0]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        det = np.where(np.abs(det) > 1e-14, det, 1e-14)
        dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det[:, None]
        dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / det[:, None]
        mm = np.stack([np.linalg.norm(dpdu, axis=1), np.linalg.norm(dpdv, axis=1)], -1) * 10.0 / R
        mm = np.clip(mm, 1e-3, None)
        tex_mm = mm[inv]
        # smooth out per-triangle noise a little (covered texels only matter)
        self.texel_mm = tex_mm.astype(np.float32).reshape(H, W, 2)
        self.vertices = V.astype(np.float32)

    def interpolate_vertex_values(self, values, texels=None) -> np.ndarray:
        """Barycentric interpolation of per-vertex values (V, ...) at texels (flat indices; all)."""
        vals = np.asarray(values)
        tri = self.triangle.reshape(-1)
        b = self.bary.reshape(-1, 3)
        if texels is not None:
            tri, b = tri[texels], b[texels]
        corner = vals[self.topology.triangles[tri]]  # (N, 3, ...)
        b = b.reshape(b.shape + (1,) * (vals.ndim - 1))
        return (corner * b).sum(axis=1)

    def with_vertices(self, vertices) -> "UVAtlas":
        """A copy sharing the rasterisation, with positions of another identity's mesh."""
        new = object.__new__(UVAtlas)
        new.__dict__.update(self.__dict__)
        new.set_vertices(vertices)
        return new

    def texel_uv(self) -> np.ndarray:
        """(R, 2R, 2) UV of each texel centre."""
        H, W = self.shape
        R = self.resolution
        u = (np.arange(W) + 0.5) / R
        v = 1.0 - (np.arange(H) + 0.5) / R
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], -1)


# --------------------------------------------------------------------------------------------
# Regions (soft weights from 3D position relative to landmarks)
# --------------------------------------------------------------------------------------------


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _seg_dist(p, a, b):
    """Distance from points p (N, D) to segment a-b (D,)."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1)


def _polyline_dist(p, pts):
    return np.min([_seg_dist(p, pts[i], pts[i + 1]) for i in range(len(pts) - 1)], axis=0)


def closed_catmull_rom(points: np.ndarray, per_segment: int = 8) -> np.ndarray:
    """(K * per_segment, D) points of the closed centripetal Catmull-Rom curve through `points`
    (K, D), in order. The lips' landmarks are 12 points on a rounded contour: the polygon through
    them cuts inside it by up to ~1 mm where it curves fastest (the lower lip's middle and the
    Cupid's bow), and the skin's colour showed there on the rendered lip."""
    P = np.asarray(points, np.float64)
    k = len(P)
    t = np.linspace(0.0, 1.0, per_segment, endpoint=False)[:, None]
    out = []
    for i in range(k):
        p0, p1, p2, p3 = P[i - 1], P[i], P[(i + 1) % k], P[(i + 2) % k]
        # centripetal knots (alpha 1/2): no cusps or overshoot at uneven spacing
        d01, d12, d23 = (max(float(np.linalg.norm(b - a)) ** 0.5, 1e-9) for a, b in ((p0, p1), (p1, p2), (p2, p3)))
        t0, t1, t2, t3 = 0.0, d01, d01 + d12, d01 + d12 + d23
        u = t1 + t * (t2 - t1)
        a1 = (t1 - u) / (t1 - t0) * p0 + (u - t0) / (t1 - t0) * p1
        a2 = (t2 - u) / (t2 - t1) * p1 + (u - t1) / (t2 - t1) * p2
        a3 = (t3 - u) / (t3 - t2) * p2 + (u - t2) / (t3 - t2) * p3
        b1 = (t2 - u) / (t2 - t0) * a1 + (u - t0) / (t2 - t0) * a2
        b2 = (t3 - u) / (t3 - t1) * a2 + (u - t1) / (t3 - t1) * a3
        out.append((t2 - u) / (t2 - t1) * b1 + (u - t1) / (t2 - t1) * b2)
    return np.concatenate(out, axis=0)


def _polygon_signed_dist_2d(p, poly):
    """Signed distance (negative inside) from p (N, 2) to a closed polygon (K, 2)."""
    closed = np.vstack([poly, poly[:1]])
    d = _polyline_dist(p, closed)
    inside = np.zeros(len(p), bool)
    x, y = p[:, 0], p[:, 1]
    for i in range(len(poly)):
        (xa, ya), (xb, yb) = closed[i], closed[i + 1]
        cond = (ya > y) != (yb > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = xa + (y - ya) * (xb - xa) / (yb - ya)
        inside ^= cond & (x < xc)
    return np.where(inside, -d, d)


def _periorbital(p, L):
    """Under-eye crescent and eyelid weight, 0..1, of points p (N, 3) given the 68 landmarks.

    Below each eye: falling off over 1.4 cm from the lower lid line, strongest at the inner
    canthus (the tear trough, where dark circles show most) and fading to 0.4 past the outer
    corner; above it: the eyelid up to ~0.8 cm over the upper lid line at 0.6."""
    x, y = p[:, 0], p[:, 1]
    out = np.zeros(len(p))
    for inner, lower, upper, outer in ((39, (40, 41), (38, 37), 36), (42, (47, 46), (43, 44), 45)):
        xi, xo = L[inner, 0], L[outer, 0]
        t = (x - xi) / (xo - xi)  # 0 at the inner corner, 1 at the outer, on either eye
        along = _smoothstep(-0.5, -0.15, t) * (1 - _smoothstep(1.1, 1.6, t))
        upper_line = L[[inner, *upper, outer]]
        order = np.argsort(upper_line[:, 0])
        upper_y = np.interp(x, upper_line[order, 0], upper_line[order, 1])
        # both sides split at the upper lid line: the lower weight reaches up to it, so the lid
        # margins inside the eye opening are not left at 0 between the two
        for ids, side, amp, reach in (((inner, *lower, outer), -1.0, 1.0, 1.4), ((inner, *upper, outer), 1.0, 0.6, 0.8)):
            line = L[list(ids)]
            on_side = _smoothstep(-0.05, 0.1, side * (y - upper_y))
            fall = 1 - _smoothstep(0.1, reach, _polyline_dist(p, line))
            medial = 1 - 0.6 * _smoothstep(0.3, 1.3, t) if side < 0 else 1.0
            out = np.maximum(out, amp * fall * on_side * along * medial)
    return out


REGION_NAMES = ("lips", "cheeks", "brows", "tzone", "forehead", "nose", "beard", "front",
                "crows_feet_r", "crows_feet_l", "periorbital")


def region_weights(points: np.ndarray, landmarks: np.ndarray) -> dict[str, np.ndarray]:
    """Soft region weights in [0, 1] (float32) for 3D points (N, 3) cm given the 68 3D landmarks.

    Keys: see REGION_NAMES. Everything is zero behind the face (z well behind the jaw corners).
    """
    p = np.asarray(points, np.float64)
    L = np.asarray(landmarks, np.float64)
    sub = np.nonzero(p[:, 2] > L[0, 2] - 3.5)[0]
    part = _region_weights(p[sub], L)
    out = {}
    for k in REGION_NAMES:
        full = np.zeros(len(p), np.float32)
        full[sub] = part[k]
        out[k] = full
    return out


def _region_weights(p, L):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    face_w = L[16, 0] - L[0, 0]  # jaw width (cm)
    # "front": points on the facial front (exclude back of the head with the same x, y)
    front = _smoothstep(L[0, 2] - 2.5, L[0, 2] - 0.5, z)
    # lips: inside the outer lip contour (a smooth curve through landmarks 48-59, projected on
    # the frontal plane), soft edge
    lip_poly = closed_catmull_rom(L[48:60, :2])
    sd = _polygon_signed_dist_2d(p[:, :2], lip_poly)
    lip_z = L[48:60, 2].min() - 1.0
    lips = (1 - _smoothstep(-0.08, 0.12, sd)) * _smoothstep(lip_z - 0.5, lip_z, z)
    # cheeks: gaussian blobs below the outer eye, lateral of the nose
    cheeks = np.zeros(len(p))
    for eye_lo, mouth, jaw, nose in ((41, 48, 2, 31), (46, 54, 14, 35)):
        c = 0.45 * L[eye_lo] + 0.25 * L[mouth] + 0.3 * L[jaw]
        c = c + np.array([0.0, 0.0, 0.8])  # out onto the surface (blend is inside the head)
        r = 0.17 * face_w
        d2 = np.sum((p - c) ** 2, axis=1)
        cheeks = np.maximum(cheeks, np.exp(-0.5 * d2 / r**2))
    cheeks *= front * (1 - lips)
    # brows: tube around the brow landmark polylines, thinning laterally
    brows = np.zeros(len(p))
    for idx in (list(range(17, 22)), list(range(22, 27))):
        pts = L[idx] - np.array([0.0, 0.15, 0.0])
        d = _polyline_dist(p, pts)
        brows = np.maximum(brows, 1 - _smoothstep(0.3, 0.6, d))
    brows *= front
    # forehead: above the brows, central
    brow_top = L[17:27, 1].max()
    forehead = (_smoothstep(brow_top + 0.2, brow_top + 1.2, y) * (1 - _smoothstep(brow_top + 5.5, brow_top + 7.5, y))
                * (1 - _smoothstep(0.2 * face_w, 0.35 * face_w, np.abs(x))) * front)
    # nose: near the bridge/tip line and the alar base
    nose_line = L[27:31]
    d_nose = np.minimum(_polyline_dist(p, nose_line), _polyline_dist(p, L[31:36]))
    nose = (1 - _smoothstep(0.6, 1.5, d_nose)) * front * (1 - lips)
    tzone = np.maximum(forehead * (1 - _smoothstep(0.12 * face_w, 0.3 * face_w, np.abs(x))), nose)
    tzone = np.maximum(tzone, (1 - _smoothstep(0.5, 1.3, _polyline_dist(p, L[[21, 27, 22]]))) * front)
    # beard: below a line through the nose base, mouth corners and the jaw (sideburns)
    ax = np.abs(x)
    xs = np.array([0.0, abs(L[48, 0]) + 0.6, abs(L[4, 0]), abs(L[1, 0]) + 0.5])
    ys = np.array([L[33, 1] - 0.25, L[33, 1] - 0.8, L[4, 1] + 1.5, L[1, 1] - 0.5])
    y_top = np.interp(ax, xs, ys)
    jaw_y = np.interp(ax, np.abs(L[0:9, 0])[::-1], L[0:9, 1][::-1])
    beard = (1 - _smoothstep(y_top - 0.6, y_top + 0.2, y)) * _smoothstep(jaw_y - 4.0, jaw_y - 2.0, y)
    beard *= _smoothstep(L[0, 2] - 3.0, L[0, 2] - 1.0, z) * (1 - _smoothstep(0.6 * face_w, 0.65 * face_w, ax))
    beard *= (1 - _smoothstep(0.0, 0.5, 1 - _smoothstep(-0.3, 0.25, sd)))  # exclude lips + rim
    beard *= 1 - nose
    # crow's feet: rings lateral of the eye corners (36 right, 45 left)
    crow = {}
    for name, ci, sgn in (("crows_feet_r", 36, -1.0), ("crows_feet_l", 45, 1.0)):
        c = L[ci]
        d = np.linalg.norm(p - c, axis=1)
        lateral = _smoothstep(-0.1, 0.4, sgn * (x - c[0]))
        crow[name] = (_smoothstep(0.25, 0.6, d) * (1 - _smoothstep(1.6, 2.4, d)) * lateral * front)
    out = dict(lips=lips, cheeks=cheeks, brows=brows, tzone=tzone, forehead=forehead, nose=nose,
               beard=beard, front=front, **crow, periorbital=_periorbital(p, L) * front)
    return {k: np.clip(v, 0.0, 1.0).astype(np.float32) for k, v in out.items()}


# --------------------------------------------------------------------------------------------
# Noise helpers
# --------------------------------------------------------------------------------------------


def _noise3d(rng, pts, wavelength_cm, lo, hi):
    """Smooth value noise, roughly zero mean / unit std, at pts (N, 3) cm.

    A random lattice with spacing wavelength/2 interpolated with the quintic fade (C2 smooth);
    seamless on the surface because it lives in 3D.
    """
    spacing = wavelength_cm / 2.0
    dims = np.ceil((hi - lo) / spacing).astype(int) + 3
    grid = rng.standard_normal(tuple(dims)).astype(np.float32)
    f = (pts - lo) / spacing + 1.0
    i = np.floor(f).astype(np.int64)
    t = (f - i).astype(np.float32)
    t = t * t * t * (t * (t * 6 - 15) + 10)
    i = np.clip(i, 0, dims - 2)
    sy, sz = dims[1] * dims[2], dims[2]
    base = i[:, 0] * sy + i[:, 1] * sz + i[:, 2]
    g = grid.reshape(-1)
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
    c00 = g[base] * (1 - tz) + g[base + 1] * tz
    c01 = g[base + sz] * (1 - tz) + g[base + sz + 1] * tz
    c10 = g[base + sy] * (1 - tz) + g[base + sy + 1] * tz
    c11 = g[base + sy + sz] * (1 - tz) + g[base + sy + sz + 1] * tz
    c0 = c00 * (1 - ty) + c01 * ty
    c1 = c10 * (1 - ty) + c11 * ty
    return ((c0 * (1 - tx) + c1 * tx) / np.float32(0.68)).astype(np.float64)


def _fbm3d(rng, pts, base_cm, octaves, lo, hi, gain=0.55):
    out = np.zeros(len(pts))
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        out += amp * _noise3d(rng, pts, base_cm / 2**o, lo, hi)
        tot += amp**2
        amp *= gain
    return out / np.sqrt(tot)


# --------------------------------------------------------------------------------------------
# Maps
# --------------------------------------------------------------------------------------------


@dataclass
class AppearanceMaps:
    """Texture maps in the (R, 2R) skin atlas (see module docstring for the convention)."""

    albedo: np.ndarray  # (R, 2R, 3) float32, linear Rec.709
    specular: np.ndarray  # (R, 2R) float32 in [0, 1], Principled "specular" amount
    roughness: np.ndarray  # (R, 2R) float32, perceptual roughness
    normal: np.ndarray  # (R, 2R, 3) float32, tangent space unit normals (+Z out, X +u, Y +v)
    displacement: np.ndarray  # (R, 2R) float32, millimetres (negative = into the skin)
    coverage: np.ndarray  # (R, 2R) bool
    params: AppearanceParams
    regions: dict = field(default_factory=dict)  # name -> (R, 2R) float32 soft weights

    def preview_png(self, path) -> None:
        """Write a 2x2 sRGB preview: albedo | normal / specular | roughness."""
        write_preview_png(self, path)


def _height_to_normal(disp_mm, texel_mm):
    """Tangent-space normals from a height field; X along +u (columns), Y along +v (up rows)."""
    h = disp_mm.astype(np.float64)
    hp = np.pad(h, 1, mode="edge")
    dh_dc = (hp[1:-1, 2:] - hp[1:-1, :-2]) * 0.5  # per texel along +u
    dh_dv = (hp[:-2, 1:-1] - hp[2:, 1:-1]) * 0.5  # row above is larger v
    gx = dh_dc / texel_mm[..., 0]
    gy = dh_dv / texel_mm[..., 1]
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n.astype(np.float32)


height_to_normal = _height_to_normal  # public: datagen.wrinkles re-derives a window per sample


def _splat_pores(rng, shape, cell, keep_prob, depth, sigma):
    """Jittered-grid (blue-noise-ish) impulses blurred into Gaussian dimples, (H, W)."""
    H, W = shape
    ny, nx = int(np.ceil(H / cell)), int(np.ceil(W / cell))
    jy = rng.random((ny, nx))
    jx = rng.random((ny, nx))
    keep_u = rng.random((ny, nx))
    amp = depth * (0.6 + 0.8 * rng.random((ny, nx)))
    ry = np.minimum(((np.arange(ny)[:, None] + jy) * cell).astype(np.int64), H - 1)
    rx = np.minimum(((np.arange(nx)[None, :] + jx) * cell).astype(np.int64), W - 1)
    kp = keep_prob[ry, rx]
    sel = keep_u < kp
    img = np.zeros(shape)
    np.add.at(img, (ry[sel], rx[sel]), amp[sel])
    # unit-peak Gaussian: scale by the kernel's centre weight
    out = ndimage.gaussian_filter(img, sigma, mode="nearest", truncate=3.0)
    return out * (2 * np.pi * sigma**2)


def make_appearance_maps(params: AppearanceParams, atlas: UVAtlas, seed: int) -> AppearanceMaps:
    """Build all maps for one identity; deterministic for (params, atlas layout/positions, seed)."""
    rng = np.random.default_rng(seed)
    rngs = rng.spawn(8)
    H, W = atlas.shape
    cov = atlas.coverage
    flat_cov = np.nonzero(cov.reshape(-1))[0]
    pos = atlas.position.reshape(-1, 3)[flat_cov].astype(np.float64)
    lo = pos.min(0) - 1.0
    hi = pos.max(0) + 1.0
    inv = np.full(H * W, -1, np.int64)
    inv[flat_cov] = np.arange(len(flat_cov))
    gather = inv[atlas.fill_index]  # every texel -> compact index of nearest covered texel

    def to_img(compact):
        return compact[gather].reshape((H, W) + compact.shape[1:])

    # regions are smooth at the mesh scale: evaluate per vertex, interpolate per texel
    vreg = region_weights(atlas.vertices, atlas.landmarks)
    vstack = np.stack([vreg[k] for k in REGION_NAMES], -1)
    treg = np.clip(atlas.interpolate_vertex_values(vstack, flat_cov), 0.0, 1.0)
    reg = {k: treg[:, i] for i, k in enumerate(REGION_NAMES)}
    P = params

    # --- pigment / blood fields (3D noise: seamless) -----------------------------------------
    m_noise = _fbm3d(rngs[0], pos, 6.0, 3, lo, hi)
    h_noise = _fbm3d(rngs[1], pos, 4.0, 3, lo, hi)
    mot = P.mottling
    tmm = atlas.texel_mm
    med_mm = float(np.median(tmm[cov])) if cov.any() else 1.0
    # fine pigment irregularity / faint freckling (UV space, mm-scale: seams invisible)
    fine = ndimage.gaussian_filter(rngs[2].standard_normal((H, W)), max(1.5 / med_mm, 0.7), mode="wrap")
    fine = fine.reshape(-1)[flat_cov]
    fine = fine / (fine.std() + 1e-12)
    # faint freckles only on light skin (they read as blotches on dark skin)
    freck = 0.12 * mot * np.maximum(fine - 1.5, 0) * np.clip((0.12 - P.melanin) / 0.1, 0, 1)
    melanin = P.melanin * np.exp(0.13 * mot * m_noise + 0.05 * mot * fine + freck)
    haem = P.haemoglobin * np.exp(0.30 * mot * h_noise)
    lips = reg["lips"]
    melanin *= 1.0 - lip_melanin_drop(P.melanin) * lips
    haem *= 1.0 + reg["cheeks"] * 1.6 * P.cheek_flush
    haem *= 1.0 + 0.35 * reg["nose"] * (0.5 + 0.5 * P.cheek_flush)
    # under the eyes and on the lids (periorbital darkening): more melanin and more blood, the
    # extra blood venous (the thin lid skin shows the plexus under it: bluish on fair skin, a
    # brown-dark ring on darker skin)
    peri = reg["periorbital"] * P.periorbital
    melanin *= 1.0 + PERIORBITAL_MELANIN * peri
    haem += PERIORBITAL_BLOOD * P.haemoglobin * peri
    haem = np.minimum(haem, SKIN_BLOOD_CAP)
    # the lips' own blood, mottled like the face's, blended in over the region's soft edge
    lip_haem = np.minimum(lip_blood(P.haemoglobin, P.lip_redness) * np.exp(0.30 * mot * h_noise), LIP_BLOOD_CAP)
    haem = (1.0 - lips) * haem + lips * lip_haem
    albedo = _AlbedoLUT(P.eumelanin_ratio, P.oxygenation)(melanin, haem)
    on_lips = lips > 0
    if on_lips.any():
        lip_lut = _AlbedoLUT(P.eumelanin_ratio, lip_oxygenation(P.oxygenation), epidermis=LIP_EPIDERMIS)
        w = lips[on_lips, None]
        albedo[on_lips] = (1.0 - w) * albedo[on_lips] + w * lip_lut(melanin[on_lips], haem[on_lips])

    on_peri = peri > 0
    if on_peri.any():
        venous = _AlbedoLUT(P.eumelanin_ratio, PERIORBITAL_OXYGENATION)
        w = peri[on_peri, None]
        albedo[on_peri] = (1.0 - w) * albedo[on_peri] + w * venous(melanin[on_peri], haem[on_peri])

    # --- UV-space fine structure --------------------------------------------------------------

    # hair patterns (brows: elongated streaks; beard: stubble speckle)
    white = rngs[3].standard_normal((H, W))
    streak = ndimage.gaussian_filter(white, (max(0.25 / med_mm, 0.4), max(1.2 / med_mm, 0.8)), mode="wrap")
    streak = np.clip(0.5 + streak / (streak.std() + 1e-12) * 0.35, 0, 1)
    brow_w = to_img(reg["brows"].astype(np.float64))
    brow_dark = brow_w * P.brow_darkness * (0.55 + 0.45 * streak)
    speck = ndimage.gaussian_filter(rngs[4].standard_normal((H, W)), max(0.12 / med_mm, 0.5), mode="wrap")
    speck = speck / (speck.std() + 1e-12)
    beard_w = to_img(reg["beard"].astype(np.float64)) * P.beard_density
    stubble = beard_w * (0.35 + 0.65 * _smoothstep(-0.5, 1.5, speck))

    alb_img = to_img(albedo)
    hair_col = np.array([0.035, 0.028, 0.024])
    alb_img = alb_img * (1 - 0.85 * brow_dark[..., None]) + hair_col * 0.85 * brow_dark[..., None]
    # beard shadow: hair under/through the skin, bluish-grey darkening
    shade = np.array([0.62, 0.55, 0.45])
    alb_img = alb_img * (1 - 0.6 * stubble[..., None] * shade)

    # --- displacement (mm) ---------------------------------------------------------------------
    pore_img_reg = to_img(np.maximum(reg["nose"], reg["cheeks"]).astype(np.float64))
    lips_img = to_img(reg["lips"].astype(np.float64))
    brow_hair = np.maximum(brow_w, beard_w)
    cell_small = max(0.7 / med_mm, 2.0)
    cell_large = max(1.0 / med_mm, 2.5)
    keep_small = 0.75 * (1 - lips_img)
    keep_large = 0.9 * pore_img_reg * (1 - lips_img)
    sig_small = max(0.10 / med_mm, 0.45)
    sig_large = max(0.16 / med_mm, 0.6)
    pores = _splat_pores(rngs[5], (H, W), cell_small, keep_small, 0.025, sig_small)
    pores += _splat_pores(rngs[5], (H, W), cell_large, keep_large, 0.04, sig_large)
    pores *= P.pore_strength

    # fine micro-relief: two crossing anisotropic noise layers (UV space)
    w1 = ndimage.gaussian_filter(rngs[6].standard_normal((H, W)), (max(0.15 / med_mm, 0.5), max(0.9 / med_mm, 1.5)), mode="wrap")
    w2 = ndimage.gaussian_filter(rngs[6].standard_normal((H, W)), (max(0.9 / med_mm, 1.5), max(0.15 / med_mm, 0.5)), mode="wrap")
    micro = -(np.abs(w1 / (w1.std() + 1e-12)) + np.abs(w2 / (w2.std() + 1e-12)))
    micro = (micro - micro.mean()) * 0.004

    # wrinkles in 3D: forehead horizontal lines, crow's feet radiating from the eye corners
    wr = np.zeros(len(pos))
    wsel = np.nonzero((reg["forehead"] + reg["crows_feet_r"] + reg["crows_feet_l"]) > 1e-4)[0]
    wp = pos[wsel]
    ph = _noise3d(rngs[7], wp, 3.0, lo, hi)
    amp_n = 0.5 + 0.5 * np.clip(_noise3d(rngs[7], wp, 2.0, lo, hi), -1, 1)
    period = 0.9  # cm between forehead lines
    f = (wp[:, 1] / period + 0.25 * ph) % 1.0
    crease = np.exp(-0.5 * ((f - 0.5) / 0.06) ** 2)
    wsub = -0.15 * reg["forehead"][wsel] * crease * amp_n
    L = atlas.landmarks.astype(np.float64)
    for name, ci in (("crows_feet_r", 36), ("crows_feet_l", 45)):
        d = wp[:, :2] - L[ci, :2]
        theta = np.arctan2(d[:, 1], np.abs(d[:, 0]))
        g = (theta * 7.0 / np.pi + 0.3 * ph) % 1.0
        crease = np.exp(-0.5 * ((g - 0.5) / 0.07) ** 2)
        wsub -= 0.10 * reg[name][wsel] * crease * amp_n
    wr[wsel] = wsub
    # nasolabial-ish softness is left to geometry; scale by strength
    wr *= P.wrinkle_strength
    disp = -pores + micro * (0.5 + P.wrinkle_strength) + to_img(wr)
    disp = np.where(brow_hair > 0.3, disp * (1 - 0.5 * brow_hair), disp)
    disp = disp.astype(np.float64)
    normal = _height_to_normal(disp, tmm.astype(np.float64))

    # --- specular / roughness ------------------------------------------------------------------
    tz = to_img(reg["tzone"].astype(np.float64))
    oil_n = to_img(0.5 + 0.5 * np.tanh(_noise3d(rngs[2], pos, 1.5, lo, hi)))
    spec = 0.5 * (1 + 0.6 * P.oiliness * tz * (0.7 + 0.3 * oil_n)) + 0.08 * lips_img
    spec = spec * (1 - 0.3 * brow_hair) * (1 - 0.15 * np.clip(pores / 0.04, 0, 1))
    rough = P.roughness * (1 - 0.4 * P.oiliness * tz * (0.7 + 0.3 * oil_n)) * (1 - 0.2 * lips_img)
    rough = rough + 0.15 * brow_hair + 0.03 * np.clip(pores / 0.04, 0, 1)
    spec = np.clip(spec, 0.0, 1.0)
    rough = np.clip(rough, 0.05, 0.95)

    regions = {k: to_img(v).astype(np.float32) for k, v in reg.items()}
    return AppearanceMaps(
        albedo=np.clip(alb_img, 1e-4, 0.999).astype(np.float32),
        specular=spec.astype(np.float32),
        roughness=rough.astype(np.float32),
        normal=normal,
        displacement=disp.astype(np.float32),
        coverage=cov.copy(),
        params=params,
        regions=regions,
    )


# --------------------------------------------------------------------------------------------
# Preview (dependency-free PNG)
# --------------------------------------------------------------------------------------------




def write_preview_png(maps: AppearanceMaps, path) -> None:
    a = linear_to_srgb(maps.albedo)
    n = maps.normal * 0.5 + 0.5
    s = np.repeat(maps.specular[..., None], 3, -1)
    r = np.repeat(maps.roughness[..., None], 3, -1)
    top = np.concatenate([a, n], axis=1)
    bot = np.concatenate([s, r], axis=1)
    img = np.concatenate([top, bot], axis=0)
    write_png(path, np.round(np.clip(img, 0, 1) * 255).astype(np.uint8))
