"""Face-bound strands: eyelashes, eyebrows, moustache and beard (datagen.groom.facial), one
Mitsuba `bsplinecurve` per part with the `hair` BSDF, each with its own segmentation id.

They deform with the face (blinks close the lashes, an open jaw moves the beard): every sample
rebuilds their control points from the posed mesh (FaceStrands.posed) and writes them through
`control_points`. Fixed slots per part, sized from the manifest's upper bounds, unused ones parked
as the scalp's are (hair.py), so identities never rebuild the scene. A part no identity of the job
can grow (facial hair off) is not in the scene at all.
"""

from __future__ import annotations

import numpy as np

from ...groom.facial import BEARD_K, BROW_K, FACE_HAIR_PART_IDS, FACE_HAIR_PRIMS, LASH_K
from ...registry import PartSpec
from .base import SceneContext, SceneContributor
from .hair import FIBRE, HAIR_ORDER, curve_shape, parked_strand
from ..jit_arrays import jit_array



def face_hair_slots(section) -> dict:
    """{part: (slots, control points)} of the enabled face-bound parts."""
    out = {}
    if section.brows.enabled:
        out["brows"] = (2 * int(section.brows.strands[1]), BROW_K)
    if section.lashes.enabled:
        out["lashes"] = (2 * int(section.lashes.upper[1] + section.lashes.lower[1]), LASH_K)
    if section.facial.enabled and any(section.facial.style_probabilities.get(s, 0) > 0 for s in ("moustache", "beard")):
        out["beard"] = (int(section.facial.strands[1]), BEARD_K)
    return out


class FaceHairContributor(SceneContributor):
    name = "face_hair"

    def __init__(self, section):
        self.slots = face_hair_slots(section)
        self.parts = tuple(PartSpec(name=p, id=FACE_HAIR_PART_IDS[p], usd_prim=FACE_HAIR_PRIMS[p]) for p in self.slots)
        self.strand_part_ids = tuple(FACE_HAIR_PART_IDS[p] for p in self.slots)
        self._parked = {p: np.broadcast_to(parked_strand(k), (n, k, 4)).copy() for p, (n, k) in self.slots.items()}
        self.strands = {}  # part -> FaceStrands of the current identity (absent: all parked)
        self.albedo = {p: np.zeros(3, np.float32) for p in self.slots}

    def active(self) -> bool:
        return bool(self.slots)

    def objects(self, mi) -> list:
        return [((HAIR_ORDER[0] + 1 + i,), p, curve_shape(mi, n, k)) for i, (p, (n, k)) in enumerate(self.slots.items())]

    def bind(self, params) -> None:
        for p, (n, k) in self.slots.items():
            got = len(params[f"{p}.control_points"])
            if got != n * k * 4:
                raise RuntimeError(f"{p} shape holds {got // 4} control points, expected {n} x {k}")

    def ground_truth_labels(self) -> list:
        return [(p, FACE_HAIR_PART_IDS[p], self.albedo[p]) for p in self.slots]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        from ...groom.groom import hair_colour

        groom = getattr(identity, "groom", None)
        face = getattr(groom, "face", None) or {}
        self.strands = {}
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        for part, (n, k) in self.slots.items():
            fs = face.get(part)
            if fs is None:
                continue
            if fs.n_strands > n or fs.k != k:
                raise ValueError(f"{part}: {fs.n_strands} x {fs.k} strands do not fit the scene's {n} x {k} slots")
            self.strands[part] = fs
            self.albedo[part] = hair_colour(fs.eumelanin, fs.pheomelanin, FIBRE["azimuthal_roughness"])
            p[f"{part}.bsdf.eumelanin"] = o(mi.Float(float(fs.eumelanin)))
            p[f"{part}.bsdf.pheomelanin"] = o(mi.Float(float(fs.pheomelanin)))

    def posed(self, part: str, points_world: np.ndarray) -> np.ndarray:
        """(slots, k, 4) control points and radii of a part on the posed mesh (parked slots unchanged)."""
        out = self._parked[part].copy()
        fs = self.strands.get(part)
        if fs is not None and fs.n_strands:
            out[: fs.n_strands, :, :3] = fs.posed(points_world)
            out[: fs.n_strands, :, 3] = fs.radius
        return out

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        for part in self.slots:
            ctx.params[f"{part}.control_points"] = jit_array(ctx.mi.Float, self.posed(part, head.points_world).ravel())
