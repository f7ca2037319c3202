"""Makeup as seeded albedo layers over an identity's skin maps: lipstick, blush, eyeliner,
eyeshadow and foundation.

Each layer is worn with its manifest probability (drawn once per identity, from
sampling.STAGE_SKIN_DETAIL), in a shade from the allowed names, at a drawn opacity. A layer is
pigment over skin: albedo' = albedo (1 - a m) + shade a m, with m the layer's soft mask in the
skin atlas (lips and cheeks from appearance.region_weights; the eyeliner a band along the upper
lid's landmark contour; the eyeshadow the lid above it, up to the crease and winged past the outer
corner; the foundation the facial front but lips, brows and the eyes' surroundings) and a the
opacity. The foundation's shade is the identity's own median face albedo (times an undertone),
so it evens out mottling, spots, flush and dark circles without changing the skin's colour.
Lipstick also lowers the lips' roughness (gloss), foundation raises the face's (matte). Layers
are painted in PAINT_ORDER. The maps' other channels stay as they are; the drawn layers are
recorded per identity.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Linear Rec.709 pigment colours.
LIPSTICK_SHADES = {"red": (0.42, 0.03, 0.04), "berry": (0.22, 0.03, 0.07), "pink": (0.60, 0.20, 0.28),
                   "nude": (0.45, 0.24, 0.18), "coral": (0.65, 0.20, 0.12), "brown": (0.18, 0.07, 0.04)}
BLUSH_SHADES = {"rose": (0.62, 0.25, 0.27), "peach": (0.70, 0.35, 0.24), "berry": (0.45, 0.14, 0.20)}
EYELINER_SHADES = {"black": (0.02, 0.02, 0.02), "brown": (0.07, 0.04, 0.025), "navy": (0.02, 0.03, 0.08)}
EYESHADOW_SHADES = {"taupe": (0.20, 0.15, 0.12), "bronze": (0.33, 0.17, 0.07), "plum": (0.17, 0.07, 0.12),
                    "smoky": (0.05, 0.045, 0.045), "champagne": (0.62, 0.48, 0.36)}
# Foundation undertones: a factor on the identity's own median face albedo.
FOUNDATION_SHADES = {"matched": (1.0, 1.0, 1.0), "warm": (1.03, 1.0, 0.93), "cool": (0.98, 1.0, 1.05)}
UPPER_LIDS = ((36, 37, 38, 39), (42, 43, 44, 45))  # 68-landmark upper lid contours
# Draw order (fixed: new layers are appended, so no existing layer's draws move) and paint order
# (the base first, the liner over the shadow; lipstick, blush and eyeliner keep the order they
# were always painted in, so an identity without the newer layers gets the same bytes).
DRAW_ORDER = ("lipstick", "blush", "eyeliner", "eyeshadow", "foundation")
PAINT_ORDER = ("foundation", "lipstick", "blush", "eyeshadow", "eyeliner")
OPACITY = {"lipstick": (0.55, 0.9), "blush": (0.15, 0.4), "eyeliner": (0.7, 0.95), "eyeshadow": (0.3, 0.6),
           "foundation": (0.3, 0.6)}


def _smoothstep(a, b, x):
    t = np.clip((np.asarray(x, np.float64) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def draw_makeup(rng: np.random.Generator, section, sex_axis: float | None = None, coupling: float = 0.0) -> dict:
    """{layer: {"shade": name, "opacity": a}} of the layers this identity wears (maybe none).
    Fixed draw order (DRAW_ORDER; each: worn?, shade, opacity) whatever is worn.
    sex_axis, coupling: identity.sex_coupling (datagen.sex_coupling) moves each layer's
    probability's logit towards the feminine side; the draws stay the same."""
    from .sex_coupling import MAKEUP_MASCULINITY, probability, shift

    shifted = shift(coupling, sex_axis)
    out = {}
    for layer in DRAW_ORDER:
        shades = getattr(section, f"{layer}_shades")
        u, k, a = rng.random(), rng.random(), rng.random()
        if u < probability(getattr(section, layer), shifted, MAKEUP_MASCULINITY) and shades:
            lo, hi = OPACITY[layer]
            out[layer] = {"shade": shades[int(k * len(shades)) % len(shades)], "opacity": float(lo + (hi - lo) * a)}
    return out


def _polyline_distance(p: np.ndarray, pts: np.ndarray, best: np.ndarray | None = None) -> np.ndarray:
    """(N,) distance (cm) of points p (N, 3) to the polyline pts (K, 3), or to it and whatever
    `best` already holds, whichever is nearer."""
    best = np.full(len(p), np.inf) if best is None else best
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    return best


