"""OpenUSD scene description of the dataset: topology, rig and per-sample stages.

Layout of a dataset:

* topology layer (once): defaultPrim ``/Head``, a ``Mesh`` with THE global triangle list
  (face index t == triangle id t), a faceVarying indexed ``primvars:st`` and one
  ``GeomSubset`` per named part (familyName "part", a partition of the faces), plus one
  ``look_<name>`` subset per material the renderer uses (familyName "materialBind", a second
  partition; see `triangle_looks`).
* rig layer (once): ``/Rig`` SkelRoot with a one-joint ``Skeleton`` ("head") and a guide-purpose
  ``Mesh`` that references the topology layer, rigidly bound to the joint, with one
  ``BlendShape`` per identity mode then per expression (sparse: ``pointIndices``).
* identity rig (per identity, ``identities/<id>/rig.usdc``): the rig layer by reference with
  the identity baked into the rest points and only the expression shapes listed, so the
  animated weights are the expression weights, all in [0, 1] (`write_identity_rig_stage`).
* sample layer (per sample): ``/World`` with ``Head`` (topology reference + posed world
  points, ``holeIndices`` = faces of the parts the render did not show, per-look material
  bindings on its look subsets), ``Rig`` (identity rig reference + a ``SkelAnimation`` whose
  evaluation reproduces the same points; values authored as defaults and as time samples at
  ANIM_FRAME), ``Camera``, ``Lights`` (authored once, in the renderer's units), ``Looks``
  (UsdPreviewSurface materials) and a ``/Render/Settings`` prim with the resolution.

Conventions: centimetres (metersPerUnit 0.01), +Y up, right-handed, CCW triangles seen from
outside. Posed points are p_world = R (neutral + sum a_s S + sum a_e E) + t. Cameras follow
OpenCV in the dicts (looks along +Z, +Y down, pixel (i, j) centre at (i + 0.5, j + 0.5)) and
USD in the stage (looks along -Z, +Y up), related by diag(1, -1, -1). Focal length and
apertures are in tenths of a scene unit (= mm here), with pixel pitch s = 36 / width.
Relative asset paths are relative to the layer that holds them.
"""

from __future__ import annotations

import json
import os
import re
from functools import lru_cache
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, UsdSkel, UsdValidation, Vt

from ..facemodel import PART_NAMES, REALTIME_SHELLS, FaceTopology

METERS_PER_UNIT = 0.01
FILM_WIDTH_MM = 36.0
JOINT = "head"
DEFAULT = Usd.TimeCode.Default()
# A blend shape is stored sparsely when fewer than this fraction of its points move: the
# indices cost 4 bytes a point (less once crate compresses them) against 12 saved.
SPARSE_MAX_FRACTION = 0.9
# Flips between the OpenCV camera frame (+Y down, looks +Z) and USD's (+Y up, looks -Z).
CV_TO_USD = np.diag([1.0, -1.0, -1.0, 1.0])
# The skin atlas is one image two UDIM tiles wide (u in [0, 2)): texture s = u / 2, t = v.
SKIN_ST_SCALE = (0.5, 1.0)
# Subset family that carries the per-look material bindings (the "part" family is labels only).
LOOK_FAMILY = UsdShade.Tokens.materialBind
LOOK_PREFIX = "look_"
# Colour space of every texture datagen writes (linear Rec.709 EXR).
LINEAR_REC709 = Gf.ColorSpaceNames.LinearRec709  # "lin_rec709_scene"
# Topology primvar: eyeball vertex angles (degrees); sample primvar: the eyeball colours.
EYE_ANGLE_PRIMVAR = "datagen:eyeAngleDeg"
EYE_COLOR_PRIMVAR = "eyeColor"
# Radius of the sphere that stands for the renderer's point light (scene units, 0.5 mm). Lit
# like the point wherever the whole sphere is above a surface's horizon (irradiance L pi r^2 /
# d^2 exactly); at the lights' 60-120 cm it differs only within 0.05 deg of grazing, and a
# shadow cast s cm away gets a penumbra of 2 r s / d (the nose's, s ~ 3: 0.05 mm).
POINT_LIGHT_RADIUS = 0.05

__all__ = [
    "write_topology_stage",
    "write_rig_stage",
    "write_sample_stage",
    "write_groom_stage",
    "read_groom_world_points",
    "read_labelled_shapes",
    "read_sample_stage",
    "evaluate_rig",
    "project_points",
    "validate_usd",
    "usd_safe_names",
]


# ----------------------------------------------------------------------------- helpers


def _new_stage(path, default_prim: str) -> Usd.Stage:
    """A fresh stage with the dataset's units and axis (validators require all three)."""
    path = os.fspath(path)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    layer = Sdf.Layer.Find(path)
    if layer is not None:  # still open in this process: reuse it, CreateNew would refuse
        layer.Clear()
    else:
        if os.path.exists(path):
            os.remove(path)  # a rewrite starts clean
        layer = Sdf.Layer.CreateNew(path)
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetMetadata("defaultPrim", default_prim)
    return stage


def _gf_matrix(m) -> Gf.Matrix4d:
    """Column-vector 4x4 (numpy convention) -> Gf, which multiplies row vectors."""
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


def _np_matrix(m: Gf.Matrix4d) -> np.ndarray:
    """Gf (row-vector) 4x4 -> column-vector numpy 4x4."""
    return np.array(m, dtype=np.float64).T


def _set_transform(prim: Usd.Prim, m) -> None:
    UsdGeom.Xformable(prim).AddTransformOp().Set(_gf_matrix(m))


def _anchored(relpath) -> str:
    """'a/b.usdc' -> './a/b.usdc': Ar treats bare relative paths as search paths, './' pins
    them to the authoring layer's folder. Absolute and './', '../' paths pass unchanged."""
    p = os.fspath(relpath).replace(os.sep, "/")
    if os.path.isabs(p) or p.startswith(("./", "../")) or "://" in p:
        return p
    return "./" + p


def _vec3f_array(a) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3))


def _extent(points) -> Vt.Vec3fArray:
    p = np.asarray(points, dtype=np.float32)
    return _vec3f_array(np.stack([p.min(axis=0), p.max(axis=0)]))


def usd_safe_names(names, reserved=()) -> list[str]:
    """Valid, unique USD identifiers for `names`, in order (also distinct from `reserved`)."""
    taken = set(reserved)
    out = []
    for name in names:
        # Prefix rather than replace a leading digit, so "1x" and "2x" stay distinct.
        base = re.sub(r"\W", "_", str(name), flags=re.ASCII) or "shape"
        base = "_" + base if base[0].isdigit() else base
        cand, k = base, 1
        while cand in taken:
            cand, k = f"{base}_{k}", k + 1
        taken.add(cand)
        out.append(cand)
    return out


def _rotation_to_quat(R) -> Gf.Quatf:
    """3x3 rotation (acts on column vectors) -> unit quaternion."""
    R = np.asarray(R, dtype=np.float64)
    rot = Gf.Matrix3d(R.T.tolist()).ExtractRotation()  # Gf wants the row-vector form
    return Gf.Quatf(rot.GetQuat())


def _quat_to_rotation(q) -> np.ndarray:
    m = Gf.Matrix3d(Gf.Rotation(Gf.Quatd(q)))
    return np.array(m, dtype=np.float64).T


# ----------------------------------------------------------------------------- topology


