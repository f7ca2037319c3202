"""ICT expression shapes -> Apple ARKit blendshape names (by name; no retargeting).

The ICT-FaceKit expression set was built after ARKit's 52 coefficients, so most shapes map one to
one: `<name>_L` -> `<name>Left`, `<name>_R` -> `<name>Right`, unsuffixed names are kept. ARKit
has one `browInnerUp` and one `cheekPuff` where ICT has a left and a right shape: the ARKit value
is their mean. ICT has no `tongueOut` (ARKit's value is 0) and four shapes ARKit lacks
(`PupilDilate_L/R`, `cheekRaiser_L/R`): they are kept under their ICT names in the ICT arrays only.
The side suffix is ICT's (the subject's own left); the mapping keeps it as is.
"""

from __future__ import annotations

import numpy as np

from ..core import EXPRESSION_NAMES

ARKIT_NAMES = (
    "eyeBlinkLeft eyeLookDownLeft eyeLookInLeft eyeLookOutLeft eyeLookUpLeft eyeSquintLeft eyeWideLeft "
    "eyeBlinkRight eyeLookDownRight eyeLookInRight eyeLookOutRight eyeLookUpRight eyeSquintRight eyeWideRight "
    "jawForward jawLeft jawRight jawOpen mouthClose mouthFunnel mouthPucker mouthLeft mouthRight "
    "mouthSmileLeft mouthSmileRight mouthFrownLeft mouthFrownRight mouthDimpleLeft mouthDimpleRight "
    "mouthStretchLeft mouthStretchRight mouthRollLower mouthRollUpper mouthShrugLower mouthShrugUpper "
    "mouthPressLeft mouthPressRight mouthLowerDownLeft mouthLowerDownRight mouthUpperUpLeft mouthUpperUpRight "
    "browDownLeft browDownRight browInnerUp browOuterUpLeft browOuterUpRight cheekPuff cheekSquintLeft "
    "cheekSquintRight noseSneerLeft noseSneerRight tongueOut"
).split()
assert len(ARKIT_NAMES) == 52

NOT_IN_ARKIT = ("PupilDilate_L", "PupilDilate_R", "cheekRaiser_L", "cheekRaiser_R")


def _arkit_name(ict: str) -> str:
    if ict.endswith("_L"):
        return ict[:-2] + "Left"
    if ict.endswith("_R"):
        return ict[:-2] + "Right"
    return ict


def ict_to_arkit_mapping() -> dict[str, str | None]:
    """ICT shape name -> ARKit name (None: no ARKit counterpart). Two ICT shapes may share one."""
    out = {}
    for n in EXPRESSION_NAMES:
        if n in NOT_IN_ARKIT:
            out[n] = None
        elif n in ("browInnerUp_L", "browInnerUp_R"):
            out[n] = "browInnerUp"
        elif n in ("cheekPuff_L", "cheekPuff_R"):
            out[n] = "cheekPuff"
        else:
            out[n] = _arkit_name(n)
    return out


def arkit_matrix() -> np.ndarray:
    """(52, 57) A with arkit = A @ ict: 1 for a one-to-one shape, 1/2 for the averaged pairs."""
    mapping = ict_to_arkit_mapping()
    A = np.zeros((len(ARKIT_NAMES), len(EXPRESSION_NAMES)))
    for j, n in enumerate(EXPRESSION_NAMES):
        target = mapping[n]
        if target is not None:
            A[ARKIT_NAMES.index(target), j] = 1.0
    sums = A.sum(axis=1, keepdims=True)
    return np.divide(A, sums, out=np.zeros_like(A), where=sums > 0)


def ict_to_arkit(ict_weights: np.ndarray) -> np.ndarray:
    """(..., 57) ICT weights -> (..., 52) ARKit weights (ARKIT_NAMES order)."""
    return np.asarray(ict_weights, np.float64) @ arkit_matrix().T
