"""Job manifest: schema, loading (TOML or JSON, one schema), validation with field paths.

Every section is a frozen dataclass. `parse_manifest(dict)` walks the dict against the
dataclasses, rejecting unknown keys and bad values with a `ManifestError` that names the
field path, the value and what is allowed. Defaults live on the dataclasses, so a manifest
only states what it changes; `Manifest.to_dict()` gives the fully resolved manifest "as run".
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .capture import CAPTURE_MODES
from .core import EXPRESSION_NAMES, EXPRESSION_PRESETS
from . import lens as lens_model  # pure numpy: the distortion models and their fold check
from .errors import ManifestError
from .facemodel import NARROW_FACE_VERTICES, PART_NAMES, REALTIME_SHELLS
from .groom import facial_names as hair_facial  # names only (pure data)
from . import makeup  # shade names (numpy only)
from .groom import families as hair_families  # names only (pure data)
from .accessories import names as accessory_names  # names only (pure data)
from .body import names as body_names  # names only (pure data)
from .samplers import SAMPLERS, sampler_sample_count  # pure rules: parsing never starts Mitsuba

ALL_PASSES = (
    "beauty",  # linear HDR render (RGB)
    "alpha",  # coverage of the rendered head (any part)
    "skin_mask",  # the pixels the composite keeps from the render
    "segmentation",  # per-part label (part id, 0 background)
    "depth",  # camera-space Z, cm
    "normal",  # world-space shading normal
    "uv",  # texture coordinates (UDIM u)
    "albedo",  # diffuse albedo, linear Rec.709
    "triangle_id",  # global triangle index, -1 background
    "barycentric",  # barycentric coordinates (b1, b2) of the visible point
    "mesh_triangle_id",  # triangle of a body/garment/glasses/set USD mesh, -1 elsewhere
    "position",  # world-space position, cm
    "canonical_position",  # position on the generic neutral head (dense correspondence)
    "part_masks",  # per-part visible and amodal masks ("visible.<part>", "amodal.<part>")
    "hair_orientation",  # projected strand angle at the pixel centre and its confidence
)
DENSE_LANDMARK_SETS = ("none", "face", "narrow_face", "skin")
# Landmark sets written beside the vertex landmarks68 (datagen.landmarks).
LANDMARK_SETS = ("landmarks68_300w",)
RENDERABLE_PARTS = tuple(p for p in PART_NAMES if p not in REALTIME_SHELLS)


def _range(lo, hi, min, max):
    """A [lo, hi] range field with physical bounds [min, max] on both ends."""
    return field(default_factory=lambda: [lo, hi], metadata={"kind": "range", "min": min, "max": max})


def _meta(**kw):
    return kw


@dataclass(frozen=True)
class JobSection:
    seed: int = field(default=0, metadata=_meta(min=0, max=2**63 - 1))
    samples: int = field(default=8, metadata=_meta(min=1, max=10**12))
    shard_size: int = field(default=4, metadata=_meta(min=1, max=100_000))
    output: str = ""
    name: str = "datagen-job"


@dataclass(frozen=True)
class FaceModelSection:
    path: str = ""  # empty: the default search (see facemodel.locate_face_model)


@dataclass(frozen=True)
class ProportionsSection:
    """Per-identity proportions beyond the ICT modes (datagen.proportions): face width and
    length, eye spacing and height, nose, mouth, lips, chin, jaw, cheekbones, brow ridge and
    forehead, each a smooth landmark-anchored deformation of the neutral shape. Each lever is
    N(0, 1) clipped to +-max_sigma, times `spread`; `structure` scales its loading on a shared
    sex-correlated axis (0: independent levers); `age_sag` scales the soft-tissue sag of an age
    drawn uniformly. The bounds and the field's own check (datagen.proportions: Jacobian < 0.5,
    the teeth clear of the lips, else the draw is halved) are the plausibility check: at spread
    1 about one draw in 12 is halved, at 1.5 about half of them."""

    enabled: bool = True
    spread: float = field(default=1.0, metadata=_meta(min=0.0, max=2.0))
    max_sigma: float = field(default=2.5, metadata=_meta(min=0.5, max=3.0))
    structure: float = field(default=1.0, metadata=_meta(min=0.0, max=1.0))
    age_sag: float = field(default=1.0, metadata=_meta(min=0.0, max=1.5))


@dataclass(frozen=True)
class AgeingSection:
    """What the proportions' age (identity.proportions) shows beyond sag and wrinkle depth
    (datagen.ageing): `age_spots` scales the count of sun spots on the face (x 40 expected at the
    oldest, none below age 0.35; 0 = none); `greying` how strongly the age tilts the hair colour
    draw towards grey and white (0 = independent of age). Needs identity.proportions on (without
    it there is no age and nothing is drawn)."""

    enabled: bool = False
    age_spots: float = field(default=1.0, metadata=_meta(min=0.0, max=3.0))
    greying: float = field(default=1.0, metadata=_meta(min=0.0, max=2.0))


@dataclass(frozen=True)
class LookSection:
    """Per-identity look levers a face recogniser reads (datagen.identity_look): eye size and
    canthal tilt (a similarity of each eye assembly inside the proportions' rigid eye blend, so
    they need identity.proportions on), brow thickness and arch (the strand brows, hair.brows).
    Each lever is N(0, 1) clipped to +-max_sigma, times its sigma here (0: the lever is off).
    The bounds keep the extremes inside adult variation: +-20 % eye size at 2.5 sigma of the
    largest sigma, +-15 deg of tilt, brows 0.37x-2.7x as thick (their strands capped at the
    scene's hair.brows slots), arches +-0.75 cm."""

    enabled: bool = False
    eye_size: float = field(default=0.04, metadata=_meta(min=0.0, max=0.08))
    canthal_tilt_deg: float = field(default=2.5, metadata=_meta(min=0.0, max=6.0))
    brow_thickness: float = field(default=0.25, metadata=_meta(min=0.0, max=0.4))
    brow_arch_cm: float = field(default=0.12, metadata=_meta(min=0.0, max=0.3))
    max_sigma: float = field(default=2.5, metadata=_meta(min=0.5, max=2.5))


@dataclass(frozen=True)
class IdentitySection:
    count: int = field(default=2, metadata=_meta(min=1, max=10**9))
    modes: int = field(default=100, metadata=_meta(min=0, max=100))
    # Shape coefficients ~ N(0, sigma^2) per mode: sigma = leading_spread on the first
    # `leading_modes` modes (face length, width, jaw, brow ridge: what tells people apart),
    # spread on the rest; each coefficient clipped to +-max_sigma. The bounds are the
    # plausibility check: a wide spread on the fine modes opens the nostrils into black holes
    # at 2 sigma; 2.2 sigma on the leading ones pinched some jaws and moved lip colour onto the
    # chin (1.5, the default, did not), and past 3 sigma (4 on one mode) they leave the space
    # of human faces.
    spread: float = field(default=1.0, metadata=_meta(min=0.0, max=3.0))
    leading_modes: int = field(default=10, metadata=_meta(min=0, max=100))
    leading_spread: float = field(default=1.5, metadata=_meta(min=0.0, max=3.0))
    max_sigma: float = field(default=3.5, metadata=_meta(min=0.5, max=4.0))
    # Identity-disjoint splits, e.g. {train = 0.8, val = 0.1, test = 0.1}; empty: one split "all".
    splits: dict = field(default_factory=dict, metadata=_meta(kind="splits"))
    proportions: ProportionsSection = field(default_factory=ProportionsSection)
    look: LookSection = field(default_factory=LookSection)
    ageing: AgeingSection = field(default_factory=AgeingSection)
    # How strongly the identity's hair, brows and makeup follow its proportions' sex-correlated
    # structure axis (datagen.sex_coupling): 0 = independent draws, 1 = strongly coupled (beards
    # and short hair mostly on the masculine side; nothing forbidden). Needs identity.proportions.
    sex_coupling: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))


@dataclass(frozen=True)
class ExpressionSection:
    # Probability that a blendshape is inactive (weight exactly 0) in a random expression.
    sparsity: float = field(default=0.85, metadata=_meta(min=0.0, max=1.0))
    # Named blendshape -> [lo, hi] within [0, 1]; empty: every shape in [0, max_weight].
    ranges: dict = field(default_factory=dict, metadata=_meta(kind="shape_ranges"))
    max_weight: float = field(default=0.8, metadata=_meta(min=0.0, max=1.0))
    presets: list = field(default_factory=lambda: ["neutral", "smile", "jaw_open", "surprise", "blink"],
                          metadata=_meta(kind="presets"))
    preset_probability: float = field(default=0.4, metadata=_meta(min=0.0, max=1.0))
    preset_strength: list = _range(0.5, 1.0, 0.0, 1.0)
    # Random expressions obey datagen.expression_rules (conjugate gaze, antagonists cancel,
    # mouthClose <= jawOpen, a mouth budget); false: independent weights, as drawn.
    coherent: bool = True


@dataclass(frozen=True)
class HeadPoseSection:
    # Head rotation about its own centre; translation (cm, each axis) within a head's size.
    yaw_deg: list = _range(-15.0, 15.0, -180.0, 180.0)
    pitch_deg: list = _range(-10.0, 10.0, -90.0, 90.0)
    roll_deg: list = _range(-5.0, 5.0, -180.0, 180.0)
    translation_cm: list = _range(-1.0, 1.0, -30.0, 30.0)