def write_topology_stage(path, topology: FaceTopology, uvs_note: str | None = None, *,
                         points=None) -> None:
    """Write the dataset's topology layer (defaultPrim ``/Head``, a Mesh).

    `points` (V, 3) should be the neutral mesh, so the layer is valid and viewable alone; the
    signature keeps it optional because FaceTopology has no positions (zeros are written then).
    `uvs_note` is kept as documentation on the st primvar (e.g. the UDIM tile layout).
    """
    stage = _new_stage(path, "Head")
    mesh = UsdGeom.Mesh.Define(stage, "/Head")
    tris = np.asarray(topology.triangles, dtype=np.int32)
    if points is None:
        points = np.zeros((topology.n_vertices, 3), np.float32)
    mesh.CreatePointsAttr(_vec3f_array(points))
    mesh.CreateExtentAttr(_extent(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(False)

    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(topology.uvs, dtype=np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(np.asarray(topology.tri_uvs, np.int32).reshape(-1)))
    if uvs_note:
        st.GetAttr().SetDocumentation(uvs_note)
    if topology.eye_angle_deg is not None:
        # Angle of each eyeball vertex from its eye's axis, from which the renderer colours the
        # eyeball (pupil, iris, limbus, sclera); other vertices index the 180 degree entry.
        angle = np.asarray(topology.eye_angle_deg, np.float64)
        eye = np.nonzero(np.isfinite(angle))[0]
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            EYE_ANGLE_PRIMVAR, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.FloatArray.FromNumpy(np.concatenate([[180.0], angle[eye]]).astype(np.float32)))
        indices = np.zeros(len(angle), np.int32)
        indices[eye] = np.arange(1, len(eye) + 1, dtype=np.int32)
        pv.SetIndices(Vt.IntArray.FromNumpy(indices))

    part = np.asarray(topology.tri_part)
    for pid, name in enumerate(PART_NAMES, start=1):
        idx = np.nonzero(part == pid)[0].astype(np.int32)
        UsdGeom.Subset.CreateGeomSubset(
            mesh, name, UsdGeom.Tokens.face, Vt.IntArray.FromNumpy(idx), "part",
            UsdGeom.Tokens.partition)
    # A second partition, by look (the material datagen's renderer gives a face): the sample
    # layers bind one material to each of these subsets.
    for look, idx in triangle_looks(topology).items():
        UsdGeom.Subset.CreateGeomSubset(
            mesh, LOOK_PREFIX + look, UsdGeom.Tokens.face, Vt.IntArray.FromNumpy(idx),
            LOOK_FAMILY, UsdGeom.Tokens.partition)
    stage.GetRootLayer().Save()


def triangle_looks(topology: FaceTopology) -> dict[str, np.ndarray]:
    """{look: sorted triangle ids}: the renderer's material key of each (part, ICT material)
    group (datagen.render.materials.material_key), as USD-safe names; a partition of the faces."""
    from ..render.materials import material_key

    part = np.asarray(topology.tri_part)
    mat = np.asarray(topology.tri_material) if topology.tri_material is not None else None
    keys = np.empty(len(part), dtype=object)
    for pid, name in enumerate(PART_NAMES, start=1):
        sel = part == pid
        if mat is None:
            keys[sel] = material_key(name, "")
            continue
        for m in np.unique(mat[sel]):
            keys[sel & (mat == m)] = material_key(name, topology.material_names[m])
    looks = {}
    for key in dict.fromkeys(keys.tolist()):  # first-seen order: stable across runs
        looks[Tf.MakeValidIdentifier(key)] = np.nonzero(keys == key)[0].astype(np.int32)
    return looks


# ----------------------------------------------------------------------------- rig


def write_rig_stage(path, topology_relpath, neutral, identity_basis, expression_basis,
                    identity_names, expression_names) -> None:
    """Write the UsdSkel rig layer (defaultPrim ``/Rig``).

    ``/Rig/Skel`` has one joint "head" with identity bind/rest transforms; ``/Rig/Mesh``
    references the topology layer (`topology_relpath` is relative to this file), re-authors the
    neutral points (so the rig never depends on how the topology layer was written), is bound
    rigidly to the joint and lists the blend shapes identity-first. Its purpose is guide so it
    never renders beside the sample's posed mesh.
    """
    stage = _new_stage(path, "Rig")
    root = UsdSkel.Root.Define(stage, "/Rig")
    n_id, n_ex = len(identity_basis), len(expression_basis)
    root.GetPrim().SetCustomDataByKey("datagen:identityCount", n_id)
    root.GetPrim().SetCustomDataByKey("datagen:expressionCount", n_ex)

    skel = UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    skel.CreateJointsAttr([JOINT])
    skel.CreateJointNamesAttr([JOINT])
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))

    mesh = UsdGeom.Mesh.Define(stage, "/Rig/Mesh")
    mesh.GetPrim().GetReferences().AddReference(_anchored(topology_relpath))
    mesh.CreatePointsAttr(_vec3f_array(neutral))
    mesh.CreateExtentAttr(_extent(neutral))
    mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)

    names = usd_safe_names(list(identity_names) + list(expression_names), reserved=PART_NAMES)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    # Rigid binding: one constant influence, joint 0 with weight 1.
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    binding.CreateBlendShapesAttr(names)
    targets = []
    bases = [identity_basis, expression_basis]
    shapes = (b[i] for b in bases for i in range(len(b)))
    for name, offsets in zip(names, shapes):
        targets.append(_write_blend_shape(stage, mesh.GetPath().AppendChild(name), offsets))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    stage.GetRootLayer().Save()


def _write_blend_shape(stage, path: Sdf.Path, offsets) -> Sdf.Path:
    """One BlendShape; sparse (pointIndices) when most of its points do not move."""
    offsets = np.asarray(offsets, dtype=np.float32)
    shape = UsdSkel.BlendShape.Define(stage, path)
    moving = np.nonzero(np.any(offsets != 0, axis=1))[0]
    if len(moving) < SPARSE_MAX_FRACTION * len(offsets):
        shape.CreateOffsetsAttr(_vec3f_array(offsets[moving]))
        shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moving.astype(np.int32)))
    else:
        shape.CreateOffsetsAttr(_vec3f_array(offsets))
    return path


@lru_cache(maxsize=8)
def _rig_info(rig_path: str, mtime_ns: int, size: int) -> tuple[tuple[str, ...], int]:
    """Blend shape names and identity count of a rig layer (cached: read once per dataset)."""
    layer = Sdf.Layer.FindOrOpen(rig_path)
    if layer is None:
        raise FileNotFoundError(f"rig layer {rig_path!r} cannot be opened")
    names = layer.GetAttributeAtPath("/Rig/Mesh.skel:blendShapes").default
    n_id = layer.GetPrimAtPath("/Rig").customData["datagen"]["identityCount"]  # ":" nests keys
    return tuple(names), int(n_id)


def _rig_info_for(sample_path, rig_relpath):
    rig = Path(rig_relpath)
    if not rig.is_absolute():
        rig = Path(sample_path).resolve().parent / rig
    st = rig.stat()
    return _rig_info(str(rig.resolve()), st.st_mtime_ns, st.st_size)


# ----------------------------------------------------------------------------- sample


def write_sample_stage(path, *, topology_relpath, rig_relpath, points, identity_weights,
                       expression_weights, head_rotation, head_translation, camera, lights,
                       material, parts=None, iris_rgb=None, groom_relpath=None, face_strands=None,
                       extra_meshes=None, extra_lights=None, backplate=None, eye_textures=None) -> None:
    """Write one sample's stage (defaultPrim ``/World``); see the module docstring for layout.

    `points` (V, 3) are the posed world points; the rig animation (weights, head pose) is
    authored so that evaluating ``/World/Rig`` with UsdSkel gives the same points. Identity
    weights shorter than the rig's identity count are padded with zeros. Paths are relative to
    this file. `camera`, `lights` and `material` are the dicts described in the module brief.
    `parts` are the parts the render shows (None: all but the real-time shells); the faces of
    every other part are listed in the Head's ``holeIndices`` (face ids stay those of the
    topology). `iris_rgb` is the identity's iris colour (recorded on the eyeball look).
    `groom_relpath`: the identity's groom.usdc (write_groom_stage); ``/World/Hair`` references it
    under the head's rigid transform (hair follows head pose, not expressions), so the strands
    are stored once per identity, not copied into every sample.
    `face_strands`: {prim path: (points (N, K, 3) world, radii (N, K), eumelanin, pheomelanin[,
    part, part id])} of the strands that deform with the face (lashes, brows, beard), written per sample as
    B-spline BasisCurves in world space.
    `extra_meshes`: meshes of other contributors (the torso and garment), see _write_extra_mesh.
    `extra_lights`: {prim path: light dict} of emitters that belong to a part of the scene rather
    than to the sample's lighting (the set's window), written as UsdLux prims at those paths, outside
    /World/Lights (which holds the sample's lights, the ones `read_sample_stage` returns).
    `backplate`: the keyword arguments of _write_backplate (the plate's card), or None.
    `eye_textures`: {eyeball look (M_IrisLeft/Right): texture path} of the eyeball colour the
    renderer used for this sample (eyes.textured: the identity's iris stretched to the sample's
    pupil, in the eyeball's own UV tile); each eyeball look reads it through primvar st, and the
    per-vertex eyeColor (the untextured renderer's colours) is not written. `material["normal"]`
    may name an already [0, 1]-encoded map (`..._encoded.exr`: the sample's wrinkled one).
    """
    names, n_id_rig = _rig_info_for(path, rig_relpath)
    stage = _new_stage(path, "World")
    UsdGeom.Xform.Define(stage, "/World")

    head = UsdGeom.Mesh.Define(stage, "/World/Head")
    head.GetPrim().GetReferences().AddReference(_anchored(topology_relpath))
    head.CreatePointsAttr(_vec3f_array(points))
    head.CreateExtentAttr(_extent(points))

    _write_rig_animation(stage, rig_relpath, names, n_id_rig, identity_weights,
                         expression_weights, head_rotation, head_translation)
    cam_path = _write_camera(stage, "/World/Camera", camera)
    _write_render_settings(stage, cam_path, camera)
    UsdGeom.Scope.Define(stage, "/World/Lights")
    for i, light in enumerate(lights or []):
        _write_light(stage, f"/World/Lights/{Tf.MakeValidIdentifier(light['type'])}_{i}", light)
    _hide_unrendered_parts(head, parts)
    if iris_rgb is not None and not eye_textures:
        _write_eye_colours(head, iris_rgb)
    if material:
        _bind_looks(stage, head, "/World/Looks", material, iris_rgb, shown=parts, eye_textures=eye_textures)
    if groom_relpath is not None:
        hair = UsdGeom.Xform.Define(stage, "/World/Hair")
        hair.GetPrim().GetReferences().AddReference(_anchored(groom_relpath))
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = np.asarray(head_rotation, np.float64), np.asarray(head_translation, np.float64)
        _set_transform(hair.GetPrim(), pose)
    for prim_path, (pts, radius, eu, pheo, *label) in sorted((face_strands or {}).items()):
        parent = prim_path.rsplit("/", 1)[0]
        if not stage.GetPrimAtPath(parent).IsValid():
            UsdGeom.Scope.Define(stage, parent)
        _define_bspline_curves(stage, prim_path, pts, radius, eu, pheo, *label)
    for mesh in extra_meshes or []:
        _write_extra_mesh(stage, **mesh)
    for light_path, light in sorted((extra_lights or {}).items()):
        _write_light(stage, light_path, light)
    if backplate is not None:
        _write_backplate(stage, **backplate)
    stage.GetRootLayer().Save()


