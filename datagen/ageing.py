"""Age you can see beyond sag and wrinkle depth: age spots on the skin and greying hair.

The identity's age is the proportions' uniform draw (datagen.proportions: 0 youngest, 1
oldest), which already sags the soft tissue and deepens the expression wrinkles. With
`[identity.ageing]` on it also drives, per identity:

- **age spots** (solar lentigines): flat brown macules, 1-6 mm, on the sun-exposed face
  (forehead, temples, cheeks, nose), none before age ~0.35 and up to `age_spots` x 40 at the
  oldest. Each is an irregular ellipse in the skin atlas that multiplies the albedo by a brown
  tint (more melanin: blue and green drop most), so on dark skin it is as faint as it is in life.
  A spot whose footprint would cross a UV island's edge is not painted (half a spot at a seam).
- **greying**: the share of grey and white scalp hair moves with the age: the table's grey and
  white weights tilted by exp(shift x weight), shift = greying x GAIN x (2 age - 1), so the young
  grey less than `hair.colour_probabilities` says and the old more. The colour drawn from the
  table stays the draw (groom.draw_params); the age only turns a colour grey (older: with the
  probability that lifts the grey share to the tilted one) or a grey into a colour of the table's
  others (younger), with a uniform of its own, so an old brunette never turns blond. Brows,
  lashes and beard take their melanin from the scalp's, so they follow.

Draws (sampling.sample_ageing, stage STAGE_AGEING): the spot count (Poisson), a seed for the
placement and the greying uniform, nothing else; with ageing off nothing is drawn and every
output stays as it was.
"""

from __future__ import annotations

import dataclasses

import numpy as np

GAIN = 2.5  # logit shift of grey/white at the oldest (and minus at the youngest), greying = 1
GREYING_WEIGHTS = {"grey": 1.0, "white": 1.3}
SPOTS_AT_OLDEST = 30.0  # expected count at age 1 with age_spots = 1
ONSET, FULL = 0.35, 1.0  # the age where spots begin, and where their count is full
RADIUS_MM = (1.0, 6.0)  # semi-major axis range (log-uniform)
# Multiplicative albedo tint of a fully pigmented spot (linear RGB): more melanin absorbs blue most.
TINT = np.array([0.62, 0.48, 0.36])
# How strongly each sun-exposed region collects spots (appearance.region_weights names).
EXPOSURE = {"forehead": 1.0, "cheeks": 1.0, "nose": 0.6, "crows_feet_r": 0.8, "crows_feet_l": 0.8, "front": 0.25}


def _smoothstep(a: float, b: float, x: float) -> float:
    t = min(max((x - a) / (b - a), 0.0), 1.0)
    return t * t * (3 - 2 * t)


def expected_spots(age: float, age_spots: float) -> float:
    """Mean number of spots at this age (0 before ONSET)."""
    return float(age_spots) * SPOTS_AT_OLDEST * _smoothstep(ONSET, FULL, float(age))


def greying_shift(age: float, greying: float) -> float:
    """The logit shift of the grey/white hair colours (groom.draw_params's colour pick)."""
    return float(greying) * GAIN * (2.0 * float(age) - 1.0)


def draw_ageing(rng: np.random.Generator, age: float, section) -> dict:
    """The identity's ageing record (JSON-ready): age, spot count, placement seed, greying
    shift and uniform. The seed and uniform come first: the count (a Poisson draw, whose use of
    the stream varies with its mean) then moves neither the spots' places nor the greying."""
    seed = int(rng.integers(2**63 - 1))
    u = float(rng.uniform())
    n = int(rng.poisson(expected_spots(age, section.age_spots)))
    return {"age": float(age), "spots": n, "spot_seed": seed, "greying_shift": greying_shift(age, section.greying),
            "greying_u": u}


def _grey_share(table: dict, shift: float) -> tuple[float, float, dict]:
    """(untilted grey share, tilted grey share, tilted weights of the grey colours)."""
    total = float(sum(table.values()))
    grey = {k: float(table.get(k, 0.0)) / total for k in GREYING_WEIGHTS}
    tilted = {k: g * np.exp(shift * GREYING_WEIGHTS[k]) for k, g in grey.items()}
    b = sum(grey.values())
    t = sum(tilted.values()) / (sum(tilted.values()) + (1.0 - b)) if b < 1.0 else 1.0
    return b, t, tilted


