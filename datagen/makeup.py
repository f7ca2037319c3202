"""Makeup as seeded albedo layers over an identity's skin maps: lipstick, blush, eyeliner.

Each layer is worn with its manifest probability (drawn once per identity, from
sampling.STAGE_SKIN_DETAIL), in a shade from the allowed names, at a drawn opacity. A layer is
pigment over skin: albedo' = albedo (1 - a m) + shade a m, with m the layer's soft mask in the
skin atlas (lips and cheeks from appearance.region_weights; the eyeliner a band along the upper
lid's landmark contour) and a the opacity. Lipstick also lowers the lips' roughness (gloss).
The maps' other channels stay as they are; the drawn layers are recorded per identity.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Linear Rec.709 pigment colours.
LIPSTICK_SHADES = {"red": (0.42, 0.03, 0.04), "berry": (0.22, 0.03, 0.07), "pink": (0.60, 0.20, 0.28),
                   "nude": (0.45, 0.24, 0.18), "coral": (0.65, 0.20, 0.12), "brown": (0.18, 0.07, 0.04)}
BLUSH_SHADES = {"rose": (0.62, 0.25, 0.27), "peach": (0.70, 0.35, 0.24), "berry": (0.45, 0.14, 0.20)}
EYELINER_SHADES = {"black": (0.02, 0.02, 0.02), "brown": (0.07, 0.04, 0.025), "navy": (0.02, 0.03, 0.08)}
UPPER_LIDS = ((36, 37, 38, 39), (42, 43, 44, 45))  # 68-landmark upper lid contours


def _smoothstep(a, b, x):
    t = np.clip((np.asarray(x, np.float64) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def draw_makeup(rng: np.random.Generator, section, sex_axis: float | None = None, coupling: float = 0.0) -> dict:
    """{layer: {"shade": name, "opacity": a}} of the layers this identity wears (maybe none).
    Fixed draw order (lipstick, blush, eyeliner; each: worn?, shade, opacity) whatever is worn.
    sex_axis, coupling: identity.sex_coupling (datagen.sex_coupling) moves each layer's
    probability's logit towards the feminine side; the draws stay the same."""
    from .sex_coupling import MAKEUP_MASCULINITY, probability, shift

    shifted = shift(coupling, sex_axis)
    out = {}
    for layer, shades in (("lipstick", section.lipstick_shades), ("blush", section.blush_shades),
                          ("eyeliner", section.eyeliner_shades)):
        u, k, a = rng.random(), rng.random(), rng.random()
        if u < probability(getattr(section, layer), shifted, MAKEUP_MASCULINITY) and shades:
            lo, hi = {"lipstick": (0.55, 0.9), "blush": (0.15, 0.4), "eyeliner": (0.7, 0.95)}[layer]
            out[layer] = {"shade": shades[int(k * len(shades)) % len(shades)], "opacity": float(lo + (hi - lo) * a)}
    return out


def eyeliner_mask(atlas) -> np.ndarray:
    """(R, 2R) soft band just above the upper lid contours (cm-scale distances on the head)."""
    p = atlas.position.reshape(-1, 3).astype(np.float64)
    L = atlas.landmarks.astype(np.float64)
    best = np.full(len(p), np.inf)
    for idx in UPPER_LIDS:
        pts = L[list(idx)] + np.array([0.0, 0.06, 0.0])
        for a, b in zip(pts[:-1], pts[1:]):
            ab = b - a
            t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
            best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    m = 1.0 - _smoothstep(0.05, 0.13, best)
    return (m * atlas.coverage.reshape(-1)).reshape(atlas.shape).astype(np.float32)


def apply_makeup(maps, atlas, layers: dict):
    """A copy of `maps` (appearance.AppearanceMaps) with the layers painted on; `maps` itself
    when no layer is worn."""
    if not layers:
        return maps
    alb = maps.albedo.astype(np.float64).copy()
    rough = maps.roughness.astype(np.float64).copy()
    for name, layer in layers.items():
        shade = np.asarray({"lipstick": LIPSTICK_SHADES, "blush": BLUSH_SHADES,
                            "eyeliner": EYELINER_SHADES}[name][layer["shade"]])
        if name == "eyeliner":
            m = eyeliner_mask(atlas)
        else:
            m = np.asarray(maps.regions["lips" if name == "lipstick" else "cheeks"], np.float64)
        w = layer["opacity"] * m[..., None]
        alb = alb * (1 - w) + shade * w
        if name == "lipstick":
            rough = rough * (1 - 0.35 * w[..., 0])
    return dataclasses.replace(maps, albedo=np.clip(alb, 1e-4, 0.999).astype(np.float32),
                               roughness=np.clip(rough, 0.05, 0.95).astype(np.float32))
