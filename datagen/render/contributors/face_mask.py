"""Face masks: datagen.accessories.face_mask's sheet and ear loops in the scene, re-fitted per sample.

One fixed slot (face_mask.grid_sizes: the sheet's grid and four ear-loop tubes), whatever the
draw; an identity without a mask parks it 1 km below the head. Per identity: the fabric tile
(dye, grain, print). Per sample: the mask re-fitted to the posed face in the head's frame (it
follows the jaw and the expression), posed with the head, smooth vertex normals.

Material: `principled` with sheen inside `twosided` (the sheet's inside shows at its edges):
Mitsuba 3 has no cloth BSDF; sheen brightens the fibres at grazing angles, a high roughness
keeps the non-woven / woven fabric matte. The pleats are geometry (face_mask.py), so they shade
and cast their own small shadows.

Ground truth: `ground_truth_labels` names it (segmentation id FACE_MASK_PART_ID); the face under
it stays in the face's `amodal.*` mask; landmarks under it count as occluded (the visibility ray
stops at the mask). It is a `mesh_triangle_keys` shape: the writer puts the very face list of
the sample's fit in the USD (/World/Accessories/FaceMask).
"""

from __future__ import annotations

import numpy as np

from ...accessories.face_mask import TEXTURE_RES, grid_sizes
from ...accessories.names import FACE_MASK_PART_ID, FACE_MASK_PRIM
from ...registry import PartSpec
from .base import SceneContext, SceneContributor, parked_points
from ..jit_arrays import jit_array

MASK_KEY = "face_mask"
MASK_ORDER = (1 << 28, 3)  # after the glasses, before hair and the lights
FABRIC = {"roughness": 0.9, "specular": 0.15, "sheen": 0.8, "sheen_tint": 0.3}


class FaceMaskContributor(SceneContributor):
    name = "face_mask"
    parts = (PartSpec(name="face_mask", id=FACE_MASK_PART_ID, usd_prim="/World/Accessories/FaceMask"),)
    mesh_triangle_keys = (MASK_KEY,)

    def __init__(self):
        self.sizes = grid_sizes()
        self.mask = None
        self._bsdf_prefix = None
        self._posed = {}

    def objects(self, mi) -> list:
        nv, nf = self.sizes
        tex = {"type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "clamp",
               "data": jit_array(mi.TensorXf, np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32))}
        bsdf = mi.load_dict({"type": "twosided", "bsdf": {"type": "principled", "base_color": tex, **FABRIC}})
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(MASK_KEY, nv, nf, props=props, has_vertex_normals=True, has_vertex_texcoords=True)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, parked_points(nv).ravel())
        p["vertex_normals"] = jit_array(mi.Float, np.tile(np.array([0, 0, 1], np.float32), nv))
        p["vertex_texcoords"] = jit_array(mi.Float, np.zeros(nv * 2, np.float32))
        p["faces"] = jit_array(mi.UInt32, (np.arange(nf * 3, dtype=np.uint32) % nv))
        p.update()
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, np.full(nf, -1.0, np.float32)))
        return [(MASK_ORDER + (0,), MASK_KEY, mesh)]

    def bind(self, params) -> None:
        keys = [k for k in params.keys() if k.startswith(f"{MASK_KEY}.bsdf.") and k.endswith("base_color.data")]
        if len(keys) != 1:
            raise RuntimeError(f"face mask texture parameter not found ({keys})")
        self._bsdf_prefix = keys[0]

    def ground_truth_labels(self) -> list:
        return [(MASK_KEY, FACE_MASK_PART_ID, None)]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        acc = getattr(identity, "accessories", None)
        if acc is None:
            raise ValueError("accessories are enabled but the identity carries none (GeometryStage builds them)")
        self.mask = acc.face_mask
        if self.mask is not None:
            ctx.params[self._bsdf_prefix] = jit_array(ctx.mi.TensorXf, np.ascontiguousarray(self.mask.texture))

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        from ...accessories.assets import posed_face_mask
        from ..scene import vertex_normals

        mi, p = ctx.mi, ctx.params
        self._posed = {}
        if self.mask is None:
            p[f"{MASK_KEY}.vertex_positions"] = jit_array(mi.Float, parked_points(self.sizes[0]).ravel())
            return
        g = posed_face_mask(self.mask, spec, head.points_world)
        self._posed = {FACE_MASK_PRIM: g}
        if (len(g.points), len(g.faces)) != self.sizes:
            raise ValueError("face mask geometry does not fit the scene's slot")
        p[f"{MASK_KEY}.faces"] = jit_array(mi.UInt32, g.faces.ravel())
        p[f"{MASK_KEY}.vertex_positions"] = jit_array(mi.Float, g.points.ravel())
        p[f"{MASK_KEY}.vertex_normals"] = jit_array(mi.Float, vertex_normals(g.points, g.faces.astype(np.int64)).ravel())
        p[f"{MASK_KEY}.vertex_texcoords"] = jit_array(mi.Float, g.uv.ravel())

    def posed_meshes(self) -> dict:
        return dict(self._posed)