def _define_bspline_curves(stage, prim_path: str, points, radius, eumelanin: float, pheomelanin: float,
                           part: str | None = None, part_id: int | None = None):
    """Cubic non-periodic B-spline BasisCurves (widths = 2 x radii, per vertex; strandId), with
    the segmentation part they are labelled with in customData (as _write_extra_mesh does), so
    the validator can re-cast the sample's labels from the stage alone."""
    pts = np.asarray(points, np.float32)
    n, k = pts.shape[:2]
    curves = UsdGeom.BasisCurves.Define(stage, prim_path)
    curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curves.CreateBasisAttr(UsdGeom.Tokens.bspline)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, k, np.int32)))
    flat = pts.reshape(-1, 3)
    curves.CreatePointsAttr(_vec3f_array(flat))
    curves.CreateExtentAttr(_extent(flat))
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(2.0 * np.asarray(radius, np.float32).reshape(-1)))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    UsdGeom.PrimvarsAPI(curves).CreatePrimvar("strandId", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
        Vt.IntArray.FromNumpy(np.arange(n, dtype=np.int32)))
    prim = curves.GetPrim()
    prim.SetCustomDataByKey("datagen:eumelanin", float(eumelanin))
    prim.SetCustomDataByKey("datagen:pheomelanin", float(pheomelanin))
    if part is not None:
        prim.SetCustomDataByKey("datagen:part", part)
        prim.SetCustomDataByKey("datagen:partId", int(part_id))
    return curves


def read_face_strands(sample_path, prim_path: str) -> np.ndarray | None:
    """(N, K, 3) world-space control points of one per-sample strand prim (None if absent)."""
    stage = _open(sample_path)  # held: a prim expires with its stage
    prim = stage.GetPrimAtPath(prim_path)
    if not prim.IsValid():
        return None
    curves = UsdGeom.BasisCurves(prim)
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get(), np.int64)
    pts = np.asarray(curves.GetPointsAttr().Get(), np.float64)
    return pts.reshape(len(counts), int(counts[0]) if len(counts) else 0, 3)


# customData key on the mesh prims the EXR layer `mesh_triangle_id` indexes (value: that layer).
MESH_TRIANGLE_ID_KEY = "datagen:meshTriangleIdLayer"
# customData key: the id of the prim's triangle 0 in that layer (a part numbering several prims in
# turn, the set's room then window, starts each where the previous one ends; 0 for the rest).
MESH_TRIANGLE_FIRST_KEY = "datagen:meshTriangleIdFirst"


def _define_triangle_mesh(stage, prim: str, points, faces) -> UsdGeom.Mesh:
    """A polygonal (no subdivision) triangle mesh at `prim`, its parents made Xforms."""
    path = Sdf.Path(prim)
    for parent in reversed(path.GetParentPath().GetPrefixes()):
        if not stage.GetPrimAtPath(parent).IsValid():
            UsdGeom.Xform.Define(stage, parent)
    m = UsdGeom.Mesh.Define(stage, path)
    pts = np.asarray(points, np.float32)
    f = np.asarray(faces, np.int32)
    m.CreatePointsAttr(_vec3f_array(pts))
    m.CreateExtentAttr(_extent(pts))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.ravel()))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return m


def _write_extra_mesh(stage, *, prim: str, points, faces, part: str, part_id: int, colors=None,
                      look: dict | None = None, triangle_ids: str | None = None, triangle_id_first: int = 0,
                      preview: dict | None = None, st=None) -> None:
    """A triangle mesh in world space (cm) at `prim` (parents become Xforms): the sample's posed
    points, its faces, per-vertex `displayColor` (linear albedo; a garment's is its dye colour,
    the print is in customData) and the part it is labelled with in the segmentation.
    `triangle_ids`: the EXR layer whose ids index these faces (customData MESH_TRIANGLE_ID_KEY);
    faceVertexIndices row k is id `triangle_id_first` + k of that layer (MESH_TRIANGLE_FIRST_KEY;
    every face is a triangle). `preview`: the UsdPreviewSurface a DCC renders it with
    (_bind_preview), or None (displayColor only). `st`: (n, 2) per-vertex texture coordinates
    (the renderer's), primvar st, which a textured preview reads."""
    m = _define_triangle_mesh(stage, prim, points, faces)
    pts = np.asarray(points, np.float32)
    if st is not None:
        _set_st(m, st)
    if colors is not None:
        c = np.asarray(colors, np.float32).reshape(-1, 3)
        pv = m.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex if len(c) == len(pts) else UsdGeom.Tokens.constant)
        pv.Set(_vec3f_array(c))
    p = m.GetPrim()
    p.SetCustomDataByKey("datagen:part", part)
    p.SetCustomDataByKey("datagen:partId", int(part_id))
    if look:
        p.SetCustomDataByKey("datagen:look", json.dumps(look, sort_keys=True, default=_jsonable))
    if triangle_ids:
        p.SetCustomDataByKey(MESH_TRIANGLE_ID_KEY, str(triangle_ids))
        p.SetCustomDataByKey(MESH_TRIANGLE_FIRST_KEY, int(triangle_id_first))
    if preview:
        _bind_preview(stage, m, f"{prim}Look", preview)


def _set_st(mesh: UsdGeom.Mesh, st) -> None:
    """Per-vertex texture coordinates (n, 2) as primvar st, which UsdUVTexture looks read."""
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(st, np.float32)))


def _bind_preview(stage, mesh: UsdGeom.Mesh, path: str, preview: dict) -> None:
    """A UsdPreviewSurface for a part the renderer shades with its own BSDF (principled with
    sheen, a conductor, a thin dielectric): the nearest preview a DCC draws, bound to `mesh`.
    `preview`: {"diffuse": (r, g, b) linear, "displayColor" (the mesh's vertex colours) or
    {"texture": path relative to the stage, "wrap": "repeat" | "clamp"} (an image read at the
    mesh's primvar st), "roughness", "specular" (principled's, turned into the ior of its F0),
    "metallic", "opacity", "ior", "emissive": (r, g, b)}; absent keys keep the
    UsdPreviewSurface defaults. The renderer's exact BSDF stays in customData datagen:look."""
    mat, surf = _preview_surface(stage, path)
    diffuse = preview.get("diffuse")
    if isinstance(diffuse, dict):
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            _uv_texture(stage, path, "Diffuse", diffuse["texture"], diffuse.get("wrap", "clamp")))
    elif isinstance(diffuse, str):
        reader = UsdShade.Shader.Define(stage, f"{path}/ColourReader")
        reader.CreateIdAttr("UsdPrimvarReader_float3")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(diffuse)
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            reader.CreateOutput("result", Sdf.ValueTypeNames.Float3))
    elif diffuse is not None:
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, diffuse)))
    if "specular" in preview:  # the principled BSDF's specular: its F0, as the skin's look does
        surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(
            _ior_from_f0(float(preview["specular"]) * PRINCIPLED_F0_PER_SPECULAR))
    for key, name in (("roughness", "roughness"), ("metallic", "metallic"), ("opacity", "opacity"), ("ior", "ior")):
        if key in preview:
            surf.CreateInput(name, Sdf.ValueTypeNames.Float).Set(float(preview[key]))
    if "emissive" in preview:
        surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, preview["emissive"])))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)


