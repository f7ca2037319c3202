"""One Mitsuba scene per worker, assembled from scene contributors and updated in place.

The scene is built once from the job's structure: the sensor and film here, every shape,
material and emitter from the contributors (render/contributors: head, eyes, teeth, lights; see
base.py for their contract). Afterwards a sample only writes parameters through
`mi.traverse(scene)`: textures once per identity, vertices, sensor and emitters per sample, with
one `params.update()` per phase.

Outputs are numpy arrays; see `render/passes.py` for the ground-truth passes cast at pixel
centres, which do not depend on the Monte Carlo sampler.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..core import CameraSpec
from ..samplers import sampler_sample_count
from ..sampling import render_chunk_seed
from .contributors import FaceMeshContributor, LightsContributor, SceneContext
from .mitsuba_env import mitsuba, update_on_one_thread
from .jit_arrays import jit_array

# Largest wavefront of one deterministic render kernel (lanes = pixels x samples per pixel).
MAX_LANES = 1 << 22
# Mitsuba's camera looks along +Z with +X left and +Y up: OpenCV's frame turned 180° about Z.
CV_TO_MITSUBA_CAMERA = np.diag([-1.0, -1.0, 1.0, 1.0])


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted normals per position vertex (shared across UV seams, so no shading seams)."""
    p = points.astype(np.float64)
    fn = np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, triangles[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(np.float32)


@dataclass
class RenderStats:
    """Counters the skip-rule tests read: work that was (not) done."""

    scene_builds: int = 0
    texture_uploads: int = 0
    beauty_renders: int = 0
    irradiance_renders: int = 0
    gt_casts: int = 0
    denoise_calls: int = 0
    # Seconds spent in each contributor's hooks, {name: {"identity": s, "sample": s}}, and in the
    # parameter updates they trigger ("update": BVH rebuilds included), summed over the worker's life.
    contributor_s: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def add_time(self, name: str, phase: str, seconds: float) -> None:
        d = self.contributor_s.setdefault(name, {})
        d[phase] = d.get(phase, 0.0) + seconds


@dataclass(frozen=True)
class _Posed:
    points_world: np.ndarray
    normals: np.ndarray


class SceneRenderer:
    """Holds the warm Mitsuba scene of one worker."""

    def __init__(self, topology, contributors: list, *, width: int, height: int, max_depth: int = 4,
                 sampler: str = "multijitter", device: str = "auto", deterministic: bool = True):
        self.mi = mitsuba(device)
        self.topology = topology
        self.contributors = list(contributors)
        self.width, self.height = int(width), int(height)
        self.max_depth = int(max_depth)
        self.sampler = sampler
        # Deterministic mode: no film; per-pixel means taken in numpy (see _render_without_film),
        # bit-identical at any thread count. Otherwise mi.render with a Gaussian filter.
        self.deterministic = bool(deterministic)
        self.stats = RenderStats()
        self._sampler = None  # replaces the sensor's sampler in deterministic renders
        self._pixel_samplers = {}  # spp -> sampler of render_pixels
        self._identity_key = None
        self.backplate = None  # the last beauty render's plate radiance (render_beauty)
        self._mesh_only = None  # mesh_only_scene(), built at first use
        self._build()
        self._face = [c for c in self.contributors if isinstance(c, FaceMeshContributor)]
        # Contributors whose shapes move per sample: the face meshes, then the others in scene
        # order (hair); the lights move in set_lights.
        self._movers = self._face + [c for c in self.contributors
                                     if not isinstance(c, (FaceMeshContributor, LightsContributor))]
        # Normals are summed over every rendered face-model triangle in scene order.
        mat = {name: k for k, name in enumerate(topology.material_names)}
        self.groups = sorted((g for c in self._face for g in c.groups), key=lambda g: (self._face[0].order[g.part], mat[g.material]))
        self._rendered_tris = np.concatenate([g.tri_ids for g in self.groups])

    @property
    def lights(self) -> LightsContributor:
        return next(c for c in self.contributors if isinstance(c, LightsContributor))

    # ---------------------------------------------------------------- scene construction
    def _build(self):
        mi = self.mi
        scene = {"type": "scene",
                 "integrator": {"type": "path", "max_depth": self.max_depth},
                 "sensor": {"type": "perspective", "fov": 20.0, "fov_axis": "x", "near_clip": 0.1, "far_clip": 1e6,
                            "sampler": {"type": self.sampler, "sample_count": 4},
                            "film": {"type": "hdrfilm", "width": self.width, "height": self.height,
                                     "pixel_format": "rgb",
                                     "rfilter": {"type": "box" if self.deterministic else "gaussian"}}}}
        objects = [obj for c in self.contributors for obj in c.objects(mi)]
        keys = [key for _, key, _ in objects]
        if len(set(keys)) != len(keys) or {"sensor", "integrator"} & set(keys):
            raise ValueError(f"scene contributors gave clashing object names: {sorted(keys)}")
        for _, key, obj in sorted(objects, key=lambda o: o[0]):
            scene[key] = obj
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        for c in self.contributors:
            c.bind(self.params)
        self.ctx = SceneContext(mi, self.params, self._update_geometry)
        self.stats.scene_builds += 1

    def ground_truth_labels(self) -> list:
        """[(shape, part id, albedo rgb)] of shapes without face-model triangles that the exact
        casts label by part (contributors' `ground_truth_labels`, e.g. hair strands)."""
        by_id = {s.id(): s for s in self.scene.shapes()}
        return [(by_id[key], pid, albedo) for c in self.contributors
                for key, pid, albedo in getattr(c, "ground_truth_labels", lambda: [])()]

    def mesh_only_scene(self):
        """The scene's meshes without its curves (render/mesh_scene.py), at this sample's
        positions: built at first use, its BVH rebuilt on each call."""
        from .mesh_scene import MeshOnlyScene

        if self._mesh_only is None:
            self._mesh_only = MeshOnlyScene(self)
        self._mesh_only.sync()
        return self._mesh_only

    def mesh_triangle_keys(self) -> set:
        """Scene keys of labelled meshes the USD repeats face for face (`mesh_triangle_keys` of
        the contributors): their hit face is the pixel's `mesh_triangle_id`."""
        return {key for c in self.contributors for key in getattr(c, "mesh_triangle_keys", ())}

    def mesh_triangle_offsets(self) -> dict:
        """{scene key: first mesh_triangle_id} of shapes numbered after another prim's faces (the
        set's window after its room); the rest start at 0."""
        return {k: v for c in self.contributors for k, v in getattr(c, "mesh_triangle_offsets", dict)().items()}

    # ---------------------------------------------------------------- per-identity update
    def set_identity(self, identity) -> None:
        """Upload an identity's maps and colours (records.IdentityAssets); a no-op when that
        identity is loaded."""
        if identity.index == self._identity_key:
            return
        for c in self.contributors:
            t0 = time.perf_counter()
            c.set_identity(self.ctx, identity)
            self.stats.add_time(c.name, "identity", time.perf_counter() - t0)
        t0 = time.perf_counter()
        self.params.update()
        self.stats.add_time("scene", "update", time.perf_counter() - t0)
        self._identity_key = identity.index
        self.stats.texture_uploads += 1

    # ---------------------------------------------------------------- per-sample update
    def set_geometry(self, points_world: np.ndarray, spec=None):
        posed = _Posed(points_world, vertex_normals(points_world, self.topology.triangles[self._rendered_tris]))
        if spec is not None and getattr(spec, "lights", None):
            # The area-light rectangles move with this shape update, so set_lights(spec.lights)
            # does not rebuild the BVH a second time (with hair, most of an update's cost).
            self.lights.place_area_lights(self.ctx, spec.lights)
        for c in self._movers:
            t0 = time.perf_counter()
            c.set_sample(self.ctx, spec, posed)
            self.stats.add_time(c.name, "sample", time.perf_counter() - t0)
        t0 = time.perf_counter()
        self._update_geometry()
        self.stats.add_time("scene", "update", time.perf_counter() - t0)
        self.points_world = points_world

    def _update_geometry(self):
        """Apply pending shape changes; the BVH is rebuilt here, on one thread (update_on_one_thread)."""
        update_on_one_thread(self.params)

    def set_camera(self, cam: CameraSpec):
        mi, p = self.mi, self.params
        if (cam.width, cam.height) != (self.width, self.height):
            raise ValueError(f"camera {cam.width}x{cam.height} does not match the scene film {self.width}x{self.height}")
        if not math.isclose(cam.fx, cam.fy, rel_tol=1e-9):
            raise ValueError("Mitsuba's perspective sensor needs square pixels (fx == fy)")
        # Every per-sample value goes in as an opaque Dr.Jit variable: a Python scalar would be
        # baked into the kernel as a literal and cost a recompile (about 2 s) per sample.
        o = self.ctx.opaque
        p["sensor.x_fov"] = o(jit_array(mi.Float, math.degrees(2 * math.atan(cam.width / (2 * cam.fx)))))
        # Mitsuba's offsets are fractions of the film, positive towards its own +X (left) and
        # +Y (up): the opposite of OpenCV's pixel axes (checked against the pixel-centre rays).
        p["sensor.principal_point_offset_x"] = o(mi.Float(-(cam.cx - cam.width / 2) / cam.width))
        p["sensor.principal_point_offset_y"] = o(mi.Float(-(cam.cy - cam.height / 2) / cam.height))
        # Clip planes are scalars in Mitsuba (kernel literals): fixed wide values, never per sample.
        p["sensor.to_world"] = o(mi.Transform4f(np.asarray(cam.world_from_camera) @ CV_TO_MITSUBA_CAMERA))
        p.update()
        self.camera = cam

    def set_lights(self, lights: list[dict]) -> np.ndarray:
        """Apply light records; returns the environment radiance image that was used."""
        t0 = time.perf_counter()
        img = self.lights.set_lights(self.ctx, lights)  # includes the area lights' shape update
        self.stats.add_time(self.lights.name, "sample", time.perf_counter() - t0)
        t0 = time.perf_counter()
        self.params.update()
        self.stats.add_time("scene", "update", time.perf_counter() - t0)
        return img

    # ---------------------------------------------------------------- rendering
    def _render(self, spp: int, seed: int) -> np.ndarray:
        if not self.deterministic:
            return np.array(self.mi.render(self.scene, spp=int(spp), seed=int(seed)), dtype=np.float32)
        return self._render_without_film(int(spp), int(seed))

    def _render_without_film(self, spp: int, seed: int, plate: np.ndarray | None = None) -> np.ndarray:
        """Trace all spp samples of every pixel in one kernel and average them here.

        mi.render splats samples into the film from many threads; the order of those float
        additions varies with the thread count, and so do the last bits of a pixel (and whole
        samples where a box-filtered sample sits on a pixel edge). Here each lane's radiance
        depends only on its own random stream (Mitsuba's sampler seeded as mi.render seeds it,
        pixel-major lanes with spp consecutive samples), and the per-pixel mean is taken in
        numpy in a fixed order: bit-identical results at any thread or worker count. The
        reconstruction filter is a box over the pixel."""
        w, h = self.width, self.height
        # Bound the wavefront (memory): chunks of whole samples per pixel, fixed order and seeds.
        per_chunk = self._chunk_size(spp, max(1, MAX_LANES // (w * h)))
        acc = np.zeros((h, w, 3), np.float64)
        misses = None if plate is None else np.zeros(plate.shape[0] * plate.shape[1], np.int64)
        done, chunk = 0, 0
        while done < spp:
            n = min(per_chunk, spp - done)
            rgb = self._trace_chunk(n, render_chunk_seed(seed, chunk), plate, first=done, total=spp)
            if plate is not None:
                rgb, m = rgb
                misses += m
            acc += rgb.sum(axis=2)
            done += n
            chunk += 1
        if plate is not None:  # each missed sample sees the plate texel it falls in
            from .backplate import plate_behind

            self.backplate = plate_behind(plate, misses, spp)
        return (acc / spp).astype(np.float32)

    def _chunk_size(self, spp: int, limit: int) -> int:
        """Largest chunk <= limit that divides spp and that the sampler takes as given."""
        if sampler_sample_count(self.sampler, spp) != spp:
            raise ValueError(f"render.spp: the {self.sampler!r} sampler cannot take {spp} samples per pixel")
        return max(d for d in range(1, min(spp, limit) + 1)
                   if spp % d == 0 and sampler_sample_count(self.sampler, d) == d)

    def _trace_chunk(self, spp: int, seed: int, plate: np.ndarray | None = None, first: int = 0,
                     total: int | None = None):
        """(H, W, spp, 3) float64 radiance samples of one kernel launch: samples first ..
        first + spp - 1 of a render of `total` samples per pixel. With a backplate: the
        samples whose camera ray reaches no surface are 0, and the second result counts them
        per plate texel (the texel under each one's film position)."""
        mi = self.mi
        import drjit as dr

        w, h = self.width, self.height
        sensor = self.scene.sensors()[0]
        sampler = (self._sampler or sensor.sampler()).fork()
        sampler.set_sample_count(spp)
        sampler.set_samples_per_wavefront(spp)
        n = w * h * spp
        # An opaque seed: a literal one would be baked into the kernel and force a recompile
        # (about a second) for every sample.
        seed_var = jit_array(mi.UInt32, seed & 0xFFFFFFFF)
        dr.make_opaque(seed_var)
        sampler.seed(seed_var, n)
        idx = dr.arange(mi.UInt32, n) // spp
        pos = jit_array(mi.Vector2f, jit_array(mi.Float, idx % w), jit_array(mi.Float, idx // w)) + sampler.next_2d()
        wavelength_sample = sampler.next_1d()
        ray, weight = self._primary_rays(sampler, pos, wavelength_sample, w * h, spp, first, total or spp)
        radiance = self.scene.integrator().sample(self.scene, sampler, ray, None, True)[0] * weight
        if plate is None:
            dr.eval(radiance)
        else:
            missed = ~self.scene.ray_test(ray)
            dr.eval(radiance, missed, pos)
        rgb = np.stack([np.array(radiance[k]) for k in range(3)], axis=-1).astype(np.float64)
        if plate is None:
            return rgb.reshape(h, w, spp, 3)
        from .backplate import texel_counts

        miss = np.array(missed, dtype=bool)
        rgb[miss] = 0.0
        return rgb.reshape(h, w, spp, 3), texel_counts(plate.shape, np.array(pos[0])[miss], np.array(pos[1])[miss])

    def _primary_rays(self, sampler, pos, wavelength_sample, pixels: int, spp: int, first: int, total: int):
        """(ray, weight) for film positions `pos`: datagen's own rays when the camera has a lens,
        a thin lens or chromatic aberration, else the sensor's. One definition for the beauty and
        for extra samples on a few pixels (render_pixels), so both see the same camera."""
        mi = self.mi
        cam = self.camera
        if cam.lens is not None or cam.aperture is not None or cam.chromatic is not None:
            aperture_sample = sampler.next_2d() if cam.aperture is not None else None
            mag, weight = 1.0, 1.0
            if cam.chromatic is not None:
                mag, weight = self._channel_lanes(pixels, spp, first, total)
            return self._camera_rays(pos, aperture_sample, mag), weight
        w, h = self.width, self.height
        ray, weight = self.scene.sensors()[0].sample_ray_differential(0.0, wavelength_sample,
                                                                       pos / mi.ScalarVector2f(w, h), mi.Point2f(0.5))
        ray.scale_differential(mi.Float(float(1.0 / np.sqrt(spp))))
        return ray, weight

    def _channel_lanes(self, pixels: int, spp: int, first: int, total: int):
        """Lateral chromatic aberration: sample g of pixel p traces colour channel (p + g) mod 3
        through that channel's magnification, weighted total / (samples of that channel in the
        pixel), so each channel's mean is exact whatever the chunking (total >= 3). Dr.Jit
        arrays: computed inside the render kernel."""
        mi = self.mi
        import drjit as dr

        if total < 3:
            raise ValueError("lateral chromatic aberration needs at least 3 samples per pixel (render.spp)")
        lane = dr.arange(mi.UInt32, pixels * spp)
        pix, g = lane // spp, first + lane % spp
        c = (pix + g) % 3
        count = jit_array(mi.Float, (total - ((c + 3 - pix % 3) % 3) + 2) // 3)
        wgt = mi.Float(float(total)) / count
        ch = self.camera.chromatic
        red, blue = self.ctx.opaque(jit_array(mi.Float64, ch["red_magnification"])), self.ctx.opaque(jit_array(mi.Float64, ch["blue_magnification"]))
        mag = dr.select(c == 0, red, dr.select(c == 2, blue, mi.Float64(1.0)))
        zero = mi.Float(0.0)
        return mag, jit_array(mi.Color3f, dr.select(c == 0, wgt, zero), dr.select(c == 1, wgt, zero), dr.select(c == 2, wgt, zero))

    def _camera_rays(self, pos, aperture_sample=None, magnification=1.0):
        """datagen's own primary rays for lenses Mitsuba's sensors lack (distortion with a
        principal point; a thin lens with one), as Dr.Jit arithmetic fused into the render
        kernel, every camera value opaque (no recompile per sample). The sampled film positions
        (pixels, corner origin) go through the inverse of the distortion (lens.FIXED_NEWTON
        Newton steps in float64 on datagen.lens's own maps; `tests/test_camera_lens.py` checks
        them against the converged inverse) to the chief ray through the lens centre; a thin
        lens then starts the ray at a uniform point of its aperture disk and aims it at where
        the chief ray meets the focus plane (z = focus distance). `magnification`: the colour
        channel's scale (lateral chromatic aberration). No ray differentials (the textures are
        not mip-mapped)."""
        mi = self.mi
        import drjit as dr

        from .. import lens as lens_model

        cam, o64 = self.camera, (lambda v: self.ctx.opaque(mi.Float64(float(v))))
        a_d = (jit_array(mi.Float64, pos.x) - o64(cam.cx)) / (o64(cam.fx) * magnification)
        b_d = (jit_array(mi.Float64, pos.y) - o64(cam.cy)) / (o64(cam.fy) * magnification)
        x, y, z = a_d, b_d, mi.Float64(1.0)
        if cam.lens is not None and cam.lens["model"] == "brown_conrady":
            c = tuple(o64(v) for v in lens_model.coeffs(cam.lens))
            x, y = a_d, b_d
            for _ in range(lens_model.FIXED_NEWTON):
                x, y, _, _ = lens_model.bc_newton_step(c, x, y, a_d, b_d)
        elif cam.lens is not None and cam.lens["model"] == "kannala_brandt":
            c = tuple(o64(v) for v in lens_model.coeffs(cam.lens))
            rd = dr.sqrt(a_d * a_d + b_d * b_d)
            t = dr.minimum(rd, lens_model.MAX_THETA)
            for _ in range(lens_model.FIXED_NEWTON):
                t = dr.clip(t - (lens_model.kb_map(c, t) - rd) / lens_model.kb_slope(c, t), 0.0, math.pi / 2)
            s = dr.select(rd > 0, dr.sin(t) / dr.select(rd > 0, rd, 1.0), 0.0)
            x, y, z = a_d * s, b_d * s, dr.cos(t)
        d = jit_array(mi.Vector3f, jit_array(mi.Float, x), jit_array(mi.Float, y), jit_array(mi.Float, z))
        o = mi.Vector3f(0.0)
        if cam.aperture is not None:
            a = cam.aperture
            focus = d * (self.ctx.opaque(jit_array(mi.Float, a["focus_distance_cm"])) / d.z)
            disk = mi.warp.square_to_uniform_disk_concentric(aperture_sample)
            r = self.ctx.opaque(jit_array(mi.Float, a["aperture_radius_cm"]))
            o = jit_array(mi.Vector3f, disk.x * r, disk.y * r, 0.0)
            d = focus - o
        to_world = self.ctx.opaque(mi.Transform4f(np.asarray(cam.world_from_camera, np.float64)))
        return mi.RayDifferential3f(mi.Ray3f(to_world @ jit_array(mi.Point3f, o), dr.normalize(to_world @ d)))
    def render_pixels(self, pixels: np.ndarray, spp: int, seed: int, launch_share: int = 64,
                      stratified: bool = False, idle_padding: bool = False) -> np.ndarray:
        """(N, 3) mean radiance of `spp` more samples in each of the given flat pixel indices
        (row-major), traced alone: extra samples where a few pixels are much noisier than the
        rest (the eyes), or a pass only some pixels read (the skin's irradiance). An independent
        sampler (any count), its own seed, a fixed lane order and per-pixel sums in numpy:
        bit-identical at any thread count, like the beauty. `launch_share`: each launch traces
        1/launch_share of the frame (few pixels: the eyes; large sets: fewer, larger launches).
        `stratified`: the beauty's sampler (render.sampler, spp as it accepts them) instead of
        the independent one (when it takes spp as given), so a pass keeps the full-frame
        render's stratification. `idle_padding`: the padding lanes are inactive in the
        integrator (no ray traced), so one frame-sized launch costs only its real pixels."""
        mi = self.mi
        import drjit as dr

        pixels = np.asarray(pixels, np.int64)
        w, h = self.width, self.height
        # The wavefront size is part of the compiled kernel: every launch traces a fixed number
        # of pixels (1/launch_share of the frame, at least 256; the last pixel repeated as
        # padding), so one kernel per scene serves every sample instead of a compile per count.
        per = max(1, min(max(256, (w * h) // launch_share), MAX_LANES // max(1, spp)))
        out = np.zeros((len(pixels), 3), np.float64)
        for k, start in enumerate(range(0, len(pixels), per)):
            px = pixels[start:start + per]
            m = len(px)
            px = np.concatenate([px, np.full(per - m, px[-1])])
            n = len(px) * spp
            if stratified and sampler_sample_count(self.sampler, spp) == spp:
                # the beauty's sampler, lanes laid out as _trace_chunk lays them (pixel-major)
                sampler = (self._sampler or self.scene.sensors()[0].sampler()).fork()
                sampler.set_sample_count(spp)
                sampler.set_samples_per_wavefront(spp)
            else:
                if spp not in self._pixel_samplers:
                    self._pixel_samplers[spp] = self.mi.load_dict({"type": "independent", "sample_count": spp})
                sampler = self._pixel_samplers[spp].fork()  # a fresh fork each time: one kernel per size
            seed_var = jit_array(mi.UInt32, render_chunk_seed(seed, k) & 0xFFFFFFFF)
            dr.make_opaque(seed_var)
            sampler.seed(seed_var, n)
            lane_px = jit_array(mi.UInt32, np.repeat(px, spp).astype(np.uint32))
            pos = jit_array(mi.Vector2f, jit_array(mi.Float, lane_px % w), jit_array(mi.Float, lane_px // w)) + sampler.next_2d()
            wavelength_sample = sampler.next_1d()
            ray, weight = self._primary_rays(sampler, pos, wavelength_sample, len(px), spp, 0, spp)
            active = True
            if idle_padding:  # lanes past the real pixels: masked off (an opaque count: no recompile)
                real = jit_array(mi.UInt32, m * spp)
                dr.make_opaque(real)
                active = dr.arange(mi.UInt32, n) < real
            radiance = self.scene.integrator().sample(self.scene, sampler, ray, None, active)[0] * weight
            dr.eval(radiance)
            rgb = np.stack([np.array(radiance[c]) for c in range(3)], axis=-1).astype(np.float64)
            out[start:start + m] = rgb.reshape(len(px), spp, 3)[:m].mean(axis=1)
        return out.astype(np.float32)

    def set_sampler(self, sampler: str) -> None:
        """Switch the Monte Carlo sampler (e.g. 'independent', 'multijitter') without a rebuild."""
        self._sampler = self.mi.load_dict({"type": sampler, "sample_count": 4})
        self.sampler = sampler

    def render_beauty(self, spp: int, seed: int) -> np.ndarray:
        """(H, W, 3) linear RGB. When a contributor holds a backplate for the sample
        (`miss_radiance`), the samples that reach no surface are left out and their plate
        radiance is kept apart in `self.backplate` (H, W, 3): beauty = result + backplate."""
        self.stats.beauty_renders += 1
        self.backplate = None
        plate = next((c.miss_radiance for c in self.contributors if getattr(c, "miss_radiance", None) is not None), None)
        if plate is None:
            return self._render(spp, seed)
        if not self.deterministic:
            raise ValueError("a backplate needs render.deterministic (per-sample miss test)")
        return self._render_without_film(int(spp), int(seed), plate)

    def render_diffuse_irradiance(self, spp: int, seed: int, pixels: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) the skin lit with albedo 1 and no specular: what subsurface diffusion blurs.

        `pixels` (flat row-major indices, e.g. the skin's): trace only those (render_pixels in
        one frame-sized launch whose unused lanes are inactive), the rest stay 0. The blur reads the
        irradiance only inside the skin mask, so the other pixels (hair, background) were
        wasted work; with hair they cost several times the skin's own paths."""
        self.stats.irradiance_renders += 1
        for c in self.contributors:
            c.set_irradiance_mode(self.ctx, True)
        self.params.update()
        try:
            if pixels is None:
                return self._render(spp, seed)
            out = np.zeros((self.height * self.width, 3), np.float32)
            pixels = np.asarray(pixels, np.int64)
            if len(pixels):
                out[pixels] = self.render_pixels(pixels, spp, seed, launch_share=1, stratified=True,
                                                 idle_padding=True)
            return out.reshape(self.height, self.width, 3)
        finally:
            for c in self.contributors:
                c.set_irradiance_mode(self.ctx, False)
            self.params.update()