def eyeshadow_mask(atlas) -> np.ndarray:
    """(R, 2R) the lid above each upper lid contour, up to ~0.9 cm (the crease and a little
    over it), strongest over the outer half and winged 0.3 of the eye's width past its corner."""
    p = atlas.position.reshape(-1, 3).astype(np.float64)
    L = atlas.landmarks.astype(np.float64)
    out = np.zeros(len(p))
    for inner, outer, lid in ((39, 36, (36, 37, 38, 39)), (42, 45, (42, 43, 44, 45))):
        t = (p[:, 0] - L[inner, 0]) / (L[outer, 0] - L[inner, 0])  # 0 inner corner, 1 outer
        line = L[list(lid)]
        order = np.argsort(line[:, 0])
        lid_y = np.interp(p[:, 0], line[order, 0], line[order, 1])
        above = _smoothstep(-0.02, 0.08, p[:, 1] - lid_y)
        d = _polyline_distance(p, line)
        along = _smoothstep(-0.15, 0.1, t) * (1 - _smoothstep(1.1, 1.3, t)) * (0.7 + 0.3 * _smoothstep(0.2, 0.7, t))
        out = np.maximum(out, (1 - _smoothstep(0.45, 0.9, d)) * above * along)
    return (out * atlas.coverage.reshape(-1)).reshape(atlas.shape).astype(np.float32)


def foundation_mask(maps, atlas) -> np.ndarray:
    """(R, 2R) the facial front (appearance's "front" region), less the lips, the brows and
    what lies within 0.35-0.7 cm of an eye landmark (the lids: the eyeliner / eyeshadow's ground)."""
    reg = maps.regions
    p = atlas.position.reshape(-1, 3).astype(np.float64)
    L = atlas.landmarks.astype(np.float64)
    d_eye = np.min([np.linalg.norm(p[:, :2] - L[i, :2], axis=1) for i in range(36, 48)], axis=0)
    near_eye = (1 - _smoothstep(0.35, 0.7, d_eye)).reshape(atlas.shape)
    lips = np.minimum(2.0 * np.asarray(reg["lips"], np.float64), 1.0)  # none on the lips themselves
    m = np.asarray(reg["front"], np.float64) * (1 - lips) * (1 - reg["brows"]) * (1 - near_eye)
    return (m * atlas.coverage).astype(np.float32)


def foundation_shade(maps, mask: np.ndarray, shade: str) -> np.ndarray:
    """(3,) the layer's colour: the median albedo where it is laid, times the undertone."""
    on = mask > 0.5
    base = np.median(maps.albedo[on].astype(np.float64), axis=0) if on.any() else np.full(3, 0.5)
    return np.clip(base * np.asarray(FOUNDATION_SHADES[shade]), 1e-4, 0.999)


def eyeliner_mask(atlas) -> np.ndarray:
    """(R, 2R) soft band just above the upper lid contours (cm-scale distances on the head)."""
    p = atlas.position.reshape(-1, 3).astype(np.float64)
    L = atlas.landmarks.astype(np.float64)
    best = None
    for idx in UPPER_LIDS:  # the contours raised 0.6 mm
        best = _polyline_distance(p, L[list(idx)] + np.array([0.0, 0.06, 0.0]), best)
    m = 1.0 - _smoothstep(0.05, 0.13, best)
    return (m * atlas.coverage.reshape(-1)).reshape(atlas.shape).astype(np.float32)


def apply_makeup(maps, atlas, layers: dict):
    """A copy of `maps` (appearance.AppearanceMaps) with the layers painted on; `maps` itself
    when no layer is worn."""
    if not layers:
        return maps
    alb = maps.albedo.astype(np.float64).copy()
    rough = maps.roughness.astype(np.float64).copy()
    for name in (n for n in PAINT_ORDER if n in layers):
        layer = layers[name]
        if name == "foundation":
            m = foundation_mask(maps, atlas)
            shade = foundation_shade(maps, m, layer["shade"])
        else:
            shade = np.asarray({"lipstick": LIPSTICK_SHADES, "blush": BLUSH_SHADES, "eyeliner": EYELINER_SHADES,
                                "eyeshadow": EYESHADOW_SHADES}[name][layer["shade"]])
            m = {"eyeliner": eyeliner_mask, "eyeshadow": eyeshadow_mask}[name](atlas) if name in ("eyeliner", "eyeshadow") \
                else np.asarray(maps.regions["lips" if name == "lipstick" else "cheeks"], np.float64)
        w = layer["opacity"] * m[..., None]  # a float32 mask stays float32 here, as it always was
        alb = alb * (1 - w) + shade * w
        if name == "lipstick":
            rough = rough * (1 - 0.35 * w[..., 0])
        elif name == "foundation":  # a matte base
            rough = rough + (0.7 - rough) * 0.3 * w[..., 0]
    return dataclasses.replace(maps, albedo=np.clip(alb, 1e-4, 0.999).astype(np.float32),
                               roughness=np.clip(rough, 0.05, 0.95).astype(np.float32))
