"""The writer stage: EXR, USD, the index record with checksums; identity and dataset files.

    dataset_header(m, model) -> dict            what dataset.json records
    ensure_dataset_files(layout, model)         topology.usdc and rig.usdc, once per dataset
    WriterStage.write_identity(identity)        identities/<id>/ maps, neutral mesh, params, once
    WriterStage.write_sample(staging, rs, identity) -> index record

Built from the manifest (passes, parts) and the dataset layout. Everything goes to a staging
directory or under a temporary name first, then is renamed: a reader sees whole files or none.
A sample whose status is not "ok" gets its index record and no files.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import SCHEMA_VERSION, __version__
from ..backgrounds import LEGEND as BACKGROUND_LEGEND
from ..body.names import TRIM_ORDER
from ..facemodel import PART_ID, FaceModel, eye_axis
from ..groom.groom import HAIR_PART_ID
from ..io import exr as exr_io
from ..io import usd as usd_io
from ..io.shards import DatasetLayout, commit_dir, identity_name, sample_name, sha256_file, write_json_atomic
from ..manifest import Manifest
from ..records import IdentityAssets, RenderedSample
from ..registry import INPAINTED_LABEL, Registry
from ..sampling import sample_identity

IDENTITY_TEXTURES = ("albedo", "roughness", "specular", "normal", "displacement")
GROOM_FILE = "groom.usdc"  # identities/<id>/: the groom as BasisCurves, model space
# Part -> the USD mesh prims whose triangles the EXR layer mesh_triangle_id indexes, numbered in
# turn (the set: the room's triangles, then the window's).
MESH_TRIANGLE_PRIMS = {"torso": ["/World/Body/Torso"],
                       "garment": ["/World/Body/Garment"] + [f"/World/Body/Garment{n}" for n in TRIM_ORDER],
                       "glasses_frame": ["/World/Accessories/GlassesFrame"],
                       "glasses_lens": ["/World/Accessories/GlassesLens"],
                       "face_mask": ["/World/Accessories/FaceMask"],
                       "earrings": ["/World/Accessories/Earrings"],
                       "headwear": ["/World/Accessories/Headwear"],
                       "set": ["/World/Set/Room", "/World/Set/Window"]}


def garment_prims(m: Manifest) -> list[str]:
    """The garment's USD prims this job can write: the body, then the trims of its kinds."""
    from ..body.garment_kinds import TRIMS

    worn = {n for k in m.clothing.kinds for n in TRIMS.get(k, ())}
    return ["/World/Body/Garment"] + [f"/World/Body/Garment{n}" for n in TRIM_ORDER if n in worn]