def read_extra_mesh(sample_path, prim: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(points (n, 3) world, faces (f, 3)) of a mesh written by _write_extra_mesh, or None."""
    stage = _open(sample_path)
    p = stage.GetPrimAtPath(prim)
    if not p.IsValid():
        return None
    m = UsdGeom.Mesh(p)
    pts = np.asarray(m.GetPointsAttr().Get(), np.float64)
    faces = np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
    return pts, faces


def write_groom_stage(path, *, points, radius, eumelanin: float, pheomelanin: float, params=None,
                      part: str | None = None, part_id: int | None = None) -> None:
    """One identity's groom in model space (defaultPrim ``/Groom``, a Xform holding
    ``/Groom/Strands``): N strands of K control points as a cubic, non-periodic B-spline
    BasisCurves, the curve the renderer's `bsplinecurve` traces from the same control points
    (K - 3 segments per strand). `widths` are diameters (2 × the renderer's radii), per vertex;
    `primvars:strandId` numbers the strands; the fibre's melanin and the groom's draws are in
    customData (datagen:eumelanin, datagen:pheomelanin, datagen:groom)."""
    stage = _new_stage(path, "Groom")
    UsdGeom.Xform.Define(stage, "/Groom")
    prim = _define_bspline_curves(stage, "/Groom/Strands", points, radius, eumelanin, pheomelanin,
                                  part, part_id).GetPrim()
    if params:
        prim.SetCustomDataByKey("datagen:groom", json.dumps(params, sort_keys=True, default=_jsonable))
    stage.GetRootLayer().Save()


def read_groom_world_points(sample_path) -> np.ndarray | None:
    """(N, K, 3) world-space control points of the sample's hair (None without hair): the
    referenced groom through ``/World/Hair``'s transform, as a USD consumer sees them."""
    stage = _open(sample_path)
    prim = stage.GetPrimAtPath("/World/Hair/Strands")
    if not prim.IsValid():
        return None
    curves = UsdGeom.BasisCurves(prim)
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get(), np.int64)
    pts = np.asarray(curves.GetPointsAttr().Get(), np.float64)
    m = _np_matrix(UsdGeom.XformCache(DEFAULT).GetLocalToWorldTransform(prim))
    world = pts @ m[:3, :3].T + m[:3, 3]
    return world.reshape(len(counts), int(counts[0]), 3)


def read_labelled_shapes(sample_path) -> dict:
    """Every labelled non-head shape of a sample stage, in world space, as a consumer sees it:
    {"meshes": [(prim path, part, part id, points (n, 3), faces (f, 3))],
     "curves": [(prim path, part, part id, control points (N, K, 3), radii (N, K))],
     "unlabelled_curves": [prim paths]} (curves written before they carried datagen:partId).
    Meshes and curves carry ``datagen:partId`` in customData; referenced grooms are included."""
    stage = _open(sample_path)
    cache = UsdGeom.XformCache(DEFAULT)
    out = {"meshes": [], "curves": [], "unlabelled_curves": []}
    for prim in stage.Traverse():
        pid = prim.GetCustomDataByKey("datagen:partId")
        if prim.IsA(UsdGeom.BasisCurves):
            if pid is None:
                out["unlabelled_curves"].append(str(prim.GetPath()))
                continue
            c = UsdGeom.BasisCurves(prim)
            counts = np.asarray(c.GetCurveVertexCountsAttr().Get(), np.int64)
            k = int(counts[0]) if len(counts) else 0
            pts = np.asarray(c.GetPointsAttr().Get(), np.float64)
            m = _np_matrix(cache.GetLocalToWorldTransform(prim))
            if not np.allclose(m, np.eye(4)):
                pts = pts @ m[:3, :3].T + m[:3, 3]
            radii = 0.5 * np.asarray(c.GetWidthsAttr().Get(), np.float32)
            out["curves"].append((str(prim.GetPath()), str(prim.GetCustomDataByKey("datagen:part")), int(pid),
                                  pts.reshape(len(counts), k, 3), radii.reshape(len(counts), k)))
        elif prim.IsA(UsdGeom.Mesh) and pid is not None:
            m = UsdGeom.Mesh(prim)
            out["meshes"].append((str(prim.GetPath()), str(prim.GetCustomDataByKey("datagen:part")), int(pid),
                                  np.asarray(m.GetPointsAttr().Get(), np.float64),
                                  np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)))
    return out


def read_indexed_meshes(sample_path, layer: str = "mesh_triangle_id") -> dict:
    """{part id: [(prim path, first id, points (n, 3) world, faces (f, 3)), ...] by first id} of
    the mesh prims whose faces the EXR layer `layer` indexes (customData MESH_TRIANGLE_ID_KEY):
    id `first + k` is the prim's triangle k."""
    stage = _open(sample_path)
    out: dict = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or prim.GetCustomDataByKey(MESH_TRIANGLE_ID_KEY) != layer:
            continue
        m = UsdGeom.Mesh(prim)
        counts = np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64)
        if np.any(counts != 3):
            raise ValueError(f"{prim.GetPath()}: {layer} indexes triangles, the prim has other faces")
        out.setdefault(int(prim.GetCustomDataByKey("datagen:partId")), []).append(
            (str(prim.GetPath()), int(prim.GetCustomDataByKey(MESH_TRIANGLE_FIRST_KEY) or 0),
             np.asarray(m.GetPointsAttr().Get(), np.float64),
             np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)))
    return {pid: sorted(v, key=lambda x: x[1]) for pid, v in out.items()}


def _subsets(mesh: UsdGeom.Mesh, family: str) -> dict[str, UsdGeom.Subset]:
    return {sub.GetPrim().GetName(): sub
            for sub in UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, family)}


def _hide_unrendered_parts(head: UsdGeom.Mesh, parts) -> None:
    """holeIndices = every face of a part the render does not show (topology face ids kept)."""
    shown = set(parts) if parts is not None else set(PART_NAMES) - set(REALTIME_SHELLS)
    unknown = shown - set(PART_NAMES)
    if unknown:
        raise ValueError(f"parts {sorted(unknown)} are not parts of the topology ({PART_NAMES})")
    hidden = [sub.GetIndicesAttr().Get() for name, sub in _subsets(head, "part").items()
              if name not in shown]
    holes = np.sort(np.concatenate([np.asarray(h, np.int32) for h in hidden])) if hidden else []
    head.CreateHoleIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(holes, np.int32)))
    head.GetPrim().SetCustomDataByKey("datagen:renderedParts", Vt.StringArray(sorted(shown)))


def _write_eye_colours(head: UsdGeom.Mesh, iris_rgb) -> None:
    """primvars:eyeColor (vertex, indexed like the topology's eye angles): the renderer's
    per-vertex eyeball colours for this identity's iris (render/materials.eyeball_colours)."""
    from ..render.materials import eyeball_colours

    angles = UsdGeom.PrimvarsAPI(head).GetPrimvar(EYE_ANGLE_PRIMVAR)
    if not angles or not angles.HasValue():
        return
    colours = eyeball_colours(np.asarray(angles.Get(), np.float64), iris_rgb)
    pv = UsdGeom.PrimvarsAPI(head).CreatePrimvar(
        EYE_COLOR_PRIMVAR, Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
    pv.Set(_vec3f_array(colours))
    pv.SetIndices(angles.GetIndices())


def _bind_looks(stage, mesh: UsdGeom.Mesh, looks_path: str, textures: dict, iris_rgb=None, shown=None,
                eye_textures=None):
    """One material per look subset of `mesh` (family materialBind), bound on the subset; the
    mesh itself is bound to the skin (importers that skip subsets still get the skin right)."""
    UsdGeom.Scope.Define(stage, looks_path)
    skin = _write_skin_material(stage, f"{looks_path}/skin", textures)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(skin)
    made = {"skin": skin}
    for name, sub in _subsets(mesh, LOOK_FAMILY).items():
        look = name[len(LOOK_PREFIX):] if name.startswith(LOOK_PREFIX) else name
        if look not in made:
            made[look] = _write_constant_material(stage, f"{looks_path}/{look}", look, iris_rgb,
                                                  tear_film=shown is not None and "lacrimal_fluid" in shown,
                                                  texture=(eye_textures or {}).get(look))
        prim = stage.OverridePrim(sub.GetPath())
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(made[look])
    return made


def _write_rig_animation(stage, rig_relpath, names, n_id_rig, identity_weights,
                         expression_weights, rotation, translation) -> None:
    """Reference the rig and bind an animation: blend shape weights + the head joint's pose."""
    rig = UsdSkel.Root.Define(stage, "/World/Rig")
    rig.GetPrim().GetReferences().AddReference(_anchored(rig_relpath))
    rig.CreatePurposeAttr(UsdGeom.Tokens.guide)

    a_id = np.asarray(identity_weights, dtype=np.float32).reshape(-1)
    a_ex = np.asarray(expression_weights, dtype=np.float32).reshape(-1)
    n_ex_rig = len(names) - n_id_rig
    baked = n_id_rig == 0  # an identity rig: the identity is its rest shape, not a weight
    if (len(a_id) > n_id_rig and not baked) or len(a_ex) > n_ex_rig:
        raise ValueError(f"{len(a_id)} identity / {len(a_ex)} expression weights do not fit a "
                         f"rig with {n_id_rig} identity and {n_ex_rig} expression shapes")
    weights = np.zeros(len(names), np.float32)
    if not baked:
        weights[: len(a_id)] = a_id
    weights[n_id_rig : n_id_rig + len(a_ex)] = a_ex

    anim = UsdSkel.Animation.Define(stage, "/World/Rig/Anim")
    anim.GetPrim().SetCustomDataByKey("datagen:identityWeightCount", len(a_id))
    anim.GetPrim().SetCustomDataByKey("datagen:expressionWeightCount", len(a_ex))
    if baked:
        anim.GetPrim().SetCustomDataByKey("datagen:identityWeights", Vt.FloatArray.FromNumpy(a_id))
    anim.CreateJointsAttr([JOINT])
    # Each animated value at its default (what UsdSkel queries at Default time read) and as a
    # time sample at ANIM_FRAME (what DCC importers read: Blender applies only sampled ones).
    for attr, value in (
            (anim.CreateTranslationsAttr(),
             _vec3f_array(np.asarray(translation, np.float64).reshape(1, 3))),
            (anim.CreateRotationsAttr(), Vt.QuatfArray([_rotation_to_quat(rotation)])),
            (anim.CreateScalesAttr(), Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)])),
            (anim.CreateBlendShapeWeightsAttr(), Vt.FloatArray.FromNumpy(weights))):
        attr.Set(value)
        attr.Set(value, Usd.TimeCode(ANIM_FRAME))
    anim.CreateBlendShapesAttr(list(names))
    stage.SetStartTimeCode(ANIM_FRAME)
    stage.SetEndTimeCode(ANIM_FRAME)

    skel = stage.OverridePrim("/World/Rig/Skel")
    UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([anim.GetPath()])