@dataclass(frozen=True)
class LensSection:
    """Lens distortion rendered by the camera's own rays (datagen.lens): OpenCV's Brown-Conrady
    model (k1, k2, p1, p2, k3) or its Kannala-Brandt fisheye (k1-k4). Each coefficient is drawn
    uniformly from its range per sample (per sequence in sequence jobs); "none" = a pinhole."""

    model: str = field(default="none", metadata=_meta(choices=lens_model.MODELS))
    # Fraction of samples that get a distorted lens (the rest are pinholes).
    probability: float = field(default=1.0, metadata=_meta(min=0.0, max=1.0))
    k1: list = _range(0.0, 0.0, -10.0, 10.0)
    k2: list = _range(0.0, 0.0, -10.0, 10.0)
    k3: list = _range(0.0, 0.0, -10.0, 10.0)
    k4: list = _range(0.0, 0.0, -10.0, 10.0)  # fisheye only
    p1: list = _range(0.0, 0.0, -1.0, 1.0)  # Brown-Conrady only (tangential)
    p2: list = _range(0.0, 0.0, -1.0, 1.0)
    # Thin-lens depth of field: f-number drawn uniformly from f_stop (empty: a pinhole, all in
    # focus), focus distance = the camera's distance to the face centre + focus_offset_cm. The
    # lens's focal length is the camera's (36 mm wide sensor).
    f_stop: list = field(default_factory=list, metadata=_meta(kind="range_or_empty", min=0.5, max=128.0))
    focus_offset_cm: list = _range(-3.0, 3.0, -1000.0, 1000.0)
    # Lateral chromatic aberration: the red and blue images are magnified by 1 + these (drawn
    # uniformly) about the principal point against the green one (landmarks and ground truth are
    # green's). Each of a pixel's samples traces one colour channel (stratified: needs spp >= 3).
    lateral_ca_red: list = _range(0.0, 0.0, -0.05, 0.05)
    lateral_ca_blue: list = _range(0.0, 0.0, -0.05, 0.05)


@dataclass(frozen=True)
class MotionBlurSection:
    """Motion blur from the head's rigid motion during the shutter (Mitsuba 3 has no animated
    shapes): `subframes` renders at instants spread over the shutter interval, render.spp / subframes
    samples each, averaged. Ground truth is at the shutter's midpoint. Drawn per sample."""

    enabled: bool = False
    probability: float = field(default=1.0, metadata=_meta(min=0.0, max=1.0))
    subframes: int = field(default=4, metadata=_meta(min=2, max=64))  # the budget: BVH rebuilds per sample
    shutter_s: list = _range(1 / 250, 1 / 30, 1e-5, 1.0)
    # Speeds, each about / along a uniformly random direction.
    angular_velocity_deg_s: list = _range(0.0, 60.0, 0.0, 3600.0)
    linear_velocity_cm_s: list = _range(0.0, 20.0, 0.0, 1000.0)


@dataclass(frozen=True)
class CameraSection:
    resolution: list = field(default_factory=lambda: [256, 256], metadata=_meta(kind="resolution"))
    # Horizontal field of view; a non-empty focal_length_mm (36 mm wide sensor) replaces it.
    fov_deg: list = field(default_factory=lambda: [18.0, 24.0], metadata=_meta(kind="range", min=1.0, max=150.0))
    focal_length_mm: list = field(default_factory=list, metadata=_meta(kind="range_or_empty", min=1.0, max=2000.0))
    distance_cm: list = field(default_factory=lambda: [55.0, 75.0], metadata=_meta(kind="range", min=1.0, max=10000.0))
    yaw_deg: list = _range(-30.0, 30.0, -180.0, 180.0)
    pitch_deg: list = _range(-15.0, 15.0, -89.0, 89.0)  # the look-at up vector degenerates at +-90
    roll_deg: list = _range(-3.0, 3.0, -180.0, 180.0)
    principal_point_jitter_px: float = field(default=0.0, metadata=_meta(min=0.0, max=10000.0))
    # Keep the face in frame: the distance is raised if needed so the head fits (fraction of width).
    framing: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    lens: LensSection = field(default_factory=LensSection)
    motion_blur: MotionBlurSection = field(default_factory=MotionBlurSection)


@dataclass(frozen=True)
class EnvironmentSection:
    # "sky": procedural sky/ground gradient with a sun; "studio": soft uniform with a top light;
    # "hdr": one of the user's maps in hdr_dir.
    sources: list = field(default_factory=lambda: ["sky", "studio"], metadata=_meta(kind="env_sources"))
    hdr_dir: str = ""
    intensity: list = field(default_factory=lambda: [0.6, 1.5], metadata=_meta(kind="range", min=0.0, max=1e12))
    rotation_deg: list = _range(0.0, 360.0, -360.0, 720.0)
    color_temperature_k: list = field(default_factory=lambda: [5000.0, 7500.0],
                                      metadata=_meta(kind="range", min=1000.0, max=40000.0))
    resolution: list = field(default_factory=lambda: [128, 64], metadata=_meta(kind="resolution"))


@dataclass(frozen=True)
class PointLightSection:
    count: list = field(default_factory=lambda: [0, 1], metadata=_meta(kind="int_range", min=0, max=8))
    intensity: list = field(default_factory=lambda: [500.0, 3000.0], metadata=_meta(kind="range", min=0.0, max=1e15))
    color_temperature_k: list = field(default_factory=lambda: [2700.0, 6500.0],
                                      metadata=_meta(kind="range", min=1000.0, max=40000.0))
    distance_cm: list = field(default_factory=lambda: [60.0, 120.0], metadata=_meta(kind="range", min=1.0, max=1e5))
    elevation_deg: list = _range(-10.0, 60.0, -90.0, 90.0)
    azimuth_deg: list = _range(-120.0, 120.0, -360.0, 360.0)


@dataclass(frozen=True)
class AreaLightSection:
    count: list = field(default_factory=lambda: [1, 1], metadata=_meta(kind="int_range", min=0, max=8))
    radiance: list = field(default_factory=lambda: [1.0, 4.0], metadata=_meta(kind="range", min=0.0, max=1e15))
    size_cm: list = field(default_factory=lambda: [30.0, 80.0], metadata=_meta(kind="range", min=0.1, max=1e4))
    color_temperature_k: list = field(default_factory=lambda: [4500.0, 6500.0],
                                      metadata=_meta(kind="range", min=1000.0, max=40000.0))
    distance_cm: list = field(default_factory=lambda: [80.0, 150.0], metadata=_meta(kind="range", min=1.0, max=1e5))
    elevation_deg: list = _range(0.0, 50.0, -89.0, 89.0)  # an area light faces the head (look-at)
    azimuth_deg: list = _range(-90.0, 90.0, -360.0, 360.0)


@dataclass(frozen=True)
class LightsSection:
    environment: EnvironmentSection = field(default_factory=EnvironmentSection)
    point: PointLightSection = field(default_factory=PointLightSection)
    area: AreaLightSection = field(default_factory=AreaLightSection)


@dataclass(frozen=True)
class WrinklesSection:
    """Expression wrinkles (datagen/wrinkles.py): per identity, crease templates in the skin atlas
    (forehead, glabella, crow's feet, nasolabial folds, bunny lines), blended per sample into the
    normal map by the blendshape weights that drive them. `strength`: the identity's depth scale,
    drawn uniformly (1 = the reference depths, a few tenths of a mm); `age_depth`: how much the
    proportions' age (identity.proportions) deepens them: x (1 - age_depth/2 + age_depth * age);
    `resting`: static lines of age, the activation an older identity's creases keep at rest
    (wrinkles.RESTING_SHARE per kind at age 1, from age wrinkles.RESTING_ONSET), 0 = none."""

    enabled: bool = False
    strength: list = _range(0.6, 1.0, 0.0, 2.0)
    age_depth: float = field(default=0.6, metadata=_meta(min=0.0, max=1.0))
    resting: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))


@dataclass(frozen=True)
class AppearanceSection:
    # Overrides of AppearanceParams ranges: name -> [lo, hi]; e.g. melanin = [0.02, 0.45].
    ranges: dict = field(default_factory=dict, metadata=_meta(kind="float_ranges"))
    texture_resolution: int = field(default=512, metadata=_meta(choices=(128, 256, 512, 1024, 2048)))
    wrinkles: WrinklesSection = field(default_factory=WrinklesSection)


