"""Plain records handed from stage to stage; shapes are checked where a record is made.

    SampleSpec (sampling) -> IdentityAssets, PosedHead (geometry, appearance)
                          -> RenderedSample (render) -> completed in place (image stages)
                          -> index record + files (writer)

A record holds arrays and plain values only: no renderer, no file handle, no stage state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def expect_shape(what: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    """Raise if `a` does not have `shape` (None matches any size)."""
    a = np.asarray(a)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{what}: expected shape {want}, got {a.shape}")
    return a


@dataclass(frozen=True)
class IdentityAssets:
    """What one identity looks like before expression and pose: built once per identity."""

    index: int
    mesh: np.ndarray  # (V, 3) neutral-expression mesh of this identity, model space, cm
    maps: object  # appearance.AppearanceMaps in the (R, 2R) skin atlas
    iris_rgb: tuple  # linear Rec.709 base colour of the irises
    groom: object = None  # groom.Groom when hair is enabled (model space, rigid with the head)
    body: object = None  # body.assets.BodyAssets when [body] is on (model space torso, garment)
    accessories: object = None  # accessories.assets.Accessories when [accessories] is on (model space)
    eyes: object = None  # eyes.EyeLook when eyes.textured (iris patterns, sclera textures)
    mouth: object = None  # mouth.MouthLook: teeth shade, gums, tongue
    proportions: dict | None = None  # datagen.proportions draw + its plausibility check, when on
    wrinkles: object = None  # wrinkles.WrinkleTemplates when appearance.wrinkles is on

    def __post_init__(self):
        expect_shape("IdentityAssets.mesh", self.mesh, (None, 3))
        expect_shape("IdentityAssets.iris_rgb", np.asarray(self.iris_rgb), (3,))


@dataclass(frozen=True)
class PosedHead:
    """The face model's mesh for one sample: identity + expression, posed in world space."""

    points_world: np.ndarray  # (V, 3) cm
    landmarks_3d: np.ndarray  # (68, 3) cm, the 68 landmark vertices of points_world

    def __post_init__(self):
        expect_shape("PosedHead.points_world", self.points_world, (None, 3))
        expect_shape("PosedHead.landmarks_3d", self.landmarks_3d, (68, 3))


@dataclass
class RenderedSample:
    """One sample's passes and ground truth; image stages add layers and may change status."""

    spec: object  # sampling.SampleSpec
    passes: dict  # layer name -> (H, W[, C]) array, or {part: (H, W)} for part-mask layers
    points_world: np.ndarray  # (V, 3)
    landmarks_2d: np.ndarray  # (68, 2) pixels, corner origin
    landmarks_3d: np.ndarray  # (68, 3) world cm
    landmarks_visible: np.ndarray  # (68,) bool
    env_image: np.ndarray  # (h, w, 3) the environment radiance the sample was lit by
    timings: dict
    status: str = "ok"
    reason: str = ""
    dense: dict | None = None  # dense landmarks (render.dense_landmarks)
    # extra 68-point sets (render.landmark_sets): name -> {xy, xyz_world, visible, on_contour, on_margin}
    landmark_sets: dict = field(default_factory=dict)
    neural: dict | None = None  # projection record (exposure, quality, basis, iterations)
    extra_records: dict = field(default_factory=dict)  # per-sample index fields added by stages
    # USD prim -> geometry a contributor fitted to this sample (the face mask on the posed face),
    # so the writer writes the very surface that was rendered without fitting it again
    posed_meshes: dict = field(default_factory=dict)
    # name -> texture a contributor composed for this sample alone (the eyeballs at its pupil,
    # the wrinkled skin normal map), so the writer's USD looks get the very texels rendered
    sample_textures: dict = field(default_factory=dict)

    def __post_init__(self):
        expect_shape("RenderedSample.points_world", self.points_world, (None, 3))
        expect_shape("RenderedSample.landmarks_2d", self.landmarks_2d, (68, 2))
        expect_shape("RenderedSample.landmarks_3d", self.landmarks_3d, (68, 3))
        expect_shape("RenderedSample.landmarks_visible", self.landmarks_visible, (68,))
        hw = (self.spec.camera.height, self.spec.camera.width)
        for name, a in self.passes.items():
            for part, arr in (a.items() if isinstance(a, dict) else [(None, a)]):
                if arr.shape[:2] != hw:
                    what = f"{name}.{part}" if part else name
                    raise ValueError(f"pass {what}: expected {hw[0]}x{hw[1]} pixels, got {arr.shape}")


def nonfinite_layers(passes: dict) -> list[str]:
    """Names of float layers (or part channels) holding NaN or Inf."""
    return [f"{k}.{c}" if c else k for k, v in passes.items()
            for c, a in (v.items() if isinstance(v, dict) else [("", v)])
            if a.dtype.kind == "f" and not np.all(np.isfinite(a))]


def quarantine_nonfinite(rs: RenderedSample) -> None:
    """Mark a sample quarantined when any layer or its mesh holds NaN/Inf: never written as ok."""
    bad = nonfinite_layers(rs.passes)
    if bad or not np.all(np.isfinite(rs.points_world)):
        rs.status, rs.reason = "quarantined", f"non-finite values in {bad or ['mesh points']}"
