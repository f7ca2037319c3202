"""Per-sample stages wired together: the code every executor (CLI, service, Ray) runs.

    spec      = plan_sample(manifest, i)                                  sampling
    identity  = worker.identity_assets(spec)   (mesh + maps, once per identity)
    head      = pose_points(model.evaluate(...))                          face model
    rendered  = worker.render(spec, head, identity)                       Mitsuba + GT passes
    files     = write_sample(...)                                         EXR + USD

A `Worker` keeps the warm state (face model, Mitsuba scene, the current identity) across
samples and shards. It never commits: `run_shard` returns a staging directory that the
driver verifies and renames (see executors).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import SCHEMA_VERSION, __version__
from .appearance import AppearanceParams, UVAtlas, make_appearance_maps
from .facemodel import NARROW_FACE_VERTICES, PART_ID, SKIN_PARTS, FaceModel, pose_points
from .io import exr as exr_io
from .io import usd as usd_io
from .io.shards import DatasetLayout, identity_name, sample_name, sha256_file, write_json_atomic, commit_dir
from .manifest import Manifest
from .memory import trim_heap
from .sampling import IRIS_PALETTE, STAGE_APPEARANCE, STAGE_PROJECTION, plan_sample, shard_ranges, stage_seed

BUNDLED_PRIOR = Path(__file__).resolve().parent / "assets" / "prior" / "prior64.safetensors"
GT_LAYERS = ("skin_mask", "segmentation", "depth", "normal", "uv", "albedo", "triangle_id", "barycentric", "position")


@dataclass
class IdentityAssets:
    index: int
    mesh: np.ndarray  # (V, 3) neutral-expression mesh, model space
    maps: object  # AppearanceMaps
    relpaths: dict = field(default_factory=dict)  # texture name -> path relative to dataset root


@dataclass
class RenderedSample:
    spec: object
    passes: dict
    points_world: np.ndarray
    landmarks_2d: np.ndarray
    landmarks_3d: np.ndarray
    landmarks_visible: np.ndarray
    env_image: np.ndarray
    timings: dict
    status: str = "ok"
    reason: str = ""
    dense: dict | None = None  # dense landmarks (render.dense_landmarks)
    neural: dict | None = None  # projection record (exposure, quality, basis, iterations)


def dataset_header(m: Manifest, model: FaceModel) -> dict:
    """What dataset.json records: enough to explain the dataset years later."""
    return {
        "schema_version": SCHEMA_VERSION,
        "code_version": __version__,
        "manifest": m.to_dict(),
        "face_model": {"file": model.path.name, "sha256": model.sha256,
                       "name": "ICT Face Model Light (USC ICT-FaceKit)", "licence": "MIT"},
        "topology": "topology.usdc",
        "rig": "rig.usdc",
        "legend": {
            "parts": {name: PART_ID[name] for name in PART_ID},
            "background_part_id": 0,
            "landmarks68_vertex_indices": model.topology.landmarks68.tolist(),
            "rendered_parts": list(m.render.parts),
            "skin_mask": {"kept_vertex_ranges": m.render.keep_region,
                          "meaning": "visible kept-region triangles at the pixel centre"},
            "exr_layers": {k: {"channels": [f"{k}.{c}" for c in v[0]], "dtype": v[1], "meaning": v[2]}
                           for k, v in exr_io.LAYERS.items() if k in m.render.passes},
            "part_mask_layers": ({layer: {"channels": [f"{layer}.{p}" for p in m.render.parts], "meaning": meaning}
                                  for layer, meaning in exr_io.PART_LAYERS.items()}
                                 if "part_masks" in m.render.passes else {}),
            "composite_alpha": "pixels painted by the neural stage are marked by the composite's alpha; "
                               "no part label is claimed for them",
            "splits": dict(m.identity.splits) or {"all": 1.0},
        },
        "conventions": {
            "units": "centimetres (USD metersPerUnit 0.01)",
            "world_axes": "right-handed, +Y up, neutral face looks along +Z",
            "camera": "OpenCV pinhole: x right, y down, z forward; K in pixels with the origin at the "
                      "top-left corner of the top-left pixel (pixel centres at i+0.5); "
                      "world_from_camera maps camera to world coordinates",
            "usd_camera": "UsdGeom.Camera looks along -Z, +Y up; transform = world_from_camera @ diag(1,-1,-1,1)",
            "depth": "camera-space Z along the optical axis, cm, sampled at pixel centres; 0 = background",
            "normals": "world space, unit, interpolated shading normal without the normal map",
            "head_pose": "p_world = R p_model + t; R = Ry(yaw) Rx(pitch) Rz(roll), degrees",
            "colour": "EXR beauty and albedo are linear Rec.709 (scene-referred); PNG previews are sRGB-encoded "
                      "after the exposure metered on the skin (datagen.display)",
            "landmarks": "Multi-PIE 68 points; 2D in the pixel convention above; visible = unoccluded ray from the "
                         "camera centre",
        },
    }


def nonfinite_layers(passes: dict) -> list[str]:
    """Names of float layers (or part channels) holding NaN or Inf."""
    return [f"{k}.{c}" if c else k for k, v in passes.items()
            for c, a in (v.items() if isinstance(v, dict) else [("", v)])
            if a.dtype.kind == "f" and not np.all(np.isfinite(a))]


# A head facing the camera, in OpenCV camera axes: model +X -> +X, +Y (up) -> -Y, +Z (face) -> -Z.
FACING_CAMERA = np.diag([1.0, -1.0, -1.0])


def head_in_camera(spec) -> dict:
    """Head pose relative to the camera: the OpenCV rotation/translation and Euler angles.

    R_cam = camera_from_world[:3,:3] @ R_head maps model axes to camera axes; the angles are
    those of R_rel = FACING_CAMERA^T @ R_cam in the same Y-X-Z order as head_pose (0, 0, 0 =
    facing the camera; +yaw turns the head to its left, +pitch tilts the face down)."""
    cfw = spec.camera.camera_from_world
    R = cfw[:3, :3] @ np.asarray(spec.head_rotation)
    t = cfw[:3, :3] @ np.asarray(spec.head_translation) + cfw[:3, 3]
    rel = FACING_CAMERA.T @ R
    pitch = np.degrees(np.arcsin(np.clip(-rel[1, 2], -1, 1)))
    yaw = np.degrees(np.arctan2(rel[0, 2], rel[2, 2]))
    roll = np.degrees(np.arctan2(rel[1, 0], rel[1, 1]))
    return {"rotation_opencv": R.tolist(), "translation_cm": t.tolist(), "euler_order": "YXZ",
            "yaw_pitch_roll_deg": [float(yaw), float(pitch), float(roll)],
            "reference": "R_rel = diag(1,-1,-1)^T R_cam; (0,0,0) faces the camera"}


class Worker:
    """Warm per-process state. Create once per process; call `run_shard` many times."""

    def __init__(self, manifest: Manifest, root: str | Path):
        self.m = manifest
        self.layout = DatasetLayout(root)
        self.model = FaceModel(manifest.face_model.path or None)
        self.keep_triangles = self.model.topology.vertex_region_triangles(manifest.render.keep_region)
        self._renderer = None
        self._atlas = None
        self._identity: IdentityAssets | None = None
        self.counters = {"identity_builds": 0, "samples": 0, "shards": 0}

    # ---------------------------------------------------------------- warm state
    @property
    def renderer(self):
        if self._renderer is None:
            from .render.scene import SkinRenderer

            m = self.m
            w, h = m.camera.resolution
            self._renderer = SkinRenderer(
                self.model.topology, parts=m.render.parts, width=w, height=h,
                max_point_lights=m.lights.point.count[1], max_area_lights=m.lights.area.count[1],
                env_resolution=m.lights.environment.resolution, texture_resolution=m.appearance.texture_resolution,
                max_depth=m.render.max_depth, sampler=m.render.sampler, device=m.render.device,
                deterministic=m.render.deterministic)
        return self._renderer

    def identity_assets(self, spec) -> IdentityAssets:
        """Mesh and maps of the sample's identity: built once per identity, files written once."""
        if self._identity is not None and self._identity.index == spec.identity_index:
            return self._identity
        mesh = self.model.identity_mesh(spec.identity)
        if self._atlas is None:
            self._atlas = UVAtlas(self.model.topology, self.model.neutral, resolution=self.m.appearance.texture_resolution)
        atlas = self._atlas.with_vertices(mesh)
        params = AppearanceParams(**spec.appearance)
        maps = make_appearance_maps(params, atlas, seed=stage_seed(self.m.job.seed, STAGE_APPEARANCE, spec.identity_index))
        assets = IdentityAssets(index=spec.identity_index, mesh=mesh, maps=maps)
        assets.relpaths = self._write_identity(assets)
        self.counters["identity_builds"] += 1
        self._identity = assets
        return assets

    def _identity_weights(self, identity_index: int) -> np.ndarray:
        from .sampling import sample_identity

        return sample_identity(self.m, identity_index)

    def _write_identity(self, assets: IdentityAssets) -> dict:
        final = self.layout.identity_dir(assets.index)
        rel = {name: f"identities/{identity_name(assets.index)}/{name}.exr"
               for name in ("albedo", "roughness", "specular", "normal", "displacement")}
        if (final / "identity.json").is_file():
            return rel
        staging = final.parent / f".{final.name}.{np.random.default_rng().integers(1 << 62):x}"
        staging.mkdir(parents=True)
        mp = assets.maps
        for name in rel:
            exr_io.write_rgb_texture(staging / f"{name}.exr", getattr(mp, name))
        usd_io.write_identity_mesh_stage(
            staging / "neutral.usdc", topology_relpath="../../topology.usdc", points=assets.mesh,
            material={k: f"./{k}.exr" for k in ("albedo", "roughness", "specular", "normal")},
            rig_relpath="../../rig.usdc", identity_names=self.model.identity_names,
            expression_names=self.model.expression_names)
        write_json_atomic(staging / "identity.json", {
            "identity_index": assets.index, "appearance": mp.params.to_dict(), "neutral_mesh": "neutral.usdc",
            "identity_weights": self._identity_weights(assets.index).tolist(),
            "textures": {k: Path(v).name for k, v in rel.items()},
            "atlas": "UDIM tiles 0-1 side by side: s = u / 2, row 0 = v 1 (see datagen.appearance)",
            "normal_map": "tangent space, +Z out, +X along +u, +Y along +v, unit vectors (not [0,1]-encoded)",
        })
        commit_dir(staging, final)
        return rel

    # ---------------------------------------------------------------- one sample
    @property
    def dense_vertex_ids(self) -> np.ndarray:
        """Vertices of the dense landmark set: every vertex of the chosen region."""
        name = self.m.render.dense_landmarks
        topo = self.model.topology
        if name == "narrow_face":
            return np.arange(NARROW_FACE_VERTICES[0], NARROW_FACE_VERTICES[1] + 1)
        parts = {"face": ["face"], "skin": list(SKIN_PARTS)}[name]
        return np.unique(topo.triangles[topo.triangle_mask(parts)])

    def _canonical_position(self, gt) -> np.ndarray:
        tri, b = gt["triangle_id"], gt["barycentric"]
        hit = tri >= 0
        v = self.model.neutral[self.model.topology.triangles[np.where(hit, tri, 0)]]  # (H, W, 3, 3)
        p = (1 - b[..., :1] - b[..., 1:]) * v[..., 0, :] + b[..., :1] * v[..., 1, :] + b[..., 1:] * v[..., 2, :]
        return np.where(hit[..., None], p, 0.0).astype(np.float32)

    # ---------------------------------------------------------------- neural completion
    @property
    def generator(self):
        if getattr(self, "_generator", None) is None:
            import torch

            from .neural.checkpoints import generator_provenance, open_generator

            # One torch thread: Dr.Jit's render threads stay hot between samples, and two torch
            # threads competing with them made the projection slower, not faster (measured on 2
            # cores: 4.3-5.9 s against 7.1-8.8 s per sample at 30 iterations).
            torch.set_num_threads(1)
            self._generator = open_generator(self.m.projection.generator or BUNDLED_PRIOR)
            self._generator.eval()
            self.generator_record = generator_provenance(self._generator)
            self._bases = {}
        return self._generator

    @property
    def face_parser(self):
        """Ψ for λ_seg (projection.face_parser), loaded once; None when not configured."""
        if not self.m.projection.face_parser:
            return None
        if getattr(self, "_face_parser", None) is None:
            from .neural.parsing import load_face_parser, parser_provenance

            self._face_parser = load_face_parser(self.m.projection.face_parser)
            self.face_parser_record = parser_provenance(self._face_parser)
        return self._face_parser

    def _basis(self, seed: int):
        from .neural.basis import SeededBasis

        G = self.generator
        if seed not in self._bases:  # built once per seed; the cache holds one per variant
            pr = self.m.projection
            while len(self._bases) >= pr.variants:
                self._bases.pop(next(iter(self._bases)))
            self._bases[seed] = SeededBasis(G, pr.basis_size, seed=seed, psi=pr.psi,
                                            segments_per_layer=pr.segments_per_layer)
            self.counters["basis_builds"] = self.counters.get("basis_builds", 0) + 1
        return self._bases[seed]

    @property
    def lambdas(self):
        from .neural.energies import Lambdas

        pr = self.m.projection
        return Lambdas(rend=pr.lambda_rend, seg=pr.lambda_seg, mean=pr.lambda_mean, temp=pr.lambda_temp,
                       inpt=pr.lambda_inpt, bg=pr.lambda_bg)

    def _projection_key(self, spec) -> int:
        """What a basis seed is drawn for: the identity (identity_consistent), else the sequence
        (all its frames share one basis), else the sample."""
        if self.m.projection.identity_consistent:
            return spec.identity_index
        return spec.sequence["index"] if spec.sequence is not None else spec.index

    def projection_groups(self, specs: list) -> list[list]:
        """Samples projected together: a sequence's frames (sequence.joint), or the samples of one
        identity inside a shard (identity_consistent: they share λ_mean's x̄ and P̄), else one by one."""
        m, groups = self.m, []
        if m.sequence.frames > 1:
            key = (lambda s: s.sequence["index"]) if m.sequence.joint else (lambda s: s.index)
        elif m.projection.identity_consistent:
            key = lambda s: s.identity_index  # noqa: E731
        else:
            key = lambda s: s.index  # noqa: E731
        for spec in specs:
            if groups and key(groups[-1][-1]) == key(spec):
                groups[-1].append(spec)
            else:
                groups.append([spec])
        return groups

    def complete(self, samples: list) -> None:
        """Neural completion of rendered samples projected as one group (see projection_groups):
        every variant solves the group jointly with its own basis and noise seed; one exposure
        (metered on the group's first frame) for all, so the frames share one display transform."""
        from .colour import srgb_decode
        from .composite import QualityThresholds
        from .display import meter_exposure
        from .neural.project import complete_sequence

        pr, sq = self.m.projection, self.m.sequence
        t0 = time.perf_counter()
        first = samples[0]
        key = self._projection_key(first.spec)
        exposure = meter_exposure(first.passes["beauty"], first.passes["skin_mask"])
        sequence = sq.frames > 1 and sq.joint
        # The view changes between frames (camera or head motion, or another sample of the
        # identity): noise maps would stick to the image, and P̄ is not one image -> off.
        motion = len(samples) > 1 and (not sequence or bool({"camera", "head_pose"} & set(sq.vary)))
        lambdas = self.lambdas
        records = [[] for _ in samples]
        for v in range(pr.variants):
            seed = stage_seed(self.m.job.seed, STAGE_PROJECTION, key, *((v,) if v else ()))
            noise_seed = stage_seed(self.m.job.seed, STAGE_PROJECTION, 1_000_000_000 + key, *((v,) if v else ()))
            out = complete_sequence(
                self.generator, self._basis(seed), [s.passes["beauty"] for s in samples],
                [s.passes["skin_mask"] for s in samples], [s.landmarks_2d for s in samples],
                exposure=exposure, iterations=pr.iterations, lr=pr.lr, energy="vgg" if pr.vgg16 else "fallback",
                vgg=pr.vgg16 or None, seg_net=self.face_parser, noise_seed=noise_seed,
                ordered=sequence, camera_motion=motion, lambdas=lambdas,
                background_targets=pr.background_targets,
                background_masks=[s.passes["segmentation"] == 0 if "segmentation" in s.passes else None
                                  for s in samples] if pr.background_targets else None,
                thresholds=QualityThresholds(max_skin_fit=pr.max_skin_fit, max_seam=pr.max_seam))
            res = out["result"]
            for k, s in enumerate(samples):
                s.passes[exr_io.variant_layer("projection", v)] = (srgb_decode(out["projection"][k]) / exposure).astype(np.float32)
                s.passes[exr_io.variant_layer("composite", v)] = (srgb_decode(out["composite"][k]) / exposure).astype(np.float32)
                if v == 0:
                    s.passes["neural_alpha"] = out["alpha"][k].astype(np.float32)
                    s.passes["neural_valid"] = out["neural_valid"][k].astype(np.float32)
                quality = {q: (float(x) if isinstance(x, (float, np.floating)) else x)
                           for q, x in out["quality"][k].items()}
                records[k].append({"variant": v, "basis_seed": seed, "noise_seed": None if motion else noise_seed,
                                   "quality": quality, "skipped": bool(res.skipped),
                                   "background_fraction": out["background_fraction"][k]})
        dt = (time.perf_counter() - t0) / len(samples)
        group = {"samples": [s.spec.index for s in samples], "joint": len(samples) > 1, "ordered": sequence,
                 "lambdas": lambdas.as_dict(),
                 "camera_motion": motion, "iterations_run": res.iterations_run, "anchor": res.anchor_reason,
                 "noise": res.noise_mode}
        for s, recs in zip(samples, records):
            s.timings["projection"] = dt
            s.neural = {"exposure": exposure, "generator": self.generator_record, "group": group,
                        "face_parser": getattr(self, "face_parser_record", None),
                        "variants": recs, **{k: recs[0][k] for k in ("basis_seed", "quality", "skipped")}}
            failed = [r for r in recs if not r["quality"]["ok"]]
            if failed and s.status == "ok":
                s.status = "rejected"
                s.reason = "neural completion: " + "; ".join(
                    f"variant {r['variant']}: {r['quality']['reason']}" for r in failed)
            self._check_finite(s)

    def render_group(self, group: list) -> list:
        """Render one projection group (see projection_groups), then complete it jointly."""
        rendered = [self.render(spec, complete=False) for spec in group]
        good = [r for r in rendered if r.status == "ok"]  # a quarantined render is no target
        if self.m.projection.enabled and good:
            self.complete(good)
        return rendered

    @staticmethod
    def _check_finite(rs) -> None:
        bad = nonfinite_layers(rs.passes)
        if bad or not np.all(np.isfinite(rs.points_world)):
            rs.status, rs.reason = "quarantined", f"non-finite values in {bad or ['mesh points']}"

    def render(self, spec, complete: bool = True) -> RenderedSample:
        """One sample's skin render and ground truth; with `complete` (and projection on) also its
        neural completion on its own (run_shard completes groups instead, see render_group)."""
        from .render.passes import cast_ground_truth, coverage_alpha, landmark_visibility, peel_parts
        from .render.subsurface import apply_subsurface

        m, t = self.m, {}
        t0 = time.perf_counter()
        ident = self.identity_assets(spec)
        t["identity"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        points = pose_points(self.model.evaluate(spec.identity, spec.expression, identity_mesh=ident.mesh),
                             spec.head_rotation, spec.head_translation)
        t["mesh"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = self.renderer
        mp = ident.maps
        r.set_identity(ident.index, mp.albedo, mp.roughness, mp.specular, mp.normal, IRIS_PALETTE[spec.iris])
        r.set_geometry(points)
        r.set_camera(spec.camera)
        env = r.set_lights(spec.lights)
        t["scene_update"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        gt = cast_ground_truth(r, self.model.topology, self.keep_triangles)
        lm3 = points[self.model.topology.landmarks68]
        lm2, _ = spec.camera.project(lm3)
        vis = landmark_visibility(r, lm3)
        t["ground_truth"] = time.perf_counter() - t0

        passes = {k: gt[k] for k in GT_LAYERS if k in m.render.passes}
        if "canonical_position" in m.render.passes:
            passes["canonical_position"] = self._canonical_position(gt)
        if "part_masks" in m.render.passes:
            amodal = peel_parts(r, self.model.topology)
            names = [p for p in m.render.parts]
            passes["visible"] = {p: (gt["segmentation"] == PART_ID[p]).astype(np.float32) for p in names}
            passes["amodal"] = {p: amodal.get(PART_ID[p], np.zeros_like(gt["hit"])).astype(np.float32) for p in names}
        if "alpha" in m.render.passes:
            passes["alpha"] = coverage_alpha(r)
        if "beauty" in m.render.passes:
            t0 = time.perf_counter()
            seed = spec.seeds["render"]
            beauty = r.render_beauty(m.render.spp, seed)
            t["render"] = time.perf_counter() - t0
            if m.render.subsurface and m.render.subsurface_scale > 0:
                t0 = time.perf_counter()
                skin = (gt["segmentation"] == PART_ID["face"]) | (gt["segmentation"] == PART_ID["head_neck"])
                irr = r.render_diffuse_irradiance(max(4, m.render.spp // 4), seed ^ 0x5A5A5A5)
                zs = gt["depth"][skin]
                px_per_mm = spec.camera.fx / (10.0 * float(np.median(zs))) if zs.size else 0.0
                beauty = apply_subsurface(beauty, irr, gt["albedo"], skin.astype(np.float32), px_per_mm,
                                          m.render.subsurface_scale)
                t["subsurface"] = time.perf_counter() - t0
            if m.render.denoise:
                from .render.denoise import denoise

                t0 = time.perf_counter()
                beauty = denoise(beauty, gt["albedo"], gt["normal"], gt["hit"])
                r.stats.denoise_calls += 1
                t["denoise"] = time.perf_counter() - t0
            passes["beauty"] = beauty
        out = RenderedSample(spec=spec, passes=passes, points_world=points, landmarks_2d=lm2, landmarks_3d=lm3,
                             landmarks_visible=vis, env_image=env, timings=t)
        if m.render.dense_landmarks != "none":
            ids = self.dense_vertex_ids
            dxy, _ = spec.camera.project(points[ids])
            out.dense = {"vertex_ids": ids.astype(np.int32), "xy": dxy.astype(np.float32),
                         "xyz_world": points[ids].astype(np.float32),
                         "visible": landmark_visibility(r, points[ids])}
        self._check_finite(out)
        if complete and m.projection.enabled and out.status == "ok":
            self.complete([out])
        return out

    # ---------------------------------------------------------------- writing
    def write_sample(self, staging: Path, rs: RenderedSample, ident: IdentityAssets) -> dict:
        spec = rs.spec
        name = sample_name(spec.index)
        rec = {"index": spec.index, "status": rs.status, "reason": rs.reason, "params": spec.record(),
               "landmarks68": {"xy": rs.landmarks_2d.tolist(), "visible": rs.landmarks_visible.tolist(),
                               "xyz_world": rs.landmarks_3d.tolist()},
               "identity_assets": f"identities/{identity_name(ident.index)}",
               "head_in_camera": head_in_camera(spec),
               "files": {}}
        if "eye_left" in self.m.render.parts or "eye_right" in self.m.render.parts:
            rec["gaze"] = self.gaze(rs.points_world, spec)
        if rs.neural is not None:
            rec["neural"] = rs.neural
        if rs.status != "ok":  # keep the index entry, never write a bad image as a good one
            return rec
        t0 = time.perf_counter()
        exr_path, usd_path, env_path = staging / f"{name}.exr", staging / f"{name}.usdc", staging / f"{name}_env.exr"
        exr_io.write_exr(exr_path, rs.passes, {"sample_index": spec.index})
        exr_io.write_rgb_texture(env_path, rs.env_image)
        lights = [dict(l) for l in spec.lights]
        lights[0] = {**lights[0], "texture": env_path.name}
        usd_io.write_sample_stage(
            usd_path, topology_relpath="../../topology.usdc",
            rig_relpath=f"../../identities/{identity_name(ident.index)}/rig.usdc",
            points=rs.points_world, identity_weights=spec.identity, expression_weights=spec.expression,
            head_rotation=spec.head_rotation, head_translation=spec.head_translation,
            camera=spec.camera.to_dict(), lights=lights,
            material={k: f"../../{v}" for k, v in ident.relpaths.items() if k != "displacement"},
            parts=list(self.m.render.parts), iris_rgb=IRIS_PALETTE[spec.iris])
        files = [("exr", exr_path), ("usd", usd_path), ("env", env_path)]
        if rs.dense is not None:
            dense_path = staging / f"{name}_dense_landmarks.npz"
            with open(dense_path, "wb") as f:  # np.savez_compressed writes no timestamps: stable bytes
                np.savez_compressed(f, **rs.dense)
            files.append(("dense_landmarks", dense_path))
        for key, p in files:
            rec["files"][key] = {"path": p.name, "sha256": sha256_file(p), "bytes": p.stat().st_size}
        rs.timings["write"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        trim_heap()  # see datagen.memory: keeps a long-running worker's resident memory flat
        rs.timings["release"] = time.perf_counter() - t0
        return rec

    def gaze(self, points_world: np.ndarray, spec) -> dict:
        """Per eye: eyeball centre and unit gaze direction (world and OpenCV camera axes)."""
        topo, out = self.model.topology, {}
        cfw = spec.camera.camera_from_world
        for side, mat in (("left", "M_IrisLeft"), ("right", "M_IrisRight")):
            verts = np.unique(topo.triangles[topo.tri_material == topo.material_names.index(mat)])
            front = verts[np.nanargmin(topo.eye_angle_deg[verts])]
            centre = points_world[verts].astype(np.float64).mean(axis=0)
            g = points_world[front] - centre
            g = g / np.linalg.norm(g)
            out[side] = {"centre_world_cm": centre.tolist(), "direction_world": g.tolist(),
                         "direction_camera": (cfw[:3, :3] @ g).tolist()}
        return out

    def run_shard(self, shard: int, progress=None) -> Path:
        """Render and write every sample of a shard into a new staging dir; returns its path."""
        self.ensure_dataset_files()
        indices = shard_ranges(self.m)[shard]
        staging = self.layout.new_staging(shard)
        records, timings = [], []
        t_plan = {}
        specs = []
        for i in indices:
            t0 = time.perf_counter()
            specs.append(plan_sample(self.m, i))
            t_plan[i] = time.perf_counter() - t0
        for group in self.projection_groups(specs):
            for rs in self.render_group(group):
                rs.timings["sampling"] = t_plan[rs.spec.index]
                records.append(self.write_sample(staging, rs, self.identity_assets(rs.spec)))
                timings.append({"index": rs.spec.index, **rs.timings})
                self.counters["samples"] += 1
                if progress is not None:
                    progress(1)
        write_json_atomic(staging / "index.json", {"shard": shard, "schema_version": SCHEMA_VERSION,
                                                   "samples": records})
        # Timings vary run to run: kept apart from the index so checksummed content stays fixed.
        (staging / "timings.json").write_text(json.dumps(timings))
        self.counters["shards"] += 1
        return staging

    def ensure_dataset_files(self) -> None:
        ensure_dataset_files(self.layout, self.model)


def ensure_dataset_files(layout: DatasetLayout, model: FaceModel) -> None:
    """topology.usdc and rig.usdc: written once (by the driver, before any worker starts), each
    under a temporary name and renamed, so a dataset never holds half a layer."""
    layout.root.mkdir(parents=True, exist_ok=True)
    if not layout.topology.is_file():
        tmp = layout.root / f".topology.{np.random.default_rng().integers(1 << 62):x}.usdc"
        usd_io.write_topology_stage(tmp, model.topology, points=model.neutral)
        tmp.replace(layout.topology)
    if not layout.rig.is_file():
        tmp = layout.root / f".rig.{np.random.default_rng().integers(1 << 62):x}.usdc"
        usd_io.write_rig_stage(tmp, "./topology.usdc", model.neutral, model.identity_basis,
                               model.expression_basis, model.identity_names, model.expression_names)
        tmp.replace(layout.rig)