@dataclass(frozen=True)
class RenderSection:
    spp: int = field(default=16, metadata=_meta(min=1, max=65536))
    max_depth: int = field(default=4, metadata=_meta(min=1, max=64))
    sampler: str = field(default="multijitter", metadata=_meta(choices=SAMPLERS))
    passes: list = field(default_factory=lambda: list(ALL_PASSES), metadata=_meta(kind="passes"))
    parts: list = field(default_factory=lambda: ["face", "head_neck", "mouth_socket", "eye_socket"],
                        metadata=_meta(kind="parts"))
    # Vertex ranges (inclusive) whose skin the composite keeps: default the narrow face area.
    keep_region: list = field(default_factory=lambda: [list(NARROW_FACE_VERTICES)], metadata=_meta(kind="vertex_ranges"))
    subsurface: bool = True
    # Scale of the diffusion profile (1.0 = the published skin profile, in mm).
    subsurface_scale: float = field(default=1.0, metadata=_meta(min=0.0, max=100.0))
    # Light through thin tissue (ears, nostrils, eyelids lit from behind; render/translucency.py):
    # skin pixels whose tissue behind them is thin get the transmitted direct light. `scale`
    # multiplies it (1 = the diffusion transmittance of published skin coefficients);
    # `samples`: (direction into the tissue, light sample) pairs per thin pixel.
    translucency: bool = False
    translucency_scale: float = field(default=1.0, metadata=_meta(min=0.0, max=100.0))
    translucency_samples: int = field(default=16, metadata=_meta(min=1, max=4096))
    denoise: bool = False
    # The denoiser's albedo/normal guides averaged over this n x n grid of sub-pixel positions
    # (render/passes.denoise_guides): strands thinner than a pixel then guide it by their coverage.
    # 1: the pixel-centre ground-truth passes, which turn sub-pixel strands into specks.
    denoise_guide_grid: int = field(default=4, metadata=_meta(min=1, max=16))
    # n x n sub-pixel positions of the `alpha` pass on the pixels within 1 px of a strand (hair,
    # brows, lashes, beard) or of a silhouette/part edge (render/passes.coverage_alpha); every
    # other pixel keeps the 4 x 4 grid. 8: 64 positions. 4 or less: the 4 x 4 grid everywhere.
    alpha_edge_grid: int = field(default=8, metadata=_meta(min=1, max=32))
    # Bit-identical renders whatever the thread or worker count (box filter, no film splatting).
    deterministic: bool = True
    device: str = field(default="auto", metadata=_meta(choices=("auto", "cpu", "cuda")))
    # Dense landmarks exported per sample (2D, 3D, visibility): a named vertex set or ranges.
    dense_landmarks: str = field(default="none", metadata=_meta(choices=DENSE_LANDMARK_SETS))
    # 68-point sets besides the vertex `landmarks68` (always written): "landmarks68_300w" = the
    # iBUG 300-W semantics (jaw on the occluding contour, brows on their centre line, lids and
    # inner lips on the visible margin of the eye / mouth opening).
    landmark_sets: list = field(default_factory=lambda: ["landmarks68_300w"], metadata=_meta(kind="landmark_sets"))


@dataclass(frozen=True)
class ProjectionSection:
    """Neural completion (seeded-basis projection into a StyleGAN2 S-space, then composite).

    `generator` empty means the bundled prior (datagen/assets/prior/prior64.safetensors: 64x64,
    trained by `datagen prior train` on datagen's own ICT renders; it has never seen hair or
    real backgrounds). For photoreal completion name an official StyleGAN2-ADA FFHQ pickle."""

    enabled: bool = False
    generator: str = ""
    # What the generator is: "photoreal" (a face generator trained on photographs, e.g. an
    # official FFHQ pickle) or "prior" (softer than the render: datagen's bundled prior and any
    # generator `datagen prior train` made). "auto": datagen-trained weights are "prior",
    # anything else "photoreal".
    generator_kind: str = field(default="auto", metadata=_meta(choices=("auto", "photoreal", "prior")))
    # What the composite keeps from the render: "rendered" = every pixel the renderer draws
    # (only what it does not draw is completed: with today's renderer, which draws the
    # environment behind the head, nothing, and the stage is skipped), "skin" = the kept skin
    # region only (render.keep_region; the paper's mode: the generator paints everything else).
    # "auto": "skin" with a photoreal generator, "rendered" with a prior, so a generator that is
    # worse than the render never paints over it.
    keep: str = field(default="auto", metadata=_meta(choices=("auto", "rendered", "skin")))
    vgg16: str = ""  # VGG16 weights for the perceptual energy; empty: masked L1 + SSIM fallback
    basis_size: int = field(default=64, metadata=_meta(min=1, max=4096))
    psi: float = field(default=0.7, metadata=_meta(min=0.0, max=1.0))
    segments_per_layer: int = field(default=64, metadata=_meta(min=1, max=4096))
    # How segments are cut (§3.2): "style_vector" = each style vector (one per affine) is split
    # into segments_per_layer pieces, as the paper states; "w_index" = the style vectors fed by
    # one w index are split together (fewer segments: C = 1088 instead of 1600 at 1024²).
    grouping: str = field(default="style_vector", metadata=_meta(choices=("style_vector", "w_index")))
    iterations: int = field(default=200, metadata=_meta(min=0, max=100_000))
    lr: float = field(default=0.1, metadata=_meta(min=1e-6, max=100.0))
    # Step-size schedule over each solve's step budget (issue 20): "constant" = lr throughout;
    # "cosine" = linear warm-up over lr_warmup steps, then cosine from lr down to lr * lr_final
    # at the last step; "step" = lr, then lr * lr_final for the last third. Adam's betas.
    lr_schedule: str = field(default="constant", metadata=_meta(choices=("constant", "cosine", "step")))
    lr_warmup: int = field(default=0, metadata=_meta(min=0, max=100_000))
    lr_final: float = field(default=0.01, metadata=_meta(min=0.0, max=1.0))
    adam_beta1: float = field(default=0.9, metadata=_meta(min=0.0, max=0.9999))
    adam_beta2: float = field(default=0.999, metadata=_meta(min=0.0, max=0.99999))
    adam_eps: float = field(default=1e-8, metadata=_meta(min=1e-12, max=1.0))
    # Where the solve starts: "basis_mean" (zero logits, the basis centroid) or "encoder" (the
    # prediction of the generator's encoder, `datagen prior encoder train`; `encoder` names the
    # file, empty = the one cached for the generator's fingerprint; missing -> error).
    initialiser: str = field(default="basis_mean", metadata=_meta(choices=("basis_mean", "encoder")))
    encoder: str = ""
    # Early stop per window: relative improvement of the best energy below early_stop_tol over
    # early_stop_patience steps (0 = off). bf16: autocast of the generator's passes.
    early_stop_tol: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    early_stop_patience: int = field(default=20, metadata=_meta(min=1, max=100_000))
    bf16: bool = False
    # All samples of one identity share a basis seed (consistent eyes and hair across its images).
    identity_consistent: bool = True
    max_skin_fit: float = field(default=0.08, metadata=_meta(min=0.0, max=1.0))
    max_seam: float = field(default=0.10, metadata=_meta(min=0.0, max=1.0))
    # k inpainting variants per sample from k basis seeds, all on one skin render (paper §4.3):
    # variant 0 fills `projection`/`composite`, variant v > 0 `projection_v<v>`/`composite_v<v>`.
    variants: int = field(default=1, metadata=_meta(min=1, max=64))
    # User-supplied face-parsing network Psi (TorchScript, see datagen.neural.parsing) for the
    # lambda_seg term; empty: the term is off.
    face_parser: str = ""
    # Paper §3.2.2: environment pixels behind the head in the top corners of the aligned crop are
    # soft targets, so the inpainted background agrees with the light on the skin (λ_inpt then off).
    background_targets: bool = False
    # Energy weights (paper §3.3 defaults; λ_bg is ours). `datagen bench sequence --lambda-scales`
    # measures the trade-off of λ_mean/λ_temp between flicker and fit on held-out sequences.
    lambda_rend: float = field(default=1.0, metadata=_meta(min=0.0, max=1e6))
    lambda_seg: float = field(default=0.01, metadata=_meta(min=0.0, max=1e6))
    lambda_mean: float = field(default=1e-4, metadata=_meta(min=0.0, max=1e6))
    lambda_temp: float = field(default=1e-4, metadata=_meta(min=0.0, max=1e6))
    lambda_inpt: float = field(default=0.1, metadata=_meta(min=0.0, max=1e6))
    lambda_bg: float = field(default=0.1, metadata=_meta(min=0.0, max=1e6))


SEQUENCE_VARY = ("expression", "head_pose", "camera", "lights")


@dataclass(frozen=True)
class SequenceSection:
    """Sequence jobs (paper §3.2, §4.1): consecutive blocks of `frames` samples show one identity
    along a trajectory through `keyframes` seeded draws of what `vary` names (eased piecewise-
    linear interpolation); everything else is drawn once per sequence. frames = 1: independent
    samples. With projection on, a sequence's frames are projected jointly (λ_temp, λ_mean,
    shared noise; camera or head motion turns noise and λ_inpt off) unless joint = false."""

    frames: int = field(default=1, metadata=_meta(min=1, max=100_000))
    vary: list = field(default_factory=lambda: ["expression"], metadata=_meta(kind="sequence_vary"))
    keyframes: int = field(default=2, metadata=_meta(min=2, max=1000))
    joint: bool = True
    # How the sequence is filmed (datagen.capture): "keyframes" (the camera follows `vary`),
    # "handheld" (a phone sweeping around a still face) or "rig" (rig_cameras synchronised
    # cameras; frames = instants x rig_cameras); the last two replace the camera `vary` would
    # move. fps, smoothness and arc_deg are drawn per sequence.
    capture: str = field(default="keyframes", metadata=_meta(choices=CAPTURE_MODES))
    fps: list = field(default_factory=lambda: [24.0, 30.0], metadata=_meta(kind="range", min=1.0, max=240.0))
    smoothness: list = field(default_factory=lambda: [0.6, 1.0], metadata=_meta(kind="range", min=0.0, max=1.0))
    arc_deg: list = field(default_factory=lambda: [40.0, 90.0], metadata=_meta(kind="range", min=0.0, max=340.0))
    rig_cameras: int = field(default=4, metadata=_meta(min=2, max=64))
    # The procedural facial performance (datagen.performance: blinks, saccades, viseme-like speech,
    # expression episodes, head sway) drives the expression instead of the keyframes.
    performance: bool = False
    talk_fraction: float = field(default=0.5, metadata=_meta(min=0.0, max=1.0))