def dataset_header(m: Manifest, model: FaceModel, registry: Registry | None = None) -> dict:
    """What dataset.json records: enough to explain the dataset years later. The part legend is
    the face model's part table plus every part kind the job's contributors add (registry)."""
    extra = {n: spec.id for n, (spec, _) in (registry.parts.items() if registry else ()) if n not in PART_ID}
    return {
        "schema_version": SCHEMA_VERSION,
        "code_version": __version__,
        "manifest": m.to_dict(),
        "face_model": {"file": model.path.name, "sha256": model.sha256,
                       "name": "ICT Face Model Light (USC ICT-FaceKit)", "licence": "MIT"},
        "topology": "topology.usdc",
        "rig": "rig.usdc",
        "legend": {
            "parts": {**{name: PART_ID[name] for name in PART_ID}, **extra},
            "background_part_id": 0,
            "landmarks68_vertex_indices": model.topology.landmarks68.tolist(),
            "rendered_parts": list(m.rendered_parts),
            "skin_mask": {"kept_vertex_ranges": m.render.keep_region,
                          "meaning": "visible kept-region triangles at the pixel centre"},
            "exr_layers": {k: {"channels": [f"{k}.{c}" for c in v[0]], "dtype": v[1], "meaning": v[2]}
                           for k, v in exr_io.LAYERS.items()
                           if k in m.render.passes or (k == "image" and m.sensor.enabled)},
            "part_mask_layers": ({layer: {"channels": [f"{layer}.{p}" for p in [*m.rendered_parts, *extra]],
                                          "meaning": meaning}
                                  for layer, meaning in exr_io.PART_LAYERS.items()}
                                 if "part_masks" in m.render.passes else {}),
            "composite_alpha": "pixels painted by the neural stage are marked by the composite's alpha; "
                               "no part label is claimed for them",
            "inpainted_label": INPAINTED_LABEL,
            "splits": dict(m.identity.splits) or {"all": 1.0},
            **({"hair": {"part": "hair", "meaning": "ray-traced strands (B-spline curves, datagen.groom): segmentation "
                         "holds the hair id; triangle_id is the background value and barycentric, uv, "
                         "canonical_position and skin_mask are 0 there; depth, position and normal are the "
                         "fibre's surface; albedo is the fibre colour of the identity's melanin",
                         "usd": "/World/Hair references identities/<id>/groom.usdc (B-spline BasisCurves, "
                                "widths = 2 x radius) under the head's rigid transform; every strand prim carries "
                                "datagen:part and datagen:partId, so `datagen validate` re-casts hair pixels",
                         "strand_parts": ["hair", *[p for p in ("brows", "lashes", "beard") if p in extra]],
                         "face_strands": "brows, lashes and beard (datagen.groom.facial) deform with the face: "
                                         "each sample's USD holds them in world space under /World/FaceHair; "
                                         "with strand lashes ICT's eyelash card is not rendered (not in "
                                         "rendered_parts, holeIndices in the USD)"}}
               if m.hair.enabled else {}),
            **({"body": {"parts": ["torso", "garment"] if m.clothing.enabled else ["torso"],
                         "meaning": "parametric shoulders/torso joined to the ICT neck's cut (datagen.body) and a "
                         "garment over it: segmentation holds their ids; triangle_id is the background value "
                         "(no face-model triangle) and "
                         + ("uv, canonical_position and skin_mask are 0 there (their dense correspondence: "
                            "mesh_triangle_id and barycentric, see mesh_triangle_id)"
                            if "mesh_triangle_id" in m.render.passes else
                            "barycentric, uv, canonical_position and skin_mask are 0 there")
                         + "; depth, position, normal and albedo are the surface's own",
                         "usd": "/World/Body/Torso and /World/Body/Garment: world-space triangle meshes"}}
               if m.body.enabled else {}),
            **({"accessories": {"parts": ["glasses_frame", "glasses_lens"]
                                + (["face_mask"] if m.accessories.face_mask_probability > 0 else [])
                                + (["earrings"] if m.accessories.earring_probability > 0 else [])
                                + (["headwear"] if m.accessories.headwear_probability > 0 else []),
                                "meaning": "eyeglasses fitted to the face (datagen.accessories): segmentation holds "
                                "their ids where they are the first surface (through a lens the eye is in its "
                                "amodal mask only; landmarks behind a lens count as occluded); triangle_id is the "
                                "background value there"
                                + ("; mesh_triangle_id and barycentric index the frame's and lens's USD meshes"
                                   if "mesh_triangle_id" in m.render.passes else ""),
                                "usd": "/World/Accessories/GlassesFrame and /World/Accessories/GlassesLens",
                                **({"face_mask": "a surgical or cloth mask (datagen.accessories.face_mask, part "
                                    "face_mask) re-fitted to each sample's posed face: the face under it is in "
                                    "its amodal mask only, landmarks under it count as occluded; USD "
                                    "/World/Accessories/FaceMask (sheet and ear loops, world space)"}
                                   if m.accessories.face_mask_probability > 0 else {}),
                                **({"earrings": "a pair of studs or hoops (datagen.accessories.earrings, part "
                                    "earrings) on the ear lobes, rigid with the head, gold or silver "
                                    "roughconductor; USD /World/Accessories/Earrings (both ears, world space)"}
                                   if m.accessories.earring_probability > 0 else {}),
                                **({"headwear": "a knit beanie, a baseball cap or a headscarf tied at the nape (datagen.accessories.headwear, part "
                                    "headwear) fitted to the neutral head, rigid with the head, twosided principled "
                                    "with sheen; the scalp hair above its rim is taken out of the groom (the USD "
                                    "groom is the one rendered), the scalp under it is in its amodal mask only; USD "
                                    "/World/Accessories/Headwear (world space)"}
                                   if m.accessories.headwear_probability > 0 else {})}}
               if m.accessories.enabled else {}),
            **({"backgrounds": BACKGROUND_LEGEND} if {"background", "set"} & set(extra) else {}),
            **({"mesh_triangle_id": {
                "prims": {p: garment_prims(m) if p == "garment" else MESH_TRIANGLE_PRIMS[p]
                          for p in extra if p in MESH_TRIANGLE_PRIMS},
                "meaning": "dense correspondence on the parts beyond the face model: where the pixel's part "
                           "(segmentation) is one of `prims`, mesh_triangle_id numbers the triangles of that "
                           "part's USD mesh prims in turn (faceVertexIndices rows of 3; every face is a "
                           "triangle): a prim's row k is id datagen:meshTriangleIdFirst + k (customData, 0 but "
                           "for the set's window, which follows the room), and barycentric holds the visible "
                           "point's (b1, b2): p = (1-b1-b2) v0 + b1 v1 + b2 v2 with the prim's world-space "
                           "points; 4294967295 in the file (-1 read back) elsewhere. triangle_id (the head's "
                           "index into the topology) is unchanged and is the background value on these parts; "
                           "hair and face strands (curves) have no mesh_triangle_id",
                "prims_absent": "a part with no prim in a sample's USD (no garment or glasses drawn for that "
                                "identity) has no pixels either"}}
               if "mesh_triangle_id" in m.render.passes and set(extra) & set(MESH_TRIANGLE_PRIMS) else {}),
        },
        "conventions": {
            "units": "centimetres (USD metersPerUnit 0.01)",
            "world_axes": "right-handed, +Y up, neutral face looks along +Z",
            "camera": "OpenCV pinhole: x right, y down, z forward; K in pixels with the origin at the "
                      "top-left corner of the top-left pixel (pixel centres at i+0.5); "
                      "world_from_camera maps camera to world coordinates",
            "usd_camera": "UsdGeom.Camera looks along -Z, +Y up; transform = world_from_camera @ diag(1,-1,-1,1)",
            **({"lens": "camera.lens = OpenCV distortion coefficients (brown_conrady: distCoeffs k1,k2,p1,p2,k3; "
                        "kannala_brandt: fisheye D k1..k4) applied to normalised coordinates before K; USD custom "
                        "attributes datagen:lens:*; 2D landmarks are distorted; rays and ground truth use the "
                        "undistorted ray of each distorted pixel position (datagen.lens)"}
               if m.camera.lens.model != "none" else {}),
            **({"aperture": "camera.aperture = thin lens (f_stop, focus_distance_cm along the axis, focal_length_cm, "
                            "aperture_radius_cm); USD fStop/focusDistance; ground truth and landmarks use the ray "
                            "through the lens centre, never blurred"} if m.camera.lens.f_stop else {}),
            "depth": "camera-space Z along the optical axis, cm, sampled at pixel centres; 0 = background",
            "normals": "world space, unit, interpolated shading normal without the normal map",
            "head_pose": "p_world = R p_model + t; R = Ry(yaw) Rx(pitch) Rz(roll), degrees",
            "colour": "EXR beauty and albedo are linear Rec.709 (scene-referred); PNG previews are sRGB-encoded "
                      "after the exposure metered on the skin (datagen.display)",
            "landmarks": "Multi-PIE 68 points; 2D in the pixel convention above; visible = unoccluded ray from the "
                         "camera centre",
            "landmarks68_300w": "the same 68 points in iBUG 300-W semantics (datagen.landmarks): jaw 0-16 on the "
                                "occluding contour where their path crosses it (on_contour), else the vertex; "
                                "brows 17-26 on the brow centre line; eye-lid and inner-lip pairs on the visible margin "
                                "of the eye / mouth opening (one point when closed), flagged on_margin where one "
                                "moved there; the rest = landmarks68",
        },
    }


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


