"""Light through thin tissue: the red glow of an ear, a nostril or an eyelid lit from behind.

The path tracer treats skin as an opaque surface and the screen-space pass (subsurface.py) only
spreads light sideways within the lit side, so a backlit ear stays dark. Here, per skin pixel p
(normal n, towards the camera), we cast rays into the tissue along cosine-distributed
directions w about -n, take the exit point q at distance d (the thickness along w), gather the
direct irradiance E_q arriving at q from outside (Mitsuba's emitter sampling with visibility:
environment, point and area lights, shadows included), attenuate it by the diffusion
transmittance of skin T = exp(-sigma_tr * d) and add it as diffuse radiance:

    L_t(p) = scale * A(p) / pi * mean_w [ T(d_w) * E_q(w) ]          (A: albedo at p)

sigma_tr = sqrt(3 sigma_a (sigma_a + sigma_s')) is the effective transport coefficient of the
diffusion approximation, per RGB channel, from Jensen et al. 2001 ("A Practical Model for
Subsurface Light Transport", Table, skin1): sigma_s' = (0.74, 0.88, 1.01) /mm, sigma_a = (0.032,
0.17, 0.48) /mm, so sigma_tr = (0.27, 0.73, 1.47) /mm: red crosses 3 mm of ear with ~44 %,
green with ~11 %, blue with ~1 %.

Cheap where the tissue is thick: one ray per skin pixel along -n first, and only pixels whose
thickness there is below MAX_THICKNESS_CM (red transmittance 1e-3) get the sampled directions
and the light samples (an approximation: an oblique path can be shorter than the normal one).
"""

from __future__ import annotations

import numpy as np

SIGMA_S_PRIME_PER_MM = np.array([0.74, 0.88, 1.01])
SIGMA_A_PER_MM = np.array([0.032, 0.17, 0.48])
SIGMA_TR_PER_CM = 10.0 * np.sqrt(3.0 * SIGMA_A_PER_MM * (SIGMA_A_PER_MM + SIGMA_S_PRIME_PER_MM))
MIN_TRANSMITTANCE = 1e-3
MAX_THICKNESS_CM = float(np.log(1.0 / MIN_TRANSMITTANCE) / SIGMA_TR_PER_CM.min())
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
    (N, 2), the direct irradiance (N, 3) at the exit point from outside (one emitter sample)."""
    mi = renderer.mi
    import drjit as dr

    n_all = len(o)
    dist = np.full(n_all, np.inf)
    irr = np.zeros((n_all, 3))
    for start in range(0, n_all, BATCH):
        sl = slice(start, min(n_all, start + BATCH))
        m = sl.stop - sl.start
        ob, db = _pad(o[sl], BATCH), _pad(d[sl], BATCH)
        f = lambda a, k: mi.Float(np.ascontiguousarray(a[:, k], np.float32))  # noqa: E731
        ray = mi.Ray3f(mi.Point3f(f(ob, 0), f(ob, 1), f(ob, 2)), mi.Vector3f(f(db, 0), f(db, 1), f(db, 2)))
        si = renderer.scene.ray_intersect(ray)
        hit = si.is_valid() & ~si.shape.is_emitter()
        if light_u is None:
            dr.eval(hit, si.t)
            t = np.where(np.array(hit, bool), np.array(si.t, np.float64), np.inf)
            dist[sl] = t[:m]
            continue
        si.n = dr.select(dr.dot(si.n, ray.d) < 0, -si.n, si.n)  # the exit side's outward normal
        ub = _pad(light_u[sl], BATCH)
        ds, w = renderer.scene.sample_emitter_direction(si, mi.Point2f(f(ub, 0), f(ub, 1)), True)
        e = w * dr.maximum(0.0, dr.dot(si.n, ds.d))
        dr.eval(hit, si.t, e)
        h = np.array(hit, bool)
        t = np.where(h, np.array(si.t, np.float64), np.inf)
        ev = np.stack([np.array(e[k], np.float64) for k in range(3)], axis=1)
        dist[sl] = t[:m]
        irr[sl] = np.where(h[:, None] & np.isfinite(ev), ev, 0.0)[:m]
    return dist, irr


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
    d0, _ = _cast(renderer, inside, -n, None)
    thin = d0 < MAX_THICKNESS_CM
    stats["translucency_thin_pixels"] = int(thin.sum())
    if not thin.any():  # thick everywhere (most views of a face): no light samples at all
        return out.reshape(h, w, 3)
    rng = np.random.default_rng(seed)
    k = int(thin.sum())
    u = rng.random((k * samples, 4))
    nk = np.repeat(-n[thin], samples, axis=0)
    dirs = _cosine_directions(nk, u[:, :2])
    dist, irr = _cast(renderer, np.repeat(inside[thin], samples, axis=0), dirs, u[:, 2:])
    trans = transmittance(np.where(np.isfinite(dist), dist + START_INSIDE_CM, np.inf)) * irr  # (k*S, 3)
    mean = trans.reshape(k, samples, 3).mean(axis=1)
    alb = gt["albedo"].reshape(-1, 3)[idx[thin]].astype(np.float64)
    out[idx[thin]] = (scale / np.pi * alb * mean).astype(np.float32)
    return out.reshape(h, w, 3)