@dataclass(frozen=True)
class LashesSection:
    """Eyelashes as strands on both lids, following ICT's (animated) lash cards; the cards are
    then not rendered. Counts are per eye."""

    enabled: bool = False
    upper: list = field(default_factory=lambda: [100, 140], metadata=_meta(kind="int_range", min=0, max=400))
    lower: list = field(default_factory=lambda: [25, 40], metadata=_meta(kind="int_range", min=0, max=200))
    # Length relative to ICT's card (about 0.75 cm upper, 0.5 cm lower).
    length_scale: list = field(default_factory=lambda: [0.85, 1.15], metadata=_meta(kind="range", min=0.1, max=3.0))
    radius_cm: list = field(default_factory=lambda: [0.005, 0.0065], metadata=_meta(kind="range", min=1e-4, max=0.05))


@dataclass(frozen=True)
class BrowsSection:
    """Eyebrows as strands (the painted brows in the albedo fade to a faint tint). Counts per brow."""

    enabled: bool = False
    strands: list = field(default_factory=lambda: [450, 700], metadata=_meta(kind="int_range", min=0, max=5000))
    length_cm: list = field(default_factory=lambda: [0.6, 1.0], metadata=_meta(kind="range", min=0.05, max=5.0))
    radius_cm: list = field(default_factory=lambda: [0.005, 0.007], metadata=_meta(kind="range", min=1e-4, max=0.05))


@dataclass(frozen=True)
class FacialHairSection:
    """A facial-hair style per identity: none, stubble (albedo: appearance's beard shadow),
    moustache or beard (strands). `strands` is a full beard's; a moustache grows a share."""

    enabled: bool = False
    style_probabilities: dict = field(default_factory=lambda: dict(hair_facial.DEFAULT_FACIAL_STYLE_PROBABILITIES),
                                      metadata=_meta(kind="facial_styles"))
    strands: list = field(default_factory=lambda: [2500, 4000], metadata=_meta(kind="int_range", min=0, max=50_000))
    length_cm: list = field(default_factory=lambda: [0.4, 2.0], metadata=_meta(kind="range", min=0.05, max=30.0))
    radius_cm: list = field(default_factory=lambda: [0.006, 0.008], metadata=_meta(kind="range", min=1e-4, max=0.05))


@dataclass(frozen=True)
class HairSection:
    """Procedural scalp hair as ray-traced strands (datagen.groom, render/contributors/hair.py).

    One groom per identity, drawn from the job seed: a style family and texture, a length inside
    both the family's range and `length_cm`, a baldness pattern and a colour family from their
    probability tables. The scene keeps `strands[1]` strand slots (the upper bound), so changing
    identity never rebuilds it."""

    enabled: bool = False
    styles: list = field(default_factory=lambda: list(hair_families.STYLES), metadata=_meta(kind="hair_styles"))
    textures: list = field(default_factory=lambda: list(hair_families.TEXTURES), metadata=_meta(kind="hair_textures"))
    length_cm: list = field(default_factory=lambda: [0.3, 45.0], metadata=_meta(kind="range", min=0.1, max=100.0))
    # Strands of a full head of hair (a baldness pattern renders fewer); the upper bound sizes the scene.
    strands: list = field(default_factory=lambda: [12000, 20000], metadata=_meta(kind="int_range", min=1, max=200_000))
    guides: int = field(default=256, metadata=_meta(min=4, max=8192))
    points_per_strand: int = field(default=16, metadata=_meta(min=6, max=64))
    # Fibre radius. A real scalp has ~100k hairs of 0.002-0.005 cm; 12-20k strands of that radius
    # leave the scalp and the background showing through at 256 px, so a strand stands for a few.
    radius_cm: list = field(default_factory=lambda: [0.008, 0.011], metadata=_meta(kind="range", min=1e-4, max=0.1))
    # Level of detail: strands are widened to at least this many pixels at the job's nominal pixel
    # footprint (camera resolution, fov and distance mid-ranges), never beyond the coverage of a real
    # head (groom.REAL_HAIR_COUNT hairs of groom.REAL_HAIR_RADIUS_CM); 0 keeps radius_cm as drawn.
    min_width_px: float = field(default=0.4, metadata=_meta(min=0.0, max=4.0))
    # Strand-count level of detail (datagen.groom.lod_strand_count): where the strands stay narrower
    # than lod_width_px at the job's nominal footprint (min_width_px's cap binds: coarse
    # footprints), a fixed subset of them is traced (the identity's own order, STAGE_HAIR_LOD), each
    # widened so the summed width, the hair's coverage, stays; a coarser job traces a subset of a
    # finer one's groom. The default equals min_width_px, so a footprint where min_width_px is
    # reached keeps every strand (the quickstart's 256^2).
    lod: bool = True
    lod_width_px: float = field(default=0.4, metadata=_meta(min=0.05, max=4.0))
    # Control points by footprint (datagen.groom.lod_points): where the job's longest strand would
    # have segments under lod_segment_px pixels, the strands are refitted with fewer control points
    # (segments of about lod_segment_px); 0 keeps points_per_strand.
    lod_segment_px: float = field(default=0.5, metadata=_meta(min=0.0, max=8.0))
    # Hair that reaches the ears is tucked behind them (datagen.groom.tuck_behind_ears): strands
    # that would hug the side of the head over the ear cut its helix into a point.
    tuck_behind_ears: bool = True
    # Long hair rests on the shoulders, back and garment (datagen.groom.drape) when [body] is on:
    # strands that reach the torso, the garment or a trim are pushed out and fall along it.
    drape_on_body: bool = True
    pattern_probabilities: dict = field(default_factory=lambda: dict(hair_families.DEFAULT_PATTERN_PROBABILITIES),
                                        metadata=_meta(kind="hair_patterns"))
    colour_probabilities: dict = field(default_factory=lambda: dict(hair_families.DEFAULT_COLOUR_PROBABILITIES),
                                       metadata=_meta(kind="hair_colours"))
    lashes: LashesSection = field(default_factory=LashesSection)
    brows: BrowsSection = field(default_factory=BrowsSection)
    facial: FacialHairSection = field(default_factory=FacialHairSection)


@dataclass(frozen=True)
class SensorSection:
    """The camera's sensor and image pipeline (datagen.isp, stages/sensor.py), drawn per sample:
    the processed 8-bit `image` layer is the training input; `beauty` stays the clean linear render."""

    enabled: bool = False
    metering_target: float = field(default=0.18, metadata=_meta(min=0.001, max=1.0))  # linear mid-grey
    ev_error: list = _range(-0.7, 0.7, -10.0, 10.0)  # stops, uniform
    # Natural vignetting: the image is multiplied by (1 - s) + s cos^4(theta), theta the angle of
    # the pixel's chief ray to the optical axis, s drawn from this range (0: none).
    vignetting: list = _range(0.0, 0.0, 0.0, 1.0)
    # Off-diagonal mixing of the camera's colour filters (each of the 6 drawn uniformly).
    crosstalk: list = _range(0.05, 0.25, 0.0, 0.45)
    bayer: str = field(default="RGGB", metadata=_meta(choices=("RGGB", "BGGR", "GRBG", "GBRG")))
    # ISO drawn log-uniformly; noise variance lambda_shot x + lambda_read (raw units, [0, 1] full scale).
    iso: list = field(default_factory=lambda: [100.0, 1600.0], metadata=_meta(kind="range", min=1.0, max=409600.0))
    shot_noise_iso100: float = field(default=1e-4, metadata=_meta(min=0.0, max=1.0))
    read_noise_iso100: float = field(default=1e-8, metadata=_meta(min=0.0, max=1.0))
    # True white-balance gains (Brooks et al. 2019 ranges) and the camera's log-gain error (sigma).
    wb_red_gain: list = _range(1.9, 2.4, 0.1, 10.0)
    wb_blue_gain: list = _range(1.5, 1.9, 0.1, 10.0)
    wb_error: float = field(default=0.05, metadata=_meta(min=0.0, max=2.0))
    tone_strength: list = _range(0.5, 1.0, 0.0, 1.0)
    sharpen_amount: list = _range(0.0, 0.6, 0.0, 5.0)
    sharpen_sigma_px: float = field(default=1.0, metadata=_meta(min=0.1, max=20.0))
    jpeg_quality: list = field(default_factory=lambda: [70, 95], metadata=_meta(kind="int_range", min=1, max=100))
    chroma_subsampling: str = field(default="4:2:0", metadata=_meta(choices=("4:4:4", "4:2:2", "4:2:0")))
    # Low-resolution faces: with this probability the image is down-scaled by a factor from
    # downscale_factor before the JPEG and up-scaled back after it.
    downscale_probability: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    downscale_factor: list = _range(0.25, 0.6, 0.02, 1.0)


