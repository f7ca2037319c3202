"""One Mitsuba scene per worker, updated in place for every sample.

The scene is built once from the job's structure (which parts, how many light slots, film
size); afterwards a sample only writes vertex positions/normals, textures (once per identity),
sensor and emitter parameters through `mi.traverse(scene)`. Light slots beyond a sample's count
get zero radiance and zero sampling weight, so they cost no samples.

Outputs are numpy arrays; see `render/passes.py` for the ground-truth passes cast at pixel
centres, which do not depend on the Monte Carlo sampler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..facemodel import PART_ID, FaceTopology
from ..sampling import CameraSpec
from .environment import environment_image
from .materials import PART_MATERIALS, eyeball_colours, material_key, principled_dict

DEFAULT_IRIS_RGB = (0.25, 0.13, 0.06)
# Where unused area-light slots wait: 1 km below the head, 1 mm wide (blocks ~1e-14 sr).
PARKED_RECTANGLE = np.diag([0.05, 0.05, 1.0, 1.0]) @ np.array(
    [[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]]) + np.array(
    [[0, 0, 0, 0], [0, 0, 0, -1e5], [0, 0, 0, 0], [0, 0, 0, 0]])
# Largest wavefront of one deterministic render kernel (lanes = pixels x samples per pixel).
MAX_LANES = 1 << 22
from .mitsuba_env import mitsuba

# Mitsuba's camera looks along +Z with +X left and +Y up: OpenCV's frame turned 180° about Z.
CV_TO_MITSUBA_CAMERA = np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass
class MeshGroup:
    """Triangles of one part and material, with vertices split at UV seams."""

    key: str
    part: str
    material: str
    tri_ids: np.ndarray  # (n,) global triangle ids
    pos_index: np.ndarray  # (m,) position index of each render vertex
    faces: np.ndarray  # (n, 3) local render-vertex indices
    texcoords: np.ndarray  # (m, 2) Mitsuba uv (v flipped, skin atlas u halved)


def build_groups(topo: FaceTopology, parts: list[str]) -> list[MeshGroup]:
    groups = []
    for part in parts:
        pid = PART_ID[part]
        for mat in np.unique(topo.tri_material[topo.tri_part == pid]):
            tri_ids = np.nonzero((topo.tri_part == pid) & (topo.tri_material == mat))[0].astype(np.int32)
            corners = np.stack([topo.triangles[tri_ids].ravel(), topo.tri_uvs[tri_ids].ravel()], axis=1)
            uniq, inverse = np.unique(corners, axis=0, return_inverse=True)
            uv = topo.uvs[uniq[:, 1]].astype(np.float64)
            # Skin atlas spans UDIM tiles 0-1 (u in [0, 2)); Mitsuba's v runs top-down.
            u = uv[:, 0] / 2.0 if material_key(part, topo.material_names[mat]) == "skin" else uv[:, 0] % 1.0
            groups.append(MeshGroup(
                key=f"{part}__{topo.material_names[mat]}", part=part, material=topo.material_names[mat],
                tri_ids=tri_ids, pos_index=uniq[:, 0].astype(np.int32),
                faces=inverse.reshape(-1, 3).astype(np.uint32),
                texcoords=np.stack([u, 1.0 - uv[:, 1]], axis=1).astype(np.float32)))
    return groups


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
    extra: dict = field(default_factory=dict)


class SkinRenderer:
    """Holds the warm Mitsuba scene of one worker."""

    def __init__(self, topology: FaceTopology, *, parts: list[str], width: int, height: int,
                 max_point_lights: int, max_area_lights: int, env_resolution=(128, 64), texture_resolution=512,
                 max_depth: int = 4, sampler: str = "multijitter", device: str = "auto",
                 deterministic: bool = True):
        self.mi = mitsuba(device)
        self.topology = topology
        self.parts = list(parts)
        self.width, self.height = int(width), int(height)
        self.n_point, self.n_area = int(max_point_lights), int(max_area_lights)
        self.env_resolution = tuple(env_resolution)
        self.tex_res = int(texture_resolution)
        self.max_depth = int(max_depth)
        self.sampler = sampler
        # Deterministic mode: no film; per-pixel means taken in numpy (see _render_without_film),
        # bit-identical at any thread count. Otherwise mi.render with a Gaussian filter.
        self.deterministic = bool(deterministic)
        self.stats = RenderStats()
        self._sampler = None  # replaces the sensor's sampler in deterministic renders
        self.groups = build_groups(topology, self.parts)
        self._rendered_tris = np.concatenate([g.tri_ids for g in self.groups])
        self._identity_key = None
        self._build()

    # ---------------------------------------------------------------- scene construction
    def _texture(self, channels: int, value: float, raw: bool) -> dict:
        r = self.tex_res
        return {"type": "bitmap", "raw": raw, "filter_type": "bilinear", "wrap_mode": "clamp",
                "data": self.mi.TensorXf(np.full((r, 2 * r, channels), value, np.float32))}

    def _skin_bsdf(self) -> dict:
        def lobe(spec):
            return {"type": "principled", "base_color": self._texture(3, 0.5, False),
                    "roughness": self._texture(1, 0.45, True), "specular": spec}

        return {"type": "normalmap",
                "normalmap": {**self._texture(3, 0.5, True)},
                "bsdf": {"type": "blendbsdf", "weight": self._texture(1, 0.5, True),
                         "bsdf_0": lobe(0.0), "bsdf_1": lobe(1.0)}}

    def _mesh(self, g: MeshGroup, bsdf):
        mi = self.mi
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(g.key, len(g.pos_index), len(g.faces), props=props,
                       has_vertex_normals=True, has_vertex_texcoords=True)
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(np.zeros(len(g.pos_index) * 3, np.float32))
        p["vertex_normals"] = mi.Float(np.tile(np.array([0, 0, 1], np.float32), len(g.pos_index)))
        p["vertex_texcoords"] = mi.Float(g.texcoords.ravel())
        p["faces"] = mi.UInt32(g.faces.ravel())
        p.update()
        # Global triangle id as a face attribute: exact in float32 below 2^24.
        mesh.add_attribute("face_tri_id", 1, mi.Float(g.tri_ids.astype(np.float32)))
        if PART_MATERIALS.get(g.material, {}).get("base_color") == "vertex_color":
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], DEFAULT_IRIS_RGB)
            mesh.add_attribute("vertex_color", 3, mi.Float(col.ravel()))
        return mesh

    def _eyeball_groups(self):
        return [g for g in self.groups if PART_MATERIALS.get(g.material, {}).get("base_color") == "vertex_color"]

    def _build(self):
        mi = self.mi
        skin = mi.load_dict(self._skin_bsdf())
        others = {}
        scene = {"type": "scene",
                 "integrator": {"type": "path", "max_depth": self.max_depth},
                 "sensor": {"type": "perspective", "fov": 20.0, "fov_axis": "x", "near_clip": 0.1, "far_clip": 1e6,
                            "sampler": {"type": self.sampler, "sample_count": 4},
                            "film": {"type": "hdrfilm", "width": self.width, "height": self.height,
                                     "pixel_format": "rgb",
                                     "rfilter": {"type": "box" if self.deterministic else "gaussian"}}}}
        for g in self.groups:
            mk = material_key(g.part, g.material)
            if mk == "skin":
                bsdf = skin
            else:
                if mk not in others:
                    others[mk] = mi.load_dict(principled_dict(PART_MATERIALS.get(mk, PART_MATERIALS["mouth_socket"])))
                bsdf = others[mk]
            scene[g.key] = self._mesh(g, bsdf)
        ew, eh = self.env_resolution
        scene["env"] = {"type": "envmap", "bitmap": mi.Bitmap(np.ones((eh, ew, 3), np.float32))}
        for k in range(self.n_point):
            scene[f"point{k}"] = {"type": "point", "position": [0, 0, 100 + k], "intensity": {"type": "rgb", "value": 0.0}}
        for k in range(self.n_area):
            scene[f"area{k}"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f(PARKED_RECTANGLE),
                                 "bsdf": {"type": "diffuse", "reflectance": 0.0},
                                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 0.0}}}
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        self.stats.scene_builds += 1

    # ---------------------------------------------------------------- per-identity update
    def set_identity(self, key, albedo, roughness, specular, normal, iris_rgb=DEFAULT_IRIS_RGB):
        """Upload an identity's skin maps and eye colour; a no-op when that identity is loaded."""
        if key == self._identity_key:
            return
        mi, p = self.mi, self.params
        for g in self._eyeball_groups():
            col = eyeball_colours(self.topology.eye_angle_deg[g.pos_index], iris_rgb)
            p[f"{g.key}.vertex_color"] = mi.Float(col.ravel())
        pre = self._skin_prefix()
        self._albedo = np.ascontiguousarray(albedo, np.float32)
        for lobe in ("bsdf_0", "bsdf_1"):
            p[f"{pre}.nested_bsdf.{lobe}.base_color.data"] = mi.TensorXf(self._albedo)
            p[f"{pre}.nested_bsdf.{lobe}.roughness.data"] = mi.TensorXf(np.ascontiguousarray(roughness, np.float32)[..., None])
        p[f"{pre}.nested_bsdf.weight.data"] = mi.TensorXf(np.ascontiguousarray(specular, np.float32)[..., None])
        p[f"{pre}.normalmap.data"] = mi.TensorXf(np.ascontiguousarray(normal * 0.5 + 0.5, np.float32))
        p.update()
        self._identity_key = key
        self.stats.texture_uploads += 1

    def _skin_prefix(self) -> str:
        for g in self.groups:
            if material_key(g.part, g.material) == "skin":
                return f"{g.key}.bsdf"
        raise RuntimeError("no skin part in the scene")

    def _set_albedo(self, albedo: np.ndarray):
        pre = self._skin_prefix()
        for lobe in ("bsdf_0", "bsdf_1"):
            self.params[f"{pre}.nested_bsdf.{lobe}.base_color.data"] = self.mi.TensorXf(albedo)

    def _set_specular_off(self, off: bool):
        pre = self._skin_prefix()
        self.params[f"{pre}.nested_bsdf.bsdf_1.specular"] = 0.0 if off else 1.0

    # ---------------------------------------------------------------- per-sample update
    def set_geometry(self, points_world: np.ndarray):
        mi, p = self.mi, self.params
        normals = vertex_normals(points_world, self.topology.triangles[self._rendered_tris])
        for g in self.groups:
            p[f"{g.key}.vertex_positions"] = mi.Float(points_world[g.pos_index].ravel())
            p[f"{g.key}.vertex_normals"] = mi.Float(normals[g.pos_index].ravel())
        self._update_geometry()
        self.points_world = points_world

    @staticmethod
    def _opaque(value):
        import drjit as dr

        dr.make_opaque(value)
        return value

    def _update_geometry(self):
        """Apply pending shape changes. The acceleration structure is rebuilt here; a
        multi-threaded build gives a tree that depends on the thread count, and rays grazing an
        edge can then hit another triangle: build it on one thread so renders do not depend on
        the worker layout."""
        import drjit as dr

        threads = dr.thread_count()
        dr.set_thread_count(1)
        try:
            self.params.update()
        finally:
            dr.set_thread_count(threads)

    def set_camera(self, cam: CameraSpec):
        mi, p = self.mi, self.params
        if (cam.width, cam.height) != (self.width, self.height):
            raise ValueError(f"camera {cam.width}x{cam.height} does not match the scene film {self.width}x{self.height}")
        if not math.isclose(cam.fx, cam.fy, rel_tol=1e-9):
            raise ValueError("Mitsuba's perspective sensor needs square pixels (fx == fy)")
        # Every per-sample value goes in as an opaque Dr.Jit variable: a Python scalar would be
        # baked into the kernel as a literal and cost a recompile (about 2 s) per sample.
        o = self._opaque
        p["sensor.x_fov"] = o(mi.Float(math.degrees(2 * math.atan(cam.width / (2 * cam.fx)))))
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
        mi, p = self.mi, self.params
        env = lights[0]
        assert env["type"] == "environment"
        ew, eh = self.env_resolution
        img = environment_image(env, ew, eh)
        p["env.data"] = mi.TensorXf(img)
        o = self._opaque
        p["env.to_world"] = o(mi.Transform4f(np.array(mi.ScalarTransform4f().rotate([0, 1, 0], float(env["rotation_deg"])).matrix)))
        points = [l for l in lights if l["type"] == "point"]
        areas = [l for l in lights if l["type"] == "area"]
        if len(points) > self.n_point or len(areas) > self.n_area:
            raise ValueError("more lights than the scene has slots")
        for k in range(self.n_point):
            on = k < len(points)
            p[f"point{k}.intensity.value"] = o(mi.Color3f(*(points[k]["intensity_rgb"] if on else (0.0, 0.0, 0.0))))
            if on:
                p[f"point{k}.position"] = o(mi.Point3f(*points[k]["position"]))
            p[f"point{k}.sampling_weight"] = 1.0 if on else 0.0
        # Area-light rectangles are shapes: move them in an update of their own, before their
        # emitters change (updating both at once left the renders depending on where the
        # rectangle was in the previous sample), and park unused ones at one fixed far place
        # (a stale rectangle would still occlude).
        for k in range(self.n_area):
            if k < len(areas):
                a = areas[k]
                m = np.asarray(a["to_world"]) @ np.diag([a["width"] / 2, a["height"] / 2, 1.0, 1.0])
            else:
                m = PARKED_RECTANGLE
            p[f"area{k}.to_world"] = o(mi.Transform4f(m))
        self._update_geometry()
        for k in range(self.n_area):
            on = k < len(areas)
            p[f"area{k}.emitter.radiance.value"] = o(mi.Color3f(*(areas[k]["radiance_rgb"] if on else (0.0, 0.0, 0.0))))
            p[f"area{k}.emitter.sampling_weight"] = 1.0 if on else 0.0
        p.update()
        return img

    # ---------------------------------------------------------------- rendering
    def _render(self, spp: int, seed: int) -> np.ndarray:
        if not self.deterministic:
            return np.array(self.mi.render(self.scene, spp=int(spp), seed=int(seed)), dtype=np.float32)
        return self._render_without_film(int(spp), int(seed))

    def _render_without_film(self, spp: int, seed: int) -> np.ndarray:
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
        done, chunk = 0, 0
        while done < spp:
            n = min(per_chunk, spp - done)
            chunk_seed = seed if chunk == 0 else (seed * 1_000_003 + chunk) & 0x7FFFFFFF
            acc += self._trace_chunk(n, chunk_seed).sum(axis=2)
            done += n
            chunk += 1
        return (acc / spp).astype(np.float32)

    def _chunk_size(self, spp: int, limit: int) -> int:
        """Largest chunk <= limit that divides spp and that the sampler takes as given."""
        from ..manifest import sampler_sample_count

        if sampler_sample_count(self.sampler, spp) != spp:
            raise ValueError(f"render.spp: the {self.sampler!r} sampler cannot take {spp} samples per pixel")
        return max(d for d in range(1, min(spp, limit) + 1)
                   if spp % d == 0 and sampler_sample_count(self.sampler, d) == d)

    def _trace_chunk(self, spp: int, seed: int) -> np.ndarray:
        """(H, W, spp, 3) float64 radiance samples of one kernel launch."""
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
        seed_var = mi.UInt32(seed & 0xFFFFFFFF)
        dr.make_opaque(seed_var)
        sampler.seed(seed_var, n)
        idx = dr.arange(mi.UInt32, n) // spp
        pos = mi.Vector2f(mi.Float(idx % w), mi.Float(idx // w)) + sampler.next_2d()
        wavelength_sample = sampler.next_1d()
        ray, weight = sensor.sample_ray_differential(0.0, wavelength_sample, pos / mi.ScalarVector2f(w, h),
                                                     mi.Point2f(0.5))
        ray.scale_differential(mi.Float(float(1.0 / np.sqrt(spp))))
        radiance = self.scene.integrator().sample(self.scene, sampler, ray, None, True)[0] * weight
        dr.eval(radiance)
        rgb = np.stack([np.array(radiance[k]) for k in range(3)], axis=-1).reshape(h, w, spp, 3)
        return rgb.astype(np.float64)

    def set_sampler(self, sampler: str) -> None:
        """Switch the Monte Carlo sampler (e.g. 'independent', 'multijitter') without a rebuild."""
        self._sampler = self.mi.load_dict({"type": sampler, "sample_count": 4})
        self.sampler = sampler

    def render_beauty(self, spp: int, seed: int) -> np.ndarray:
        """(H, W, 3) linear RGB."""
        self.stats.beauty_renders += 1
        return self._render(spp, seed)

    def render_diffuse_irradiance(self, spp: int, seed: int) -> np.ndarray:
        """(H, W, 3) the skin lit with albedo 1 and no specular: what subsurface diffusion blurs."""
        self.stats.irradiance_renders += 1
        r = self.tex_res
        self._set_albedo(np.ones((r, 2 * r, 3), np.float32))
        self._set_specular_off(True)
        self.params.update()
        try:
            return self._render(spp, seed)
        finally:
            self._set_albedo(self._albedo)
            self._set_specular_off(False)
            self.params.update()