def _write_camera(stage, path: str, cam: dict) -> Sdf.Path:
    """OpenCV pinhole dict -> UsdGeom.Camera; exact up to float32 attribute storage."""
    W, H = float(cam["width"]), float(cam["height"])
    fx, fy, cx, cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
    if abs(fx - fy) > 1e-9 * max(abs(fx), 1.0):
        raise ValueError(f"camera: fx ({fx}) must equal fy ({fy}); USD has square pixels only")
    s = FILM_WIDTH_MM / W  # pixel pitch in tenths of a scene unit
    usd_cam = UsdGeom.Camera.Define(stage, path)
    _set_transform(usd_cam.GetPrim(), np.asarray(cam["world_from_camera"], np.float64) @ CV_TO_USD)
    usd_cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    usd_cam.CreateFocalLengthAttr(fx * s)
    usd_cam.CreateHorizontalApertureAttr(W * s)
    usd_cam.CreateVerticalApertureAttr(H * s)
    # The aperture offset moves the film window (Y up); a principal point right of / below the
    # image centre means the window lies left of / above the optical axis.
    usd_cam.CreateHorizontalApertureOffsetAttr((W / 2 - cx) * s)
    usd_cam.CreateVerticalApertureOffsetAttr((cy - H / 2) * s)
    usd_cam.CreateClippingRangeAttr(Gf.Vec2f(cam.get("near", 1.0), cam.get("far", 1000.0)))
    if cam.get("lens"):
        _write_lens(usd_cam.GetPrim(), cam["lens"])
    if cam.get("chromatic_aberration"):  # lateral CA: red/blue image scale against green
        for k, v in cam["chromatic_aberration"].items():
            a = usd_cam.GetPrim().CreateAttribute(LENS_NS + k, Sdf.ValueTypeNames.Double, custom=True)
            a.Set(float(v))
            a.SetDocumentation(f"lateral chromatic aberration: the {k.split('_')[0]} image is scaled by this about "
                               "the principal point against green (landmarks and ground truth are green's)")
    if cam.get("aperture"):  # thin lens: USD's own depth-of-field attributes (scene units = cm)
        usd_cam.CreateFStopAttr(float(cam["aperture"]["f_stop"]))
        usd_cam.CreateFocusDistanceAttr(float(cam["aperture"]["focus_distance_cm"]))
    return usd_cam.GetPath()


# USD has no lens-distortion schema: the coefficients are custom attributes on the camera prim.
LENS_NS = "datagen:lens:"
LENS_DOC = ("Lens distortion applied after the pinhole projection of this camera, on normalised OpenCV "
            "camera coordinates (x right, y down): model 'brown_conrady' = OpenCV distCoeffs (k1, k2, p1, p2, k3), "
            "'kannala_brandt' = OpenCV fisheye D (k1, k2, k3, k4); see datagen.lens. A rendered pixel's ray is "
            "the undistorted ray of the distorted pixel position.")


def _write_lens(prim, lens: dict) -> None:
    from .. import lens as lens_model

    a = prim.CreateAttribute(LENS_NS + "model", Sdf.ValueTypeNames.String, custom=True)
    a.Set(str(lens["model"]))
    a.SetDocumentation(LENS_DOC)
    for k in lens_model.COEFFS[lens["model"]]:
        c = prim.CreateAttribute(LENS_NS + k, Sdf.ValueTypeNames.Double, custom=True)
        c.Set(float(lens[k]))
        c.SetDocumentation(f"distortion coefficient {k} of the {lens['model']} model ({LENS_NS}model)")


def _read_lens(prim) -> dict | None:
    from .. import lens as lens_model

    a = prim.GetAttribute(LENS_NS + "model")
    if not a or not a.HasAuthoredValue():
        return None
    model = str(a.Get())
    return {"model": model, **{k: float(prim.GetAttribute(LENS_NS + k).Get()) for k in lens_model.COEFFS[model]}}


def _write_render_settings(stage, cam_path: Sdf.Path, cam: dict) -> None:
    """USD keeps the image resolution on RenderSettings, not on the camera."""
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(int(cam["width"]), int(cam["height"])))
    settings.CreatePixelAspectRatioAttr(1.0)
    settings.CreateCameraRel().SetTargets([cam_path])
    stage.SetMetadata("renderSettingsPrimPath", str(settings.GetPath()))


def _color_and_intensity(rgb) -> tuple[Gf.Vec3f, float]:
    """Split an RGB quantity into USD's normalised colour and a scalar intensity."""
    rgb = np.asarray(rgb, dtype=np.float64).reshape(3)
    peak = float(rgb.max())
    if peak <= 0:
        return Gf.Vec3f(1, 1, 1), 0.0
    return Gf.Vec3f(*(rgb / peak)), peak


def _frame_looking_along(direction) -> np.ndarray:
    """4x4 rotation whose local -Z points along `direction` (USD lights emit along -Z)."""
    d = np.asarray(direction, dtype=np.float64)
    z = -d / np.linalg.norm(d)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
    return m


def _jsonable(value):
    """json.dumps fallback: numpy arrays and scalars become lists and numbers."""
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"light field of type {type(value).__name__} is not JSON-serializable")


