"""Scene contributors: each adds its objects to the one Mitsuba scene and keeps them current.

Adding one (hair, torso, garments, accessories, sets) = a module here with a SceneContributor
subclass, plus one line in `build_contributors`, which builds it from its own manifest section.
See base.py for the contract.
"""

from __future__ import annotations

from .background import BACKGROUND_PART_ID, SET_PART_ID, BackgroundContributor
from .base import FaceMeshContributor, MeshGroup, SceneContext, SceneContributor, build_groups
from .eyes import EyesContributor
from .hair import HAIR_PART_ID, HairContributor
from .head import HeadContributor
from .lights import PARKED_RECTANGLE, LightsContributor
from .teeth import TeethContributor

__all__ = ["SceneContributor", "FaceMeshContributor", "SceneContext", "MeshGroup", "build_groups",
           "HeadContributor", "EyesContributor", "TeethContributor", "LightsContributor",
           "PARKED_RECTANGLE", "HairContributor", "HAIR_PART_ID", "build_contributors",
           "BackgroundContributor", "BACKGROUND_PART_ID", "SET_PART_ID"]


def build_contributors(m, topology) -> list[SceneContributor]:
    """The contributors a manifest switches on, in scene order (meshes before lights)."""
    parts = list(m.render.parts)
    found = [HeadContributor(topology, parts, m.appearance.texture_resolution),
             EyesContributor(topology, parts),
             TeethContributor(topology, parts)]
    found = [c for c in found if c.active()]  # skip rule: parts switched off are not in the scene
    if m.hair.enabled:
        found.append(HairContributor(m.hair))
    if any(m.background.kinds.get(k, 0.0) > 0 for k in ("backplate", "set")):  # default: nothing added
        found.append(BackgroundContributor(m.background, m.lights.environment.resolution))
    found.append(LightsContributor(m.lights.point.count[1], m.lights.area.count[1], m.lights.environment.resolution))
    return found
