"""Scene contributors: each adds its objects to the one Mitsuba scene and keeps them current.

Adding one (hair, torso, garments, accessories, sets) = a module here with a SceneContributor
subclass, plus one line in `build_contributors`, which builds it from its own manifest section.
See base.py for the contract.
"""

from __future__ import annotations

from .body import GARMENT_PART_ID, TORSO_PART_ID, BodyContributor
from .glasses import GlassesContributor
from .face_mask import FaceMaskContributor
from .earrings import EarringsContributor
from .headwear import HeadwearContributor
from .background import BACKGROUND_PART_ID, SET_PART_ID, BackgroundContributor
from .base import FaceMeshContributor, MeshGroup, SceneContext, SceneContributor, build_groups
from .eyes import EyesContributor
from .face_hair import FACE_HAIR_PART_IDS, FaceHairContributor
from .hair import HAIR_PART_ID, HairContributor
from .head import HeadContributor
from .lights import PARKED_RECTANGLE, LightsContributor
from .teeth import TeethContributor

__all__ = ["SceneContributor", "FaceMeshContributor", "SceneContext", "MeshGroup", "build_groups",
           "HeadContributor", "EyesContributor", "TeethContributor", "LightsContributor",
           "PARKED_RECTANGLE", "HairContributor", "HAIR_PART_ID", "FaceHairContributor", "FACE_HAIR_PART_IDS",
           "build_contributors", "BodyContributor", "TORSO_PART_ID", "GARMENT_PART_ID", "GlassesContributor",
           "FaceMaskContributor", "EarringsContributor", "HeadwearContributor",
           "BackgroundContributor", "BACKGROUND_PART_ID", "SET_PART_ID"]


def build_contributors(m, topology) -> list[SceneContributor]:
    """The contributors a manifest switches on, in scene order (meshes before lights)."""
    parts = list(m.rendered_parts)  # without the lash card under strand lashes
    found = [HeadContributor(topology, parts, m.appearance.texture_resolution),
             EyesContributor(topology, parts, m.eyes.textured, m.eyes.texture_resolution),
             TeethContributor(topology, parts)]
    found = [c for c in found if c.active()]  # skip rule: parts switched off are not in the scene
    if m.body.enabled:
        found.append(BodyContributor(topology, m.clothing.enabled, tuple(m.clothing.kinds)))
    if m.accessories.enabled:
        found.append(GlassesContributor())
        if m.accessories.face_mask_probability > 0:  # default 0: nothing added, nothing costs
            found.append(FaceMaskContributor())
        if m.accessories.earring_probability > 0:  # default 0: nothing added, nothing costs
            found.append(EarringsContributor())
        if m.accessories.headwear_probability > 0:  # default 0: nothing added, nothing costs
            found.append(HeadwearContributor())
    if m.hair.enabled:
        from ...groom.groom import pixel_footprint_cm

        found.append(HairContributor(m.hair, pixel_footprint_cm(m.camera)))
        face_hair = FaceHairContributor(m.hair)
        if face_hair.active():
            found.append(face_hair)
    if any(m.background.kinds.get(k, 0.0) > 0 for k in ("backplate", "set")):  # default: nothing added
        found.append(BackgroundContributor(m.background, m.lights.environment.resolution))
    found.append(LightsContributor(m.lights.point.count[1], m.lights.area.count[1], m.lights.environment.resolution))
    return found
