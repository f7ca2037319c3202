"""Capture modes of a sequence: how the camera(s) film the subject (`sequence.capture`).

  keyframes  today's sequences: the camera is keyframe 0's draw, or moves between keyframe draws
             when `sequence.vary` names "camera".
  handheld   a phone held at arm's length sweeping around a roughly still face, as in RigNeRF's
             captures: the orbit yaw sweeps `arc_deg` (eased at both ends), the pitch and the
             distance drift slowly, and hand shake (three sinusoids per axis at 0.8-4 Hz, in real
             seconds through the sampled frame rate) is scaled by 1 - smoothness.
  rig        `rig_cameras` synchronised cameras on a horizontal arc of `arc_deg` around the face,
             fixed for the sequence; frames are instant-major (frame f = instant f // V, camera
             f % V), so the V frames of an instant show the same expression and pose.

One draw per sequence (stage CAPTURE): frame rate, smoothness, arc and the shake's frequencies
and phases. Pure numpy on the camera parameter dicts of sampling.draw_camera.
"""

from __future__ import annotations

import math

import numpy as np

CAPTURE_MODES = ("keyframes", "handheld", "rig")
SHAKE_DEG = {"yaw": 2.0, "pitch": 2.0, "roll": 1.5}  # shake amplitudes at smoothness 0
SHAKE_DISTANCE = 0.03  # relative


def _u(rng, r) -> float:
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def draw_capture(sq, rng: np.random.Generator) -> dict:
    """The per-sequence capture draw (numbers only)."""
    cap = {"fps": _u(rng, sq.fps), "smoothness": _u(rng, sq.smoothness), "arc_deg": _u(rng, sq.arc_deg),
           "direction": 1.0 if rng.random() < 0.5 else -1.0,
           "pitch_amp_deg": float(rng.uniform(2.0, 6.0)), "pitch_cycles": float(rng.uniform(0.5, 1.5)),
           "pitch_phase": float(rng.uniform(0, 2 * math.pi)), "distance_amp": float(rng.uniform(0.0, 0.05)),
           "distance_phase": float(rng.uniform(0, 2 * math.pi))}
    for axis in ("yaw", "pitch", "roll", "distance"):
        cap[f"shake_{axis}"] = [(float(rng.uniform(0.8, 4.0)), float(rng.uniform(0, 2 * math.pi))) for _ in range(3)]
    return cap


def _shake(terms, time_s: float) -> float:
    # Three unit sinusoids: the sum's RMS is sqrt(3/2); scaled so the amplitude reads as "typical".
    return sum(math.sin(2 * math.pi * f * time_s + ph) for f, ph in terms) / math.sqrt(1.5)


def _ease(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return t * t * (3 - 2 * t)


def handheld_camera(base: dict, cap: dict, t: float, time_s: float) -> dict:
    """Camera parameters (sampling.draw_camera's keys) at normalised time t and time_s seconds."""
    a = 1.0 - cap["smoothness"]
    p = dict(base)
    p["yaw"] = base["yaw"] + cap["direction"] * cap["arc_deg"] * (_ease(t) - 0.5) \
        + a * SHAKE_DEG["yaw"] * _shake(cap["shake_yaw"], time_s)
    p["pitch"] = base["pitch"] + cap["pitch_amp_deg"] * math.sin(2 * math.pi * cap["pitch_cycles"] * t + cap["pitch_phase"]) \
        + a * SHAKE_DEG["pitch"] * _shake(cap["shake_pitch"], time_s)
    p["roll"] = base["roll"] + a * SHAKE_DEG["roll"] * _shake(cap["shake_roll"], time_s)
    p["distance"] = base["distance"] * (1.0 + cap["distance_amp"] * math.sin(2 * math.pi * t + cap["distance_phase"])
                                        + a * SHAKE_DISTANCE * _shake(cap["shake_distance"], time_s))
    return p


def rig_camera(base: dict, cap: dict, camera_index: int, cameras: int) -> dict:
    """Camera `camera_index` of a rig of `cameras` on an arc of arc_deg centred on keyframe 0's yaw."""
    p = dict(base)
    p["yaw"] = base["yaw"] + cap["arc_deg"] * (camera_index / (cameras - 1) - 0.5)
    return p
