"""A procedural facial performance: what a person's face does while being filmed, as ICT weights.

No speech or motion-capture data ships with datagen, so this is a hand-built stochastic model
from published ranges, not a learned one. One `Performance` is drawn per sequence (stage
PERFORMANCE) as a list of timed events over the sequence's duration; `expression_at(t)` and
`head_sway_at(t)` evaluate it at any time t in seconds, so the frames of a video (and the V
cameras of a rig at one instant) read one continuous performance.

  blinks      spontaneous blinking: inter-blink intervals log-normal, median BLINK_MEDIAN_S (about
              17 blinks a minute at rest, faster while talking); a blink lasts 0.2-0.4 s, the lid
              closing in the first third and reopening more slowly; 20 % are incomplete (peak
              0.55-0.9).
  gaze        fixations and saccades: fixation durations log-normal (median 0.35 s, clipped to
              0.1-2 s); targets near the camera (yaw ~ N(0, 8°), pitch ~ N(0, 5°), clipped to ±25°);
              a saccade takes the main-sequence time 21 ms + 2.2 ms/°, eased. Gaze angles drive
              eyeLook{In,Out,Up,Down}_{L,R} (EYE_LOOK_RANGE_DEG = weight 1).
  speech      talking bursts (log-normal, median 2 s) between pauses (median 2 s (1 - f) / f, so a
              fraction f = talk_fraction of the time is speech); inside a burst
              syllables at 3.5-5.5 per second, each one of six viseme-like mouth shapes (VISEMES:
              open, spread, rounded, half-open round, bilabial closure, labiodental) with a
              random amplitude, blended by overlapping raised-cosine windows (coarticulation).
              No phonetics: the mouth moves like speech in rhythm and shape, not in content.
  episodes    expression episodes (smile, surprise, frown, pucker) as a Poisson process of rate
              EPISODE_RATE_HZ, each with an attack (0.3-0.8 s), hold (0.5-3 s) and release
              (0.5-1.5 s) envelope and an amplitude 0.3-1.
  head sway   the subject keeps roughly still: yaw/pitch/roll wander by two slow sinusoids each
              (0.05-0.4 Hz, amplitudes up to 1.5°/1°/0.7°).

Weights add and are clipped to [0, 1]; a blink overrides the eye-closing weights it exceeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core import EXPRESSION_NAMES, EXPRESSION_PRESETS

BLINK_MEDIAN_S = 3.5
EYE_LOOK_RANGE_DEG = 30.0
EPISODE_RATE_HZ = 1.0 / 6.0
EPISODE_PRESETS = ("smile", "smile", "surprise", "frown", "pucker")  # smiles twice as often

# Viseme-like mouth shapes (ICT weights at amplitude 1).
VISEMES: dict[str, dict[str, float]] = {
    "open": {"jawOpen": 0.45, "mouthLowerDown_L": 0.25, "mouthLowerDown_R": 0.25},
    "spread": {"jawOpen": 0.15, "mouthStretch_L": 0.35, "mouthStretch_R": 0.35, "mouthSmile_L": 0.1, "mouthSmile_R": 0.1},
    "rounded": {"jawOpen": 0.1, "mouthPucker": 0.6, "mouthFunnel": 0.35},
    "half_round": {"jawOpen": 0.3, "mouthFunnel": 0.4},
    "bilabial": {"mouthPress_L": 0.45, "mouthPress_R": 0.45, "mouthRollLower": 0.15, "mouthRollUpper": 0.1},
    "labiodental": {"jawOpen": 0.05, "mouthRollLower": 0.45, "mouthUpperUp_L": 0.2, "mouthUpperUp_R": 0.2},
}
_IDX = {n: i for i, n in enumerate(EXPRESSION_NAMES)}


def _vec(weights: dict[str, float]) -> np.ndarray:
    v = np.zeros(len(EXPRESSION_NAMES))
    for k, w in weights.items():
        v[_IDX[k]] = w
    return v


_VISEME_VECS = {k: _vec(v) for k, v in VISEMES.items()}
_VISEME_NAMES = tuple(VISEMES)


@dataclass(frozen=True)
class Performance:
    duration_s: float
    blinks: tuple  # (start_s, duration_s, peak)
    fixations: tuple  # (start_s, yaw_deg, pitch_deg, saccade_s): the saccade into it begins at start_s
    syllables: tuple  # (centre_s, half_width_s, viseme, amplitude)
    episodes: tuple  # (start_s, attack_s, hold_s, release_s, preset, amplitude)
    sway: tuple  # per axis (yaw, pitch, roll): ((amp_deg, freq_hz, phase), (amp, freq, phase))

    def record(self) -> dict:
        """Counts for the sample record (the events themselves are re-derivable from the seed)."""
        return {"model": "datagen.performance (procedural: blinks, fixations/saccades, viseme-like "
                         "speech, expression episodes, head sway)", "duration_s": self.duration_s,
                "blinks": len(self.blinks), "fixations": len(self.fixations),
                "syllables": len(self.syllables), "episodes": len(self.episodes)}


def make_performance(rng: np.random.Generator, duration_s: float, talk_fraction: float = 0.5) -> Performance:
    T = float(duration_s) + 1.0  # a little past the end so the last frame sits inside events
    blinks, t = [], float(rng.uniform(0.0, 2.0))
    while t < T:
        dur = float(rng.uniform(0.2, 0.4))
        peak = 1.0 if rng.random() > 0.2 else float(rng.uniform(0.55, 0.9))
        blinks.append((t, dur, peak))
        t += dur + float(np.clip(rng.lognormal(math.log(BLINK_MEDIAN_S), 0.6), 0.6, 12.0))
    fix, t, yaw, pitch = [], 0.0, float(rng.normal(0, 4)), float(rng.normal(0, 3))
    fix.append((0.0, yaw, pitch, 0.0))
    while t < T:
        t += float(np.clip(rng.lognormal(math.log(0.35), 0.5), 0.1, 2.0))
        ny, npitch = float(np.clip(rng.normal(0, 8), -25, 25)), float(np.clip(rng.normal(0, 5), -25, 25))
        amp = math.hypot(ny - yaw, npitch - pitch)
        sac = (21.0 + 2.2 * amp) / 1000.0
        fix.append((t, ny, npitch, sac))
        yaw, pitch = ny, npitch
        t += sac
    syl, t = [], 0.0
    talking = rng.random() < talk_fraction
    while t < T:
        median = 2.0 if talking else 2.0 * (1.0 - talk_fraction) / max(talk_fraction, 1e-3)
        seg = float(rng.lognormal(math.log(max(median, 1e-3)), 0.5))
        if talking:
            s = t + float(rng.uniform(0.0, 0.1))
            while s < min(t + seg, T):
                gap = 1.0 / float(rng.uniform(3.5, 5.5))
                syl.append((s, 1.2 * gap, _VISEME_NAMES[int(rng.integers(len(_VISEME_NAMES)))],
                            float(rng.uniform(0.5, 1.0))))
                s += gap
        t += seg
        talking = not talking if 0.0 < talk_fraction < 1.0 else talking
    eps, t = [], float(rng.exponential(1.0 / EPISODE_RATE_HZ)) * 0.5
    while t < T:
        eps.append((t, float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.5, 1.5)),
                    EPISODE_PRESETS[int(rng.integers(len(EPISODE_PRESETS)))], float(rng.uniform(0.3, 1.0))))
        t += float(rng.exponential(1.0 / EPISODE_RATE_HZ)) + eps[-1][1] + eps[-1][2]
    sway = tuple(tuple((float(rng.uniform(0.3, 1.0)) * a, float(rng.uniform(0.05, 0.4)), float(rng.uniform(0, 2 * math.pi)))
                       for _ in range(2)) for a in (1.5 / 2, 1.0 / 2, 0.7 / 2))
    return Performance(float(duration_s), tuple(blinks), tuple(fix), tuple(syl), tuple(eps), sway)


def _smooth(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


def blink_at(p: Performance, t: float) -> float:
    w = 0.0
    for start, dur, peak in p.blinks:
        u = (t - start) / dur
        if 0.0 <= u <= 1.0:  # fast close (first third), slower reopening
            w = max(w, peak * (_smooth(u / 0.33) if u < 0.33 else 1.0 - _smooth((u - 0.33) / 0.67)))
    return w


def gaze_at(p: Performance, t: float) -> tuple[float, float]:
    """(yaw, pitch) of the gaze in degrees, relative to the head (+yaw: the subject's left, +pitch: down)."""
    prev = p.fixations[0]
    for f in p.fixations[1:]:
        if f[0] > t:
            break
        if t < f[0] + f[3]:  # inside the saccade into f
            a = _smooth((t - f[0]) / f[3])
            return prev[1] + a * (f[1] - prev[1]), prev[2] + a * (f[2] - prev[2])
        prev = f
    return prev[1], prev[2]


def _episode_envelope(e, t: float) -> float:
    start, att, hold, rel, _, amp = e
    u = t - start
    if u < 0 or u > att + hold + rel:
        return 0.0
    if u < att:
        return amp * _smooth(u / att)
    if u < att + hold:
        return amp
    return amp * (1.0 - _smooth((u - att - hold) / rel))


def expression_at(p: Performance, t: float) -> np.ndarray:
    """(57,) ICT expression weights at time t (seconds)."""
    w = np.zeros(len(EXPRESSION_NAMES))
    for e in p.episodes:
        a = _episode_envelope(e, t)
        if a > 0:
            w += a * _vec(EXPRESSION_PRESETS[e[4]])
    for centre, half, vis, amp in p.syllables:
        u = abs(t - centre) / half
        if u < 1.0:
            w += amp * 0.5 * (1 + math.cos(math.pi * u)) * _VISEME_VECS[vis]
    yaw, pitch = gaze_at(p, t)
    gy, gp = yaw / EYE_LOOK_RANGE_DEG, pitch / EYE_LOOK_RANGE_DEG
    if gy > 0:  # looking to the subject's left: the left eye turns out, the right eye in
        w[_IDX["eyeLookOut_L"]] += gy
        w[_IDX["eyeLookIn_R"]] += gy
    else:
        w[_IDX["eyeLookIn_L"]] -= gy
        w[_IDX["eyeLookOut_R"]] -= gy
    for side in ("L", "R"):
        w[_IDX[f"eyeLookDown_{side}" if gp > 0 else f"eyeLookUp_{side}"]] += abs(gp)
    b = blink_at(p, t)
    for side in ("L", "R"):
        i = _IDX[f"eyeBlink_{side}"]
        w[i] = max(w[i], b)
    return np.clip(w, 0.0, 1.0).astype(np.float32)


def head_sway_at(p: Performance, t: float) -> np.ndarray:
    """(yaw, pitch, roll) offsets in degrees added to the sequence's head pose."""
    return np.array([sum(a * math.sin(2 * math.pi * f * t + ph) for a, f, ph in axis) for axis in p.sway])