@dataclass(frozen=True)
class CalibrationSection:
    """Calibration noise (datagen.calibration): each index record gets a perturbed "estimated"
    copy of its camera and expression weights beside the exact ones, flagged as such."""

    enabled: bool = False
    focal_rel_sigma: float = field(default=0.02, metadata=_meta(min=0.0, max=1.0))
    principal_point_px: float = field(default=2.0, metadata=_meta(min=0.0, max=1000.0))
    rotation_deg: float = field(default=0.5, metadata=_meta(min=0.0, max=45.0))
    translation_cm: float = field(default=0.5, metadata=_meta(min=0.0, max=100.0))
    expression_sigma: float = field(default=0.05, metadata=_meta(min=0.0, max=1.0))


@dataclass(frozen=True)
class BodySection:
    """Shoulders and torso joined to the ICT neck (datagen.body, render/contributors/body.py).

    Drawn once per identity; widths and depths scale with the identity's neck (a broader neck,
    broader shoulders). The shoulders follow `torso_share` of the head's rotation, about the
    base of the neck; the neck bends the rest."""

    enabled: bool = False
    shoulder_width_cm: list = _range(38.0, 46.0, 25.0, 70.0)
    shoulder_slope_deg: list = _range(12.0, 24.0, 0.0, 45.0)
    chest_depth_cm: list = _range(20.0, 26.0, 10.0, 45.0)
    neck_length_cm: list = _range(0.0, 2.0, 0.0, 8.0)
    build: list = _range(-1.0, 1.0, -1.0, 1.0)
    torso_share: float = field(default=0.35, metadata=_meta(min=0.0, max=1.0))


@dataclass(frozen=True)
class ClothingSection:
    """A procedural garment over the torso (datagen.body.garment); needs [body]. Per identity:
    whether it wears one (`probability`), its kind from `kinds` (name = probability: the T-shirt,
    or a collared shirt, hoodie, sweater or open jacket over the T-shirt, datagen.body.garment_kinds),
    the T-shirt's neckline from `necklines` (name = probability), a T-shirt fabric from `fabrics`
    (the other kinds have their own knit; a jacket's shell its own denim, wool or leather), a colour from the palette, stripes with `stripe_probability`."""

    enabled: bool = False
    probability: float = field(default=1.0, metadata=_meta(min=0.0, max=1.0))
    necklines: dict = field(default_factory=lambda: {"crew": 0.6, "vneck": 0.4}, metadata=_meta(kind="necklines"))
    kinds: dict = field(default_factory=lambda: {"tshirt": 1.0}, metadata=_meta(kind="garment_kinds"))
    fabrics: list = field(default_factory=lambda: list(body_names.FABRICS), metadata=_meta(kind="fabrics"))
    stripe_probability: float = field(default=0.25, metadata=_meta(min=0.0, max=1.0))
    thickness_cm: list = _range(0.25, 0.5, 0.05, 3.0)


@dataclass(frozen=True)
class AccessoriesSection:
    """Accessories fitted to the face (datagen.accessories): eyeglasses per identity with
    `glasses_probability`, of which `sunglasses_probability` have dark lenses; a face mask
    (datagen.accessories.face_mask) with `face_mask_probability` (0: none, nothing in the scene),
    its kind drawn from `mask_kinds`; a pair of earrings (datagen.accessories.earrings) with
    `earring_probability` (0: none, nothing in the scene), their kind drawn from `earring_kinds`;
    headwear (datagen.accessories.headwear: a knit beanie, a baseball cap or a headscarf) with
    `headwear_probability` (0: none, nothing in the scene), its kind drawn from `headwear_kinds`."""

    enabled: bool = False
    glasses_probability: float = field(default=0.3, metadata=_meta(min=0.0, max=1.0))
    sunglasses_probability: float = field(default=0.2, metadata=_meta(min=0.0, max=1.0))
    rim_shapes: list = field(default_factory=lambda: list(accessory_names.RIM_SHAPES), metadata=_meta(kind="rim_shapes"))
    lens_width_cm: list = _range(4.6, 5.6, 3.0, 7.5)
    lens_height_cm: list = _range(3.0, 4.2, 2.0, 6.0)
    frame_radius_cm: list = _range(0.08, 0.16, 0.03, 0.5)
    face_mask_probability: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    mask_kinds: list = field(default_factory=lambda: list(accessory_names.MASK_KINDS), metadata=_meta(kind="mask_kinds"))
    earring_probability: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    earring_kinds: list = field(default_factory=lambda: list(accessory_names.EARRING_KINDS),
                                metadata=_meta(kind="earring_kinds"))
    headwear_probability: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    headwear_kinds: list = field(default_factory=lambda: list(accessory_names.HEADWEAR_KINDS),
                                 metadata=_meta(kind="headwear_kinds"))


@dataclass(frozen=True)
class EyesSection:
    """Procedural eyes (datagen/eyes.py, render/contributors/eyes.py): a textured iris per
    identity from one of `families`, a pupil per sample from the light level, sclera veins.

    `textured = false` keeps the old per-vertex colouring (no pupil draw, no texture). ICT's
    eyeball has a real pupil aperture of 2.7 mm (dark inside): a painted pupil is never smaller.
    `luminance_scale` says how many cd/m^2 one unit of scene radiance stands for (it sets the
    pupil: Moon & Spencer's fit); `pupil_jitter` is the log-normal spread between people.
    `extra_spp`: Monte Carlo samples added to every pixel that sees an eye (the iris is lit
    only through the dielectric cornea, where light sampling cannot reach: the noisiest pixels
    of a face); 0 switches it off, and a sample with its eyes closed costs nothing.
    `tear_film`: render ICT's lacrimal-fluid strip (the tear meniscus between the lid margins and
    the eyeball, ~1 mm wide, deformed by the blendshapes like the lids) as a wet surface (water's
    specular over the lid-margin tissue, meniscus normals): a wet line along the lid margins
    (render/materials.TEAR_FILM_BSDF says why it is not a clear dielectric). It is the kit's own part
    (`lacrimal_fluid`, id 9): ground truth labels its pixels with that id, the USD shows it. Off by
    default (needs an eye in render.parts)."""

    textured: bool = True
    families: list = field(default_factory=lambda: list(IRIS_FAMILIES), metadata=_meta(kind="iris_families"))
    texture_resolution: int = field(default=256, metadata=_meta(choices=(128, 256, 512, 1024)))
    pupil_diameter_mm: list = field(default_factory=lambda: [3.0, 8.0], metadata=_meta(kind="range", min=1.0, max=9.0))
    pupil_jitter: float = field(default=0.15, metadata=_meta(min=0.0, max=1.0))
    # ~30 cd/m^2 per unit radiance: the quickstart's lights then read as a dim room (pupils 3-5 mm).
    luminance_scale: float = field(default=30.0, metadata=_meta(min=1e-6, max=1e9))
    extra_spp: int = field(default=48, metadata=_meta(min=0, max=65536))
    tear_film: bool = False


@dataclass(frozen=True)
class MakeupSection:
    """Makeup layers over the skin (datagen/makeup.py), each worn by an identity with its
    probability (0 = never: the default), in one of the listed shades."""

    lipstick: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    blush: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    eyeliner: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    eyeshadow: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    foundation: float = field(default=0.0, metadata=_meta(min=0.0, max=1.0))
    lipstick_shades: list = field(default_factory=lambda: list(makeup.LIPSTICK_SHADES), metadata=_meta(kind="lipstick_shades"))
    blush_shades: list = field(default_factory=lambda: list(makeup.BLUSH_SHADES), metadata=_meta(kind="blush_shades"))
    eyeliner_shades: list = field(default_factory=lambda: list(makeup.EYELINER_SHADES), metadata=_meta(kind="eyeliner_shades"))
    eyeshadow_shades: list = field(default_factory=lambda: list(makeup.EYESHADOW_SHADES), metadata=_meta(kind="eyeshadow_shades"))
    foundation_shades: list = field(default_factory=lambda: list(makeup.FOUNDATION_SHADES), metadata=_meta(kind="foundation_shades"))

    @property
    def enabled(self) -> bool:
        return max(self.lipstick, self.blush, self.eyeliner, self.eyeshadow, self.foundation) > 0


BACKGROUND_KINDS = ("environment", "backplate", "set")
PLATE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True)
class BackgroundSection:
    """What the camera sees behind the subject (render/contributors/background.py), drawn per
    sample (per sequence in sequence jobs) from `kinds`:
    "environment": the lighting environment map, as camera rays that miss see it (the default);
    "backplate": a photo (JPEG/PNG) from `backplate_dir`, cropped to the frame and seen by the
    camera rays that miss the subject, lit by its paired HDR map (same name, .exr/.hdr, in the
    folder) or else by a low-order spherical-harmonic fill estimated from the photo;
    "set": a procedural indoor room (walls, floor, boxes, a window) with real depth."""

    kinds: dict = field(default_factory=lambda: {"environment": 1.0}, metadata=_meta(kind="background_kinds"))
    backplate_dir: str = ""
    # Crop of the plate: 1 = the largest crop of the frame's aspect, z = 1/z of that (zoomed in).
    plate_zoom: list = _range(1.0, 1.3, 1.0, 8.0)
    # How far behind the head (cm, along the optical axis) the photo's content is taken to lie:
    # a thin-lens camera defocuses the plate as it would a wall at that depth, and the USD card
    # that stands for the plate is placed there. At most 8 m: the card stays inside the camera's
    # far clip (20 x its distance + 10 m), and farther walls blur almost as infinity does.
    plate_behind_subject_cm: float = field(default=250.0, metadata=_meta(min=20.0, max=800.0))
    # Furniture-like boxes in the set; the upper bound sizes the scene's fixed slots.
    set_boxes: list = field(default_factory=lambda: [3, 6], metadata=_meta(kind="int_range", min=0, max=16))
    # Radiance of the set's window (a rectangle emitter), times a daylight colour.
    window_radiance: list = field(default_factory=lambda: [1.5, 4.0], metadata=_meta(kind="range", min=0.0, max=1e6))


