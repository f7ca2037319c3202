"""The teeth: one enamel-like principled material (render/materials.py)."""

from __future__ import annotations

from .base import FaceMeshContributor


class TeethContributor(FaceMeshContributor):
    name = "teeth"

    def __init__(self, topology, render_parts):
        super().__init__(topology, render_parts, ("teeth",))
