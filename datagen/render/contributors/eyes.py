"""The eyes: ICT's "sclera" object is the clear outer shell (cornea and wet layer), rendered as
a dielectric; its "iris" object is the whole eyeball.

With eyes.textured (the default) the eyeball's colour is a texture in its own UV tile: the
identity's iris pattern and sclera (datagen/eyes.py), recomposed per sample for the sample's
pupil (only when identity or pupil changed). Without it, per-vertex colours by the angle from
the eye's axis (pupil, iris in the identity's colour, limbal ring, sclera).

With eyes.tear_film, ICT's "lacrimal_fluid" strip (the tear meniscus along the lid margins) is
one more group here, a thin water film posed like every face-model part; off, it is not in the
scene at all. Its shading normals are the meniscus's, not the strip's flat facets: tears wet
both surfaces they meet, so the water surface turns from the lid margin's normal (along the
strip's lid edge) to the eyeball's (along its eye edge). That concave sweep is why a real tear
meniscus shows a thin bright line: some part of it mirrors a light from almost any direction."""

from __future__ import annotations

import numpy as np

from ..materials import PART_MATERIALS, TEAR_FILM_BSDF, TEAR_FILM_MATERIAL, eyeball_colours, principled_dict
from .base import FaceMeshContributor, SceneContext
from ..jit_arrays import jit_array

EYE_PARTS = ("eye_left", "eye_right", "lacrimal_fluid")
DEFAULT_IRIS_RGB = (0.25, 0.13, 0.06)
SIDE = {"M_IrisLeft": "left", "M_IrisRight": "right"}
# Across this distance (cm) from the lid's nearest vertex the film's normal turns from the lid's
# to the eyeball's (the kit's strip is ~1 mm wide; its lid edge lies on the lid's vertices).
MENISCUS_SWEEP_CM = 0.06


class EyesContributor(FaceMeshContributor):
    name = "eyes"

    def __init__(self, topology, render_parts, textured: bool = False, texture_resolution: int = 256):
        super().__init__(topology, render_parts, EYE_PARTS)
        self.textured = bool(textured)
        self.tex_res = int(texture_resolution)
        self._look = None
        self._shown = None  # (identity look, pupil) of the textures in the scene
        self._textures = {}  # "eye_left"/"eye_right" -> those textures' texels
        self._tear = [g for g in self.groups if g.material == TEAR_FILM_MATERIAL]
        if self._tear:
            from ...facemodel import PART_ID

            t = topology
            self._lid_verts = np.unique(t.triangles[t.tri_part == PART_ID["face"]])
            self._ball_verts = [np.unique(t.triangles[t.tri_material == t.material_names.index(m)])
                                for m in SIDE if m in t.material_names]

    def _eyeballs(self):
        return [g for g in self.groups if PART_MATERIALS.get(g.material, {}).get("base_color") == "vertex_color"]

    def group_bsdf(self, mi, g):
        if g.material == TEAR_FILM_MATERIAL:
            return mi.load_dict(principled_dict(TEAR_FILM_BSDF))
        if self.textured and g in self._eyeballs():
            p = {k: v for k, v in PART_MATERIALS[g.material].items() if k != "base_color"}
            r = self.tex_res
            return mi.load_dict({"type": "principled", **p, "base_color": {
                "type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "clamp",
                "data": jit_array(mi.TensorXf, np.full((r, r, 3), 0.5, np.float32))}})
        return super().group_bsdf(mi, g)

    def add_attributes(self, mi, g, mesh) -> None:
        if not self.textured and g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], DEFAULT_IRIS_RGB)
            mesh.add_attribute("vertex_color", 3, jit_array(mi.Float, col.ravel()))

    def set_identity(self, ctx: SceneContext, identity) -> None:
        if self.textured:
            if identity.eyes is None:
                raise ValueError("eyes.textured is on but the identity carries no eye look (GeometryStage builds it)")
            self._look = identity.eyes
            return
        for g in self._eyeballs():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], identity.iris_rgb)
            ctx.params[f"{g.key}.vertex_color"] = jit_array(ctx.mi.Float, col.ravel())

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        super().set_sample(ctx, spec, head)
        for g in self._tear:
            ctx.params[f"{g.key}.vertex_normals"] = jit_array(ctx.mi.Float, self.meniscus_normals(g, head).ravel())
        if not self.textured:
            return
        if spec is None or spec.pupil_mm is None:
            raise ValueError("textured eyes need the sample's pupil (SampleSpec.pupil_mm)")
        shown = (self._look, float(spec.pupil_mm))
        if self._shown is not None and self._shown[0] is shown[0] and self._shown[1] == shown[1]:
            return
        self._textures = {}
        for g in self._eyeballs():
            tex = self._look.texture(SIDE[g.material], spec.pupil_mm)
            ctx.params[f"{g.key}.bsdf.base_color.data"] = jit_array(ctx.mi.TensorXf, tex)
            self._textures[f"eye_{SIDE[g.material]}"] = tex
        self._shown = shown

    def sample_textures(self) -> dict:
        """{"eye_left"/"eye_right": texels} of the eyeballs in the scene (textured eyes only)."""
        return dict(self._textures) if self.textured else {}

    def meniscus_normals(self, g, head) -> np.ndarray:
        """(m, 3) shading normals of the tear film's vertices on this sample's posed mesh: the
        lid's (nearest lid vertex) blended into the eyeball's (radial from the nearer eyeball's
        centre) by the distance from the lid, see MENISCUS_SWEEP_CM."""
        from scipy.spatial import cKDTree

        pts = np.asarray(head.points_world, np.float64)
        p = pts[g.pos_index]
        d_lid, near = cKDTree(pts[self._lid_verts]).query(p)
        n_lid = np.asarray(head.normals, np.float64)[self._lid_verts[near]]
        centres = np.stack([pts[v].mean(axis=0) for v in self._ball_verts])
        c = centres[np.argmin(np.linalg.norm(p[:, None, :] - centres[None], axis=2), axis=1)]
        n_eye = (p - c) / np.linalg.norm(p - c, axis=1, keepdims=True)
        t = np.clip(d_lid / MENISCUS_SWEEP_CM, 0.0, 1.0)[:, None]
        t = t * t * (3 - 2 * t)
        n = (1 - t) * n_lid + t * n_eye
        return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)