@dataclass(frozen=True)
class Manifest:
    job: JobSection = field(default_factory=JobSection)
    face_model: FaceModelSection = field(default_factory=FaceModelSection)
    identity: IdentitySection = field(default_factory=IdentitySection)
    expression: ExpressionSection = field(default_factory=ExpressionSection)
    head_pose: HeadPoseSection = field(default_factory=HeadPoseSection)
    camera: CameraSection = field(default_factory=CameraSection)
    lights: LightsSection = field(default_factory=LightsSection)
    appearance: AppearanceSection = field(default_factory=AppearanceSection)
    render: RenderSection = field(default_factory=RenderSection)
    projection: ProjectionSection = field(default_factory=ProjectionSection)
    sequence: SequenceSection = field(default_factory=SequenceSection)
    hair: HairSection = field(default_factory=HairSection)
    sensor: SensorSection = field(default_factory=SensorSection)
    calibration: CalibrationSection = field(default_factory=CalibrationSection)
    body: BodySection = field(default_factory=BodySection)
    clothing: ClothingSection = field(default_factory=ClothingSection)
    accessories: AccessoriesSection = field(default_factory=AccessoriesSection)
    eyes: EyesSection = field(default_factory=EyesSection)
    makeup: MakeupSection = field(default_factory=MakeupSection)
    background: BackgroundSection = field(default_factory=BackgroundSection)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def rendered_parts(self) -> list:
        """The face-model parts the render shows: render.parts, less ICT's eyelash card when
        strand lashes (hair.lashes) replace it."""
        lashes = self.hair.enabled and self.hair.lashes.enabled
        parts = [p for p in self.render.parts if not (lashes and p == "eyelashes")]
        # The tear film is the kit's lacrimal-fluid shell, shown last (the other parts keep their order).
        return parts + (["lacrimal_fluid"] if self.eyes.tear_film else [])

    @property
    def samples_per_identity(self) -> int:
        return math.ceil(self.job.samples / self.identity.count)

    @property
    def n_sequences(self) -> int:
        return math.ceil(self.job.samples / self.sequence.frames)

    @property
    def n_shards(self) -> int:
        return math.ceil(self.job.samples / self.job.shard_size)


# --------------------------------------------------------------------------------------
# Validation


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_bounds(path, v, meta):
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ManifestError(path, v, f"a number in [{lo}, {hi}]")


def _check_range(path, v, meta, integer=False):
    what = "integers" if integer else "numbers"
    if not (isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)):
        raise ManifestError(path, v, f"[lo, hi]: two {what} with lo <= hi")
    if integer and not all(isinstance(x, int) for x in v):
        raise ManifestError(path, v, "[lo, hi]: two integers with lo <= hi")
    if v[0] > v[1]:
        raise ManifestError(path, v, "[lo, hi] with lo <= hi")
    for k, x in enumerate(v):
        _check_bounds(f"{path}[{k}]", x, meta)
    return [int(x) if integer else float(x) for x in v]


# Physical bounds of each appearance.ranges entry (AppearanceParams, datagen.appearance):
# volume fractions and shares are fractions; roughness 0 is a perfect mirror the GGX lobe cannot
# sample. Kept in sync with AppearanceParams by a test.
APPEARANCE_BOUNDS = {
    "melanin": (0.0, 0.6), "haemoglobin": (0.0, 0.2), "eumelanin_ratio": (0.0, 1.0), "oxygenation": (0.0, 1.0),
    "oiliness": (0.0, 1.0), "roughness": (0.02, 1.0), "pore_strength": (0.0, 1.0), "wrinkle_strength": (0.0, 1.0),
    "beard_density": (0.0, 1.0), "lip_redness": (0.0, 1.0), "cheek_flush": (0.0, 1.0), "brow_darkness": (0.0, 1.0),
    "mottling": (0.0, 1.0), "periorbital": (0.0, 1.0),
}
# An area light is a rectangle that occludes: it must clear the head, whose bounding radius
# about the framing target is under this (ICT head and neck, cm).
HEAD_CLEARANCE_CM = 20.0

NAME_LIST_KINDS = ("passes", "parts", "env_sources", "presets", "sequence_vary", "hair_styles", "hair_textures",
                   "iris_families", "lipstick_shades", "blush_shades", "eyeliner_shades",
                   "landmark_sets")
NAME_LIST_KINDS += ("fabrics", "rim_shapes")
NAME_LIST_KINDS += ("mask_kinds",)
NAME_LIST_KINDS += ("earring_kinds",)
NAME_LIST_KINDS += ("headwear_kinds",)
NAME_LIST_KINDS += ("eyeshadow_shades", "foundation_shades")
# Name lists that must hold at least one name (the manifest check and the OpenAPI schema read this).
NON_EMPTY_NAME_LISTS = ("env_sources", "hair_styles", "hair_textures", "iris_families")
NON_EMPTY_NAME_LISTS += ("fabrics", "rim_shapes")
NON_EMPTY_NAME_LISTS += ("mask_kinds",)
NON_EMPTY_NAME_LISTS += ("earring_kinds",)
NON_EMPTY_NAME_LISTS += ("headwear_kinds",)
# Iris colour families (the keys of sampling.IRIS_PALETTE, sorted; a test keeps them equal).
IRIS_FAMILIES = ("blue", "brown", "dark_brown", "green", "grey", "hazel")
# Tables of name = probability (each in [0, 1], summing to 1, at least one name).
PROBABILITY_KINDS = ("hair_patterns", "hair_colours", "facial_styles", "necklines")
PROBABILITY_KINDS += ("background_kinds",)  # background.kinds (own line: merges)
PROBABILITY_KINDS += ("garment_kinds",)  # clothing.kinds (own line: merges)


def allowed_names(kind: str) -> tuple[str, ...]:
    """The names a list field of this kind may hold (manifest checks and the OpenAPI schema)."""
    return {"passes": ALL_PASSES, "parts": RENDERABLE_PARTS, "sequence_vary": SEQUENCE_VARY,
            "env_sources": ("sky", "studio", "hdr"), "presets": tuple(EXPRESSION_PRESETS),
            "hair_styles": tuple(hair_families.STYLES), "hair_textures": tuple(hair_families.TEXTURES),
            "hair_patterns": hair_families.PATTERNS, "hair_colours": tuple(hair_families.COLOURS),
            "facial_styles": hair_facial.FACIAL_STYLES,
            "fabrics": body_names.FABRICS, "necklines": body_names.NECKLINES,
            "rim_shapes": accessory_names.RIM_SHAPES, "mask_kinds": accessory_names.MASK_KINDS,
            "earring_kinds": accessory_names.EARRING_KINDS,
            "headwear_kinds": accessory_names.HEADWEAR_KINDS,
            "iris_families": IRIS_FAMILIES, "lipstick_shades": tuple(makeup.LIPSTICK_SHADES),
            "blush_shades": tuple(makeup.BLUSH_SHADES), "eyeliner_shades": tuple(makeup.EYELINER_SHADES),
            "eyeshadow_shades": tuple(makeup.EYESHADOW_SHADES), "foundation_shades": tuple(makeup.FOUNDATION_SHADES),
            "background_kinds": BACKGROUND_KINDS,
            "garment_kinds": body_names.GARMENT_KINDS,
            "landmark_sets": LANDMARK_SETS}[kind]


