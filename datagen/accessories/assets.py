"""One identity's accessories: the draws (STAGE_ACCESSORIES; the mask's STAGE_FACE_MASK, by
identity index) and geometry.

    make_accessories(m, identity_index, mesh, topology) -> Accessories     once per identity
    posed_face_mask(acc, spec, points_world) -> FaceMaskGeometry (world)   per sample
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..facemodel import PART_ID
from ..landmarks import vertex_normals
from ..sampling import STAGE_ACCESSORIES, STAGE_EARRINGS, STAGE_FACE_MASK, STAGE_HEADWEAR, stage_rng
from .earrings import Earrings, fit_earrings, sample_earrings
from .face_mask import FaceMaskGeometry, FaceMaskParams, fit_face_mask, mask_texture, sample_face_mask
from .glasses import Glasses, GlassesParams, fit_glasses
from .headwear import Headwear, fit_headwear, headwear_texture, sample_headwear

# Frame colours (linear): black, tortoiseshell brown, gunmetal, gold-ish, clear-ish grey.
FRAME_COLOURS = ((0.015, 0.015, 0.015), (0.10, 0.04, 0.015), (0.12, 0.12, 0.13), (0.45, 0.33, 0.12),
                 (0.35, 0.35, 0.37))
SUN_TINTS = ((0.08, 0.08, 0.08), (0.12, 0.09, 0.05), (0.06, 0.09, 0.07))


@dataclass(frozen=True)
class FaceMask:
    """A mask's draw and what fitting it per sample needs (the geometry follows each posed face)."""

    params: FaceMaskParams
    texture: np.ndarray  # (TEXTURE_RES, TEXTURE_RES, 3) linear albedo
    landmarks68: np.ndarray  # (68,) vertex ids
    skin_vertices: np.ndarray  # face and head/neck vertex ids (the hull's candidates)
    skin_triangles: np.ndarray  # (T, 3) the same skin's triangles (the ear loops keep clear of them)


@dataclass(frozen=True)
class Accessories:
    glasses: Glasses | None
    face_mask: FaceMask | None = None
    earrings: Earrings | None = None
    headwear: Headwear | None = None

    def record(self) -> dict:
        out = {"glasses": self.glasses.params.to_dict() if self.glasses is not None else None}
        if self.face_mask is not None:  # no key without a mask: records of jobs without masks keep their bytes
            out["face_mask"] = self.face_mask.params.to_dict()
        if self.earrings is not None:  # likewise
            out["earrings"] = self.earrings.params.to_dict()
        if self.headwear is not None:  # likewise
            out["headwear"] = self.headwear.params.to_dict()
        return out


def _u(rng, r) -> float:
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def sample_glasses(section, seed: int, identity_index: int) -> GlassesParams | None:
    rng = stage_rng(seed, STAGE_ACCESSORIES, identity_index)
    wears = rng.uniform() < section.glasses_probability
    sun = bool(rng.uniform() < section.sunglasses_probability)
    rim = section.rim_shapes[int(rng.integers(len(section.rim_shapes)))]
    colour = FRAME_COLOURS[int(rng.integers(len(FRAME_COLOURS)))]
    tint = SUN_TINTS[int(rng.integers(len(SUN_TINTS)))] if sun else tuple(rng.uniform(0.9, 0.97, 3).tolist())
    p = GlassesParams(rim=rim, lens_width_cm=_u(rng, section.lens_width_cm),
                      lens_height_cm=_u(rng, section.lens_height_cm),
                      frame_radius_cm=_u(rng, section.frame_radius_cm), frame_rgb=colour,
                      frame_roughness=_u(rng, [0.15, 0.5]), sunglasses=sun, tint_rgb=tuple(tint))
    return p if wears else None


def _skin_triangles(topology) -> np.ndarray:
    """(T, 3) the face and head/neck triangles: the skin accessories sit on."""
    return topology.triangles[np.isin(topology.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]


def make_face_mask(section, seed: int, identity_index: int, topology) -> FaceMask | None:
    if section.face_mask_probability <= 0.0:  # no draw at all: the job's other draws are untouched
        return None
    rng = stage_rng(seed, STAGE_FACE_MASK, identity_index)
    params = sample_face_mask(rng, section.face_mask_probability, list(section.mask_kinds))
    if params is None:
        return None
    tris = _skin_triangles(topology)
    return FaceMask(params=params, texture=mask_texture(params, rng), landmarks68=np.asarray(topology.landmarks68),
                    skin_vertices=np.unique(tris), skin_triangles=tris)


def make_earrings(section, seed: int, identity_index: int, mesh: np.ndarray, topology) -> Earrings | None:
    """The pair on the identity's neutral head (rigid with the head: expressions barely move lobes)."""
    if section.earring_probability <= 0.0:  # no draw at all: the job's other draws are untouched
        return None
    rng = stage_rng(seed, STAGE_EARRINGS, identity_index)
    params = sample_earrings(rng, section.earring_probability, list(section.earring_kinds))
    if params is None:
        return None
    tris = _skin_triangles(topology)
    return fit_earrings(params, mesh, vertex_normals(mesh, tris), tris)


def make_headwear(section, seed: int, identity_index: int, mesh: np.ndarray, topology) -> Headwear | None:
    """The beanie or cap on the identity's neutral head (rigid with the head)."""
    if section.headwear_probability <= 0.0:  # no draw at all: the job's other draws are untouched
        return None
    rng = stage_rng(seed, STAGE_HEADWEAR, identity_index)
    params = sample_headwear(rng, section.headwear_probability, list(section.headwear_kinds))
    if params is None:
        return None
    return fit_headwear(params, headwear_texture(params, rng), mesh, _skin_triangles(topology), topology.landmarks68)


def make_accessories(m, identity_index: int, mesh: np.ndarray, topology) -> Accessories:
    params = sample_glasses(m.accessories, m.job.seed, identity_index)
    mask = make_face_mask(m.accessories, m.job.seed, identity_index, topology)
    ear = make_earrings(m.accessories, m.job.seed, identity_index, mesh, topology)
    hat = make_headwear(m.accessories, m.job.seed, identity_index, mesh, topology)
    if params is None:
        return Accessories(glasses=None, face_mask=mask, earrings=ear, headwear=hat)
    tris = _skin_triangles(topology)
    return Accessories(glasses=fit_glasses(params, mesh, topology.landmarks68, np.unique(tris), tris), face_mask=mask,
                       earrings=ear, headwear=hat)


def posed_face_mask(mask: FaceMask, spec, points_world: np.ndarray) -> FaceMaskGeometry:
    """The mask fitted to one sample's posed face (in the head's frame: it follows the jaw and the
    expression), then posed with the head: world-space points. The renderer's fit travels to the
    writer in RenderedSample.posed_meshes."""
    from ..facemodel import pose_points

    r = np.asarray(spec.head_rotation, np.float64)
    t = np.asarray(spec.head_translation, np.float64)
    local = np.einsum("vi,ij->vj", np.asarray(points_world, np.float64) - t, r, optimize=False)  # R^T (p - t)
    g = fit_face_mask(mask.params, local, mask.landmarks68, mask.skin_vertices, mask.skin_triangles)
    return FaceMaskGeometry(points=pose_points(g.points, r, t), faces=g.faces, uv=g.uv, sheet_vertices=g.sheet_vertices)
