"""Headwear: datagen.accessories.headwear's beanie, cap or headscarf in the scene, rigid with the head.

One fixed slot (headwear.sizes: crown, brim and button grids, all kinds alike), whatever the
draw; an identity without headwear parks it 1 km below the head. Per identity: the fitted hat
(head frame) and its knit or twill texture. Per sample: posed with the head's rigid transform,
as the glasses and earrings are; smooth vertex normals of the posed mesh.

Material: `principled` with sheen inside `twosided` (the cuff's and brim's undersides show),
as the face mask and garment: Mitsuba 3 has no cloth BSDF; sheen brightens the fibres at grazing
angles, a high roughness keeps wool and cotton matte; the rib knit / twill is in the albedo
texture (headwear.headwear_texture), the cuff, seams, brim and button are geometry.

Ground truth: `ground_truth_labels` names it (segmentation id HEADWEAR_PART_ID); the scalp and
the hair under it stay in their `amodal.*` masks; landmarks under it count as occluded (the
visibility ray stops at it). It is a `mesh_triangle_keys` shape: the writer puts the same face
list in the USD (/World/Accessories/Headwear). The hair under the hat is not in the scene: the
identity's groom is already trimmed (GeometryStage.hair_under_headwear).
"""

from __future__ import annotations

import numpy as np

from ...accessories.headwear import TEXTURE_RES, grid_faces, sizes
from ...accessories.names import HEADWEAR_PART_ID
from ...facemodel import pose_points
from ...registry import PartSpec
from .base import SceneContext, SceneContributor, parked_points
from ..jit_arrays import jit_array

HEADWEAR_KEY = "headwear"
HEADWEAR_ORDER = (1 << 28, 5)  # after the earrings, before hair and the lights
SPECULAR = 0.15  # a plain float in Mitsuba's principled (not a texture): one for both kinds
FABRIC = {"beanie": {"roughness": 0.95, "sheen": 1.0, "sheen_tint": 0.4},
          "cap": {"roughness": 0.85, "sheen": 0.25, "sheen_tint": 0.2}}
# The headscarf's cloth by its fabric: matte cotton, silk smoother with a brighter tinted sheen.
SCARF_FABRIC = {"cotton": {"roughness": 0.9, "sheen": 0.5, "sheen_tint": 0.3},
                "silk": {"roughness": 0.45, "sheen": 0.8, "sheen_tint": 0.7}}


def fabric(params) -> dict:
    """The principled's roughness and sheen for one hat's params."""
    return SCARF_FABRIC[params.scarf["fabric"]] if params.kind == "headscarf" else FABRIC[params.kind]


class HeadwearContributor(SceneContributor):
    name = "headwear"
    parts = (PartSpec(name="headwear", id=HEADWEAR_PART_ID, usd_prim="/World/Accessories/Headwear"),)
    mesh_triangle_keys = (HEADWEAR_KEY,)

    def __init__(self):
        self.sizes = sizes()
        self.hat = None
        self._prefix = None

    def objects(self, mi) -> list:
        nv, nf = self.sizes
        tex = {"type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "repeat",
               "data": jit_array(mi.TensorXf, np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32))}
        bsdf = mi.load_dict({"type": "twosided", "bsdf": {"type": "principled", "base_color": tex,
                                                          "specular": SPECULAR, **FABRIC["beanie"]}})
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(HEADWEAR_KEY, nv, nf, props=props, has_vertex_normals=True, has_vertex_texcoords=True)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, parked_points(nv).ravel())
        p["vertex_normals"] = jit_array(mi.Float, np.tile(np.array([0, 0, 1], np.float32), nv))
        p["vertex_texcoords"] = jit_array(mi.Float, np.zeros(nv * 2, np.float32))
        p["faces"] = jit_array(mi.UInt32, grid_faces().ravel())
        p.update()
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, np.full(nf, -1.0, np.float32)))
        return [(HEADWEAR_ORDER + (0,), HEADWEAR_KEY, mesh)]

    def bind(self, params) -> None:
        keys = [k for k in params.keys() if k.startswith(f"{HEADWEAR_KEY}.bsdf.") and k.endswith("base_color.data")]
        if len(keys) != 1:
            raise RuntimeError(f"headwear texture parameter not found ({keys})")
        self._prefix = keys[0][: -len("base_color.data")]

    def ground_truth_labels(self) -> list:
        return [(HEADWEAR_KEY, HEADWEAR_PART_ID, None)]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        acc = getattr(identity, "accessories", None)
        if acc is None:
            raise ValueError("accessories are enabled but the identity carries none (GeometryStage builds them)")
        self.hat = h = acc.headwear
        if h is None:
            return
        if (len(h.points), len(h.faces)) != self.sizes:
            raise ValueError("headwear geometry does not fit the scene's slot")
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        p[self._prefix + "base_color.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(h.texture))
        for k, v in fabric(h.params).items():
            p[self._prefix + f"{k}.value"] = o(mi.Float(float(v)))
        p[f"{HEADWEAR_KEY}.vertex_texcoords"] = jit_array(mi.Float, h.uv.ravel())

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        from ..scene import vertex_normals

        mi, p = ctx.mi, ctx.params
        if self.hat is None:
            p[f"{HEADWEAR_KEY}.vertex_positions"] = jit_array(mi.Float, parked_points(self.sizes[0]).ravel())
            return
        pts = pose_points(self.hat.points, spec.head_rotation, spec.head_translation).astype(np.float32)
        p[f"{HEADWEAR_KEY}.vertex_positions"] = jit_array(mi.Float, pts.ravel())
        p[f"{HEADWEAR_KEY}.vertex_normals"] = jit_array(mi.Float, 
            vertex_normals(pts, self.hat.faces.astype(np.int64)).astype(np.float32).ravel())