def aged_colour(colour: str, table: dict, record: dict) -> str:
    """The colour an identity of this age wears, given the one drawn from `table` (name -> weight).

    Over the population the grey share becomes the tilted one: older, a non-grey draw turns grey
    with probability (t - b) / (1 - b) (grey or white by their tilted weights); younger, a grey
    draw stays with probability t / b, else becomes one of the table's other colours by their
    weights. The record's greying uniform decides; other colours are never swapped."""
    shift, u = float(record.get("greying_shift", 0.0)), float(record.get("greying_u", 0.5))
    b, t, tilted = _grey_share(table, shift)
    if shift > 0 and colour not in GREYING_WEIGHTS and b < 1.0:
        p = (t - b) / (1.0 - b)
        if u < p and sum(tilted.values()) > 0:
            names = [k for k in tilted if tilted[k] > 0]
            w = np.cumsum([tilted[k] for k in names]) / sum(tilted[k] for k in names)
            return names[int(np.searchsorted(w, u / p, side="right").clip(0, len(names) - 1))]
    elif shift < 0 and colour in GREYING_WEIGHTS and b > 0:
        keep = t / b
        others = {k: float(v) for k, v in table.items() if k not in GREYING_WEIGHTS and v > 0}
        if u >= keep and others:
            names = list(others)
            w = np.cumsum([others[k] for k in names]) / sum(others.values())
            return names[int(np.searchsorted(w, (u - keep) / (1.0 - keep), side="right").clip(0, len(names) - 1))]
    return colour


def exposure_map(regions: dict) -> np.ndarray:
    """(R, 2R) in [0, 1]: where the sun reaches the face, minus lips, brows and beard."""
    any_region = next(iter(regions.values()))
    w = np.zeros(any_region.shape, np.float64)
    for name, k in EXPOSURE.items():
        if name in regions:
            w = np.maximum(w, k * regions[name])
    for name, k in (("lips", 1.0), ("brows", 1.0), ("beard", 0.7)):
        if name in regions:
            w *= 1.0 - k * regions[name]
    return np.clip(w, 0.0, 1.0)


def paint_age_spots(maps, atlas, record: dict):
    """A copy of `maps` (appearance.AppearanceMaps) with the record's spots in the albedo;
    `maps` itself when there are none. Deterministic for (record, atlas layout)."""
    n = int(record.get("spots", 0))
    if n <= 0:
        return maps
    rng = np.random.default_rng(record["spot_seed"])
    cov = np.asarray(atlas.coverage, bool)
    tmm = np.asarray(atlas.texel_mm, np.float64)  # (H, W, 2) mm per texel along u, v
    H, W = cov.shape
    expo = exposure_map(maps.regions)
    # Centres uniform over the skin's area, weighted by exposure: texel weight x texel area.
    weight = (expo * tmm[..., 0] * tmm[..., 1] * cov).ravel()
    if weight.sum() <= 0:
        return maps
    # Fixed draws per spot (centre, size, shape, strength, edge noise) whatever is painted.
    centres = rng.choice(weight.size, size=n, p=weight / weight.sum())
    radius_mm = np.exp(rng.uniform(*np.log(RADIUS_MM), size=n))
    aspect = rng.uniform(1.0, 1.6, size=n)
    angle = rng.uniform(0.0, np.pi, size=n)
    strength = rng.uniform(0.2, 0.6, size=n)
    phase = rng.uniform(0.0, 2 * np.pi, size=(n, 3))
    darkening = np.zeros((H, W), np.float64)
    for k in range(n):
        i, j = divmod(int(centres[k]), W)
        mu, mv = float(tmm[i, j, 0]), float(tmm[i, j, 1])
        reach = 1.3 * radius_mm[k]
        ri, rj = int(np.ceil(reach / max(mv, 1e-6))), int(np.ceil(reach / max(mu, 1e-6)))
        i0, i1, j0, j1 = i - ri, i + ri + 1, j - rj, j + rj + 1
        if i0 < 0 or j0 < 0 or i1 > H or j1 > W or not cov[i0:i1, j0:j1].all():
            continue  # would cross an island's edge (or the atlas'): half a spot at a seam
        dv = (np.arange(i0, i1) - i)[:, None] * mv  # mm
        du = (np.arange(j0, j1) - j)[None, :] * mu
        c, s = np.cos(angle[k]), np.sin(angle[k])
        a = (c * du + s * dv) / radius_mm[k]
        b = (-s * du + c * dv) / (radius_mm[k] / aspect[k])
        r = np.hypot(a, b)
        theta = np.arctan2(b, a)
        # An irregular border: the radius wobbles by a few low harmonics.
        edge = 1.0 + 0.12 * np.sin(2 * theta + phase[k, 0]) + 0.08 * np.sin(3 * theta + phase[k, 1]) \
            + 0.05 * np.sin(5 * theta + phase[k, 2])
        t = np.clip((edge - r) / 0.45, 0.0, 1.0)  # a soft rim: a macule, not a dot of paint
        spot = strength[k] * t * t * (3 - 2 * t)
        win = darkening[i0:i1, j0:j1]
        np.maximum(win, spot, out=win)
    if not darkening.any():
        return maps
    on = darkening > 0
    albedo = maps.albedo.copy()
    albedo[on] = np.clip(albedo[on].astype(np.float64) * TINT ** darkening[on][:, None], 1e-4, 0.999)
    return dataclasses.replace(maps, albedo=albedo)
