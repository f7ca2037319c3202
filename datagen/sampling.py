"""Sample plan: SampleSpec i is a pure function of (manifest, i).

Every random draw comes from `numpy.random.SeedSequence(job_seed, spawn_key=(stage, key))`:
per-identity draws are keyed by the identity index, per-sample draws by the sample index, so a
sample is identical whether it is a worker's first or its thousandth, on one process or fifty.
Identities own contiguous blocks of samples (identity = i * count // samples), so a worker
computes an identity's mesh and maps once for a whole run of samples.

World frame = the face model's frame: centimetres, +Y up, the neutral face looks along +Z.
Cameras use the OpenCV convention (x right, y down, z forward); see CameraSpec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import capture as _capture
from . import performance as _performance
from .colour import blackbody_rgb
from .core import (CORE_EXPRESSIONS, EXPRESSION_NAMES, EXPRESSION_PRESETS, CameraSpec,  # noqa: F401
                   euler_yxz_deg)
from .backgrounds import draw_background
from .manifest import IRIS_FAMILIES, Manifest, list_hdr_maps

# Stage ids in the seed spawn keys: every random draw of datagen is keyed by one of these, in
# SeedSequence(job_seed, spawn_key=(stage, key, ...)). Never renumber: datasets record their seeds.
#   IDENTITY, APPEARANCE, EYES, SPLITS   keyed by identity index
#   EXPRESSION, POSE, CAMERA, LIGHTS     keyed by sample index (sequences: by keyframe, SEQUENCE_TAG)
#   RENDER                               the Monte Carlo seed of the beauty, by sample index
#   IRRADIANCE                           the subsurface pass's irradiance render, by sample index
#   PROJECTION                           basis seed, by projection key (identity/sequence/sample), variant
#   PROJECTION_NOISE                     the generator's noise maps, by projection key, variant
#   RENDER_CHUNK                         later chunks of a chunked render: SeedSequence(render seed,
#                                        spawn_key=(RENDER_CHUNK, chunk)); chunk 0 uses the render seed
#   HAIR                                 the identity's groom (datagen.groom), by identity index
STAGE_IDENTITY, STAGE_APPEARANCE, STAGE_EXPRESSION, STAGE_POSE, STAGE_CAMERA, STAGE_LIGHTS, STAGE_RENDER, STAGE_EYES, \
    STAGE_SPLITS, STAGE_PROJECTION, STAGE_PROJECTION_NOISE, STAGE_IRRADIANCE, STAGE_RENDER_CHUNK, STAGE_HAIR = range(14)
# PERFORMANCE: the facial performance of a sequence (datagen.performance), by sequence index
STAGE_PERFORMANCE = 28
# CAPTURE: a sequence's capture draw (datagen.capture: frame rate, smoothness, arc, shake), by sequence index
STAGE_CAPTURE = 29
# The camera's lens (distortion coefficients; depth of field): by sample index (sequences: per
# sequence, keyframe 0).
STAGE_LENS = 24
# The sensor and image pipeline (stages/sensor.py): exposure error, noise, white balance, JPEG.
STAGE_SENSOR = 25
# Calibration noise: the perturbed "estimated" copy of camera and expression (datagen.calibration).
STAGE_CALIBRATION = 26
# Lashes, brows and facial hair of an identity (datagen.groom.facial), by identity index and sub-draw.
STAGE_FACIAL_HAIR = 14
# The order in which the hair's strand-count level of detail drops an identity's strands
# (datagen.groom.lod_strand_count), by identity index: a permutation, so coarser jobs keep a subset.
STAGE_HAIR_LOD = 41
# The identity's upper body (datagen.body: shoulders, chest, neck length), by identity index.
STAGE_BODY = 20
# The identity's garment (neckline, fabric, palette, print), by identity index.
STAGE_GARMENT = 21
# The garment's kind and its kind's own draws (collar, buttons, hood, drawstrings, knit: datagen.body.garment_kinds),
# by identity index: a stream of its own, so the T-shirt draws of STAGE_GARMENT do not shift.
STAGE_GARMENT_EXTRA = 35
# The identity's accessories (glasses: whether, rim, size, colours, tint), by identity index.
STAGE_ACCESSORIES = 22
# The identity's face mask (whether, kind, colour, print, fabric grain), by identity index.
STAGE_FACE_MASK = 30
# The identity's earrings (whether, kind, metal, roughness, sizes), by identity index.
STAGE_EARRINGS = 32
# The identity's headwear (whether, kind, colour, sizes, knit/twill texture), by identity index.
STAGE_HEADWEAR = 34
# EYE_DETAIL: the iris pattern and sclera, by (identity index, EYE_LOOK); the pupil's jitter by
# (sample index, or SEQUENCE_TAG and sequence index, EYE_PUPIL); the eye pass's Monte Carlo seed by
# (sample index, EYE_RENDER).
STAGE_EYE_DETAIL = 18
EYE_LOOK, EYE_PUPIL, EYE_RENDER = 0, 1, 2
# SKIN_DETAIL: per-identity looks beyond the skin maps, by (identity index, MOUTH_LOOK): teeth
# shade, gums, tongue (datagen.mouth); by (identity index, MAKEUP): the makeup layers worn.
STAGE_SKIN_DETAIL = 19
MOUTH_LOOK, MAKEUP = 0, 1
# BACKGROUND: backplate, crop and set layout (datagen.backgrounds), by sample index (sequences: by
# sequence, keyframe 0, so every frame shares one background)
STAGE_BACKGROUND = 23
# Per-identity draws added later, keyed by identity index (new numbers, never in the tuple above):
#   IDENTITY_EXTRA    skin tone across the Fitzpatrick range (appearance.fitzpatrick_skin_tone)
STAGE_IDENTITY_EXTRA = 16
#   PROPORTIONS       the identity's proportions, structure axis and age (datagen.proportions)
STAGE_PROPORTIONS = 15
#   WRINKLES          the identity's expression-wrinkle templates and depth (datagen.wrinkles)
STAGE_WRINKLES = 27
#   IDENTITY_LOOK     eye size and canthal tilt, brow thickness and arch (datagen.identity_look)
STAGE_IDENTITY_LOOK = 36
#   TRANSLUCENCY      (by sample index) the thin-tissue term's directions and light samples
STAGE_TRANSLUCENCY = 37
#   SEX_COUPLING      (by identity index) where the scalp style's integer draw falls inside its
#                     cell, read only with identity.sex_coupling on (datagen.sex_coupling)
STAGE_SEX_COUPLING = 45
#   AGEING            by identity index: the age spots' count and placement seed (datagen.ageing)
STAGE_AGEING = 38
# Iris base colours (linear Rec.709 stroma albedo), drawn once per identity. An iris is darker
# than the skin around it (a brown one reflects ~5-15 % of red light); the first palette was about
# 1.6x brighter and read as glowing amber under a skin-metered exposure.
IRIS_PALETTE = {"dark_brown": (0.06, 0.03, 0.015), "brown": (0.15, 0.075, 0.035), "hazel": (0.20, 0.14, 0.06),
                "green": (0.12, 0.18, 0.085), "blue": (0.12, 0.19, 0.31), "grey": (0.21, 0.23, 0.25)}
assert tuple(sorted(IRIS_PALETTE)) == IRIS_FAMILIES
# How often each iris family goes with a skin tone (Fitzpatrick I-II, III-IV, V-VI; rounded from
# population surveys of eye colour): brown irises dominate worldwide, light ones are concentrated
# in light skin and almost absent in dark skin. A family outside `eyes.families` is never drawn;
# the others keep their relative weights.
IRIS_FREQUENCY = {
    "light": {"blue": 0.30, "grey": 0.08, "green": 0.12, "hazel": 0.17, "brown": 0.25, "dark_brown": 0.08},
    "intermediate": {"blue": 0.04, "grey": 0.02, "green": 0.07, "hazel": 0.20, "brown": 0.45, "dark_brown": 0.22},
    "dark": {"blue": 0.0, "grey": 0.0, "green": 0.01, "hazel": 0.04, "brown": 0.30, "dark_brown": 0.65},
}
assert all(abs(sum(f.values()) - 1) < 1e-9 and tuple(sorted(f)) == IRIS_FAMILIES for f in IRIS_FREQUENCY.values())
# Target the camera looks at, in model space: between the eyes and the mouth, inside the head.
FACE_CENTRE_CM = np.array([0.0, 0.5, 6.0])
# Between the two eyeballs' centres on the neutral ICT head (model space, cm).
EYES_MIDPOINT_CM = np.array([0.0, 3.6, 8.4])


def stage_rng(job_seed: int, stage: int, key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(job_seed, spawn_key=(stage, key)))


def stage_seed(job_seed: int, stage: int, key: int, *sub: int) -> int:
    """A 31-bit seed for libraries that take an int (Mitsuba's sampler, torch); `sub` keys
    extend the spawn key (e.g. the inpainting variant), none = the original two-part key."""
    return int(np.random.SeedSequence(job_seed, spawn_key=(stage, key, *sub)).generate_state(1)[0] & 0x7FFFFFFF)


def render_chunk_seed(render_seed: int, chunk: int) -> int:
    """The Monte Carlo seed of chunk `chunk` of one render (chunk 0: the render seed itself)."""
    return int(render_seed) if chunk == 0 else stage_seed(int(render_seed), STAGE_RENDER_CHUNK, chunk)


@dataclass(frozen=True)
class SampleSpec:
    """Everything that determines sample `index`: the renderer needs nothing else."""

    index: int
    identity_index: int
    identity: np.ndarray  # (n_identity_modes,) float32 on the first `modes`, see sample_identity
    expression: np.ndarray  # (57,) float32 in [0, 1]
    expression_preset: str  # preset name, or "random"
    head_euler_deg: tuple  # (yaw, pitch, roll), order Y-X-Z, see euler_yxz_deg
    head_rotation: np.ndarray  # (3, 3)
    head_translation: np.ndarray  # (3,) cm
    camera: CameraSpec
    lights: list  # plain dicts, see sample_lights
    appearance: dict  # AppearanceParams as a dict (per identity)
    seeds: dict = field(default_factory=dict)
    iris: str = "brown"  # IRIS_PALETTE key (per identity)
    pupil_mm: float | None = None  # pupil diameter (eyes.textured), from the light level
    makeup: dict | None = None  # makeup layers worn (per identity), when [makeup] allows any
    split: str = "all"  # identity-disjoint split (identity.splits)
    sequence: dict | None = None  # sequence jobs: index, frame, trajectory weight (sequence_position)
    background: dict | None = None  # datagen.backgrounds record; None: the default environment
    proportions: dict | None = None  # datagen.proportions draw (per identity), with identity.proportions
    look: dict | None = None  # datagen.identity_look draw (per identity), with identity.look
    ageing: dict | None = None  # datagen.ageing draw (per identity), with identity.ageing

    def record(self) -> dict:
        """JSON-ready parameters of this sample (what the shard index stores)."""
        return {
            "index": self.index,
            "identity_index": self.identity_index,
            "split": self.split,
            "identity": np.asarray(self.identity).tolist(),
            "expression": {n: float(w) for n, w in zip(EXPRESSION_NAMES, self.expression) if w != 0.0},
            "expression_preset": self.expression_preset,
            "head_pose": {"euler_order": "YXZ", "yaw_pitch_roll_deg": list(map(float, self.head_euler_deg)),
                          "rotation": np.asarray(self.head_rotation).tolist(),
                          "translation_cm": np.asarray(self.head_translation).tolist()},
            "camera": self.camera.to_dict(),
            "lights": self.lights,
            "appearance": self.appearance,
            "iris": {"name": self.iris, "rgb": list(IRIS_PALETTE[self.iris]),
                     **({"pupil_diameter_mm": self.pupil_mm} if self.pupil_mm is not None else {})},
            "seeds": self.seeds,
            **({"makeup": self.makeup} if self.makeup is not None else {}),
            **({"sequence": self.sequence} if self.sequence is not None else {}),
            **({"background": self.background} if self.background is not None else {}),
            **({"proportions": self.proportions} if self.proportions is not None else {}),
            **({"look": self.look} if self.look is not None else {}),
            **({"ageing": self.ageing} if self.ageing is not None else {}),
        }


def _u(rng, r):
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def identity_of(m: Manifest, index: int) -> int:
    if m.sequence.frames > 1:  # whole sequences per identity, balanced the same way
        return (index // m.sequence.frames) * m.identity.count // m.n_sequences
    # Balanced contiguous blocks (sizes differ by at most one): every identity gets a sample
    # whenever identity.count <= job.samples. (index // samples_per_identity left the last
    # identities without samples, e.g. 5 samples of 4 identities gave identities 0, 0, 1, 1, 2.)
    return index * m.identity.count // m.job.samples


def split_assignment(m: Manifest) -> tuple[str, ...]:
    return _split_assignment(m.job.seed, m.identity.count, tuple(m.identity.splits.items()))


@lru_cache(maxsize=8)
def _split_assignment(seed: int, n: int, splits: tuple) -> tuple[str, ...]:
    """Split name of every identity: a seeded permutation cut by the fractions (largest
    remainder rounding, each split at least one identity), so splits are identity-disjoint."""
    if not splits:
        return ("all",) * n
    names = [k for k, _ in splits]
    fr = np.array([v for _, v in splits]) * n
    counts = np.maximum(np.floor(fr).astype(int), 1)
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    order = np.argsort(-(fr - np.floor(fr)), kind="stable")
    k = 0
    while counts.sum() < n:
        counts[order[k % len(order)]] += 1
        k += 1
    perm = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STAGE_SPLITS, 0))).permutation(n)
    out = [""] * n
    start = 0
    for name, c in zip(names, counts):
        for ident in perm[start : start + c]:
            out[int(ident)] = name
        start += c
    return tuple(out)


def sample_identity(m: Manifest, identity_index: int, n_modes_total: int = 100) -> np.ndarray:
    rng = stage_rng(m.job.seed, STAGE_IDENTITY, identity_index)
    a = np.zeros(n_modes_total, dtype=np.float32)
    sigma = np.full(m.identity.modes, m.identity.spread)
    sigma[: m.identity.leading_modes] = m.identity.leading_spread
    a[: m.identity.modes] = np.clip(rng.standard_normal(m.identity.modes) * sigma,
                                    -m.identity.max_sigma, m.identity.max_sigma)
    return a


def sample_proportions(m: Manifest, identity_index: int) -> dict | None:
    """The identity's proportions draw (datagen.proportions), None when they are off."""
    if not m.identity.proportions.enabled:
        return None
    from .proportions import draw

    return draw(stage_rng(m.job.seed, STAGE_PROPORTIONS, identity_index), m.identity.proportions)


def sample_look(m: Manifest, identity_index: int) -> dict | None:
    """The identity's look draw (datagen.identity_look), None when it is off."""
    if not m.identity.look.enabled:
        return None
    from .identity_look import draw

    return draw(stage_rng(m.job.seed, STAGE_IDENTITY_LOOK, identity_index), m.identity.look,
                sample_sex_axis(m, identity_index), m.identity.sex_coupling)


def sample_ageing(m: Manifest, identity_index: int) -> dict | None:
    """The identity's ageing record (datagen.ageing) when identity.ageing is on and the
    proportions draw an age, else None (nothing is drawn)."""
    if not m.identity.ageing.enabled:
        return None
    p = sample_proportions(m, identity_index)
    if p is None:
        return None
    from .ageing import draw_ageing

    return draw_ageing(stage_rng(m.job.seed, STAGE_AGEING, identity_index), p["age"], m.identity.ageing)


def sample_sex_axis(m: Manifest, identity_index: int) -> float | None:
    """The identity's structure axis (datagen.proportions' sex_axis, masculine +) when
    identity.sex_coupling reads it, else None (no coupling: nothing is drawn)."""
    if not m.identity.sex_coupling:
        return None
    p = sample_proportions(m, identity_index)
    return None if p is None else float(p["sex_axis"])


def sample_appearance(m: Manifest, identity_index: int) -> dict:
    from .appearance import sample_appearance_params

    from .appearance import fitzpatrick_skin_tone

    rng = stage_rng(m.job.seed, STAGE_APPEARANCE, identity_index)
    params = sample_appearance_params(rng, m.appearance.ranges or None).to_dict()
    ranges = m.appearance.ranges or {}
    if "melanin" not in ranges:  # an explicit melanin (or eumelanin) range is kept as given
        tone = fitzpatrick_skin_tone(stage_rng(m.job.seed, STAGE_IDENTITY_EXTRA, identity_index))
        params.update({k: v for k, v in tone.items() if k not in ranges})
    return params


def sample_expression(m: Manifest, index: int) -> tuple[np.ndarray, str]:
    return _draw_expression(m, stage_rng(m.job.seed, STAGE_EXPRESSION, index))


def _draw_expression(m: Manifest, rng: np.random.Generator) -> tuple[np.ndarray, str]:
    ex = m.expression
    w = np.zeros(len(EXPRESSION_NAMES), dtype=np.float32)
    use_preset = bool(ex.presets) and rng.uniform() < ex.preset_probability
    preset = ex.presets[int(rng.integers(len(ex.presets)))] if ex.presets else "neutral"
    strength = _u(rng, ex.preset_strength)
    ranges = ex.ranges or {n: [0.0, ex.max_weight] for n in CORE_EXPRESSIONS}
    active = rng.uniform(size=len(ranges)) >= ex.sparsity
    values = [_u(rng, r) for r in ranges.values()]
    if use_preset:
        for name, val in EXPRESSION_PRESETS[preset].items():
            w[EXPRESSION_NAMES.index(name)] = val * strength
        return w, preset
    for (name, _), on, val in zip(ranges.items(), active, values):
        if on:
            w[EXPRESSION_NAMES.index(name)] = val
    if ex.coherent:  # a face that can be made (datagen.expression_rules); bounded shapes stay
        from .expression_rules import make_coherent

        w = make_coherent(w, fixed=tuple(ex.ranges or ()))
    return w, "random"


def look_at(position: np.ndarray, target: np.ndarray, roll_deg: float, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """world_from_camera for an OpenCV camera at `position` looking at `target`."""
    f = target - position
    f = f / np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    if np.linalg.norm(r) < 1e-8:  # looking straight up or down: pick another up
        r = np.cross(f, np.array([0.0, 0.0, 1.0]))
    r = r / np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    r, d = c * r + s * d, -s * r + c * d
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, d, f, position
    return m


def orbit_direction(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Unit vector from the target towards the camera: yaw about +Y, pitch up from the XZ plane."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([math.sin(y) * math.cos(p), math.sin(p), math.cos(y) * math.cos(p)])


def sample_camera(m: Manifest, index: int, target_world: np.ndarray) -> CameraSpec:
    rng = stage_rng(m.job.seed, STAGE_LENS, index)
    return build_camera(m, draw_camera(m, stage_rng(m.job.seed, STAGE_CAMERA, index)), target_world,
                        lens=draw_lens(m, rng), aperture=draw_aperture(m, rng), chromatic=draw_chromatic(m, rng),
                        motion=draw_motion(m, rng))


def draw_aperture(m: Manifest, rng: np.random.Generator) -> dict | None:
    """Thin-lens draws (camera.lens.f_stop, focus_offset_cm) after the distortion's, or None
    (a pinhole) when f_stop is empty."""
    L = m.camera.lens
    if not L.f_stop:
        return None
    return {"f_stop": _u(rng, L.f_stop), "focus_offset_cm": _u(rng, L.focus_offset_cm)}


def draw_motion(m: Manifest, rng: np.random.Generator) -> dict | None:
    """The head's rigid motion over the shutter (camera.motion_blur, after the chromatic draws),
    or None (no blur): always the same number of draws."""
    mb = m.camera.motion_blur
    if not mb.enabled:
        return None
    on = rng.uniform() < mb.probability
    shutter = _u(rng, mb.shutter_s)
    axes = rng.standard_normal((2, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    w, v = _u(rng, mb.angular_velocity_deg_s), _u(rng, mb.linear_velocity_cm_s)
    if not on:
        return None
    return {"subframes": mb.subframes, "shutter_s": shutter, "interval_s": [-shutter / 2, shutter / 2],
            "angular_velocity_deg_s": (axes[0] * w).tolist(), "linear_velocity_cm_s": (axes[1] * v).tolist(),
            "ground_truth_at": "shutter midpoint (t = 0)",
            "subframe_times_s": [((k + 0.5) / mb.subframes - 0.5) * shutter for k in range(mb.subframes)]}


def draw_chromatic(m: Manifest, rng: np.random.Generator) -> dict | None:
    """Lateral chromatic aberration (after the thin lens's draws), or None when both ranges are 0."""
    L = m.camera.lens
    if L.lateral_ca_red == [0.0, 0.0] and L.lateral_ca_blue == [0.0, 0.0]:
        return None
    return {"red_magnification": 1.0 + _u(rng, L.lateral_ca_red), "blue_magnification": 1.0 + _u(rng, L.lateral_ca_blue)}


def draw_lens(m: Manifest, rng: np.random.Generator) -> dict | None:
    """A lens-distortion record (datagen.lens) or None (a pinhole): camera.lens, always the same
    number of draws, in a fixed order."""
    L = m.camera.lens
    if L.model == "none":
        return None
    on = rng.uniform() < L.probability
    values = {k: _u(rng, getattr(L, k)) for k in ("k1", "k2", "k3", "k4", "p1", "p2")}
    if not on:
        return None
    from .lens import COEFFS

    return {"model": L.model, **{k: values[k] for k in COEFFS[L.model]}}


def draw_camera(m: Manifest, rng: np.random.Generator) -> dict:
    """The camera's free parameters (numbers only, so sequences can interpolate them)."""
    c = m.camera
    w = c.resolution[0]
    if c.focal_length_mm:
        fx = _u(rng, c.focal_length_mm) / 36.0 * w
    else:
        fx = (w / 2) / math.tan(math.radians(_u(rng, c.fov_deg)) / 2)
    dist = _u(rng, c.distance_cm)
    if c.framing > 0:  # move back until a 24 cm head spans at most `framing` of the width
        dist = max(dist, fx * 24.0 / (c.framing * w))
    yaw, pitch, roll = _u(rng, c.yaw_deg), _u(rng, c.pitch_deg), _u(rng, c.roll_deg)
    jitter = rng.uniform(-1, 1, size=2) * c.principal_point_jitter_px
    return {"fx": fx, "distance": dist, "yaw": yaw, "pitch": pitch, "roll": roll,
            "jitter_x": float(jitter[0]), "jitter_y": float(jitter[1])}


def build_camera(m: Manifest, p: dict, target_world: np.ndarray, lens: dict | None = None,
                 aperture: dict | None = None, chromatic: dict | None = None,
                 motion: dict | None = None) -> CameraSpec:
    w, h = m.camera.resolution
    dist = p["distance"]
    pos = target_world + dist * orbit_direction(p["yaw"], p["pitch"])
    return CameraSpec(width=w, height=h, fx=p["fx"], fy=p["fx"], cx=w / 2 + p["jitter_x"], cy=h / 2 + p["jitter_y"],
                      world_from_camera=look_at(pos, target_world, p["roll"]), near=max(0.1, dist * 0.05),
                      far=dist * 20 + 1000, lens=lens, aperture=None if aperture is None else thin_lens(
                          p["fx"], w, aperture["f_stop"], dist + aperture["focus_offset_cm"]), chromatic=chromatic,
                      motion=motion)


def thin_lens(fx: float, width: int, f_stop: float, focus_distance_cm: float) -> dict:
    """The thin-lens record of a camera: focal length from fx on a 36 mm wide sensor."""
    f_cm = fx * 3.6 / width
    return {"f_stop": float(f_stop), "focus_distance_cm": float(focus_distance_cm), "focal_length_cm": f_cm,
            "aperture_radius_cm": f_cm / (2.0 * f_stop)}


def rectangle_blocks_view(to_world: np.ndarray, width: float, height: float, eye: np.ndarray,
                          target: np.ndarray, margin: float = 15.0) -> bool:
    """Whether a light panel crosses the sight line from the camera to the face (grown by a head
    radius `margin`, cm): such a panel would hide the face behind its unlit back."""
    c, u, v, n = to_world[:3, 3], to_world[:3, 0], to_world[:3, 1], to_world[:3, 2]
    d = target - eye
    denom = float(n @ d)
    if abs(denom) < 1e-9:
        return False
    t = float(n @ (c - eye)) / denom
    if not 0.0 < t < 1.0:
        return False
    q = eye + t * d - c
    return abs(float(u @ q)) < width / 2 + margin and abs(float(v @ q)) < height / 2 + margin


MAX_LIGHT_PLACEMENT_TRIES = 32


def sample_lights(m: Manifest, index: int, target_world: np.ndarray, eye: np.ndarray | None = None) -> list[dict]:
    """Light records in world space. Colours are linear Rec.709 of luminance 1 times a scale.

    Area lights are redrawn (up to MAX_LIGHT_PLACEMENT_TRIES, from the same seeded stream) while
    they would stand between the camera at `eye` and the face."""
    return draw_lights(m, stage_rng(m.job.seed, STAGE_LIGHTS, index), target_world, eye)


def draw_lights(m: Manifest, rng: np.random.Generator, target_world: np.ndarray, eye: np.ndarray | None = None,
                like: list[dict] | None = None) -> list[dict]:
    """See sample_lights. `like`: a light list whose environment source and light counts this
    draw keeps (a sequence's later keyframes keep the first keyframe's rig)."""
    L = m.lights
    env = L.environment
    source = env.sources[int(rng.integers(len(env.sources)))]
    if like is not None:
        source = like[0]["source"]
    rec = {"type": "environment", "source": source, "radiance_scale": _u(rng, env.intensity),
           "rotation_deg": _u(rng, env.rotation_deg), "tint_rgb": blackbody_rgb(_u(rng, env.color_temperature_k)).tolist(),
           "sun_elevation_deg": _u(rng, [15.0, 70.0]), "sun_azimuth_deg": _u(rng, [-180.0, 180.0]),
           "sun_strength": _u(rng, [5.0, 40.0]), "texture": None}
    if source == "hdr":
        maps = list_hdr_maps(env.hdr_dir)
        rec["hdr_path"] = str(maps[int(rng.integers(len(maps)))]) if like is None else like[0]["hdr_path"]
        rec["tint_rgb"] = [1.0, 1.0, 1.0]
    lights = [rec]
    n_point = int(rng.integers(L.point.count[0], L.point.count[1] + 1))
    if like is not None:
        n_point = sum(l["type"] == "point" for l in like)
    for _ in range(n_point):
        d = orbit_direction(_u(rng, L.point.azimuth_deg), _u(rng, L.point.elevation_deg))
        col = blackbody_rgb(_u(rng, L.point.color_temperature_k)) * _u(rng, L.point.intensity)
        lights.append({"type": "point", "position": (target_world + d * _u(rng, L.point.distance_cm)).tolist(),
                       "intensity_rgb": col.tolist()})
    n_area = int(rng.integers(L.area.count[0], L.area.count[1] + 1))
    if like is not None:
        n_area = sum(l["type"] == "area" for l in like)
    for _ in range(n_area):
        for _try in range(MAX_LIGHT_PLACEMENT_TRIES):
            d = orbit_direction(_u(rng, L.area.azimuth_deg), _u(rng, L.area.elevation_deg))
            pos = target_world + d * _u(rng, L.area.distance_cm)
            size = _u(rng, L.area.size_cm)
            # A rectangle in its local XY plane emitting along +Z: the look-at frame (rigid,
            # right-handed) has +Z towards the target.
            to_world = look_at(pos, target_world, 0.0)
            if eye is None or not rectangle_blocks_view(to_world, size, size, eye, target_world):
                break
        col = blackbody_rgb(_u(rng, L.area.color_temperature_k)) * _u(rng, L.area.radiance)
        lights.append({"type": "area", "to_world": to_world.tolist(), "width": size, "height": size,
                       "radiance_rgb": col.tolist()})
    return lights


def plan_sample(m: Manifest, index: int) -> SampleSpec:
    if not 0 <= index < m.job.samples:
        raise IndexError(f"sample index {index} outside [0, {m.job.samples})")
    if m.sequence.frames > 1:
        return _plan_sequence_frame(m, index)
    ident = identity_of(m, index)
    expression, preset = sample_expression(m, index)
    euler, trans = _draw_head_pose(m, stage_rng(m.job.seed, STAGE_POSE, index))
    rot = euler_yxz_deg(*euler)
    target = rot @ FACE_CENTRE_CM + trans
    camera = sample_camera(m, index, target)
    lights = sample_lights(m, index, target, eye=camera.world_from_camera[:3, 3])
    background, lights = draw_background(m, stage_rng(m.job.seed, STAGE_BACKGROUND, index), camera, lights)
    return _spec(m, index, ident, expression, preset, euler, trans, camera, lights, background=background)


def _spec(m: Manifest, index, ident, expression, preset, euler, trans, camera, lights, sequence=None,
          background=None) -> SampleSpec:
    seeds = {"job": m.job.seed, "render": stage_seed(m.job.seed, STAGE_RENDER, index),
             "irradiance": stage_seed(m.job.seed, STAGE_IRRADIANCE, index),
             "spawn_key_convention": "SeedSequence(job_seed, spawn_key=(stage, identity_or_sample_index))"}
    if m.eyes.extra_spp > 0:
        seeds["eyes"] = stage_seed(m.job.seed, STAGE_EYE_DETAIL, index, EYE_RENDER)
    if sequence is not None:
        seeds["sequence_spawn_key_convention"] = \
            f"SeedSequence(job_seed, spawn_key=(stage, {SEQUENCE_TAG}, sequence_index, keyframe))"
    return SampleSpec(
        index=index, identity_index=ident, identity=sample_identity(m, ident), expression=expression,
        expression_preset=preset, head_euler_deg=tuple(euler), head_rotation=euler_yxz_deg(*euler),
        head_translation=np.asarray(trans), camera=camera, lights=lights,
        appearance=sample_appearance(m, ident), seeds=seeds, iris=sample_iris(m, ident),
        split=split_assignment(m)[ident], sequence=sequence, background=background,
        pupil_mm=sample_pupil(m, index, lights, euler, trans, sequence), makeup=sample_makeup(m, ident),
        proportions=sample_proportions(m, ident), look=sample_look(m, ident), ageing=sample_ageing(m, ident),
    )


def _draw_head_pose(m: Manifest, rng: np.random.Generator) -> tuple[tuple, np.ndarray]:
    hp = m.head_pose
    euler = (_u(rng, hp.yaw_deg), _u(rng, hp.pitch_deg), _u(rng, hp.roll_deg))
    trans = rng.uniform(hp.translation_cm[0], hp.translation_cm[1], size=3)
    return euler, trans


# ------------------------------------------------------------------------------------ sequences
# Keyframe draws use 4-element spawn keys (stage, SEQUENCE_TAG, sequence, keyframe): never equal
# to a per-sample key (stage, index), so sequence and independent jobs never share a stream.
SEQUENCE_TAG = 0x5E0


def sequence_of(m: Manifest, index: int) -> int:
    return index // m.sequence.frames


def sequence_position(m: Manifest, index: int) -> dict:
    """Where frame `index` sits on its sequence's trajectory: keyframe segment j and the eased
    weight a of keyframe j + 1 (smoothstep: the motion slows into and out of every keyframe)."""
    sq = m.sequence
    f = index % sq.frames
    # A rig films every instant with all its cameras: time runs over instants, not frames.
    V = sq.rig_cameras if sq.capture == "rig" else 1
    steps, step = sq.frames // V, f // V
    t = step / (steps - 1) if steps > 1 else 0.0
    u = t * (sq.keyframes - 1)
    j = min(int(u), sq.keyframes - 2)
    a = u - j
    pos = {"index": sequence_of(m, index), "frame": f, "frames": sq.frames, "t": t, "keyframe": j,
           "weight": float(a * a * (3 - 2 * a)), "vary": list(sq.vary), "joint": sq.joint}
    if _filmed(m):  # only the capture modes add keys: keyframe sequences keep their records
        fps = sequence_capture(m, pos["index"])["fps"]
        pos.update({"capture": sq.capture, "fps": fps, "time_s": step / fps, "duration_s": steps / fps,
                    "instant": step, "camera_index": f % V, "rig_cameras": V})
    return pos


def _filmed(m: Manifest) -> bool:
    return m.sequence.capture != "keyframes" or m.sequence.performance


def sequence_capture(m: Manifest, sequence: int) -> dict:
    """The capture draw of a sequence (datagen.capture.draw_capture), stage CAPTURE."""
    return _capture.draw_capture(m.sequence, _keyframe_rng(m, STAGE_CAPTURE, sequence, 0))


def sequence_performance(m: Manifest, sequence: int) -> "_performance.Performance":
    """The facial performance of a sequence (datagen.performance), stage PERFORMANCE."""
    cap = sequence_capture(m, sequence)
    V = m.sequence.rig_cameras if m.sequence.capture == "rig" else 1
    return _performance.make_performance(_keyframe_rng(m, STAGE_PERFORMANCE, sequence, 0),
                                         (m.sequence.frames // V) / cap["fps"], m.sequence.talk_fraction)


def _keyframe_rng(m: Manifest, stage: int, sequence: int, keyframe: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(m.job.seed, spawn_key=(stage, SEQUENCE_TAG, sequence, keyframe)))


def _lerp(a, b, w):
    return (1.0 - w) * np.asarray(a, np.float64) + w * np.asarray(b, np.float64)


def _lerp_angle_deg(a: float, b: float, w: float) -> float:
    """Blend along the shorter arc (350 -> 10 passes through 0, not 180)."""
    return float(a + w * ((b - a + 180.0) % 360.0 - 180.0))


def _lerp_lights(a: list[dict], b: list[dict], w: float, target: np.ndarray) -> list[dict]:
    """Interpolate two light rigs of the same shape: numbers blend, names come from `a`; a
    panel keeps facing the target from its blended position."""
    out = []
    for la, lb in zip(a, b):
        l = dict(la)
        if la["type"] == "environment":
            for k in ("radiance_scale", "sun_elevation_deg", "sun_strength"):
                l[k] = float(_lerp(la[k], lb[k], w))
            for k in ("rotation_deg", "sun_azimuth_deg"):
                l[k] = _lerp_angle_deg(la[k], lb[k], w)
            l["tint_rgb"] = _lerp(la["tint_rgb"], lb["tint_rgb"], w).tolist()
        elif la["type"] == "point":
            l["position"] = _lerp(la["position"], lb["position"], w).tolist()
            l["intensity_rgb"] = _lerp(la["intensity_rgb"], lb["intensity_rgb"], w).tolist()
        else:
            pos = _lerp(np.asarray(la["to_world"])[:3, 3], np.asarray(lb["to_world"])[:3, 3], w)
            l["to_world"] = look_at(pos, target, 0.0).tolist()
            for k in ("width", "height"):
                l[k] = float(_lerp(la[k], lb[k], w))
            l["radiance_rgb"] = _lerp(la["radiance_rgb"], lb["radiance_rgb"], w).tolist()
        out.append(l)
    return out


def _plan_sequence_frame(m: Manifest, index: int) -> SampleSpec:
    """Frame of a sequence: what `sequence.vary` names blends between two keyframe draws, the
    rest is keyframe 0's draw. The camera and the lights are placed around the head's keyframe-0
    position, so a head that moves does not drag a fixed camera with it."""
    pos = sequence_position(m, index)
    s, j, w, vary = pos["index"], pos["keyframe"], pos["weight"], set(m.sequence.vary)
    ident = identity_of(m, index)
    keys = (j, j + 1)

    def draw(stage, name, fn):
        if name not in vary:
            return fn(_keyframe_rng(m, stage, s, 0)), None
        return fn(_keyframe_rng(m, stage, s, keys[0])), fn(_keyframe_rng(m, stage, s, keys[1]))

    (e0, p0), e1 = draw(STAGE_EXPRESSION, "expression", lambda r: _draw_expression(m, r))
    expression = e0 if e1 is None else _lerp(e0, e1[0], w).astype(np.float32)
    preset = p0 if e1 is None or e1[1] == p0 else f"{p0} -> {e1[1]}"
    ref_euler, ref_trans = _draw_head_pose(m, _keyframe_rng(m, STAGE_POSE, s, 0))
    (h0, t0), h1 = draw(STAGE_POSE, "head_pose", lambda r: _draw_head_pose(m, r))
    euler, trans = (h0, t0) if h1 is None else (tuple(_lerp(h0, h1[0], w).tolist()), _lerp(t0, h1[1], w))
    target = euler_yxz_deg(*ref_euler) @ FACE_CENTRE_CM + ref_trans
    def keyframe_camera(k):
        return build_camera(m, draw_camera(m, _keyframe_rng(m, STAGE_CAMERA, s, k if "camera" in vary else 0)), target)

    c0, c1 = draw(STAGE_CAMERA, "camera", lambda r: draw_camera(m, r))
    lens_rng = _keyframe_rng(m, STAGE_LENS, s, 0)  # one lens per sequence
    optics = {"lens": draw_lens(m, lens_rng), "aperture": draw_aperture(m, lens_rng),
              "chromatic": draw_chromatic(m, lens_rng), "motion": draw_motion(m, lens_rng)}
    camera = build_camera(m, c0 if c1 is None else {k: float(_lerp(c0[k], c1[k], w)) for k in c0}, target, **optics)
    # Each keyframe's panels are placed clear of that keyframe's camera; later keyframes keep the
    # first one's environment source and light counts, so the rigs can blend.
    first = draw_lights(m, _keyframe_rng(m, STAGE_LIGHTS, s, 0), target, eye=keyframe_camera(0).world_from_camera[:3, 3])
    if "lights" not in vary:
        lights = first
    else:
        def rig(k):
            if k == 0:
                return first
            return draw_lights(m, _keyframe_rng(m, STAGE_LIGHTS, s, k), target,
                               eye=keyframe_camera(k).world_from_camera[:3, 3], like=first)
        lights = _lerp_lights(rig(keys[0]), rig(keys[1]), w, target)
    # The background is drawn from keyframe 0 before a capture mode moves the camera: one per sequence.
    background, lights = draw_background(m, _keyframe_rng(m, STAGE_BACKGROUND, s, 0), camera, lights)
    if _filmed(m):
        expression, preset, euler, camera = _filmed_frame(m, pos, expression, preset, euler, camera, target, optics)
    return _spec(m, index, ident, expression, preset, euler, trans, camera, lights, sequence=pos, background=background)


def _filmed_frame(m: Manifest, pos: dict, expression, preset, euler, camera, target, optics: dict):
    """Capture modes and the performance override what the keyframes gave (datagen.capture,
    datagen.performance); the lights stay keyframe 0's rig. A capture camera keeps the
    sequence's optics (lens, thin lens focused at its own distance, chromatic aberration, blur)."""
    sq, s = m.sequence, pos["index"]
    if sq.performance:
        perf = sequence_performance(m, s)
        expression = _performance.expression_at(perf, pos["time_s"])
        preset = "performance"
        euler = tuple((np.asarray(euler, np.float64) + _performance.head_sway_at(perf, pos["time_s"])).tolist())
        pos["performance"] = perf.record()
    if sq.capture != "keyframes":
        cap = sequence_capture(m, s)
        base = draw_camera(m, _keyframe_rng(m, STAGE_CAMERA, s, 0))
        if sq.capture == "handheld":
            p = _capture.handheld_camera(base, cap, pos["t"], pos["time_s"])
        else:
            p = _capture.rig_camera(base, cap, pos["camera_index"], pos["rig_cameras"])
        camera = build_camera(m, p, target, **optics)
        pos["smoothness"], pos["arc_deg"] = cap["smoothness"], cap["arc_deg"]
    return expression, preset, euler, camera


def sample_pupil(m: Manifest, index: int, lights: list, euler, trans, sequence=None) -> float | None:
    """Pupil diameter (mm) from the light reaching the eyes; the jitter is one draw per sample
    (per sequence in a sequence job, so a pupil changes only with the light)."""
    if not m.eyes.textured:
        return None
    from .eyes import pupil_diameter_mm

    key = (SEQUENCE_TAG, sequence["index"]) if sequence is not None else (index,)
    rng = np.random.default_rng(np.random.SeedSequence(m.job.seed, spawn_key=(STAGE_EYE_DETAIL, *key, EYE_PUPIL)))
    eyes_world = euler_yxz_deg(*euler) @ EYES_MIDPOINT_CM + np.asarray(trans, np.float64)
    e = m.eyes
    return pupil_diameter_mm(lights, eyes_world, rng, e.luminance_scale, e.pupil_jitter, *e.pupil_diameter_mm)


def sample_makeup(m: Manifest, identity_index: int) -> dict | None:
    if not m.makeup.enabled:
        return None
    from .makeup import draw_makeup

    rng = np.random.default_rng(np.random.SeedSequence(m.job.seed, spawn_key=(STAGE_SKIN_DETAIL, identity_index, MAKEUP)))
    return draw_makeup(rng, m.makeup, sample_sex_axis(m, identity_index), m.identity.sex_coupling)


def skin_tone_group(melanin: float) -> str:
    """IRIS_FREQUENCY's group of an epidermal melanin fraction: the Fitzpatrick bands of
    appearance.FITZPATRICK_MELANIN (I-II light, III-IV intermediate, V-VI dark)."""
    from .appearance import FITZPATRICK_MELANIN

    if melanin < FITZPATRICK_MELANIN[2][0]:
        return "light"
    return "intermediate" if melanin < FITZPATRICK_MELANIN[4][0] else "dark"


def sample_iris(m: Manifest, identity_index: int) -> str:
    """The identity's iris family: one uniform draw through IRIS_FREQUENCY's weights for its skin
    tone, over the allowed families (uniform over them if all their weights are 0)."""
    names = [n for n in sorted(IRIS_PALETTE) if n in m.eyes.families]
    freq = IRIS_FREQUENCY[skin_tone_group(sample_appearance(m, identity_index)["melanin"])]
    w = np.array([freq[n] for n in names], np.float64)
    w = w / w.sum() if w.sum() > 0 else np.full(len(names), 1.0 / len(names))
    u = stage_rng(m.job.seed, STAGE_EYES, identity_index).random()
    return names[min(int(np.searchsorted(np.cumsum(w), u, side="right")), len(names) - 1)]


def shard_ranges(m: Manifest) -> list[range]:
    n, s = m.job.samples, m.job.shard_size
    return [range(k, min(k + s, n)) for k in range(0, n, s)]
