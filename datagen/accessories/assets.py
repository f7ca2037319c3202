"""One identity's accessories: the draws (STAGE_ACCESSORIES, by identity index) and geometry.

    make_accessories(m, identity_index, mesh, topology) -> Accessories     once per identity
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..facemodel import PART_ID
from ..sampling import STAGE_ACCESSORIES, stage_rng
from .glasses import Glasses, GlassesParams, fit_glasses

# Frame colours (linear): black, tortoiseshell brown, gunmetal, gold-ish, clear-ish grey.
FRAME_COLOURS = ((0.015, 0.015, 0.015), (0.10, 0.04, 0.015), (0.12, 0.12, 0.13), (0.45, 0.33, 0.12),
                 (0.35, 0.35, 0.37))
SUN_TINTS = ((0.08, 0.08, 0.08), (0.12, 0.09, 0.05), (0.06, 0.09, 0.07))


@dataclass(frozen=True)
class Accessories:
    glasses: Glasses | None

    def record(self) -> dict:
        return {"glasses": self.glasses.params.to_dict() if self.glasses is not None else None}


def _u(rng, r) -> float:
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def sample_glasses(section, seed: int, identity_index: int) -> GlassesParams | None:
    rng = stage_rng(seed, STAGE_ACCESSORIES, identity_index)
    wears = rng.uniform() < section.glasses_probability
    sun = bool(rng.uniform() < section.sunglasses_probability)
    rim = section.rim_shapes[int(rng.integers(len(section.rim_shapes)))]
    colour = FRAME_COLOURS[int(rng.integers(len(FRAME_COLOURS)))]
    tint = SUN_TINTS[int(rng.integers(len(SUN_TINTS)))] if sun else tuple(rng.uniform(0.9, 0.97, 3).tolist())
    p = GlassesParams(rim=rim, lens_width_cm=_u(rng, section.lens_width_cm),
                      lens_height_cm=_u(rng, section.lens_height_cm),
                      frame_radius_cm=_u(rng, section.frame_radius_cm), frame_rgb=colour,
                      frame_roughness=_u(rng, [0.15, 0.5]), sunglasses=sun, tint_rgb=tuple(tint))
    return p if wears else None


def make_accessories(m, identity_index: int, mesh: np.ndarray, topology) -> Accessories:
    params = sample_glasses(m.accessories, m.job.seed, identity_index)
    if params is None:
        return Accessories(glasses=None)
    head = np.unique(topology.triangles[np.isin(topology.tri_part, [PART_ID["face"], PART_ID["head_neck"]])])
    return Accessories(glasses=fit_glasses(params, mesh, topology.landmarks68, head))
