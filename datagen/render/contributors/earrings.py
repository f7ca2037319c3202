"""Earrings: datagen.accessories.earrings' pair in the scene, rigid with the head.

One fixed slot (earrings.sizes: two vertex grids, studs and hoops alike), whatever the draw; an
identity without earrings parks it 1 km below the head. Per identity: the fitted pair (head
frame, analytic normals) and the metal (`roughconductor` with Mitsuba's Au or Ag eta/k, earrings.METAL_ETA_K, and the
draw's roughness). Per sample: posed with the head's rigid transform, as the glasses are.

Ground truth: `ground_truth_labels` names it (segmentation id EARRINGS_PART_ID; albedo the metal's
normal-incidence reflectance F0, since a conductor has no diffuse albedo and the BSDF's
eval_diffuse_reflectance of a rough conductor is a view-dependent lobe value); the lobe under a stud stays in the face's `amodal.*` mask. It is a `mesh_triangle_keys`
shape: the writer puts the same face list in the USD (/World/Accessories/Earrings).
"""

from __future__ import annotations

import numpy as np

from ...accessories.earrings import METAL_ETA_K, grid_faces, metal_f0, sizes
from ...accessories.names import EARRINGS_PART_ID
from ...facemodel import pose_points
from ...registry import PartSpec
from .base import SceneContext, SceneContributor, parked_points
from ..jit_arrays import jit_array

EARRINGS_KEY = "earrings"
EARRINGS_ORDER = (1 << 28, 4)  # after the face mask, before hair and the lights


class EarringsContributor(SceneContributor):
    name = "earrings"
    parts = (PartSpec(name="earrings", id=EARRINGS_PART_ID, usd_prim="/World/Accessories/Earrings"),)
    mesh_triangle_keys = (EARRINGS_KEY,)

    def __init__(self):
        self.sizes = sizes()
        self.earrings = None
        self.albedo = None  # the worn metal's normal-incidence reflectance

    def objects(self, mi) -> list:
        nv, nf = self.sizes
        bsdf = mi.load_dict({"type": "roughconductor", "material": "Au", "alpha": 0.1})
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(EARRINGS_KEY, nv, nf, props=props, has_vertex_normals=True)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, parked_points(nv).ravel())
        p["vertex_normals"] = jit_array(mi.Float, np.tile(np.array([0, 0, 1], np.float32), nv))
        p["faces"] = jit_array(mi.UInt32, grid_faces().ravel())
        p.update()
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, np.full(nf, -1.0, np.float32)))
        return [(EARRINGS_ORDER + (0,), EARRINGS_KEY, mesh)]

    def ground_truth_labels(self) -> list:
        return [(EARRINGS_KEY, EARRINGS_PART_ID, self.albedo)]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        acc = getattr(identity, "accessories", None)
        if acc is None:
            raise ValueError("accessories are enabled but the identity carries none (GeometryStage builds them)")
        self.earrings = e = acc.earrings
        if e is None:
            return
        if (len(e.points), len(e.faces)) != self.sizes:
            raise ValueError("earring geometry does not fit the scene's slot")
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        eta, k = METAL_ETA_K[e.params.metal]
        self.albedo = metal_f0(e.params.metal)
        p[f"{EARRINGS_KEY}.bsdf.eta.value"] = o(jit_array(mi.Color3f, *eta))
        p[f"{EARRINGS_KEY}.bsdf.k.value"] = o(jit_array(mi.Color3f, *k))
        p[f"{EARRINGS_KEY}.bsdf.alpha.value"] = o(mi.Float(float(e.params.roughness)))

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        mi, p = ctx.mi, ctx.params
        if self.earrings is None:
            p[f"{EARRINGS_KEY}.vertex_positions"] = jit_array(mi.Float, parked_points(self.sizes[0]).ravel())
            return
        r = np.asarray(spec.head_rotation, np.float64)
        p[f"{EARRINGS_KEY}.vertex_positions"] = jit_array(mi.Float, 
            pose_points(self.earrings.points, r, spec.head_translation).ravel())
        n = np.einsum("vj,ij->vi", self.earrings.normals.astype(np.float64), r, optimize=False)
        p[f"{EARRINGS_KEY}.vertex_normals"] = jit_array(mi.Float, n.astype(np.float32).ravel())
