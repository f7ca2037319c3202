"""Appearance coupled to the identity's sex-correlated structure axis (`[identity] sex_coupling`).

datagen.proportions draws one structure axis per identity (`sex_axis`, N(0, 1), masculine +)
that shapes brow ridge, jaw, chin, nose and lips. Without coupling the identity's hair, brows and
makeup are drawn independently of it, so clearly feminine faces get full beards as often as
masculine ones. With coupling c in [0, 1] and the identity's axis s, every coupled choice is the
same uniform draw it was, read through a shifted inverse CDF:

    categorical   P'(k) ~ P(k) exp(GAIN c s m_k)           m_k: the option's masculinity below
    worn or not   logit P' = logit P + GAIN c s m          (makeup layers: m = -1)
    brow level    z' = sqrt(1 - r^2) z + r s, r = BROW_LOADING c   (like a proportions lever)

So nothing is forbidden (every option keeps a share > 0 at any s), the population mean shifts
little (s is symmetric about 0), c = 0 reads every draw exactly as before (byte-identical
outputs), and no other random stream moves. The one new draw (the scalp style's place inside
its integer cell, groom.draw_params) has its own stream, sampling.STAGE_SEX_COUPLING, read only
with c > 0. Coupling needs the axis: without identity.proportions there is none and every draw
is the uncoupled one.
"""

from __future__ import annotations

import math

import numpy as np

# Logit shift per unit of coupling x sex axis x masculinity: at c = 1 the beard-vs-none odds of
# a +1-sigma face are e^(1.5 x 2 x 2) ~ 400x those of a -1-sigma face (beard m = +1, none m = -1);
# over many identities beards or moustaches on 63 % of the masculine half, 10 % of the feminine.
GAIN = 1.5
# Masculinity of each option (sign: which side of the axis it is shifted to).
FACIAL_STYLE_MASCULINITY = {"none": -1.0, "stubble": 0.5, "moustache": 1.0, "beard": 1.0}
SCALP_STYLE_MASCULINITY = {"buzz": 1.0, "short": 0.75, "medium": -0.5, "long": -1.25}
PATTERN_MASCULINITY = {"none": -0.5, "receding": 0.5, "crown_thinning": 0.5, "bald": 1.0}
MAKEUP_MASCULINITY = -1.0
# Within a style's length range: masculine faces towards its short end (half the family shift).
LENGTH_MASCULINITY = 0.5
# Brow thickness's loading on the axis at c = 1 (masculine: thicker brows).
BROW_LOADING = 0.6


def shift(coupling: float, sex_axis: float | None) -> float:
    """The logit shift per unit of masculinity (0 without coupling or without an axis)."""
    if not coupling or sex_axis is None:
        return 0.0
    return GAIN * float(coupling) * float(sex_axis)


def pick(table: dict, u: float, a: float = 0.0, masculinity: dict | None = None) -> str:
    """The option of `table` (name -> weight) a uniform u in [0, 1) falls on, with the weights
    tilted by exp(a m_name). a = 0: exactly the untilted inverse CDF the groom always used."""
    names = list(table)
    p = np.array([table[n] for n in names], np.float64)
    if a:
        p = p * np.exp(a * np.array([masculinity.get(n, 0.0) for n in names]))
    return names[int(np.searchsorted(np.cumsum(p / p.sum()), u, side="right").clip(0, len(names) - 1))]


def probability(p: float, a: float, masculinity: float) -> float:
    """p with its logit moved by a m (0 and 1 stay where they are)."""
    if not a or p <= 0.0 or p >= 1.0:
        return p
    x = math.log(p / (1.0 - p)) + a * masculinity
    return 1.0 / (1.0 + math.exp(-x))


def warp_uniform(u: float, a: float, masculinity: float) -> float:
    """u in [0, 1] moved towards 0 (a m > 0) or 1 (a m < 0) through a logit shift: still a
    monotone map of the same draw."""
    if not a or u <= 0.0 or u >= 1.0:
        return u
    return probability(u, -a * masculinity, 1.0)


def level(z: float, coupling: float, sex_axis: float | None, loading: float) -> float:
    """A standard-normal lever value z re-mixed with the axis: sqrt(1 - r^2) z + r s."""
    if not coupling or sex_axis is None:
        return z
    r = loading * float(coupling)
    return math.sqrt(1.0 - r * r) * z + r * float(sex_axis)