def _check_kind(path, value, meta):
    kind = meta["kind"]
    if kind == "range":
        return _check_range(path, value, meta)
    if kind == "range_or_empty":
        return [] if value == [] else _check_range(path, value, meta)
    if kind == "int_range":
        return _check_range(path, value, meta, integer=True)
    if kind == "resolution":
        if not (isinstance(value, list) and len(value) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in value)):
            raise ManifestError(path, value, "[width, height] as two integers")
        if not all(16 <= x <= 8192 for x in value):
            raise ManifestError(path, value, "width and height in [16, 8192]")
        return list(value)
    if kind in NAME_LIST_KINDS:
        allowed = allowed_names(kind)
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise ManifestError(path, value, f"a list of names from {list(allowed)}")
        for k, x in enumerate(value):
            if x not in allowed:
                raise ManifestError(f"{path}[{k}]", x, f"one of {list(allowed)}")
        if len(set(value)) != len(value):
            raise ManifestError(path, value, "names without repeats")
        if kind in NON_EMPTY_NAME_LISTS and not value:
            raise ManifestError(path, value, f"at least one of {list(allowed)}")
        return list(value)
    if kind in PROBABILITY_KINDS:
        allowed = allowed_names(kind)
        if not isinstance(value, dict) or not value:
            raise ManifestError(path, value, f"a table of name = probability, names from {list(allowed)}")
        for k, v in value.items():
            if k not in allowed:
                raise ManifestError(f"{path}.{k}", k, f"one of {list(allowed)}")
            if not _is_number(v) or not 0 <= v <= 1:
                raise ManifestError(f"{path}.{k}", v, "a probability in [0, 1]")
        if abs(sum(value.values()) - 1.0) > 1e-6:
            raise ManifestError(path, value, "probabilities that sum to 1")
        return {k: float(v) for k, v in value.items()}
    if kind in ("shape_ranges", "float_ranges"):
        if not isinstance(value, dict):
            raise ManifestError(path, value, "a table of name = [lo, hi]")
        out = {}
        names = EXPRESSION_NAMES if kind == "shape_ranges" else None
        if kind == "float_ranges":
            names = list(APPEARANCE_BOUNDS)
        for k, v in value.items():
            if k not in names:
                raise ManifestError(f"{path}.{k}", k, f"one of {list(names)}")
            if kind == "shape_ranges":
                sub = {"min": 0.0, "max": 1.0}
            else:
                sub = dict(zip(("min", "max"), APPEARANCE_BOUNDS[k]))
            out[k] = _check_range(f"{path}.{k}", v, sub)
        return out
    if kind == "splits":
        if not isinstance(value, dict):
            raise ManifestError(path, value, "a table of split name = fraction, e.g. {train = 0.8, test = 0.2}")
        for k, v in value.items():
            if not (isinstance(k, str) and k.isidentifier()):
                raise ManifestError(f"{path}.{k}", k, "a split name made of letters, digits and _")
            if not _is_number(v) or not 0 < v <= 1:
                raise ManifestError(f"{path}.{k}", v, "a fraction in (0, 1]")
        if value and abs(sum(value.values()) - 1.0) > 1e-6:
            raise ManifestError(path, value, "fractions that sum to 1")
        return {k: float(v) for k, v in value.items()}
    if kind == "vertex_ranges":
        if not isinstance(value, list) or not value:
            raise ManifestError(path, value, "a non-empty list of [first, last] vertex ranges")
        out = []
        for k, r in enumerate(value):
            out.append(_check_range(f"{path}[{k}]", r, {"min": 0, "max": 26718}, integer=True))
        return out
    raise AssertionError(kind)


