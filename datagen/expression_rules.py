"""Rules that keep a random mix of ICT (ARKit-named) expression shapes a face can make.

`sampling` draws a random expression as independent weights per shape. Independent weights make
combinations no face makes, and the ICT shapes, being linear offsets, then push the mesh through
itself: both eyes of one person looking outwards at once, a smile and a frown on the same mouth
corner, `mouthClose` (a corrective shape meant to close the lips while the jaw is open) on a closed
jaw, which drives the lips through the teeth into a dark hole. `make_coherent` maps a draw to the
nearest face that can be made:

* gaze is conjugate: one horizontal and one vertical gaze for both eyes (the left eye's net draw,
  out − in and up − down), so the eyes never diverge or cross;
* antagonists on one side cancel to their net: smile/frown, brow down/up, eye wide/squint and
  wide/blink, jaw and mouth left/right, pucker/stretch, press/lower-down;
* `mouthClose` never exceeds `jawOpen`; sideways jaw and mouth shapes stay below CAPS;
* the mouth's shapes share a budget (MOUTH_BUDGET, the largest sum a preset uses, rounded up):
  over it, they are scaled down together.

Shapes the user bounded explicitly (`expression.ranges`) are left as drawn: a rule that involves one
is skipped.
"""

from __future__ import annotations

import numpy as np

from .core import EXPRESSION_NAMES

_I = {n: i for i, n in enumerate(EXPRESSION_NAMES)}

# (a, b): antagonists; both active cancel to their net difference.
ANTAGONISTS = tuple(
    pair for side in ("L", "R") for pair in (
        (f"mouthSmile_{side}", f"mouthFrown_{side}"),
        (f"browDown_{side}", f"browInnerUp_{side}"),
        (f"browDown_{side}", f"browOuterUp_{side}"),
        (f"eyeWide_{side}", f"eyeSquint_{side}"),
        (f"eyeWide_{side}", f"eyeBlink_{side}"),
        (f"mouthPress_{side}", f"mouthLowerDown_{side}"),
    )) + (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("mouthPucker", "mouthStretch_L"),
          ("mouthPucker", "mouthStretch_R"), ("mouthFunnel", "mouthPress_L"), ("mouthFunnel", "mouthPress_R"))
GAZE = ("eyeLookIn_L", "eyeLookOut_L", "eyeLookUp_L", "eyeLookDown_L",
        "eyeLookIn_R", "eyeLookOut_R", "eyeLookUp_R", "eyeLookDown_R")
MOUTH = tuple(n for n in EXPRESSION_NAMES if n.startswith("mouth"))
MOUTH_BUDGET = 2.0
# Sideways jaw and mouth shapes read as a dislocated jaw well before 1: a person's lateral jaw
# excursion is ~1 cm at most and rarely used in expression (looked at on ICT renders).
CAPS = {"jawLeft": 0.3, "jawRight": 0.3, "jawForward": 0.4, "mouthLeft": 0.4, "mouthRight": 0.4}


def make_coherent(w: np.ndarray, fixed=()) -> np.ndarray:
    """A copy of the expression weights `w` (len(EXPRESSION_NAMES),) under the module's rules;
    shapes named in `fixed` keep their weight and the rules that involve them are skipped."""
    out = np.asarray(w, np.float32).copy()
    fixed = set(fixed)

    def free(*names):
        return not (fixed & set(names))

    if free(*GAZE):
        h = out[_I["eyeLookOut_L"]] - out[_I["eyeLookIn_L"]]  # + : looking to the subject's left
        v = out[_I["eyeLookUp_L"]] - out[_I["eyeLookDown_L"]]
        out[[_I["eyeLookOut_L"], _I["eyeLookIn_R"]]] = max(h, 0.0)
        out[[_I["eyeLookIn_L"], _I["eyeLookOut_R"]]] = max(-h, 0.0)
        out[[_I["eyeLookUp_L"], _I["eyeLookUp_R"]]] = max(v, 0.0)
        out[[_I["eyeLookDown_L"], _I["eyeLookDown_R"]]] = max(-v, 0.0)
    for a, b in ANTAGONISTS:
        if free(a, b):
            d = out[_I[a]] - out[_I[b]]
            out[_I[a]], out[_I[b]] = max(d, 0.0), max(-d, 0.0)
    for name, cap in CAPS.items():
        if free(name):
            out[_I[name]] = min(out[_I[name]], cap)
    if free("mouthClose", "jawOpen"):
        out[_I["mouthClose"]] = min(out[_I["mouthClose"]], out[_I["jawOpen"]])
    mouth = [_I[n] for n in MOUTH if n not in fixed]
    total = float(out[mouth].sum())
    if total > MOUTH_BUDGET:
        out[mouth] *= MOUTH_BUDGET / total
    return out
