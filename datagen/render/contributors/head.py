"""The head: skin (face, head and neck, eye sockets) with the identity's maps, and the mouth
parts and eyelash cards with fixed materials (render/materials.py).

Skin is a normal-mapped `blendbsdf` of a specular-free and a full-specular principled lobe
weighted by the specular map (principled's own `specular` cannot be textured); the subsurface
pass swaps the albedo for ones and switches specular off (set_irradiance_mode)."""

from __future__ import annotations

import numpy as np

from ...wrinkles import WRINKLE_KINDS
from ..materials import material_key
from .base import FaceMeshContributor, SceneContext
from ..jit_arrays import jit_array

HEAD_PARTS = ("face", "head_neck", "eye_socket", "mouth_socket", "eyelashes")  # gums_tongue: teeth.py


class HeadContributor(FaceMeshContributor):
    name = "head"

    def __init__(self, topology, render_parts, texture_resolution: int):
        super().__init__(topology, render_parts, HEAD_PARTS)
        self.tex_res = int(texture_resolution)
        self._skin = None
        self._albedo = None
        self._wrinkles = None  # the identity's wrinkles.WrinkleTemplates (appearance.wrinkles)
        self._normal_act = None  # activations the uploaded normal map carries (None: the identity's own)
        self._wrinkled = None  # that normal map, (R, 2R, 3), when it carries creases
        self._report = ({}, {})

    def _texture(self, channels: int, value: float, raw: bool) -> dict:
        r = self.tex_res
        return {"type": "bitmap", "raw": raw, "filter_type": "bilinear", "wrap_mode": "clamp",
                "data": jit_array(self._mi.TensorXf, np.full((r, 2 * r, channels), value, np.float32))}

    def _skin_bsdf(self) -> dict:
        def lobe(spec):
            return {"type": "principled", "base_color": self._texture(3, 0.5, False),
                    "roughness": self._texture(1, 0.45, True), "specular": spec}

        return {"type": "normalmap",
                "normalmap": {**self._texture(3, 0.5, True)},
                "bsdf": {"type": "blendbsdf", "weight": self._texture(1, 0.5, True),
                         "bsdf_0": lobe(0.0), "bsdf_1": lobe(1.0)}}

    def group_bsdf(self, mi, g):
        if material_key(g.part, g.material) == "skin":
            if self._skin is None:
                self._mi = mi
                self._skin = mi.load_dict(self._skin_bsdf())
            return self._skin
        return super().group_bsdf(mi, g)

    def bind(self, params) -> None:
        # Parameters of the shared skin BSDF are named after the first mesh that uses it.
        skin = [g for g in self.groups if material_key(g.part, g.material) == "skin"]
        if not skin:
            raise RuntimeError("no skin part in the scene")
        self.prefix = f"{skin[0].key}.bsdf"

    def set_identity(self, ctx: SceneContext, identity) -> None:
        mi, p, pre = ctx.mi, ctx.params, self.prefix
        mp = identity.maps
        self._albedo = np.ascontiguousarray(mp.albedo, np.float32)
        for lobe in ("bsdf_0", "bsdf_1"):
            p[f"{pre}.nested_bsdf.{lobe}.base_color.data"] = jit_array(mi.TensorXf, self._albedo)
            p[f"{pre}.nested_bsdf.{lobe}.roughness.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(mp.roughness, np.float32)[..., None])
        p[f"{pre}.nested_bsdf.weight.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(mp.specular, np.float32)[..., None])
        p[f"{pre}.normalmap.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(mp.normal * 0.5 + 0.5, np.float32))
        self._wrinkles = getattr(identity, "wrinkles", None)
        self._normal_act = self._wrinkled = None

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        super().set_sample(ctx, spec, head)
        if self._wrinkles is not None:
            self._set_wrinkles(ctx, spec)

    def _set_wrinkles(self, ctx: SceneContext, spec) -> None:
        """Blend the identity's creases into the normal map by the sample's blendshape weights
        (datagen.wrinkles); a sample with no driver active gets the identity's own map back, and
        one with the activations already uploaded (motion-blur subframes) costs nothing."""
        import time

        t0 = time.perf_counter()
        w = self._wrinkles
        act = w.activations(spec.expression)
        key = tuple(np.round(act * w.scale, 12)) if act.any() else None
        record = {"scale": w.scale, "activations": {k: float(a) for k, a in zip(WRINKLE_KINDS, act) if a > 0}}
        if key != self._normal_act:
            nm = w.normal_map(act) if key is not None else w.base_normal
            self._wrinkled = nm if key is not None else None
            ctx.params[f"{self.prefix}.normalmap.data"] = jit_array(ctx.mi.TensorXf, np.ascontiguousarray(nm * 0.5 + 0.5, np.float32))
            self._normal_act = key
            self._report = ({"wrinkles": time.perf_counter() - t0}, {"wrinkles": record})
        else:
            self._report = ({}, {"wrinkles": record})

    def guide_normals(self, normal, gt: dict, points_world):
        if self._wrinkled is None:
            return normal
        from ...wrinkles import guide_normals

        return guide_normals(normal, gt, points_world, self.topology, self._wrinkled, self._wrinkles.base_normal)

    def sample_report(self) -> tuple[dict, dict]:
        """(timings, index fields) of the last set_sample."""
        return self._report

    def sample_textures(self) -> dict:
        """{"skin_normal": unit-vector map} when the sample's creases changed the identity's map."""
        return {} if self._wrinkled is None else {"skin_normal": self._wrinkled}

    def set_irradiance_mode(self, ctx: SceneContext, on: bool) -> None:
        mi, p, pre = ctx.mi, ctx.params, self.prefix
        r = self.tex_res
        albedo = np.ones((r, 2 * r, 3), np.float32) if on else self._albedo
        for lobe in ("bsdf_0", "bsdf_1"):
            p[f"{pre}.nested_bsdf.{lobe}.base_color.data"] = jit_array(mi.TensorXf, albedo)
        p[f"{pre}.nested_bsdf.bsdf_1.specular"] = 0.0 if on else 1.0