def _write_light(stage, path: str, light: dict) -> None:
    """One light dict -> the matching UsdLux prim; the dict itself goes to customData."""
    kind = light["type"]
    if kind == "environment":
        lux = UsdLux.DomeLight.Define(stage, path)
        if light.get("texture"):
            # The texture is the renderer's radiance image, map x tint x scale already
            # (render/environment.py): applied once, so intensity and colour stay 1.
            lux.CreateIntensityAttr(1.0)
            lux.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
            file_attr = lux.CreateTextureFileAttr(Sdf.AssetPath(_anchored(light["texture"])))
            file_attr.SetColorSpace(LINEAR_REC709)
            lux.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
        else:  # no image: a uniform dome of radiance tint x scale
            lux.CreateIntensityAttr(float(light.get("radiance_scale", 1.0)))
            lux.CreateColorAttr(Gf.Vec3f(*map(float, light.get("tint_rgb", (1, 1, 1)))))
        UsdGeom.Xformable(lux).AddRotateYOp().Set(float(light.get("rotation_deg", 0.0)))
    elif kind == "point":
        lux = UsdLux.SphereLight.Define(stage, path)
        color, intensity = _color_and_intensity(light["intensity_rgb"])
        # The renderer's point light has radiant intensity I (per steradian, scene units); a
        # USD sphere light's intensity is radiance, and a small sphere of radius r with
        # radiance L has I = L pi r^2 seen from afar: L = I / (pi r^2). A real sphere, not
        # treatAsPoint, and unnormalized: then every quantity is one UsdLux defines without
        # ambiguity (radius in scene units, L as the surface's radiance, irradiance
        # L pi (r/d)^2 whatever the unit). Renderers differ on a point's intensity (Blender
        # 5.0 takes a treatAsPoint light's radiance for its radiant intensity) and on a
        # normalized light's area (m^2 or scene units); see the README's Blender notes.
        lux.CreateColorAttr(color)
        lux.CreateIntensityAttr(intensity / (np.pi * POINT_LIGHT_RADIUS ** 2))
        lux.CreateNormalizeAttr(False)
        lux.CreateRadiusAttr(POINT_LIGHT_RADIUS)
        lux.CreateTreatAsPointAttr(False)
        UsdGeom.Xformable(lux).AddTranslateOp().Set(Gf.Vec3d(*map(float, light["position"])))
    elif kind == "area":
        lux = UsdLux.RectLight.Define(stage, path)
        color, intensity = _color_and_intensity(light["radiance_rgb"])
        lux.CreateColorAttr(color)
        lux.CreateIntensityAttr(intensity)  # radiance, as the renderer's area emitter
        lux.CreateNormalizeAttr(False)
        lux.CreateWidthAttr(float(light["width"]))
        lux.CreateHeightAttr(float(light["height"]))
        # to_world emits along its local +Z (Mitsuba); a USD RectLight emits along -Z.
        _set_transform(lux.GetPrim(), np.asarray(light["to_world"], np.float64) @ CV_TO_USD)
    elif kind == "directional":
        lux = UsdLux.DistantLight.Define(stage, path)
        color, intensity = _color_and_intensity(light["irradiance_rgb"])
        lux.CreateColorAttr(color)
        lux.CreateIntensityAttr(intensity)
        lux.CreateNormalizeAttr(True)  # normalized: intensity is the irradiance it delivers
        _set_transform(lux.GetPrim(), _frame_looking_along(light["direction"]))
    else:
        raise ValueError(f"light type {kind!r}: allowed environment, point, area, directional")
    text = json.dumps(light, sort_keys=True, default=_jsonable)
    lux.GetPrim().SetCustomDataByKey("datagen:light", text)


# Principled "specular" s (Mitsuba, Disney) means normal-incidence reflectance F0 = 0.08 s.
PRINCIPLED_F0_PER_SPECULAR = 0.08
# (texture key, PreviewSurface input, its type, texture output, scale, bias, colour space). Every
# texture is a linear EXR, so every sourceColorSpace is raw (no transfer function to undo); the
# colour one also says which primaries (colorSpace metadata on its file input).
_TEXTURE_SLOTS = (
    ("albedo", "diffuseColor", Sdf.ValueTypeNames.Color3f, "rgb", None, None, LINEAR_REC709),
    ("roughness", "roughness", Sdf.ValueTypeNames.Float, "r", None, None, None),
    # The specular map is the blend weight between a specular-free and a full principled lobe
    # (render/scene.py): F0 = 0.08 * map, which is what specularColor means.
    ("specular", "specularColor", Sdf.ValueTypeNames.Color3f, "rgb",
     (PRINCIPLED_F0_PER_SPECULAR,) * 3 + (1.0,), None, None),
    # The [0, 1]-encoded copy of the tangent-space normal map (what the renderer's normalmap
    # reads, see encoded_normal_path), decoded by the usual scale 2 / bias -1.
    ("normal", "normal", Sdf.ValueTypeNames.Normal3f, "rgb", (2.0, 2.0, 2.0, 1.0),
     (-1.0, -1.0, -1.0, 0.0), None),
)


def encoded_normal_path(normal_path) -> str:
    """The identity's [0, 1]-encoded normal map beside its unit-vector one (normal.exr holds
    n in [-1, 1]; normal_encoded.exr holds n / 2 + 1/2, as the renderer uploads it). Importers
    that drop UsdUVTexture scale/bias on normal maps (Blender 5.0) then still decode it right."""
    p = os.fspath(normal_path).replace(os.sep, "/")
    head, _, name = p.rpartition("/")
    stem = name[:-4] if name.endswith(".exr") else name
    return (head + "/" if head else "") + f"{stem}{ENCODED_SUFFIX}"


ENCODED_SUFFIX = "_encoded.exr"


def write_encoded_normal_map(normal_exr) -> Path:
    """Write encoded_normal_path(normal_exr) from the unit-vector map (idempotent)."""
    from . import exr as exr_io

    src = Path(normal_exr)
    dst = src.parent / Path(encoded_normal_path(src.name)).name
    write_encoded_normal(dst, exr_io.read_texture(src))
    return dst


def write_encoded_normal(path, normal) -> None:
    """A unit-vector normal map (H, W, 3) as n / 2 + 1/2 in half floats (what the renderer
    uploads, see encoded_normal_path): [0, 1] values keep ~5e-4 (a normal to ~0.06 degrees) at
    half the bytes."""
    from . import exr as exr_io

    exr_io.write_half_texture(path, np.asarray(normal, np.float64) * 0.5 + 0.5)


BACKPLATE_KEY = "datagen:backplate"  # customData of the plate's card (no datagen:partId: not re-cast)


def _write_backplate(stage, prim: str, *, points, faces, st, texture: str, depth_cm: float) -> None:
    """The backplate's card (render/backplate.plate_card): a two-triangle mesh that fills the
    camera's frame at camera depth `depth_cm`, double-sided, with primvar st and a
    UsdPreviewSurface that emits the plate's radiance texture (linear, already exposed) and
    reflects nothing. It carries no datagen:partId: `datagen validate` re-casts the scene's
    surfaces, and the plate is no surface of the render (its pixels are the rays that miss,
    label 87, depth 0). A DCC should hide it from all but camera rays, as the renderer does
    (customData says so; UsdPreviewSurface has no such switch)."""
    m = _define_triangle_mesh(stage, prim, points, faces)
    m.CreateDoubleSidedAttr(True)
    _set_st(m, st)
    p = m.GetPrim()
    p.SetCustomDataByKey(BACKPLATE_KEY, json.dumps({
        "depth_cm": float(depth_cm), "texture": str(texture),
        "note": "the backplate: camera rays that miss the scene see this texture at their film position "
                "(thin lens: where they meet this plane); emission only, to be hidden from secondary rays"},
        sort_keys=True))
    mat, surf = _preview_surface(stage, f"{prim}Look")
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        _uv_texture(stage, f"{prim}Look", "Plate", texture))
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    UsdShade.MaterialBindingAPI.Apply(p).Bind(mat)


def look_texture_assets(sample_path) -> list[tuple[str, str, Path]]:
    """(shader prim, authored asset path, the file it names) of every UsdUVTexture in a sample's
    stage and the layers it references (skin maps, eyeballs, the wrinkled normal map, the plate),
    sorted by shader; the file is resolved against the layer that authored the path."""
    out = []
    stage = _open(sample_path)  # held: the traversal expires with the stage
    for prim in stage.Traverse():
        sh = UsdShade.Shader(prim)
        if not sh or sh.GetIdAttr().Get() != "UsdUVTexture":
            continue
        attr = sh.GetInput("file").GetAttr()
        asset = attr.Get()
        if asset is None:
            continue
        layer = attr.GetPropertyStack(DEFAULT)[0].layer if attr.GetPropertyStack(DEFAULT) else None
        base = Path(layer.realPath).parent if layer is not None and layer.realPath else Path(sample_path).parent
        out.append((str(prim.GetPath()), asset.path, base / asset.path))
    return sorted(out)


def read_backplate(sample_path) -> dict | None:
    """{"points" (4, 3), "st" (4, 2), "texture" (path next to the stage), "depth_cm"} of a
    sample's backplate card, or None when the sample has none."""
    stage = _open(sample_path)
    for prim in stage.Traverse():
        info = prim.GetCustomDataByKey(BACKPLATE_KEY)
        if info is None:
            continue
        info = json.loads(info)
        m = UsdGeom.Mesh(prim)
        st = UsdGeom.PrimvarsAPI(m).GetPrimvar("st").Get()
        return {"points": np.asarray(m.GetPointsAttr().Get(), np.float64), "st": np.asarray(st, np.float32),
                "faces": np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3),
                "texture": Path(sample_path).parent / info["texture"], "depth_cm": info["depth_cm"]}
    return None


def _preview_surface(stage, path: str) -> tuple[UsdShade.Material, UsdShade.Shader]:
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    surf.CreateIdAttr("UsdPreviewSurface")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat, surf


def _ior_from_f0(f0: float) -> float:
    r = float(np.sqrt(np.clip(f0, 0.0, 0.99)))
    return (1.0 + r) / (1.0 - r)


