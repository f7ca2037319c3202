"""Light through thin tissue: the red glow of an ear, a nostril or an eyelid lit from behind.

The path tracer treats skin as an opaque surface and the screen-space pass (subsurface.py) only
spreads light sideways within the lit side, so a backlit ear stays dark. Here, per skin pixel p
(normal n, towards the camera), rays go into the tissue along cosine-distributed directions w
about -n; each leaves the tissue at q, r away, and we gather the direct irradiance E_q arriving
at q from outside (Mitsuba's emitter sampling with visibility: environment, point and area
lights, shadows included). Light entering at q diffuses to p with the point-to-point transfer

    G(r) = sigma_tr exp(-sigma_tr r) / (2 pi r)   per RGB channel,

the diffusion Green's function normalised so that a flat slab of thickness d lit uniformly
transmits exp(-sigma_tr d) (the plane integral of G is exactly that). With dA_q = r^2 dw / cos_q
and pdf(w) = cos_p / pi the estimator of the transmitted flux at p is

    E_t(p) = mean_w [ E_q sigma_tr r exp(-sigma_tr r) / (2 cos_q cos_p) ]

(cos_q clamped at MIN_EXIT_COSINE against grazing exits; only exits whose surface faces away
from p's side, n_q . n < 0, count: light entering on the camera's side of the tissue is the
screen-space pass's), times min(1, sigma_t' r): light
crossing less than one transport mean free path mostly goes straight on instead of diffusing
(for r >= 1/sigma_t' exp(-sigma_tr r) is within a few % of the 1D slab diffusion solution with
extrapolated boundaries, for thinner tissue diffusion overestimates). It reaches sideways as far as the
oblique rays go: light entering a lit part of the ear's back reaches the shadowed front.
The radiance added is scale * tint(p) * E_t / pi, with tint = the luminance of the pixel's
albedo over that of the medium the coefficients describe (SKIN1_ALBEDO), clipped to [0, 1.5]:
a darker (more melanin) identity transmits less; the colour of the glow is the tissue's
(sigma_tr), not the surface albedo's.

sigma_tr = sqrt(3 sigma_a (sigma_a + sigma_s')) is the effective transport coefficient of the
diffusion approximation, from Jensen et al. 2001 ("A Practical Model for Subsurface Light
Transport", skin1): sigma_s' = (0.74, 0.88, 1.01) /mm, sigma_a = (0.032, 0.17, 0.48) /mm, so
sigma_tr = (0.27, 0.73, 1.47) /mm: red crosses a 3 mm slab with ~44 %, green ~11 %, blue ~1 %.

Cheap where the tissue is thick: seven probe rays per skin pixel first (-n and six 60 degrees
off it; -n alone missed the top of an ear, whose tissue joins the head behind it), and only
pixels where one of them leaves the tissue on its far side (exit normal against n) within
MAX_THICKNESS_CM (slab transmittance 1e-3 in red) get the sampled directions and the light
samples.
"""

from __future__ import annotations

import numpy as np
from .jit_arrays import jit_array