def _parse_section(cls, data, path):
    if not isinstance(data, dict):
        raise ManifestError(path or "<root>", data, "a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            raise ManifestError(f"{path}.{key}" if path else key, data[key],
                                f"no such field; known fields: {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        fpath = f"{path}.{name}" if path else name
        if name not in data:
            continue
        value = data[name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(default):
            kwargs[name] = _parse_section(type(default), value, fpath)
        elif "kind" in f.metadata:
            kwargs[name] = _check_kind(fpath, value, f.metadata)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ManifestError(fpath, value, "true or false")
            kwargs[name] = value
        elif isinstance(default, int):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ManifestError(fpath, value, "an integer")
            _check_bounds(fpath, value, f.metadata)
            kwargs[name] = value
        elif isinstance(default, float):
            if not _is_number(value):
                raise ManifestError(fpath, value, "a finite number")
            _check_bounds(fpath, value, f.metadata)
            kwargs[name] = float(value)
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ManifestError(fpath, value, "a string")
            if len(value) > MAX_STRING:
                raise ManifestError(fpath, value, f"a string of at most {MAX_STRING} characters")
            if "choices" in f.metadata and value not in f.metadata["choices"]:
                raise ManifestError(fpath, value, f"one of {list(f.metadata['choices'])}")
            kwargs[name] = value
        else:
            raise AssertionError(fpath)
        if "choices" in f.metadata and not isinstance(default, str) and kwargs[name] not in f.metadata["choices"]:
            raise ManifestError(fpath, value, f"one of {list(f.metadata['choices'])}")
    return cls(**kwargs)


def list_hdr_maps(hdr_dir: str) -> list[Path]:
    """The user's environment maps in a folder, sorted (sample i picks by index)."""
    d = Path(hdr_dir).expanduser()
    return sorted(p for p in d.glob("*") if p.suffix.lower() in (".exr", ".hdr")) if d.is_dir() else []


def _cross_checks(m: Manifest) -> None:
    if m.identity.splits and len(m.identity.splits) > m.identity.count:
        raise ManifestError("identity.splits", m.identity.splits,
                            f"at most identity.count ({m.identity.count}) splits: each split needs an identity")
    if m.identity.count > m.job.samples:
        raise ManifestError("identity.count", m.identity.count,
                            f"at most job.samples ({m.job.samples}): every identity gets at least one sample")
    env = m.lights.environment
    if "hdr" in env.sources:
        if not env.hdr_dir:
            raise ManifestError("lights.environment.hdr_dir", env.hdr_dir,
                                "a folder of .exr/.hdr environment maps when 'hdr' is in sources")
        if not list_hdr_maps(env.hdr_dir):
            raise ManifestError("lights.environment.hdr_dir", env.hdr_dir,
                                "an existing folder holding at least one .exr or .hdr file")
    area = m.lights.area
    if area.count[1] > 0 and area.distance_cm[0] < HEAD_CLEARANCE_CM:
        # The panel faces the head, so its plane passes distance_cm from the head's centre
        # whatever its size: nearer than the head's radius, it cuts through the head.
        raise ManifestError("lights.area.distance_cm", area.distance_cm,
                            f"[lo, hi] with lo >= {HEAD_CLEARANCE_CM:g} cm when lights.area.count allows a light "
                            "(a panel, which occludes, nearer than the head's radius cuts through the head)")
    used = sampler_sample_count(m.render.sampler, m.render.spp)
    if used != m.render.spp:
        raise ManifestError("render.spp", m.render.spp,
                            f"a count the {m.render.sampler!r} sampler takes as given (it would use {used}), "
                            "or render.sampler = 'independent'")
    if "beauty" not in m.render.passes and m.render.denoise:
        raise ManifestError("render.denoise", True, "false unless 'beauty' is in render.passes")
    if m.projection.enabled:
        if m.projection.generator and not Path(m.projection.generator).expanduser().is_file():
            raise ManifestError("projection.generator", m.projection.generator,
                                "empty (the bundled prior) or an existing generator file (StyleGAN2-ADA "
                                "pickle or datagen .safetensors)")
        if "beauty" not in m.render.passes or "skin_mask" not in m.render.passes:
            raise ManifestError("render.passes", m.render.passes, "a list with 'beauty' and 'skin_mask' "
                                "when projection.enabled is true")
    if m.projection.face_parser and not Path(m.projection.face_parser).expanduser().is_file():
        raise ManifestError("projection.face_parser", m.projection.face_parser,
                            "empty (λ_seg off) or an existing TorchScript face-parsing network")
    sq = m.sequence
    if sq.frames > 1:
        if m.job.samples % sq.frames:
            raise ManifestError("job.samples", m.job.samples,
                                f"a multiple of sequence.frames ({sq.frames}): every sequence is complete")
        if m.job.shard_size % sq.frames:
            raise ManifestError("job.shard_size", m.job.shard_size,
                                f"a multiple of sequence.frames ({sq.frames}): a sequence is projected jointly "
                                "inside one shard")
        if m.identity.count > m.n_sequences:
            raise ManifestError("identity.count", m.identity.count,
                                f"at most the number of sequences ({m.n_sequences}): a sequence shows one identity")
        if not sq.vary:
            raise ManifestError("sequence.vary", sq.vary, f"at least one of {list(SEQUENCE_VARY)} when frames > 1")
        if sq.capture == "rig" and sq.frames % sq.rig_cameras:
            raise ManifestError("sequence.frames", sq.frames, f"a multiple of sequence.rig_cameras ({sq.rig_cameras}) "
                                "when capture = 'rig': every instant is filmed by every camera")
    _hair_cross_checks(m)
    _lens_cross_checks(m)
    mb = m.camera.motion_blur
    if mb.enabled:
        per = m.render.spp // mb.subframes
        if m.render.spp % mb.subframes or sampler_sample_count(m.render.sampler, per) != per:
            raise ManifestError("camera.motion_blur.subframes", mb.subframes,
                                f"a divisor of render.spp ({m.render.spp}) leaving a sample count per subframe the "
                                f"{m.render.sampler!r} sampler takes as given")
    if m.clothing.enabled and not m.body.enabled:
        raise ManifestError("clothing.enabled", True, "false unless body.enabled is true (garments dress the torso)")
    _background_cross_checks(m)
    if m.eyes.tear_film and not set(m.render.parts) & {"eye_left", "eye_right"}:
        raise ManifestError("eyes.tear_film", m.eyes.tear_film, "false when render.parts has no eye (eye_left, eye_right)")
    if not set(m.render.parts) & {"face"}:
        raise ManifestError("render.parts", m.render.parts, "a list that includes 'face' (the skin being rendered)")


MAX_STRING = 4096  # characters in any string field (names, paths)
MAX_DEPTH = 32  # nesting of tables/arrays in a manifest document (the schema needs 4)


def check_document(data, path: str = "") -> None:
    """Reject what no field can hold before any field is read: nesting beyond MAX_DEPTH, text
    that is not valid Unicode (lone surrogates, which UTF-8, SQLite and files cannot store),
    non-finite floats. Iterative, so a 100 000-level document cannot exhaust the stack."""
    stack = [(data, path or "<root>", 0)]
    while stack:
        node, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ManifestError(where, "<nested value>", f"at most {MAX_DEPTH} levels of tables and arrays")
        if isinstance(node, dict):
            for k, v in node.items():
                if not isinstance(k, str):
                    raise ManifestError(where, k, "tables with string keys")
                _check_text(f"{where}.{k}" if where != "<root>" else "<key>", k)
                stack.append((v, k if where == "<root>" else f"{where}.{k}", depth + 1))
        elif isinstance(node, list):
            for i, v in enumerate(node):
                stack.append((v, f"{where}[{i}]", depth + 1))
        elif isinstance(node, str):
            _check_text(where, node)
        elif isinstance(node, float) and not math.isfinite(node):
            raise ManifestError(where, node, "a finite number")


def _check_text(where: str, s: str) -> None:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        raise ManifestError(where, s, "valid Unicode text (no lone surrogates such as \\ud800)") from None


def _hair_cross_checks(m: Manifest) -> None:
    """Every listed style family must reach a length inside hair.length_cm."""
    lo, hi = m.hair.length_cm
    fits = [n for n, s in hair_families.STYLES.items() if s["length_cm"][1] >= lo and s["length_cm"][0] <= hi]
    for k, name in enumerate(m.hair.styles):
        if name not in fits:
            raise ManifestError(f"hair.styles[{k}]", name, f"a style whose lengths "
                                f"{list(hair_families.STYLES[name]['length_cm'])} cm meet hair.length_cm {[lo, hi]}: {fits}")


def _lens_cross_checks(m: Manifest) -> None:
    """Coefficients the model has, and no lens drawn from the ranges folds the widest frame."""
    c, L = m.camera, m.camera.lens
    if L.f_stop and c.distance_cm[0] + L.focus_offset_cm[0] <= 1.0:
        raise ManifestError("camera.lens.focus_offset_cm", L.focus_offset_cm,
                            f"offsets that keep the focus distance beyond 1 cm (camera.distance_cm starts at "
                            f"{c.distance_cm[0]:g})")
    ca = L.lateral_ca_red != [0.0, 0.0] or L.lateral_ca_blue != [0.0, 0.0]
    if ca and m.render.spp < 3:
        raise ManifestError("render.spp", m.render.spp, "at least 3 with lateral chromatic aberration "
                            "(camera.lens.lateral_ca_*): every pixel traces each colour channel")
    if L.model == "none":
        return
    names = lens_model.COEFFS[L.model]
    for k in ("k1", "k2", "k3", "k4", "p1", "p2"):
        if k not in names and getattr(L, k) != [0.0, 0.0]:
            raise ManifestError(f"camera.lens.{k}", getattr(L, k), f"[0, 0]: the {L.model} model has only {list(names)}")
    w, h = c.resolution
    fx_min = (c.focal_length_mm[0] / 36.0 * w if c.focal_length_mm
              else (w / 2) / math.tan(math.radians(c.fov_deg[1]) / 2))
    j = c.principal_point_jitter_px
    # A channel magnified by 1 + d < 1 looks further out through the lens.
    radius = math.hypot(w / 2 + j, h / 2 + j) / fx_min / (1.0 + min(0.0, L.lateral_ca_red[0], L.lateral_ca_blue[0]))
    radial = [k for k in names if k.startswith("k")]

    def corners(zeroed=None):
        import itertools

        ranges = [[0.0, 0.0] if k == zeroed else getattr(L, k) for k in radial]
        return [dict(zip(radial, combo)) for combo in itertools.product(*ranges)]

    try:
        lens_model.radial_limit(L.model, corners(), radius)
    except lens_model.FoldError as exc:
        culprit = "camera.lens"
        for k in radial:  # name the first coefficient without which nothing folds
            try:
                lens_model.radial_limit(L.model, corners(k), radius)
                culprit = f"camera.lens.{k}"
                break
            except lens_model.FoldError:
                pass
        raise ManifestError(culprit, getattr(L, culprit.rsplit(".", 1)[1]) if culprit != "camera.lens"
                            else {k: getattr(L, k) for k in radial},
                            f"coefficients whose radial map increases over the whole frame at the widest field of "
                            f"view ({exc})") from None
def list_backplates(plate_dir: str) -> list[Path]:
    """The user's backplate photos (JPEG/PNG) in a folder, sorted (a sample picks by index)."""
    d = Path(plate_dir).expanduser()
    return sorted(p for p in d.iterdir() if p.suffix.lower() in PLATE_SUFFIXES and p.is_file())


def _background_cross_checks(m: Manifest) -> None:
    """Backplates need a readable folder with photos (before anything renders), the
    deterministic renderer (the plate replaces what each camera ray that misses sees), and no
    camera motion in a sequence (a 2D plate has no parallax)."""
    bg = m.background
    if bg.kinds.get("backplate", 0.0) <= 0.0:
        return
    field_ = "background.backplate_dir"
    d = Path(bg.backplate_dir).expanduser()
    if not bg.backplate_dir or not d.is_dir():
        raise ManifestError(field_, bg.backplate_dir, "an existing folder of .jpg/.jpeg/.png backplates when "
                            "background.kinds gives 'backplate' a probability above 0")
    try:
        plates = list_backplates(bg.backplate_dir)
    except OSError as exc:
        raise ManifestError(field_, bg.backplate_dir, f"a readable folder ({exc.strerror})") from None
    if not plates:
        raise ManifestError(field_, bg.backplate_dir, "a folder holding at least one .jpg, .jpeg or .png file")
    unreadable = [p.name for p in plates if not os.access(p, os.R_OK)]
    if unreadable:
        raise ManifestError(field_, bg.backplate_dir, f"a folder whose backplates are readable (not: {unreadable[:5]})")
    if m.sequence.frames > 1 and "camera" in m.sequence.vary:
        raise ManifestError("background.kinds", bg.kinds, "no 'backplate' in a sequence whose camera moves "
                            "(sequence.vary has 'camera'; a 2D plate has no parallax): use 'environment' or 'set'")
    if m.sequence.frames > 1 and m.sequence.capture != "keyframes":
        raise ManifestError("background.kinds", bg.kinds, f"no 'backplate' with sequence.capture = "
                            f"{m.sequence.capture!r} (the camera moves or views from several places; a 2D plate "
                            "has no parallax): use 'environment' or 'set'")
    if not m.render.deterministic:
        raise ManifestError("render.deterministic", False, "true when background.kinds gives 'backplate' a "
                            "probability (the plate replaces what each camera sample that misses sees)")


def parse_manifest(data: dict, base_dir: Path | None = None) -> Manifest:
    """Validate a manifest dict. Relative paths (face model, HDR folder) resolve from base_dir."""
    check_document(data)
    if base_dir is not None:
        data = _resolve_paths(data, Path(base_dir))
    m = _parse_section(Manifest, data, "")
    _cross_checks(m)
    return m


# Every manifest field that names a file or folder to read (relative values resolve from the
# manifest's folder; the HTTP service confines them to its allowed directories).
PATH_FIELDS = ("face_model.path", "lights.environment.hdr_dir", "projection.generator", "projection.vgg16",
               "projection.face_parser", "background.backplate_dir")


def map_path_fields(data: dict, fn) -> dict:
    """A deep copy of a manifest dict with fn(field_path, value) applied to every non-empty
    string in PATH_FIELDS (other values and malformed sections are left for validation)."""
    import copy

    data = copy.deepcopy(data)
    for fpath in PATH_FIELDS:
        *sections, key = fpath.split(".")
        node = data
        for sec in sections:
            node = node.get(sec) if isinstance(node, dict) else None
        if isinstance(node, dict) and isinstance(node.get(key), str) and node[key]:
            node[key] = fn(fpath, node[key])
    return data


def _resolve_paths(data: dict, base: Path) -> dict:
    return map_path_fields(data, lambda _f, v: str(base / Path(v).expanduser()))


def load_manifest(path: str | Path) -> Manifest:
    """Load a .toml or .json manifest file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ManifestError("<file>", str(p), f"a readable manifest file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ManifestError("<file>", str(p), f"a UTF-8 text file (byte {exc.start} is "
                            f"0x{raw[exc.start]:02x})") from None
    return parse_manifest(loads_manifest_text(text, "json" if p.suffix.lower() == ".json" else "toml"), p.parent)


def loads_manifest_text(text: str, fmt: str) -> dict:
    head = text[:40] + ("..." if len(text) > 40 else "")
    try:
        if fmt == "json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ManifestError("<document>", head, f"valid {fmt.upper()} ({exc})") from None
    except RecursionError:
        raise ManifestError("<document>", head, f"{fmt.upper()} nested at most {MAX_DEPTH} levels deep") from None
    except ValueError as exc:  # integers beyond Python's digit limit (4300)
        raise ManifestError("<document>", head, f"valid {fmt.upper()} with finite numbers of at most "
                            f"4300 digits ({str(exc).splitlines()[0][:120]})") from None
    if not isinstance(data, dict):
        raise ManifestError("<document>", data, "a table/object at the top level")
    return data