def _write_skin_material(stage, path: str, textures: dict) -> UsdShade.Material:
    """UsdPreviewSurface fed by one UsdUVTexture per given map; each reads primvar st through
    a UsdTransform2d that maps the two-tile UV range onto the one-image atlas (s = u / 2)."""
    mat, surf = _preview_surface(stage, path)
    reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_in = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    xform = UsdShade.Shader.Define(stage, f"{path}/AtlasTransform")
    xform.CreateIdAttr("UsdTransform2d")
    xform.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_in)
    xform.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*SKIN_ST_SCALE))
    xform.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(0.0)
    xform.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(0.0, 0.0))
    st_out = xform.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    mat.GetPrim().SetCustomDataByKey("datagen:atlas", "UDIM tiles 1001-1002 side by side in one "
                                     "image: s = u / 2, t = v (AtlasTransform)")

    spec_workflow = bool(textures.get("specular"))
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(int(spec_workflow))
    if not spec_workflow:  # a principled specular of 0.5 (render/scene.py lobe default)
        surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(
            _ior_from_f0(0.5 * PRINCIPLED_F0_PER_SPECULAR))
    for key, surf_input, in_type, channel, scale, bias, colour_space in _TEXTURE_SLOTS:
        if not textures.get(key):
            continue
        tex = UsdShade.Shader.Define(stage, f"{path}/{key.capitalize()}Texture")
        tex.CreateIdAttr("UsdUVTexture")
        file_in = tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
        asset = textures[key]
        if key == "normal" and not asset.endswith(ENCODED_SUFFIX):
            asset = encoded_normal_path(asset)
        file_in.Set(Sdf.AssetPath(_anchored(asset)))
        if colour_space:
            file_in.GetAttr().SetColorSpace(colour_space)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        out_type = Sdf.ValueTypeNames.Float if channel == "r" else Sdf.ValueTypeNames.Float3
        out = tex.CreateOutput(channel, out_type)
        if scale is not None:
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
        if bias is not None:
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
        surf.CreateInput(surf_input, in_type).ConnectToSource(out)
    return mat


def _uv_texture(stage, path: str, name: str, texture: str, wrap: str = "clamp") -> UsdShade.Output:
    """The rgb output of a UsdUVTexture (linear Rec.709 EXR) of `texture` read at primvar st with
    no transform (the eyeball's UVs are its own [0, 1] tile, as the renderer's; a fabric's UVs
    count tiles, read with wrap "repeat" as the renderer's bitmap repeats them)."""
    f = Sdf.ValueTypeNames
    reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", f.String).Set("st")
    tex = UsdShade.Shader.Define(stage, f"{path}/{name}Texture")
    tex.CreateIdAttr("UsdUVTexture")
    file_in = tex.CreateInput("file", f.Asset)
    file_in.Set(Sdf.AssetPath(_anchored(texture)))
    file_in.GetAttr().SetColorSpace(LINEAR_REC709)
    tex.CreateInput("st", f.Float2).ConnectToSource(reader.CreateOutput("result", f.Float2))
    tex.CreateInput("sourceColorSpace", f.Token).Set("raw")
    for axis in ("wrapS", "wrapT"):
        tex.CreateInput(axis, f.Token).Set(wrap)
    return tex.CreateOutput("rgb", f.Float3)


def _write_constant_material(stage, path: str, look: str, iris_rgb=None, tear_film: bool = False,
                             texture: str | None = None) -> UsdShade.Material:
    """A look the renderer shades with constants (render/materials.PART_MATERIALS), or, for a
    look it never renders (the real-time shells), a fully transparent one. `tear_film`: the
    sample shows the lacrimal-fluid shell (eyes.tear_film), a clear water film. `texture`: the
    eyeball's colour texture (textured eyes), read through primvar st instead of eyeColor."""
    from ..render.materials import PART_MATERIALS, SCLERA_RGB, TEAR_FILM_BSDF

    mat, surf = _preview_surface(stage, path)
    params = PART_MATERIALS.get(look)
    if tear_film and look == "lacrimal_fluid":  # its look is its part (material_key)
        params = TEAR_FILM_BSDF
    f = Sdf.ValueTypeNames
    if params is None:  # never rendered: invisible for importers that ignore holeIndices
        surf.CreateInput("opacity", f.Float).Set(0.0)
        mat.GetPrim().SetCustomDataByKey("datagen:look", "not rendered (holeIndices)")
        return mat
    surf.CreateInput("useSpecularWorkflow", f.Int).Set(0)
    surf.CreateInput("metallic", f.Float).Set(0.0)
    if params.get("type") in ("dielectric", "thindielectric"):  # clear cornea shell, tear film
        surf.CreateInput("diffuseColor", f.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
        surf.CreateInput("opacity", f.Float).Set(0.0)
        surf.CreateInput("roughness", f.Float).Set(0.0)
        surf.CreateInput("ior", f.Float).Set(float(params["int_ior"]))
        return mat
    colour = params["base_color"]
    if colour == "vertex_color" and texture:  # the textured eyeball: its own UV tile, st as it is
        surf.CreateInput("diffuseColor", f.Color3f).ConnectToSource(_uv_texture(stage, path, "Eyeball", texture))
        if iris_rgb is not None:
            mat.GetPrim().SetCustomDataByKey("datagen:irisRgb", Gf.Vec3f(*map(float, iris_rgb)))
    elif colour == "vertex_color":  # the eyeball: per-vertex colours, primvars:eyeColor
        reader = UsdShade.Shader.Define(stage, f"{path}/EyeColorReader")
        reader.CreateIdAttr("UsdPrimvarReader_float3")
        reader.CreateInput("varname", f.String).Set(EYE_COLOR_PRIMVAR)
        reader.CreateInput("fallback", f.Float3).Set(Gf.Vec3f(*map(float, SCLERA_RGB)))
        out = reader.CreateOutput("result", f.Float3)
        surf.CreateInput("diffuseColor", f.Color3f).ConnectToSource(out)
        if iris_rgb is not None:
            mat.GetPrim().SetCustomDataByKey("datagen:irisRgb", Gf.Vec3f(*map(float, iris_rgb)))
    else:
        surf.CreateInput("diffuseColor", f.Color3f).Set(Gf.Vec3f(*map(float, colour)))
    surf.CreateInput("roughness", f.Float).Set(float(params["roughness"]))
    surf.CreateInput("ior", f.Float).Set(
        _ior_from_f0(PRINCIPLED_F0_PER_SPECULAR * float(params["specular"])))
    return mat


# ----------------------------------------------------------------------------- reading


def _open(path) -> Usd.Stage:
    stage = Usd.Stage.Open(os.fspath(path))
    if stage is None:
        raise FileNotFoundError(f"cannot open USD stage {os.fspath(path)!r}")
    return stage


def _resolution(stage) -> tuple[int, int]:
    settings = UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings"))
    if not settings:
        raise ValueError("stage has no /Render/Settings prim with the image resolution")
    res = settings.GetResolutionAttr().Get()
    return int(res[0]), int(res[1])


def _read_camera(stage) -> dict:
    """Rebuild the OpenCV camera dict from the USD camera's attributes."""
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    W, H = _resolution(stage)
    hap = cam.GetHorizontalApertureAttr().Get()
    vap = cam.GetVerticalApertureAttr().Get()
    focal = cam.GetFocalLengthAttr().Get()
    sx, sy = hap / W, vap / H
    near, far = cam.GetClippingRangeAttr().Get()
    xf = _np_matrix(cam.ComputeLocalToWorldTransform(DEFAULT)) @ CV_TO_USD
    return {
        "width": W, "height": H,
        "fx": focal / sx, "fy": focal / sy,
        "cx": W / 2 - cam.GetHorizontalApertureOffsetAttr().Get() / sx,
        "cy": H / 2 + cam.GetVerticalApertureOffsetAttr().Get() / sy,
        "near": float(near), "far": float(far),
        "world_from_camera": xf.tolist(),
        **({"lens": lens} if (lens := _read_lens(cam.GetPrim())) else {}),
    }


def read_sample_stage(path) -> dict:
    """Read a sample stage back: points, weights, head pose, camera dict and light dicts.

    Weights come from the SkelAnimation (identity weights trimmed to the count written),
    the pose from the head joint's rotation (float32 quaternion) and translation.
    """
    stage = _open(path)
    points = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head")).GetPointsAttr().Get(),
                        dtype=np.float32)
    anim_prim = stage.GetPrimAtPath("/World/Rig/Anim")
    anim = UsdSkel.Animation(anim_prim)
    weights = np.asarray(anim.GetBlendShapeWeightsAttr().Get(), dtype=np.float32)
    n_id_rig = stage.GetPrimAtPath("/World/Rig").GetCustomDataByKey("datagen:identityCount")
    n_id = anim_prim.GetCustomDataByKey("datagen:identityWeightCount")
    n_ex = anim_prim.GetCustomDataByKey("datagen:expressionWeightCount")
    baked = anim_prim.GetCustomDataByKey("datagen:identityWeights")
    id_weights = (np.asarray(baked, np.float32) if baked is not None else weights[:n_id])
    lights = []
    for prim in Usd.PrimRange(stage.GetPrimAtPath("/World/Lights")):
        data = prim.GetCustomDataByKey("datagen:light")
        if data:
            lights.append(json.loads(data))
    return {
        "points": points,
        "identity_weights": id_weights,
        "expression_weights": weights[n_id_rig : n_id_rig + n_ex],
        "head_rotation": _quat_to_rotation(anim.GetRotationsAttr().Get()[0]),
        "head_translation": np.asarray(anim.GetTranslationsAttr().Get()[0], dtype=np.float64),
        "camera": _read_camera(stage),
        "lights": lights,
    }