SIGMA_S_PRIME_PER_MM = np.array([0.74, 0.88, 1.01])
SIGMA_A_PER_MM = np.array([0.032, 0.17, 0.48])
SIGMA_T_PRIME_PER_CM = 10.0 * (SIGMA_A_PER_MM + SIGMA_S_PRIME_PER_MM)
SIGMA_TR_PER_CM = 10.0 * np.sqrt(3.0 * SIGMA_A_PER_MM * (SIGMA_A_PER_MM + SIGMA_S_PRIME_PER_MM))
# The diffuse reflectance of a half-space of that medium (Jensen et al.'s Rd, index-matched):
# Rd = a'/2 (1 + exp(-4/3 sqrt(3 (1 - a')))) exp(-sqrt(3 (1 - a'))), a' = sigma_s' / (sigma_s' + sigma_a).
_A = SIGMA_S_PRIME_PER_MM / (SIGMA_S_PRIME_PER_MM + SIGMA_A_PER_MM)
_S = np.sqrt(3.0 * (1.0 - _A))
SKIN1_ALBEDO = _A / 2.0 * (1.0 + np.exp(-4.0 / 3.0 * _S)) * np.exp(-_S)
MAX_TINT = 1.5
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec.709
MIN_EXIT_COSINE = 0.2
MIN_TRANSMITTANCE = 1e-3
MAX_THICKNESS_CM = float(np.log(1.0 / MIN_TRANSMITTANCE) / SIGMA_TR_PER_CM.min())
# The thickness probes, as cosine-warp inputs (u0 = sin^2 of the tilt from -n, u1 = azimuth / 2 pi):
# -n itself and six directions 60 degrees off it.
PROBES = ((0.0, 0.0), *((0.75, k / 6.0) for k in range(6)))
# Rays start this far inside the surface (cm), clear of it at float precision.
START_INSIDE_CM = 2e-3
# Lanes per kernel launch: padded to a fixed size so one compiled kernel serves every sample.
BATCH = 1 << 14


def transmittance(d_cm: np.ndarray) -> np.ndarray:
    """(..., 3) diffusion transmittance through d_cm (...) of skin."""
    return np.exp(-np.asarray(d_cm, np.float64)[..., None] * SIGMA_TR_PER_CM)


def _cosine_directions(n: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N, 3) cosine-distributed unit directions about the unit axes n (N, 3); u (N, 2) in [0, 1)."""
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))], axis=1)
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t = np.cross(n, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:] * n


def _pad(a: np.ndarray, size: int) -> np.ndarray:
    return np.concatenate([a, np.repeat(a[-1:], size - len(a), axis=0)]) if len(a) < size else a


def _cast(renderer, o: np.ndarray, d: np.ndarray, light_u: np.ndarray | None):
    """Exit distances (N,) (inf: no exit) of rays o + t d from inside the tissue and, with light_u
    (N, 2), the direct irradiance (N, 3) at the exit point from outside (one emitter sample) and
    the exit surface's outward normal (N, 3) (without light_u: distances and normals only)."""
    mi = renderer.mi
    import drjit as dr

    n_all = len(o)
    dist = np.full(n_all, np.inf)
    irr = np.zeros((n_all, 3))
    n_exit = np.zeros((n_all, 3))
    for start in range(0, n_all, BATCH):
        sl = slice(start, min(n_all, start + BATCH))
        m = sl.stop - sl.start
        ob, db = _pad(o[sl], BATCH), _pad(d[sl], BATCH)
        f = lambda a, k: jit_array(mi.Float, np.ascontiguousarray(a[:, k], np.float32))  # noqa: E731
        ray = mi.Ray3f(jit_array(mi.Point3f, f(ob, 0), f(ob, 1), f(ob, 2)), jit_array(mi.Vector3f, f(db, 0), f(db, 1), f(db, 2)))
        si = renderer.scene.ray_intersect(ray)
        hit = si.is_valid() & ~si.shape.is_emitter()
        si.n = dr.select(dr.dot(si.n, ray.d) < 0, -si.n, si.n)  # the exit side's outward normal
        if light_u is None:
            dr.eval(hit, si.t, si.n)
            t = np.where(np.array(hit, bool), np.array(si.t, np.float64), np.inf)
            dist[sl] = t[:m]
            n_exit[sl] = np.stack([np.array(si.n[k], np.float64) for k in range(3)], axis=1)[:m]
            continue
        ub = _pad(light_u[sl], BATCH)
        ds, w = renderer.scene.sample_emitter_direction(si, jit_array(mi.Point2f, f(ub, 0), f(ub, 1)), True)
        e = w * dr.maximum(0.0, dr.dot(si.n, ds.d))
        dr.eval(hit, si.t, e, si.n)
        h = np.array(hit, bool)
        t = np.where(h, np.array(si.t, np.float64), np.inf)
        ev = np.stack([np.array(e[k], np.float64) for k in range(3)], axis=1)
        dist[sl] = t[:m]
        irr[sl] = np.where(h[:, None] & np.isfinite(ev), ev, 0.0)[:m]
        n_exit[sl] = np.stack([np.array(si.n[k], np.float64) for k in range(3)], axis=1)[:m]
    return dist, irr, n_exit


