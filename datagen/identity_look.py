"""Per-identity look levers a face recogniser reads that the ICT modes and the proportions leave
nearly constant: the eyes' size and canthal tilt, and the brows' thickness and arch.

Each identity draws (STAGE_IDENTITY_LOOK, by identity index) one N(0, 1) value per lever in
LEVERS order, clipped to +-`max_sigma`, times the lever's sigma from `[identity.look]`:

    eye_size          relative scale of each eye assembly (eyeball, lids, lashes) about the
                      eyeball's centre: a similarity, so the lids stay on the eyeball (adult
                      palpebral fissures differ by ~5 % in length, irises by ~4 %)
    canthal_tilt_deg  rotation of each eye assembly about the forward (z) axis through the
                      eyeball's centre, mirrored left/right: + raises the outer corners
    brow_thickness    log-scale of the brows' strand band (its width and its strand count)
    brow_arch_cm      lift of the brow line, most at its outer third: + a higher arch

The eye levers act inside datagen.proportions' rigid eye blend (the same field, the same
plausibility check), so they move the neutral mesh before any expression and every ground truth
stays exact; the brow levers shape the strand brows (datagen.groom.facial). A draw never uses
another stage's stream, so turning the look on or off shifts no other draw.
"""

from __future__ import annotations

import math

import numpy as np

LEVERS = ("eye_size", "canthal_tilt_deg", "brow_thickness", "brow_arch_cm")
EYE_LEVERS = ("eye_size", "canthal_tilt_deg")
BROW_LEVERS = ("brow_thickness", "brow_arch_cm")
# Share of the arch lift at each brow landmark, outer end first (17..21 and 26..22): the arch
# peaks over the outer third, the inner head barely moves.
BROW_ARCH_PROFILE = (0.45, 0.9, 1.0, 0.55, 0.1)


def draw(rng: np.random.Generator, section, sex_axis: float | None = None, coupling: float = 0.0) -> dict:
    """One identity's look (a plain record, values in the levers' units). Fixed draw order.
    sex_axis, coupling: identity.sex_coupling (datagen.sex_coupling) re-mixes the brow
    thickness's z with the structure axis (masculine: thicker), before the clip."""
    from .sex_coupling import BROW_LOADING, level

    z = rng.standard_normal(len(LEVERS))
    if coupling and sex_axis is not None:
        i = LEVERS.index("brow_thickness")
        z[i] = level(float(z[i]), coupling, sex_axis, BROW_LOADING)
    z = np.clip(z, -section.max_sigma, section.max_sigma)
    sig = {name: float(getattr(section, name)) for name in LEVERS}
    out = {name: float(zk * sig[name]) for name, zk in zip(LEVERS, z)}
    out["brow_thickness"] = float(math.exp(out["brow_thickness"]))  # a scale: 1 = today's brows
    return out


def eye_matrix(look: dict | None, side: float, scale: float = 1.0) -> np.ndarray:
    """(3, 3) M with the eye assembly's displacement about its centre c = M (x - c): the eye's
    similarity (size, tilt) minus the identity. side: the sign of the eye's x (its lateral side).
    scale: the proportions' halving factor."""
    if not look:
        return np.zeros((3, 3))
    s = 1.0 + look.get("eye_size", 0.0) * scale
    t = math.radians(look.get("canthal_tilt_deg", 0.0) * scale) * side
    c, sn = math.cos(t), math.sin(t)
    R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    return s * R - np.eye(3)


def brow_params(look: dict | None) -> dict:
    """The brow levers the strand brows read (empty without a look: today's brows)."""
    if not look:
        return {}
    return {k: look[k] for k in BROW_LEVERS if k in look}