def evaluate_rig(path) -> np.ndarray:
    """World points of the sample's rig mesh, computed by UsdSkel (blend shapes + skinning)."""
    stage = _open(path)
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Rig"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    xf_cache = UsdGeom.XformCache(DEFAULT)
    for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
        skel_query = cache.GetSkelQuery(binding.GetSkeleton())
        skel_to_world = xf_cache.GetLocalToWorldTransform(binding.GetSkeleton().GetPrim())
        for skin in binding.GetSkinningTargets():
            points = UsdGeom.Mesh(skin.GetPrim()).GetPointsAttr().Get(DEFAULT)
            points = _apply_blend_shapes(skin, skel_query, points)
            xforms = skel_query.ComputeSkinningTransforms(DEFAULT)
            if not skin.ComputeSkinnedPoints(xforms, points, DEFAULT):
                raise RuntimeError(f"UsdSkel could not skin {skin.GetPrim().GetPath()}")
            pts = np.asarray(points, dtype=np.float64)
            m = np.array(skel_to_world, dtype=np.float64)  # row-vector form
            return (pts @ m[:3, :3] + m[3, :3]).astype(np.float32)
    raise ValueError(f"{os.fspath(path)}: no skinned mesh under /World/Rig")


def _apply_blend_shapes(skin, skel_query, points) -> Vt.Vec3fArray:
    """Blend shape pass of UsdSkel: anim weights remapped to the mesh's shape order."""
    if not skin.HasBlendShapes():
        return points
    anim_weights = skel_query.GetAnimQuery().ComputeBlendShapeWeights(DEFAULT)
    weights = skin.GetBlendShapeMapper().Remap(anim_weights)
    query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(skin.GetPrim()))
    sub_weights, shape_idx, sub_idx = query.ComputeSubShapeWeights(weights)
    point_indices = query.ComputeBlendShapePointIndices()
    offsets = query.ComputeSubShapePointOffsets()
    ok = query.ComputeDeformedPoints(sub_weights, shape_idx, sub_idx, point_indices, offsets,
                                     points)
    if not ok:
        raise RuntimeError(f"UsdSkel could not apply blend shapes to {skin.GetPrim().GetPath()}")
    return points


def project_points(path, points_world) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points, from the USD camera alone (Gf.Camera).

    Pixels are corner-origin: (0, 0) is the top-left corner of the top-left pixel, x right, y
    down. The resolution comes from the stage's RenderSettings.
    """
    stage = _open(path)
    gf_cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(DEFAULT)
    frustum = gf_cam.frustum
    m = np.array(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix(), np.float64)
    W, H = _resolution(stage)
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    clip = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ m
    ndc = clip[:, :2] / clip[:, 3:4]
    xy = np.stack([(ndc[:, 0] + 1) * 0.5 * W, (1 - ndc[:, 1]) * 0.5 * H], axis=1)
    lens = _read_lens(stage.GetPrimAtPath("/World/Camera"))
    if lens is None:
        return xy
    # The pinhole pixel -> normalised coordinates (K from the USD camera) -> distorted pixel.
    from .. import lens as lens_model

    c = _read_camera(stage)
    ab = np.stack([(xy[:, 0] - c["cx"]) / c["fx"], (xy[:, 1] - c["cy"]) / c["fy"], np.ones(len(xy))], axis=1)
    ab_d, _ = lens_model.project_camera(lens, ab)
    return np.stack([c["fx"] * ab_d[:, 0] + c["cx"], c["fy"] * ab_d[:, 1] + c["cy"]], axis=1)


# ----------------------------------------------------------------------------- validation


def validate_usd(path, include_warnings: bool = False) -> list[str]:
    """Run every validator registered with UsdValidation, plus a mesh topology check.

    Returns error messages (each "Error: (validator.name) message"); with `include_warnings`
    warnings are appended too, as "Warn: ..." lines. A stage that cannot be opened is one error.
    The extra "datagen:MeshTopology" check exists because no registered validator (in usd-core
    26.11) looks at mesh indices.
    """
    try:
        stage = _open(path)
    except Exception as exc:  # pxr raises Tf.ErrorException for unreadable files
        return [f"Error: (datagen:Open) {exc}"]
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    wanted = {UsdValidation.ValidationErrorType.Error}
    if include_warnings:
        wanted.add(UsdValidation.ValidationErrorType.Warn)
    out = [e.GetErrorAsString() for e in errors if e.GetType() in wanted]
    return out + _mesh_topology_errors(stage)


def _mesh_topology_errors(stage) -> list[str]:
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        counts = mesh.GetFaceVertexCountsAttr().Get() or Vt.IntArray()
        indices = mesh.GetFaceVertexIndicesAttr().Get() or Vt.IntArray()
        n_points = len(mesh.GetPointsAttr().Get() or [])
        ok, why = UsdGeom.Mesh.ValidateTopology(indices, counts, n_points)
        if not ok:
            out.append(f"Error: (datagen:MeshTopology) {prim.GetPath()}: {why}")
    return out


def write_identity_mesh_stage(path, *, topology_relpath, points, material=None,
                              rig_relpath=None, identity_names=None,
                              expression_names=None) -> None:
    """An identity's neutral-expression mesh (model space, unposed): ``/Identity`` referencing
    the topology layer with its own points, so a user can re-render or refit the identity.

    With `rig_relpath` (the dataset rig, relative to `path`'s folder) the identity's rig is
    written beside it as ``rig.usdc`` (see write_identity_rig_stage); `identity_names` and
    `expression_names` are the model's shape names, as given to write_rig_stage."""
    if rig_relpath is not None:
        write_identity_rig_stage(Path(path).parent / IDENTITY_RIG_NAME, rig_relpath, points,
                                 identity_names, expression_names)
    stage = _new_stage(path, "Identity")
    mesh = UsdGeom.Mesh.Define(stage, "/Identity")
    mesh.GetPrim().GetReferences().AddReference(_anchored(topology_relpath))
    mesh.CreatePointsAttr(_vec3f_array(points))
    mesh.CreateExtentAttr(_extent(points))
    _hide_unrendered_parts(mesh, None)
    if material:
        if material.get("normal"):
            normal = Path(material["normal"])
            write_encoded_normal_map(normal if normal.is_absolute()
                                     else Path(path).parent / normal)
        _bind_looks(stage, mesh, "/Looks", material)
    stage.GetRootLayer().Save()


IDENTITY_RIG_NAME = "rig.usdc"
# The frame the sample's animation is sampled at (DCC importers read time samples).
ANIM_FRAME = 1.0


def write_identity_rig_stage(path, rig_relpath, neutral, identity_names,
                             expression_names) -> None:
    """One identity's rig (defaultPrim ``/Rig``): the dataset rig by reference, with the
    identity baked into the rest shape (its neutral points) and only the expression shapes
    listed, so every animated weight lies in [0, 1] (identity weights, in standard deviations,
    reach beyond it and DCCs clamp shape-key values to [0, 1]). The shapes themselves stay in
    the dataset rig (sparse, pointIndices): an identity adds only its V points."""
    names = usd_safe_names(list(identity_names) + list(expression_names), reserved=PART_NAMES)
    n_id = len(identity_names)
    stage = _new_stage(path, "Rig")
    root = UsdSkel.Root.Define(stage, "/Rig")
    root.GetPrim().GetReferences().AddReference(_anchored(rig_relpath))
    root.GetPrim().SetCustomDataByKey("datagen:identityCount", 0)
    root.GetPrim().SetCustomDataByKey("datagen:expressionCount", len(expression_names))
    root.GetPrim().SetCustomDataByKey("datagen:identityBaked", True)
    mesh = UsdGeom.Mesh(stage.OverridePrim("/Rig/Mesh"))
    mesh.CreatePointsAttr(_vec3f_array(neutral))
    mesh.CreateExtentAttr(_extent(neutral))
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    binding.CreateBlendShapesAttr(names[n_id:])
    binding.CreateBlendShapeTargetsRel().SetTargets(
        [Sdf.Path("/Rig/Mesh").AppendChild(n) for n in names[n_id:]])
    stage.GetRootLayer().Save()
