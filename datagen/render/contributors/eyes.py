"""The eyes: ICT's "sclera" object is the clear outer shell (cornea and wet layer), rendered as
a dielectric; its "iris" object is the whole eyeball, coloured per vertex by the angle from the
eye's axis (pupil, iris in the identity's colour, limbal ring, sclera)."""

from __future__ import annotations

from ..materials import PART_MATERIALS, eyeball_colours
from .base import FaceMeshContributor, SceneContext

EYE_PARTS = ("eye_left", "eye_right")
DEFAULT_IRIS_RGB = (0.25, 0.13, 0.06)


class EyesContributor(FaceMeshContributor):
    name = "eyes"

    def __init__(self, topology, render_parts):
        super().__init__(topology, render_parts, EYE_PARTS)

    def _eyeballs(self):
        return [g for g in self.groups if PART_MATERIALS.get(g.material, {}).get("base_color") == "vertex_color"]

    def add_attributes(self, mi, g, mesh) -> None:
        if g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], DEFAULT_IRIS_RGB)
            mesh.add_attribute("vertex_color", 3, mi.Float(col.ravel()))

    def set_identity(self, ctx: SceneContext, identity) -> None:
        for g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], identity.iris_rgb)
            ctx.params[f"{g.key}.vertex_color"] = ctx.mi.Float(col.ravel())
