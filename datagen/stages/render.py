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

from ..core import rotation_from_axis_angle
from ..facemodel import NARROW_FACE_VERTICES, PART_ID, SKIN_PARTS
from ..records import IdentityAssets, PosedHead, RenderedSample, quarantine_nonfinite
from ..registry import LayerSpec

GT_LAYERS = ("skin_mask", "segmentation", "depth", "normal", "uv", "albedo", "triangle_id", "barycentric",
             "mesh_triangle_id", "position")




def configure_threads(device: str, threads: int) -> None:
    """Start Mitsuba with the job's device and give Dr.Jit `threads` render threads."""
    from ..render.mitsuba_env import mitsuba

    mitsuba(device)
    import drjit as dr

    dr.set_thread_count(threads)


class RenderStage:
    name = "render"
    layers = tuple(LayerSpec(n) for n in ("beauty", "alpha", *GT_LAYERS, "canonical_position", "visible", "amodal",
                                          "hair_orientation"))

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
    def strand_part_ids(self) -> list:
        """Part ids of the sub-pixel strands (hair, brows, lashes, beard) the contributors add."""
        return [i for c in self.contributors for i in getattr(c, "strand_part_ids", ())]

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
        lw = landmarks_300w(points, vertex_landmarks, self.model.neutral, self.model.topology, eye, spec.camera,
                            self.m.rendered_parts)
        # The camera ray grazes a contour point: test a hair in front of it, towards the camera.
        towards = eye - lw.xyz_world
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        probe = lw.xyz_world + np.where(lw.on_contour[:, None], CONTOUR_VISIBILITY_OFFSET_CM * towards, 0.0)
        xy, _ = spec.camera.project(lw.xyz_world)
        return {"xy": np.asarray(xy, np.float64), "xyz_world": lw.xyz_world,
                "visible": landmark_visibility(self.renderer, probe), "on_contour": lw.on_contour,
                "on_margin": np.zeros(68, bool) if lw.on_margin is None else lw.on_margin}

    def render(self, spec, identity: IdentityAssets, head: PosedHead) -> RenderedSample:
        from ..render.passes import cast_ground_truth, coverage_alpha, landmark_visibility, peel_parts
        from ..render.subsurface import apply_subsurface

        from ..errors import SampleAssetError

        m, t = self.m, {}
        t0 = time.perf_counter()
        try:
            env = self.load(spec, identity, head)
        except SampleAssetError as exc:  # e.g. a backplate that does not decode: this sample only
            return self._quarantined(spec, head, str(exc), t)
        r = self.renderer
        t["scene_update"] = time.perf_counter() - t0
        extra, posed, textures = {}, {}, {}
        for c in self.contributors:  # e.g. the head's expression wrinkles: their cost and activations
            ct, rec = c.sample_report()
            t.update(ct)
            extra.update(rec)
            posed.update(c.posed_meshes())
            textures.update(c.sample_textures())

        t0 = time.perf_counter()
        topo = self.model.topology
        gt = cast_ground_truth(r, topo, self.keep_triangles)
        lm3 = head.landmarks_3d
        lm2, _ = spec.camera.project(lm3)
        vis = landmark_visibility(r, lm3)
        t["ground_truth"] = time.perf_counter() - t0

        plate = (spec.background or {}).get("kind") == "backplate"
        if plate:  # pixel centres that reach no surface show the plate: its label, depth stays 0
            from ..render.backplate import missed_pixels
            from ..render.contributors import BACKGROUND_PART_ID

            gt["segmentation"] = np.where(missed_pixels(r), BACKGROUND_PART_ID, gt["segmentation"]).astype(np.int32)
        if "mesh_triangle_id" in m.render.passes:  # the body's, clothing's and glasses' barycentrics
            on = gt["mesh_triangle_id"] >= 0  # (the head's pixels keep theirs: disjoint from these)
            gt["barycentric"] = np.where(on[..., None], gt["mesh_barycentric"], gt["barycentric"])
        passes = {k: gt[k] for k in GT_LAYERS if k in m.render.passes}
        if "canonical_position" in m.render.passes:
            passes["canonical_position"] = self.canonical_position(gt)
        if "part_masks" in m.render.passes:
            t0 = time.perf_counter()
            amodal = peel_parts(r, topo)
            t["part_masks"] = time.perf_counter() - t0
            ids = {**{p: PART_ID[p] for p in m.rendered_parts}, **self.extra_parts}
            passes["visible"] = {p: (gt["segmentation"] == i).astype(np.float32) for p, i in ids.items()}
            passes["amodal"] = {p: amodal.get(i, np.zeros_like(gt["hit"])).astype(np.float32) for p, i in ids.items()}
            if "background" in ids:  # a plate lies behind every pixel of its sample
                passes["amodal"]["background"] = np.full(gt["hit"].shape, float(plate), np.float32)
        if "alpha" in m.render.passes:
            t0 = time.perf_counter()
            passes["alpha"] = coverage_alpha(r, gt=gt, strand_parts=self.strand_part_ids,
                                             edge_grid=m.render.alpha_edge_grid)
            t["alpha"] = time.perf_counter() - t0
        grid_hits = {} if "hair_orientation" in m.render.passes else None
        if "beauty" in m.render.passes:
            passes["beauty"] = self._beauty(spec, head, gt, t, apply_subsurface, grid_hits)
        if grid_hits is not None:  # zeros, no cast, when no pixel centre is on a strand
            from ..render.orientation import hair_orientation

            t0 = time.perf_counter()  # reuses the denoiser guides' sub-pixel hits (same grid) when they ran
            passes["hair_orientation"] = hair_orientation(r, gt, self.strand_part_ids, grid_hits=grid_hits)
            t["hair_orientation"] = time.perf_counter() - t0
        points = head.points_world
        out = RenderedSample(spec=spec, passes=passes, points_world=points, landmarks_2d=lm2, landmarks_3d=lm3,
                             landmarks_visible=vis, env_image=env, timings=t, extra_records=extra,
                             posed_meshes=posed, sample_textures=textures)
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

    def motion_blurred_beauty(self, spec, head: PosedHead) -> np.ndarray:
        """The mean of camera.motion's subframe renders (render.spp / subframes samples each, seeds
        SeedSequence(render seed, spawn_key=(STAGE_SENSOR, subframe))): the head moved rigidly
        about the framing target by its velocities times each subframe's time, hair with it.
        The scene is back at the shutter midpoint afterwards (what the ground truth shows)."""
        import dataclasses

        from ..sampling import FACE_CENTRE_CM, STAGE_SENSOR, stage_seed

        r, mo = self.renderer, spec.camera.motion
        R0, t0 = np.asarray(spec.head_rotation, np.float64), np.asarray(spec.head_translation, np.float64)
        centre = R0 @ FACE_CENTRE_CM + t0
        per = self.m.render.spp // mo["subframes"]
        acc = None
        for k, tk in enumerate(mo["subframe_times_s"]):
            Rd = rotation_from_axis_angle(np.radians(np.asarray(mo["angular_velocity_deg_s"])) * tk)
            shift = np.asarray(mo["linear_velocity_cm_s"]) * tk
            pts = ((head.points_world.astype(np.float64) - centre) @ Rd.T + centre + shift).astype(np.float32)
            moved = dataclasses.replace(spec, head_rotation=Rd @ R0, head_translation=Rd @ (t0 - centre) + centre + shift)
            r.set_geometry(pts, moved)
            img = r.render_beauty(per, stage_seed(spec.seeds["render"], STAGE_SENSOR, k)).astype(np.float64)
            acc = img if acc is None else acc + img
        r.set_geometry(head.points_world, spec)
        return (acc / len(mo["subframe_times_s"])).astype(np.float32)

    def _eye_samples(self, spec, gt, beauty, t) -> np.ndarray:
        """Add eyes.extra_spp samples to the pixels that see an eye (their iris is lit only
        through the dielectric cornea); nothing to do when no eye is visible (eyes closed)."""
        eye = np.isin(gt["segmentation"], (PART_ID["eye_left"], PART_ID["eye_right"])).reshape(-1)
        t["eye_pixels"] = int(eye.sum())
        if not eye.any():
            return beauty
        if spec.camera.motion is not None:  # the extra samples would see the head still: a sharp eye in a blur
            t["eyes_skipped_motion_blur"] = 1
            return beauty
        t0 = time.perf_counter()
        n0, n1 = self.m.render.spp, self.m.eyes.extra_spp
        idx = np.flatnonzero(eye)
        extra = self.renderer.render_pixels(idx, n1, spec.seeds["eyes"])
        out = beauty.reshape(-1, 3).copy()
        out[idx] = (out[idx].astype(np.float64) * n0 + extra.astype(np.float64) * n1) / (n0 + n1)
        t["eyes"] = time.perf_counter() - t0
        return out.reshape(beauty.shape).astype(np.float32)

    def _skin_pixels(self, gt) -> np.ndarray:
        """(H, W) bool: pixels of the skin parts (face, head and neck, contributors' skin: torso)."""
        skin_ids = [PART_ID["face"], PART_ID["head_neck"],
                    *(i for c in self.contributors for i in getattr(c, "skin_part_ids", ()))]
        return np.isin(gt["segmentation"], skin_ids)

    def _translucency(self, spec, gt, beauty, t) -> np.ndarray:
        """Add the light that crosses thin tissue (render/translucency.py) on the skin pixels."""
        from ..render.translucency import translucency_radiance
        from ..sampling import STAGE_TRANSLUCENCY, stage_seed

        t0 = time.perf_counter()
        m = self.m.render
        seed = stage_seed(spec.seeds["job"], STAGE_TRANSLUCENCY, spec.index)
        add = translucency_radiance(self.renderer, gt, self._skin_pixels(gt), seed, m.translucency_samples,
                                    m.translucency_scale, stats=t)
        t["translucency"] = time.perf_counter() - t0
        return (beauty + add).astype(np.float32)

    def _guide_normals(self, nrm, gt, head):
        """The normal guide with the contributors' per-sample shading detail (expression wrinkles)."""
        for c in self.contributors:
            nrm = c.guide_normals(nrm, gt, head.points_world)
        return nrm

    def _quarantined(self, spec, head: PosedHead, reason: str, t: dict) -> RenderedSample:
        """A sample that cannot be rendered: an index record with its reason and no files."""
        lm3 = head.landmarks_3d
        lm2, _ = spec.camera.project(lm3)
        out = RenderedSample(spec=spec, passes={}, points_world=head.points_world, landmarks_2d=lm2,
                             landmarks_3d=lm3, landmarks_visible=np.zeros(len(lm3), bool),
                             env_image=np.zeros((1, 1, 3), np.float32), timings=t)
        out.status, out.reason = "quarantined", reason
        return out

    def _beauty(self, spec, head, gt, t, apply_subsurface, grid_hits: dict | None = None) -> np.ndarray:
        m, r = self.m, self.renderer
        t0 = time.perf_counter()
        seed = spec.seeds["render"]
        if spec.camera.motion is None:
            beauty = r.render_beauty(m.render.spp, seed)
        else:
            beauty = self.motion_blurred_beauty(spec, head)
        t["render"] = time.perf_counter() - t0
        if m.eyes.extra_spp > 0:
            beauty = self._eye_samples(spec, gt, beauty, t)
        if m.render.subsurface and m.render.subsurface_scale > 0:
            t0 = time.perf_counter()
            skin_ids = [PART_ID["face"], PART_ID["head_neck"],
                        *(i for c in self.contributors for i in getattr(c, "skin_part_ids", ()))]
            skin = np.isin(gt["segmentation"], skin_ids)
            # Only the skin pixels: the blur reads the irradiance inside the skin mask alone.
            irr = r.render_diffuse_irradiance(max(4, m.render.spp // 4), spec.seeds["irradiance"],
                                              pixels=np.flatnonzero(skin))
            zs = gt["depth"][skin]
            px_per_mm = spec.camera.fx / (10.0 * float(np.median(zs))) if zs.size else 0.0
            beauty = apply_subsurface(beauty, irr, gt["albedo"], skin.astype(np.float32), px_per_mm,
                                      m.render.subsurface_scale)
            t["subsurface"] = time.perf_counter() - t0
        if m.render.translucency and m.render.translucency_scale > 0:
            beauty = self._translucency(spec, gt, beauty, t)
        if m.render.denoise:
            from ..render.denoise import denoise

            t0 = time.perf_counter()
            n = m.render.denoise_guide_grid
            if n > 1:
                from ..render.passes import denoise_guides

                alb, nrm = denoise_guides(r, gt, n, self.strand_part_ids, hits=grid_hits)
                nrm = self._guide_normals(nrm, gt, head)
                t["denoise_guides"] = time.perf_counter() - t0
                beauty = denoise(beauty, alb, nrm)
            else:
                beauty = denoise(beauty, gt["albedo"], self._guide_normals(gt["normal"], gt, head), gt["hit"])
            r.stats.denoise_calls += 1
            t["denoise"] = time.perf_counter() - t0
        if r.backplate is not None:  # the plate the missed samples saw, added after denoising the rest
            beauty = beauty + r.backplate
        return beauty