class WriterStage:
    name = "writer"

    def __init__(self, manifest, layout: DatasetLayout, model: FaceModel):
        self.m = manifest
        self.layout = layout
        self.model = model
        self._identity_files: dict[int, dict] = {}

    def write_identity(self, identity: IdentityAssets) -> dict:
        """Texture name -> path relative to the dataset root; files written once per identity."""
        if identity.index in self._identity_files:
            return self._identity_files[identity.index]
        final = self.layout.identity_dir(identity.index)
        rel = {name: f"identities/{identity_name(identity.index)}/{name}.exr" for name in IDENTITY_TEXTURES}
        if not (final / "identity.json").is_file():
            staging = final.parent / f".{final.name}.{np.random.default_rng().integers(1 << 62):x}"
            staging.mkdir(parents=True)
            mp = identity.maps
            tiles = fabric_tiles(identity)
            for name in rel:
                exr_io.write_rgb_texture(staging / f"{name}.exr", getattr(mp, name))
            usd_io.write_identity_mesh_stage(
                staging / "neutral.usdc", topology_relpath="../../topology.usdc", points=identity.mesh,
                material={k: f"./{k}.exr" for k in ("albedo", "roughness", "specular", "normal")},
                rig_relpath="../../rig.usdc", identity_names=self.model.identity_names,
                expression_names=self.model.expression_names)
            for key, tile in tiles.items():  # the prints the samples' looks read
                exr_io.write_rgb_texture(staging / fabric_tile_name(key), tile)
            if identity.groom is not None:
                g = identity.groom
                usd_io.write_groom_stage(staging / GROOM_FILE, points=g.points, radius=g.radius,
                                         eumelanin=g.eumelanin, pheomelanin=g.pheomelanin, params=g.params,
                                         part="hair", part_id=HAIR_PART_ID)
            write_json_atomic(staging / "identity.json", {
                "identity_index": identity.index, "appearance": mp.params.to_dict(), "neutral_mesh": "neutral.usdc",
                "identity_weights": sample_identity(self.m, identity.index).tolist(),
                **({"proportions": identity.proportions} if getattr(identity, "proportions", None) else {}),
                "textures": {k: Path(v).name for k, v in rel.items()},
                **({"fabric_tiles": {k: fabric_tile_name(k) for k in tiles}} if tiles else {}),
                "atlas": "UDIM tiles 0-1 side by side: s = u / 2, row 0 = v 1 (see datagen.appearance)",
                "normal_map": "tangent space, +Z out, +X along +u, +Y along +v, unit vectors (not [0,1]-encoded)",
                **({"hair": {**identity.groom.params, "guides": identity.groom.n_guides, "usd": GROOM_FILE,
                             "points_per_strand": int(identity.groom.points.shape[1])}}
                   if getattr(identity, "groom", None) is not None else {}),
            })
            commit_dir(staging, final)
        # One identity at a time is current (identities own contiguous samples).
        self._identity_files = {identity.index: rel}
        return rel

    def write_sample(self, staging: Path, rs: RenderedSample, identity: IdentityAssets) -> dict:
        spec = rs.spec
        relpaths = self.write_identity(identity)
        name = sample_name(spec.index)
        rec = {"index": spec.index, "status": rs.status, "reason": rs.reason, "params": spec.record(),
               "landmarks68": {"xy": rs.landmarks_2d.tolist(), "visible": rs.landmarks_visible.tolist(),
                               "xyz_world": rs.landmarks_3d.tolist()},
               "identity_assets": f"identities/{identity_name(identity.index)}",
               "head_in_camera": head_in_camera(spec),
               "files": {}}
        for set_name, lm in rs.landmark_sets.items():
            rec[set_name] = {"xy": np.asarray(lm["xy"]).tolist(), "visible": np.asarray(lm["visible"]).tolist(),
                             "xyz_world": np.asarray(lm["xyz_world"]).tolist(),
                             "on_contour": np.asarray(lm["on_contour"]).tolist(),
                             "on_margin": np.asarray(lm["on_margin"]).tolist()}
        if "eye_left" in self.m.render.parts or "eye_right" in self.m.render.parts:
            rec["gaze"] = self.gaze(rs.points_world, spec)
        if rs.neural is not None:
            rec["neural"] = rs.neural
        if getattr(identity, "body", None) is not None:
            rec["body"] = identity.body.record()
        if getattr(identity, "accessories", None) is not None:
            rec["accessories"] = identity.accessories.record()
        rec.update(rs.extra_records)
        if rs.status != "ok":  # keep the index entry, never write a bad image as a good one
            return rec
        t0 = time.perf_counter()
        exr_path, usd_path, env_path = staging / f"{name}.exr", staging / f"{name}.usdc", staging / f"{name}_env.exr"
        exr_io.write_exr(exr_path, rs.passes, {"sample_index": spec.index})
        exr_io.write_rgb_texture(env_path, rs.env_image)
        lights = [dict(l) for l in spec.lights]
        lights[0] = {**lights[0], "texture": env_path.name}
        material = {k: f"../../{v}" for k, v in relpaths.items() if k != "displacement"}
        files = [("exr", exr_path), ("usd", usd_path), ("env", env_path)]
        t1 = time.perf_counter()
        eye_textures = self.eye_textures(staging, name, rs, files)
        t2 = time.perf_counter()
        normal = self.wrinkled_normal(staging, name, rs, files)
        if normal is not None:
            material["normal"] = normal
            rs.timings["write_wrinkled_normal"] = time.perf_counter() - t2
        if eye_textures:
            rs.timings["write_eye_textures"] = t2 - t1
        usd_io.write_sample_stage(
            usd_path, topology_relpath="../../topology.usdc",
            rig_relpath=f"../../identities/{identity_name(identity.index)}/rig.usdc",
            points=rs.points_world, identity_weights=spec.identity, expression_weights=spec.expression,
            head_rotation=spec.head_rotation, head_translation=spec.head_translation,
            camera=spec.camera.to_dict(), lights=lights,
            material=material, parts=list(self.m.rendered_parts), iris_rgb=identity.iris_rgb,
            eye_textures=eye_textures,
            groom_relpath=(f"../../identities/{identity_name(identity.index)}/{GROOM_FILE}"
                           if identity.groom is not None else None),
            face_strands=face_strands_for_usd(identity, rs.points_world),
            extra_meshes=self.indexed(self.body_meshes(rs, identity) + self.accessory_meshes(rs, identity)
                                      + set_meshes(rs.spec)),
            extra_lights=set_lights(rs.spec), backplate=self.backplate_card(rs, staging / f"{name}_plate.exr"))
        if (staging / f"{name}_plate.exr").is_file():
            files.append(("plate", staging / f"{name}_plate.exr"))
        if rs.dense is not None:
            dense_path = staging / f"{name}_dense_landmarks.npz"
            with open(dense_path, "wb") as f:  # np.savez_compressed writes no timestamps: stable bytes
                np.savez_compressed(f, **rs.dense)
            files.append(("dense_landmarks", dense_path))
        for key, p in files:
            rec["files"][key] = {"path": p.name, "sha256": sha256_file(p), "bytes": p.stat().st_size}
        rs.timings["write"] = time.perf_counter() - t0
        return rec

    def eye_textures(self, staging: Path, name: str, rs: RenderedSample, files: list) -> dict:
        """{eyeball look: file name} of the eyeball textures this sample was rendered with
        (eyes.textured: the identity's iris stretched to the sample's pupil, eyes.compose_eyeball,
        in the eyeball's own UV tile; handed over by the eyes contributor), written beside the
        sample as `<name>_eye_<side>.exr` (the renderer's texels in half floats: 154 KB a side at
        256^2 against float32's 591 KB) and appended to `files`; {} without textured eyes or when
        no eyeball is rendered. Per sample, not per identity: the pupil is."""
        from ..eyes import EYE_MATERIALS

        out = {}
        for side, mat in EYE_MATERIALS.items():
            tex = rs.sample_textures.get(f"eye_{side}")
            if tex is None:
                continue
            path = staging / f"{name}_eye_{side}.exr"
            exr_io.write_half_texture(path, tex)
            files.append((f"eye_{side}", path))
            out[mat] = f"./{path.name}"
        return out

    def wrinkled_normal(self, staging: Path, name: str, rs: RenderedSample, files: list) -> str | None:
        """The skin normal map this sample was rendered with when its expression wrinkles changed
        the identity's map (datagen.wrinkles; handed over by the head contributor), written
        [0, 1]-encoded as `<name>_normal_encoded.exr` and appended to `files`; None (the look
        keeps the identity's map, nothing written) when no crease is active or
        appearance.wrinkles is off."""
        nm = rs.sample_textures.get("skin_normal")
        if nm is None:
            return None
        path = staging / f"{name}_normal{usd_io.ENCODED_SUFFIX}"
        usd_io.write_encoded_normal(path, nm)
        files.append(("normal", path))
        return f"./{path.name}"

    def backplate_card(self, rs: RenderedSample, texture_path: Path) -> dict | None:
        """The plate's card for the USD (render/backplate.plate_card, handed over by the
        background contributor), its radiance written as `texture_path`; None without a plate."""
        from ..render.contributors.background import BACKPLATE_PRIM

        card = rs.posed_meshes.get(BACKPLATE_PRIM)
        if card is None:
            return None
        exr_io.write_rgb_texture(texture_path, card["radiance"])
        return {"prim": BACKPLATE_PRIM, "points": card["points"], "faces": card["faces"], "st": card["st"],
                "texture": texture_path.name, "depth_cm": card["depth_cm"]}

    def indexed(self, meshes: list[dict]) -> list[dict]:
        """Mark the meshes `mesh_triangle_id` indexes when the manifest asks for that layer:
        their USD face list is the scene's, in its order."""
        if "mesh_triangle_id" not in self.m.render.passes:
            return [{k: v for k, v in m.items() if k != "triangle_id_first"} for m in meshes]
        prims = {p for ps in MESH_TRIANGLE_PRIMS.values() for p in ps}
        return [{**m, "triangle_ids": "mesh_triangle_id"} if m["prim"] in prims else m for m in meshes]

    def body_meshes(self, rs: RenderedSample, identity: IdentityAssets) -> list[dict]:
        """The torso and garment as USD meshes (posed as the renderer posed them)."""
        body = getattr(identity, "body", None)
        if body is None:
            return []
        from ..body.assets import posed_garment, posed_torso, posed_trim
        from ..render.contributors.body import trim_offsets
        from ..body.names import GARMENT_PART_ID, TORSO_PART_ID

        from ..render.contributors.body import FABRIC, JACKET_TRIMS, TEXTURED_TRIMS, TORSO_SKIN, torso_colours, trim_tile

        torso = posed_torso(body, rs.spec, rs.points_world)
        out = [{"prim": "/World/Body/Torso", "points": torso, "faces": body.torso_faces, "part": "torso",
                "part_id": TORSO_PART_ID,
                "colors": torso_colours(identity.maps.albedo, self.model.topology, body.loop,
                                        len(torso) // len(body.loop)),
                "look": {"bsdf": "principled", "base_color": "the neck's albedo at the seam, then its median"},
                "preview": {"diffuse": "displayColor", "roughness": TORSO_SKIN["roughness"],
                            "specular": TORSO_SKIN["specular"]}}]
        if body.garment is not None:
            out.append({"prim": "/World/Body/Garment", "points": posed_garment(body, rs.spec),
                        "faces": body.garment_faces, "part": "garment", "part_id": GARMENT_PART_ID,
                        "colors": [body.garment.rgb], "look": {"bsdf": "principled with sheen",
                                                               **body.garment.to_dict()},
                        "st": body.garment_uv,
                        "preview": {"diffuse": _tile_preview(identity.index, "garment"), "roughness": FABRIC["roughness"],
                                    "specular": FABRIC["specular"]}})
            # The kind's trims (collar, hood, ...), numbered after the body as the scene numbers them.
            firsts = trim_offsets(body) if body.trims else {}
            for trim in sorted(body.trims, key=lambda t: TRIM_ORDER.index(t.name)):
                diffuse, rough, st = trim.rgb, FABRIC["roughness"], None
                if trim.name in TEXTURED_TRIMS:
                    if trim.name in JACKET_TRIMS:
                        from ..body.jacket import look as jacket_look

                        rough = jacket_look(body.style, trim.name).get("roughness", rough)
                    diffuse, st = _tile_preview(identity.index, trim_tile(body, trim.name)), trim.uv
                out.append({"prim": f"/World/Body/Garment{trim.name}", "points": posed_trim(body, trim, rs.spec),
                            "faces": trim.faces, "part": "garment", "part_id": GARMENT_PART_ID,
                            "colors": [trim.rgb], "triangle_id_first": firsts[trim.name],
                            "look": {"bsdf": "principled", "trim": trim.name.lower(), **body.style.to_dict()},
                            "st": st, "preview": {"diffuse": diffuse, "roughness": rough, "specular": FABRIC["specular"]}})
        return out

    def accessory_meshes(self, rs: RenderedSample, identity: IdentityAssets) -> list[dict]:
        """The glasses' frame and lenses as USD meshes (rigid with the head, as rendered)."""
        acc = getattr(identity, "accessories", None)
        if acc is None:
            return []
        return (self.glasses_meshes(rs, acc) + self.face_mask_meshes(rs, acc, identity.index)
                + self.earring_meshes(rs, acc) + self.headwear_meshes(rs, acc, identity.index))

    def headwear_meshes(self, rs: RenderedSample, acc, identity_index: int) -> list[dict]:
        """The beanie, cap or headscarf posed with the head, as rendered (crown, brim and button in one mesh)."""
        h = getattr(acc, "headwear", None)
        if h is None:
            return []
        from ..accessories.names import HEADWEAR_PART_ID
        from ..facemodel import pose_points
        from ..render.contributors.headwear import SPECULAR, fabric

        return [{"prim": "/World/Accessories/Headwear", "part": "headwear", "part_id": HEADWEAR_PART_ID,
                 "points": pose_points(h.points, rs.spec.head_rotation, rs.spec.head_translation), "faces": h.faces,
                 "colors": [h.params.rgb], "look": {"bsdf": "twosided principled with sheen", **h.params.to_dict()},
                 "st": h.uv, "preview": {"diffuse": _tile_preview(identity_index, "headwear"),
                             "roughness": fabric(h.params)["roughness"], "specular": SPECULAR}}]

    def earring_meshes(self, rs: RenderedSample, acc) -> list[dict]:
        """The earrings posed with the head, as rendered (both ears in one mesh)."""
        e = getattr(acc, "earrings", None)
        if e is None:
            return []
        from ..accessories.earrings import metal_f0
        from ..accessories.names import EARRINGS_PART_ID
        from ..facemodel import pose_points

        return [{"prim": "/World/Accessories/Earrings", "part": "earrings", "part_id": EARRINGS_PART_ID,
                 "points": pose_points(e.points, rs.spec.head_rotation, rs.spec.head_translation), "faces": e.faces,
                 "colors": [metal_f0(e.params.metal)], "look": {"bsdf": "roughconductor", **e.params.to_dict()},
                 # UsdPreviewSurface's roughness is perceptual: the square root of the conductor's alpha.
                 "preview": {"diffuse": metal_f0(e.params.metal), "metallic": 1.0,
                             "roughness": float(np.sqrt(e.params.roughness))}}]

    def face_mask_meshes(self, rs: RenderedSample, acc, identity_index: int) -> list[dict]:
        """The face mask fitted to this sample's posed face, as rendered (sheet and ear loops)."""
        if getattr(acc, "face_mask", None) is None:
            return []
        from ..accessories.assets import posed_face_mask
        from ..accessories.names import FACE_MASK_PART_ID, FACE_MASK_PRIM
        from ..render.contributors.face_mask import FABRIC as MASK_FABRIC

        g = rs.posed_meshes.get(FACE_MASK_PRIM)
        if g is None:  # a sample that did not come from the render stage (benchmarks): fit it
            g = posed_face_mask(acc.face_mask, rs.spec, rs.points_world)
        return [{"prim": FACE_MASK_PRIM, "part": "face_mask", "part_id": FACE_MASK_PART_ID,
                 "points": g.points, "faces": g.faces, "colors": [acc.face_mask.params.rgb],
                 "look": {"bsdf": "twosided principled with sheen", **acc.face_mask.params.to_dict()},
                 "st": g.uv, "preview": {"diffuse": _tile_preview(identity_index, "face_mask"), "roughness": MASK_FABRIC["roughness"],
                             "specular": MASK_FABRIC["specular"]}}]

    def glasses_meshes(self, rs: RenderedSample, acc) -> list[dict]:
        if acc.glasses is None:
            return []
        from ..accessories.names import GLASSES_FRAME_PART_ID, GLASSES_LENS_PART_ID
        from ..facemodel import pose_points

        g, s = acc.glasses, rs.spec
        look = g.params.to_dict()
        return [{"prim": "/World/Accessories/GlassesFrame", "part": "glasses_frame", "part_id": GLASSES_FRAME_PART_ID,
                 "points": pose_points(g.frame_points, s.head_rotation, s.head_translation), "faces": g.frame_faces,
                 "colors": [g.params.frame_rgb], "look": {"bsdf": "principled", **look},
                 "preview": {"diffuse": g.params.frame_rgb, "roughness": float(np.sqrt(g.params.frame_roughness))}},
                {"prim": "/World/Accessories/GlassesLens", "part": "glasses_lens", "part_id": GLASSES_LENS_PART_ID,
                 "points": pose_points(g.lens_points, s.head_rotation, s.head_translation), "faces": g.lens_faces,
                 "colors": [g.params.tint_rgb], "look": {"bsdf": "thindielectric, ior 1.5", **look},
                 # A thin dielectric has no UsdPreviewSurface: a glossy, tinted, partly opaque sheet
                 # whose opacity is what the lens holds back.
                 "preview": {"diffuse": g.params.tint_rgb, "roughness": 0.05, "ior": 1.5,
                             "opacity": float(np.clip(1.0 - np.mean(g.params.tint_rgb), 0.05, 0.95))}}]

    def gaze(self, points_world: np.ndarray, spec) -> dict:
        """Per eye: eyeball centre and unit gaze direction (world and OpenCV camera axes)."""
        topo, out = self.model.topology, {}
        cfw = spec.camera.camera_from_world
        for side, mat in (("left", "M_IrisLeft"), ("right", "M_IrisRight")):
            # centre of the eyeball -> centre of its pupil (facemodel.pupil_rim)
            centre, g = eye_axis(points_world, *topo.eye_rims[mat])
            out[side] = {"centre_world_cm": centre.tolist(), "direction_world": g.tolist(),
                         "direction_camera": (cfw[:3, :3] @ g).tolist()}
        return out


def fabric_tiles(identity) -> dict[str, np.ndarray]:
    """{key: (H, W, 3) linear albedo tile} of the fabrics the identity's body and accessories are
    rendered with (the renderer's repeating bitmaps: garment, its band, jacket, hat, mask), which
    identities/<id>/<key>_fabric.exr holds for the samples' USD looks. {} when none is worn."""
    from ..render.contributors.body import fabric_tile, trim_tile

    out = {}
    body = getattr(identity, "body", None)
    if body is not None and body.garment is not None:
        out["garment"] = body.fabric
        for trim in body.trims:
            key = trim_tile(body, trim.name)
            if key is not None:
                out[key] = {"garment": body.fabric, "band": body.band_fabric, "jacket": body.jacket_fabric}[key]
    acc = getattr(identity, "accessories", None)
    if acc is not None and getattr(acc, "headwear", None) is not None:
        out["headwear"] = acc.headwear.texture
    if acc is not None and getattr(acc, "face_mask", None) is not None:
        out["face_mask"] = acc.face_mask.texture
    return out


def fabric_tile_name(key: str) -> str:
    return f"{key}_fabric.exr"


def _tile_preview(identity_index: int, key: str) -> dict:
    """A preview's diffuse input: the identity's fabric tile, repeated over the mesh's st (the
    renderer's texture coordinates count tiles)."""
    return {"texture": f"../../identities/{identity_name(identity_index)}/{fabric_tile_name(key)}", "wrap": "repeat"}


def set_meshes(spec) -> list[dict]:
    """The procedural set (datagen.backgrounds) as USD meshes, as the renderer placed it: the room
    with its boxes (per-vertex colours), and the window, the emitting rectangle, as a two-triangle
    mesh whose radiance is in its look (both labelled `set`). Nothing for other backgrounds."""
    rec = getattr(spec, "background", None)
    if not rec or rec.get("kind") != "set":
        return []
    from ..render.contributors.background import (N_WALLS, SET_PART_ID, WINDOW_CORNERS, WINDOW_FACES,
                                                  room_face_count, set_faces, set_geometry, window_matrix)

    n_boxes = len(rec["boxes"])
    pos, col = set_geometry(rec, n_boxes)
    # The rectangle's corners and triangles as Mitsuba meshes it (so window hits index them).
    corners = np.concatenate([WINDOW_CORNERS, np.zeros((4, 1)), np.ones((4, 1))], axis=1)
    window = (corners @ window_matrix(rec["window"]).T)[:, :3].astype(np.float32)
    return [{"prim": "/World/Set/Room", "points": pos, "faces": set_faces(N_WALLS + 6 * n_boxes), "part": "set",
             "part_id": SET_PART_ID, "colors": col, "look": {"bsdf": "two-sided diffuse, per-vertex colour"},
             "preview": {"diffuse": "displayColor", "roughness": 1.0}},
            {"prim": "/World/Set/Window", "points": window, "faces": WINDOW_FACES, "part": "set",
             "part_id": SET_PART_ID, "triangle_id_first": room_face_count(rec),
             "look": {"bsdf": "black diffuse", "emitter": "area, one-sided along +Z of its frame",
                      "radiance_rgb": list(rec["window"]["radiance_rgb"])},
             # Its light is the UsdLux RectLight beside it (set_lights): the mesh itself stays black.
             "preview": {"diffuse": (0.0, 0.0, 0.0), "roughness": 1.0}}]


# The window's UsdLux light sits this far in front of its mesh (towards the room), so a DCC that
# draws both sees no coplanar surfaces fighting.
WINDOW_LIGHT_OFFSET_CM = 0.05


def set_lights(spec) -> dict:
    """{USD prim: area-light dict} of the procedural set's window, the emitter the renderer puts
    behind /World/Set/Window's mesh: a UsdLux RectLight of the same size, radiance and facing
    (Mitsuba's rectangle emits along its local +Z), WINDOW_LIGHT_OFFSET_CM into the room, so a
    DCC lights the room as the renderer did. Nothing for other backgrounds."""
    rec = getattr(spec, "background", None)
    if not rec or rec.get("kind") != "set":
        return {}
    w = rec["window"]
    to_world = np.array(w["to_world"], np.float64)
    to_world[:3, 3] += WINDOW_LIGHT_OFFSET_CM * to_world[:3, 2] / np.linalg.norm(to_world[:3, 2])
    return {"/World/Set/WindowLight": {"type": "area", "width": float(w["width"]), "height": float(w["height"]),
                                       "radiance_rgb": [float(c) for c in w["radiance_rgb"]],
                                       "to_world": to_world.tolist(), "part": "set window"}}


def face_strands_for_usd(identity: IdentityAssets, points_world: np.ndarray) -> dict:
    """{USD prim: (points, radii, eumelanin, pheomelanin)} of the identity's face-bound strands
    (lashes, brows, beard) on this sample's posed mesh: they deform, so each sample holds its own."""
    from ..groom.facial import FACE_HAIR_PART_IDS, FACE_HAIR_PRIMS

    face = getattr(getattr(identity, "groom", None), "face", None) or {}
    return {f"{FACE_HAIR_PRIMS[p]}/Strands": (fs.posed(points_world), fs.radius, fs.eumelanin, fs.pheomelanin,
                                              p, FACE_HAIR_PART_IDS[p])
            for p, fs in face.items() if fs.n_strands}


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
