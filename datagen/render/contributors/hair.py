"""Scalp hair: the identity's groom (datagen.groom) as one Mitsuba `bsplinecurve` shape with the
`hair` BSDF (Chiang et al. 2016 fibre scattering, coloured by melanin).

Fixed slots: the shape holds hair.strands[1] strands of hair.points_per_strand control points (fewer
under the job's level of detail: groom.lod_slots, groom.lod_points),
however many the identity grows, so changing identity never rebuilds the scene. Strands an
identity lacks are parked 1 km below the head (a 1.5 cm segment of radius 1 um, blocking nothing
the camera sees). Per identity the groom's model-space control points, radii and melanin are
kept; per sample they are posed with the head's rotation and translation (p = R p + t, the rigid
part of the head's pose; expressions do not move hair) and written through `control_points`.

Ground truth: `ground_truth_labels` names the shape's part (segmentation id HAIR_PART_ID) and
the albedo its pixels carry (render/passes.py); hair pixels have no triangle (triangle_id -1).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from ...facemodel import pose_points
from ...groom.groom import HAIR_PART_ID  # 64 = registry.FIRST_FREE_PART_ID, the first beyond the face model's
from ...registry import PartSpec
from .base import PARK_Y_CM, SceneContext, SceneContributor
from ..jit_arrays import jit_array

HAIR_KEY = "hair"
# After every mesh, before the lights (LIGHTS_ORDER = (1 << 30,)).
HAIR_ORDER = (1 << 29,)
PARK_RADIUS_CM = 1e-4
# Fibre optics (Mitsuba `hair` BSDF); melanin comes per identity from its groom.
FIBRE = {"longitudinal_roughness": 0.25, "azimuthal_roughness": 0.3, "scale_tilt": 2.0, "int_ior": 1.55}


def parked_strand(k: int) -> np.ndarray:
    """(k, 4) x, y, z, radius of an unused slot: short, thin, far below the head."""
    out = np.zeros((k, 4), np.float32)
    out[:, 0] = np.linspace(0.0, 1.5, k)
    out[:, 1] = PARK_Y_CM
    out[:, 3] = PARK_RADIUS_CM
    return out


def curve_shape(mi, slots: int, k: int):
    """A `bsplinecurve` of `slots` parked strands of k control points with the hair BSDF.

    Mitsuba loads curves from a text file: "x y z radius" per control point, a blank line
    between strands. Its content only fixes the structure; set_identity fills the values."""
    fd, path = tempfile.mkstemp(suffix=".txt", prefix="datagen-hair-")
    try:
        block = "\n".join(" ".join(f"{v:.6g}" for v in row) for row in parked_strand(k))
        with os.fdopen(fd, "w") as f:
            f.write(("\n\n".join([block] * slots)) + "\n")
        return mi.load_dict({"type": "bsplinecurve", "filename": path,
                             "bsdf": {"type": "hair", "eumelanin": 1.3, "pheomelanin": 0.2, **FIBRE}})
    finally:
        os.unlink(path)


class HairContributor(SceneContributor):
    name = "hair"
    parts = (PartSpec(name="hair", id=HAIR_PART_ID, usd_prim="/World/Hair"),)
    strand_part_ids = (HAIR_PART_ID,)  # sub-pixel strands: the denoiser's guides are averaged around them

    def __init__(self, section, footprint_cm: float = 0.0):
        from ...groom.groom import lod_points, lod_slots

        # The job's level of detail sets the slots (strands traced, control points) once per job.
        self.slots = lod_slots(section, footprint_cm)
        self.k = lod_points(section, footprint_cm)
        self._parked = np.broadcast_to(parked_strand(self.k), (self.slots, self.k, 4)).copy()
        self._model = self._parked.copy()  # (slots, k, 4): model-space x, y, z and radius
        self._n = 0  # strands of the current identity
        self.albedo = np.zeros(3, np.float32)
        self.groom = None

    def objects(self, mi) -> list:
        return [(HAIR_ORDER, HAIR_KEY, curve_shape(mi, self.slots, self.k))]

    def bind(self, params) -> None:
        n = len(params[f"{HAIR_KEY}.control_points"])
        if n != self.slots * self.k * 4:
            raise RuntimeError(f"hair shape holds {n // 4} control points, expected {self.slots} x {self.k}")

    def ground_truth_labels(self) -> list:
        """[(scene key, part id, albedo rgb)]: shapes the exact casts label by part."""
        return [(HAIR_KEY, HAIR_PART_ID, self.albedo)]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        from ...groom.groom import hair_colour

        groom = getattr(identity, "groom", None)
        if groom is None:
            raise ValueError("hair is enabled but the identity carries no groom (GeometryStage builds it)")
        if groom.points.shape[1] != self.k or groom.n_strands > self.slots:
            raise ValueError(f"groom of {groom.points.shape[:2]} strands x points does not fit the scene's "
                             f"{self.slots} x {self.k} slots")
        n = groom.n_strands
        self._model = self._parked.copy()
        self._model[:n, :, :3] = groom.points
        self._model[:n, :, 3] = groom.radius
        self._n = n
        self.groom = groom
        self.albedo = hair_colour(groom.eumelanin, groom.pheomelanin, FIBRE["azimuthal_roughness"])
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        p[f"{HAIR_KEY}.bsdf.eumelanin"] = o(mi.Float(float(groom.eumelanin)))
        p[f"{HAIR_KEY}.bsdf.pheomelanin"] = o(mi.Float(float(groom.pheomelanin)))

    def posed(self, spec) -> np.ndarray:
        """(slots, k, 4) world control points and radii of the sample (parked slots unchanged)."""
        out = self._model.copy()
        n = self._n
        if n:
            pts = pose_points(self._model[:n, :, :3].reshape(-1, 3), spec.head_rotation, spec.head_translation)
            out[:n, :, :3] = pts.reshape(n, self.k, 3)
        return out

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        if spec is None:
            raise ValueError("hair follows the head's pose: set_geometry needs the sample's spec")
        ctx.params[f"{HAIR_KEY}.control_points"] = jit_array(ctx.mi.Float, self.posed(spec).ravel())
