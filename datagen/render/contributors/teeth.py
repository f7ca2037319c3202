"""The mouth's inside: teeth, and gums with the tongue, coloured per vertex per identity
(datagen/mouth.py: enamel shade with a translucent edge, gums, tongue; the identity's
`mouth.vertex_rgb`); wet principled materials (render/materials.py). The oral cavity
("mouth_socket") belongs to the head."""

from __future__ import annotations

import numpy as np

from .base import FaceMeshContributor, SceneContext
from ..jit_arrays import jit_array

MOUTH_PARTS = ("teeth", "gums_tongue")
# Before any identity is set (and for identities without a mouth look).
PLACEHOLDER_RGB = {"teeth": (0.80, 0.76, 0.66), "gums_tongue": (0.55, 0.17, 0.17)}


class TeethContributor(FaceMeshContributor):
    name = "teeth"

    def __init__(self, topology, render_parts):
        super().__init__(topology, render_parts, MOUTH_PARTS)

    def _placeholder(self, g) -> np.ndarray:
        return np.tile(np.asarray(PLACEHOLDER_RGB[g.part], np.float32), (len(g.pos_index), 1))

    def add_attributes(self, mi, g, mesh) -> None:
        mesh.add_attribute("vertex_color", 3, jit_array(mi.Float, self._placeholder(g).ravel()))

    def set_identity(self, ctx: SceneContext, identity) -> None:
        look = getattr(identity, "mouth", None)
        for g in self.groups:
            rgb = self._placeholder(g) if look is None or look.vertex_rgb is None else look.vertex_rgb[g.pos_index]
            ctx.params[f"{g.key}.vertex_color"] = jit_array(ctx.mi.Float, np.ascontiguousarray(rgb, np.float32).ravel())
