"""The eyes: ICT's "sclera" object is the clear outer shell (cornea and wet layer), rendered as
a dielectric; its "iris" object is the whole eyeball.

With eyes.textured (the default) the eyeball's colour is a texture in its own UV tile: the
identity's iris pattern and sclera (datagen/eyes.py), recomposed per sample for the sample's
pupil (only when identity or pupil changed). Without it, per-vertex colours by the angle from
the eye's axis (pupil, iris in the identity's colour, limbal ring, sclera)."""

from __future__ import annotations

import numpy as np

from ..materials import PART_MATERIALS, eyeball_colours
from .base import FaceMeshContributor, SceneContext

EYE_PARTS = ("eye_left", "eye_right")
DEFAULT_IRIS_RGB = (0.25, 0.13, 0.06)
SIDE = {"M_IrisLeft": "left", "M_IrisRight": "right"}


class EyesContributor(FaceMeshContributor):
    name = "eyes"

    def __init__(self, topology, render_parts, textured: bool = False, texture_resolution: int = 256):
        super().__init__(topology, render_parts, EYE_PARTS)
        self.textured = bool(textured)
        self.tex_res = int(texture_resolution)
        self._look = None
        self._shown = None  # (identity look, pupil) of the textures in the scene

    def _eyeballs(self):
        return [g for g in self.groups if PART_MATERIALS.get(g.material, {}).get("base_color") == "vertex_color"]

    def group_bsdf(self, mi, g):
        if self.textured and g in self._eyeballs():
            p = {k: v for k, v in PART_MATERIALS[g.material].items() if k != "base_color"}
            r = self.tex_res
            return mi.load_dict({"type": "principled", **p, "base_color": {
                "type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "clamp",
                "data": mi.TensorXf(np.full((r, r, 3), 0.5, np.float32))}})
        return super().group_bsdf(mi, g)

    def add_attributes(self, mi, g, mesh) -> None:
        if not self.textured and g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], DEFAULT_IRIS_RGB)
            mesh.add_attribute("vertex_color", 3, mi.Float(col.ravel()))

    def set_identity(self, ctx: SceneContext, identity) -> None:
        if self.textured:
            if identity.eyes is None:
                raise ValueError("eyes.textured is on but the identity carries no eye look (GeometryStage builds it)")
            self._look = identity.eyes
            return
        for g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], identity.iris_rgb)
            ctx.params[f"{g.key}.vertex_color"] = ctx.mi.Float(col.ravel())

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        super().set_sample(ctx, spec, head)
        if not self.textured:
            return
        if spec is None or spec.pupil_mm is None:
            raise ValueError("textured eyes need the sample's pupil (SampleSpec.pupil_mm)")
        shown = (self._look, float(spec.pupil_mm))
        if self._shown is not None and self._shown[0] is shown[0] and self._shown[1] == shown[1]:
            return
        for g in self._eyeballs():
            tex = self._look.texture(SIDE[g.material], spec.pupil_mm)
            ctx.params[f"{g.key}.bsdf.base_color.data"] = ctx.mi.TensorXf(tex)
        self._shown = shown