def translucency_radiance(renderer, gt: dict, skin: np.ndarray, seed: int, samples: int = 16,
                          scale: float = 1.0, stats: dict | None = None) -> np.ndarray:
    """(H, W, 3) radiance that reaches the skin pixels (`skin` (H, W) bool) through the tissue
    behind them, to be added to the beauty. `samples` (direction, light sample) pairs per pixel."""
    h, w = skin.shape
    out = np.zeros((h * w, 3), np.float32)
    idx = np.flatnonzero(skin.reshape(-1))
    stats = {} if stats is None else stats
    stats["translucency_skin_pixels"] = int(len(idx))
    if len(idx) == 0 or scale <= 0:
        stats["translucency_thin_pixels"] = 0
        return out.reshape(h, w, 3)
    p = gt["position"].reshape(-1, 3)[idx].astype(np.float64)
    n = gt["normal"].reshape(-1, 3)[idx].astype(np.float64)
    eye = np.asarray(renderer.camera.world_from_camera, np.float64)[:3, 3]
    n = np.where((np.sum(n * (eye - p), axis=1) < 0)[:, None], -n, n)  # the side the camera sees
    inside = p - START_INSIDE_CM * n
    thin = np.zeros(len(idx), bool)
    for u in PROBES:  # -n and a ring tilted 60 degrees: tissue attached behind (an ear's top) is thick along -n only
        d, _, nq = _cast(renderer, inside, _cosine_directions(-n, np.broadcast_to(u, (len(idx), 2))), None)
        thin |= (d < MAX_THICKNESS_CM) & (np.sum(nq * n, axis=1) < 0)  # through to the far side
    stats["translucency_thin_pixels"] = int(thin.sum())
    if not thin.any():  # thick everywhere (most views of a face): no light samples at all
        return out.reshape(h, w, 3)
    rng = np.random.default_rng(seed)
    k = int(thin.sum())
    u = rng.random((k * samples, 4))
    u[:, 0] = (np.tile(np.arange(samples), k) + u[:, 0]) / samples  # stratified in the tilt: less noise
    nk = np.repeat(-n[thin], samples, axis=0)
    dirs = _cosine_directions(nk, u[:, :2])
    dist, irr, n_q = _cast(renderer, np.repeat(inside[thin], samples, axis=0), dirs, u[:, 2:])
    cos_q = np.sum(n_q * dirs, axis=1)
    # Only light that enters on the far side of the tissue: an oblique ray can leave through a
    # surface that faces the camera's side too (a cheek's ray through the nose's flank), whose
    # light the screen-space pass already spreads.
    irr = np.where((np.sum(n_q * nk, axis=1) > 0)[:, None], irr, 0.0)
    r = np.where(np.isfinite(dist), dist + START_INSIDE_CM, np.inf)[:, None]  # cm
    cos_p = np.maximum(np.sum(dirs * nk, axis=1), 1e-6)[:, None]
    with np.errstate(invalid="ignore", over="ignore"):
        g = SIGMA_TR_PER_CM * r * np.exp(-SIGMA_TR_PER_CM * r) / (2.0 * np.maximum(cos_q, MIN_EXIT_COSINE)[:, None] * cos_p)
    g = np.where(np.isfinite(r), g * np.minimum(1.0, SIGMA_T_PRIME_PER_CM * r), 0.0)
    mean = (g * irr).reshape(k, samples, 3).mean(axis=1)
    alb = gt["albedo"].reshape(-1, 3)[idx[thin]].astype(np.float64)
    tint = np.clip((alb @ LUMINANCE) / float(SKIN1_ALBEDO @ LUMINANCE), 0.0, MAX_TINT)[:, None]
    out[idx[thin]] = (scale / np.pi * tint * mean).astype(np.float32)
    return out.reshape(h, w, 3)
