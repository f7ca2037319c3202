"""Eyeglasses: datagen.accessories' frame and lenses in the scene, rigid with the head.

Fixed slots (glasses.frame_sizes): one frame mesh (principled, the draw's colour and roughness)
and one lens sheet (`thindielectric`, IOR 1.5, its transmittance tinted: near 1 for clear
lenses, dark for sunglasses). An identity without glasses parks both 1 km below the head.
Per sample both are posed with the head's rigid transform (p = R p + t; expressions do not move
glasses).

Ground truth: `ground_truth_labels` names both (glasses_frame, glasses_lens); lens pixels are
the lens's (its first hit), the eye and skin behind are in their `amodal.*` masks; landmarks
behind a lens count as occluded (the visibility ray stops at the lens). Both are
`mesh_triangle_keys`: the identity's frame_faces / lens_faces are the scene's and the USD's.
"""

from __future__ import annotations

import numpy as np

from ...accessories.glasses import frame_sizes
from ...accessories.names import GLASSES_FRAME_PART_ID, GLASSES_LENS_PART_ID
from ...facemodel import pose_points
from ...registry import PartSpec
from .base import SceneContext, SceneContributor, parked_points
from ..jit_arrays import jit_array

FRAME_KEY, LENS_KEY = "glasses_frame", "glasses_lens"
GLASSES_ORDER = (1 << 28, 2)  # after the body's meshes, before hair and the lights
LENS_REFLECTANCE = 0.3  # of the uncoated Fresnel reflectance (anti-reflection coating)


class GlassesContributor(SceneContributor):
    name = "glasses"
    parts = (PartSpec(name="glasses_frame", id=GLASSES_FRAME_PART_ID, usd_prim="/World/Accessories/GlassesFrame"),
             PartSpec(name="glasses_lens", id=GLASSES_LENS_PART_ID, usd_prim="/World/Accessories/GlassesLens"))

    mesh_triangle_keys = (FRAME_KEY, LENS_KEY)

    def __init__(self):
        self.sizes = frame_sizes()
        self.glasses = None

    def _mesh(self, mi, key, n_verts, n_faces, bsdf):
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(key, n_verts, n_faces, props=props, has_vertex_normals=False)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, parked_points(n_verts).ravel())
        f = np.arange(n_faces * 3, dtype=np.uint32).reshape(-1, 3) % n_verts
        p["faces"] = jit_array(mi.UInt32, f.ravel())
        p.update()
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, np.full(n_faces, -1.0, np.float32)))
        return mesh

    def objects(self, mi) -> list:
        fp, ff, lp, lf = self.sizes
        frame = mi.load_dict({"type": "principled", "base_color": {"type": "rgb", "value": [0.02, 0.02, 0.02]},
                              "roughness": 0.3, "specular": 0.5})
        # Reflectance scaled down: lenses are usually anti-reflection coated.
        lens = mi.load_dict({"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0,
                             "specular_reflectance": LENS_REFLECTANCE,
                             "specular_transmittance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}})
        return [(GLASSES_ORDER + (0,), FRAME_KEY, self._mesh(mi, FRAME_KEY, fp, ff, frame)),
                (GLASSES_ORDER + (1,), LENS_KEY, self._mesh(mi, LENS_KEY, lp, lf, lens))]

    def ground_truth_labels(self) -> list:
        return [(FRAME_KEY, GLASSES_FRAME_PART_ID, None), (LENS_KEY, GLASSES_LENS_PART_ID, None)]

    def set_identity(self, ctx: SceneContext, identity) -> None:
        acc = getattr(identity, "accessories", None)
        if acc is None:
            raise ValueError("accessories are enabled but the identity carries none (GeometryStage builds them)")
        g = acc.glasses
        self.glasses = g
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        if g is None:
            return
        fp, ff, lp, lf = self.sizes
        if (len(g.frame_points), len(g.frame_faces), len(g.lens_points), len(g.lens_faces)) != self.sizes:
            raise ValueError("glasses geometry does not fit the scene's slots")
        p[f"{FRAME_KEY}.faces"] = jit_array(mi.UInt32, g.frame_faces.ravel())
        p[f"{LENS_KEY}.faces"] = jit_array(mi.UInt32, g.lens_faces.ravel())
        p[f"{FRAME_KEY}.bsdf.base_color.value"] = o(jit_array(mi.Color3f, *map(float, g.params.frame_rgb)))
        p[f"{FRAME_KEY}.bsdf.roughness.value"] = o(mi.Float(float(g.params.frame_roughness)))
        p[f"{LENS_KEY}.bsdf.specular_transmittance.value"] = o(jit_array(mi.Color3f, *map(float, g.params.tint_rgb)))

    def posed(self, spec) -> tuple[np.ndarray, np.ndarray] | None:
        g = self.glasses
        if g is None:
            return None
        return (pose_points(g.frame_points, spec.head_rotation, spec.head_translation),
                pose_points(g.lens_points, spec.head_rotation, spec.head_translation))

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        mi, p = ctx.mi, ctx.params
        if self.glasses is None:
            p[f"{FRAME_KEY}.vertex_positions"] = jit_array(mi.Float, parked_points(self.sizes[0]).ravel())
            p[f"{LENS_KEY}.vertex_positions"] = jit_array(mi.Float, parked_points(self.sizes[2]).ravel())
            return
        frame, lens = self.posed(spec)
        p[f"{FRAME_KEY}.vertex_positions"] = jit_array(mi.Float, frame.ravel())
        p[f"{LENS_KEY}.vertex_positions"] = jit_array(mi.Float, lens.ravel())
