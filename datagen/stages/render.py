"""The render stage: the worker's Mitsuba scene, exact ground truth, beauty, subsurface, denoise.

    render(spec, identity, head) -> RenderedSample

Built from the `render`, `camera`, `lights` and `appearance` sections. It owns the scene (see
render/scene.py and the contributors that fill it) and Dr.Jit's thread settings
(`configure_threads`). Passes nobody asked for are not computed: beauty only when 'beauty' is in
render.passes, part masks only with 'part_masks', dense landmarks only when a set is named.
"""

from __future__ import annotations

import time

import numpy as np

from ..facemodel import NARROW_FACE_VERTICES, PART_ID, SKIN_PARTS
from ..records import IdentityAssets, PosedHead, RenderedSample, quarantine_nonfinite
from ..registry import LayerSpec

GT_LAYERS = ("skin_mask", "segmentation", "depth", "normal", "uv", "albedo", "triangle_id", "barycentric", "position")


def configure_threads(device: str, threads: int) -> None:
    """Start Mitsuba with the job's device and give Dr.Jit `threads` render threads."""
    from ..render.mitsuba_env import mitsuba

    mitsuba(device)
    import drjit as dr

    dr.set_thread_count(threads)


class RenderStage:
    name = "render"
    layers = tuple(LayerSpec(n) for n in ("beauty", "alpha", *GT_LAYERS, "canonical_position", "visible", "amodal"))

    def __init__(self, manifest, model):
        from ..render.contributors import build_contributors

        self.m = manifest
        self.model = model
        self.keep_triangles = model.topology.vertex_region_triangles(manifest.render.keep_region)
        self.contributors = build_contributors(manifest, model.topology)
        self._renderer = None

    @property
    def extra_parts(self) -> dict:
        """{name: id} of part kinds beyond the face model's (hair), in contributor order."""
        return {p.name: p.id for c in self.contributors for p in c.parts if p.name not in PART_ID}

    @property
    def renderer(self):
        """The warm scene, built at first use (so a worker that only writes never boots Mitsuba)."""
        if self._renderer is None:
            from ..render.scene import SceneRenderer

            m = self.m
            w, h = m.camera.resolution
            self._renderer = SceneRenderer(self.model.topology, self.contributors, width=w, height=h,
                                           max_depth=m.render.max_depth, sampler=m.render.sampler,
                                           device=m.render.device, deterministic=m.render.deterministic)
        return self._renderer

    def load(self, spec, identity: IdentityAssets, head: PosedHead) -> np.ndarray:
        """Put one sample into the scene; returns the environment image it is lit by."""
        r = self.renderer
        r.set_identity(identity)
        r.set_geometry(head.points_world, spec)
        r.set_camera(spec.camera)
        return r.set_lights(spec.lights)

    @property
    def dense_vertex_ids(self) -> np.ndarray:
        """Vertices of the dense landmark set: every vertex of the chosen region."""
        name = self.m.render.dense_landmarks
        topo = self.model.topology
        if name == "narrow_face":
            return np.arange(NARROW_FACE_VERTICES[0], NARROW_FACE_VERTICES[1] + 1)
        parts = {"face": ["face"], "skin": list(SKIN_PARTS)}[name]
        return np.unique(topo.triangles[topo.triangle_mask(parts)])

    def canonical_position(self, gt: dict) -> np.ndarray:
        """(H, W, 3) the visible point on the generic neutral head (dense correspondence)."""
        tri, b = gt["triangle_id"], gt["barycentric"]
        hit = tri >= 0
        v = self.model.neutral[self.model.topology.triangles[np.where(hit, tri, 0)]]  # (H, W, 3, 3)
        p = (1 - b[..., :1] - b[..., 1:]) * v[..., 0, :] + b[..., :1] * v[..., 1, :] + b[..., 1:] * v[..., 2, :]
        return np.where(hit[..., None], p, 0.0).astype(np.float32)

    def landmarks_300w(self, spec, points: np.ndarray, vertex_landmarks: np.ndarray) -> dict:
        """The 68 points in 300-W semantics (datagen.landmarks) with their visibility."""
        from ..landmarks import CONTOUR_VISIBILITY_OFFSET_CM, landmarks_300w
        from ..render.passes import landmark_visibility

        eye = np.asarray(spec.camera.world_from_camera, np.float64)[:3, 3]
        lw = landmarks_300w(points, vertex_landmarks, self.model.neutral, self.model.topology, eye)
        # The camera ray grazes a contour point: test a hair in front of it, towards the camera.
        towards = eye - lw.xyz_world
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        probe = lw.xyz_world + np.where(lw.on_contour[:, None], CONTOUR_VISIBILITY_OFFSET_CM * towards, 0.0)
        xy, _ = spec.camera.project(lw.xyz_world)
        return {"xy": np.asarray(xy, np.float64), "xyz_world": lw.xyz_world,
                "visible": landmark_visibility(self.renderer, probe), "on_contour": lw.on_contour}

    def render(self, spec, identity: IdentityAssets, head: PosedHead) -> RenderedSample:
        from ..render.passes import cast_ground_truth, coverage_alpha, landmark_visibility, peel_parts
        from ..render.subsurface import apply_subsurface

        m, t = self.m, {}
        t0 = time.perf_counter()
        env = self.load(spec, identity, head)
        r = self.renderer
        t["scene_update"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        topo = self.model.topology
        gt = cast_ground_truth(r, topo, self.keep_triangles)
        lm3 = head.landmarks_3d
        lm2, _ = spec.camera.project(lm3)
        vis = landmark_visibility(r, lm3)
        t["ground_truth"] = time.perf_counter() - t0

        passes = {k: gt[k] for k in GT_LAYERS if k in m.render.passes}
        if "canonical_position" in m.render.passes:
            passes["canonical_position"] = self.canonical_position(gt)
        if "part_masks" in m.render.passes:
            amodal = peel_parts(r, topo)
            ids = {**{p: PART_ID[p] for p in m.render.parts}, **self.extra_parts}
            passes["visible"] = {p: (gt["segmentation"] == i).astype(np.float32) for p, i in ids.items()}
            passes["amodal"] = {p: amodal.get(i, np.zeros_like(gt["hit"])).astype(np.float32) for p, i in ids.items()}
        if "alpha" in m.render.passes:
            passes["alpha"] = coverage_alpha(r)
        if "beauty" in m.render.passes:
            passes["beauty"] = self._beauty(spec, gt, t, apply_subsurface)
        points = head.points_world
        out = RenderedSample(spec=spec, passes=passes, points_world=points, landmarks_2d=lm2, landmarks_3d=lm3,
                             landmarks_visible=vis, env_image=env, timings=t)
        if "landmarks68_300w" in m.render.landmark_sets:
            t0 = time.perf_counter()
            out.landmark_sets["landmarks68_300w"] = self.landmarks_300w(spec, points, lm3)
            t["landmarks_300w"] = time.perf_counter() - t0
        if m.render.dense_landmarks != "none":
            ids = self.dense_vertex_ids
            dxy, _ = spec.camera.project(points[ids])
            out.dense = {"vertex_ids": ids.astype(np.int32), "xy": dxy.astype(np.float32),
                         "xyz_world": points[ids].astype(np.float32),
                         "visible": landmark_visibility(r, points[ids])}
        quarantine_nonfinite(out)
        return out

    def _beauty(self, spec, gt, t, apply_subsurface) -> np.ndarray:
        m, r = self.m, self.renderer
        t0 = time.perf_counter()
        seed = spec.seeds["render"]
        beauty = r.render_beauty(m.render.spp, seed)
        t["render"] = time.perf_counter() - t0
        if m.render.subsurface and m.render.subsurface_scale > 0:
            t0 = time.perf_counter()
            skin = (gt["segmentation"] == PART_ID["face"]) | (gt["segmentation"] == PART_ID["head_neck"])
            irr = r.render_diffuse_irradiance(max(4, m.render.spp // 4), spec.seeds["irradiance"])
            zs = gt["depth"][skin]
            px_per_mm = spec.camera.fx / (10.0 * float(np.median(zs))) if zs.size else 0.0
            beauty = apply_subsurface(beauty, irr, gt["albedo"], skin.astype(np.float32), px_per_mm,
                                      m.render.subsurface_scale)
            t["subsurface"] = time.perf_counter() - t0
        if m.render.denoise:
            from ..render.denoise import denoise

            t0 = time.perf_counter()
            beauty = denoise(beauty, gt["albedo"], gt["normal"], gt["hit"])
            r.stats.denoise_calls += 1
            t["denoise"] = time.perf_counter() - t0
        return beauty
