"""USD topology / rig / sample stages: UsdSkel reproduces the posed points, the USD camera
reproduces the OpenCV projection, read-back round trips, and the validators stay clean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import Usd, UsdGeom, UsdSkel  # noqa: E402

from datagen.facemodel import PART_NAMES, FaceModel  # noqa: E402
from datagen.io import usd  # noqa: E402

MODEL_PATH = Path("/work/shared/assets/ict_face_model_light.npz")
TEXTURES = {"albedo": "../tex/albedo.exr", "roughness": "../tex/roughness.exr",
            "specular": "../tex/specular.exr", "normal": "../tex/normal.exr"}


@pytest.fixture(scope="module")
def model() -> FaceModel:
    if not MODEL_PATH.is_file():
        pytest.skip(f"face model {MODEL_PATH} not present (data the repository never carries)")
    return FaceModel(MODEL_PATH)


@pytest.fixture(scope="module")
def dataset(model, tmp_path_factory) -> Path:
    """A dataset folder with the topology and rig layers written once, and stand-in textures."""
    root = tmp_path_factory.mktemp("usd_dataset")
    usd.write_topology_stage(root / "topology.usdc", model.topology, "UDIM tiles",
                             points=model.neutral)
    usd.write_rig_stage(root / "rig.usdc", "topology.usdc", model.neutral, model.identity_basis,
                        model.expression_basis, model.identity_names, model.expression_names)
    (root / "tex").mkdir()
    (root / "samples").mkdir()
    # Stand-ins: the validators check that every asset path resolves.
    for rel in [*TEXTURES.values(), "../tex/normal_encoded.exr", "env.exr"]:
        (root / "samples" / rel).resolve().touch()
    return root


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def make_camera(rng, width=640, height=480, cx=301.37, cy=262.81) -> dict:
    """A camera at ~60 cm looking at the origin roughly, principal point off centre."""
    pose = np.eye(4)
    pose[:3, :3] = random_rotation(rng)
    pose[:3, 3] = -pose[:3, :3] @ np.array([0.0, 0.0, 60.0]) + rng.normal(size=3)
    return {"width": width, "height": height, "fx": 913.25, "fy": 913.25, "cx": cx, "cy": cy,
            "world_from_camera": pose.tolist(), "near": 0.5, "far": 500.0}


LIGHTS = [
    {"type": "environment", "radiance_scale": 0.8, "tint_rgb": [1.0, 0.9, 0.8],
     "texture": "env.exr", "rotation_deg": 37.5},
    {"type": "environment", "radiance_scale": 0.2, "tint_rgb": [0.5, 0.5, 0.5],
     "texture": None, "rotation_deg": 0.0},
    {"type": "point", "position": [10.0, 40.0, 60.0], "intensity_rgb": [800.0, 700.0, 650.0]},
    {"type": "area", "to_world": np.eye(4).tolist(), "width": 30.0, "height": 20.0,
     "radiance_rgb": [3.0, 3.0, 3.0]},
    {"type": "directional", "direction": [0.2, -1.0, -0.5], "irradiance_rgb": [1.0, 1.0, 0.9]},
]


def make_sample(model, dataset, name, rng, n_identity=100):
    """Write a sample with random weights and pose; returns (path, inputs)."""
    a_id = rng.normal(size=n_identity)
    a_ex = rng.uniform(size=model.n_expression)
    R, t = random_rotation(rng), rng.normal(size=3) * 20
    unposed = (model.neutral.astype(np.float64)
               + np.tensordot(a_id, model.identity_basis[:n_identity].astype(np.float64), 1)
               + np.tensordot(a_ex, model.expression_basis.astype(np.float64), 1))
    points = (unposed @ R.T + t).astype(np.float32)
    inputs = dict(points=points, identity_weights=a_id, expression_weights=a_ex,
                  head_rotation=R, head_translation=t, camera=make_camera(rng), lights=LIGHTS,
                  material=TEXTURES)
    path = dataset / "samples" / f"{name}.usdc"
    usd.write_sample_stage(path, topology_relpath="../topology.usdc", rig_relpath="../rig.usdc",
                           **inputs)
    return path, inputs


@pytest.fixture(scope="module")
def sample(model, dataset):
    return make_sample(model, dataset, "sample0", np.random.default_rng(1234))


def test_rig_evaluation_reproduces_points(model, dataset, sample):
    path, inputs = sample
    assert np.abs(usd.evaluate_rig(path) - inputs["points"]).max() < 1e-3
    # Fewer identity weights than the rig has shapes: padded with zeros.
    path2, inputs2 = make_sample(model, dataset, "short_identity", np.random.default_rng(7), 40)
    assert np.abs(usd.evaluate_rig(path2) - inputs2["points"]).max() < 1e-3


def test_head_points_are_plain_and_rig_is_guide(sample):
    path, inputs = sample
    stage = Usd.Stage.Open(str(path))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    np.testing.assert_array_equal(np.asarray(head.GetPointsAttr().Get()), inputs["points"])
    n_faces = len(head.GetFaceVertexCountsAttr().Get())
    assert len(head.GetFaceVertexIndicesAttr().Get()) == 3 * n_faces
    rig_mesh = UsdGeom.Imageable(stage.GetPrimAtPath("/World/Rig/Mesh"))
    assert rig_mesh.ComputePurpose() == UsdGeom.Tokens.guide
    assert UsdGeom.Imageable(head).ComputePurpose() == UsdGeom.Tokens.default_


def test_projection_matches_opencv(sample):
    path, inputs = sample
    cam = inputs["camera"]
    rng = np.random.default_rng(5)
    # Points spread over (and a bit beyond) the view, 30..90 cm in front of the camera.
    z = rng.uniform(30, 90, size=500)
    xy_px = rng.uniform(-50, [cam["width"] + 50, cam["height"] + 50], size=(500, 2))
    p_cam = np.stack([(xy_px[:, 0] - cam["cx"]) * z / cam["fx"],
                      (xy_px[:, 1] - cam["cy"]) * z / cam["fy"], z], axis=1)
    pose = np.asarray(cam["world_from_camera"])
    p_world = p_cam @ pose[:3, :3].T + pose[:3, 3]
    got = usd.project_points(path, p_world)
    assert np.abs(got - xy_px).max() < 1e-4


def test_read_sample_round_trips(sample):
    path, inputs = sample
    back = usd.read_sample_stage(path)
    np.testing.assert_array_equal(back["points"], inputs["points"])
    np.testing.assert_allclose(back["identity_weights"], inputs["identity_weights"], rtol=1e-6)
    np.testing.assert_allclose(back["expression_weights"], inputs["expression_weights"], rtol=1e-6)
    np.testing.assert_allclose(back["head_rotation"], inputs["head_rotation"], atol=1e-6)
    np.testing.assert_allclose(back["head_translation"], inputs["head_translation"], atol=1e-5)
    cam_in, cam_out = inputs["camera"], back["camera"]
    assert set(cam_out) == set(cam_in)
    for key in ("width", "height"):
        assert cam_out[key] == cam_in[key]
    for key in ("fx", "fy", "cx", "cy", "near", "far"):
        assert cam_out[key] == pytest.approx(cam_in[key], rel=1e-6), key
    np.testing.assert_allclose(cam_out["world_from_camera"], cam_in["world_from_camera"],
                               atol=1e-12)
    assert back["lights"] == inputs["lights"]


def test_rig_layout(dataset, model):
    stage = Usd.Stage.Open(str(dataset / "rig.usdc"))
    mesh = stage.GetPrimAtPath("/Rig/Mesh")
    names = UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get()
    assert len(names) == model.n_identity + model.n_expression == len(set(names))
    assert not set(names) & set(PART_NAMES)  # shape prims never collide with the part subsets
    # Expression shapes touch under ~75% of the points, so they are stored sparsely.
    expr = UsdSkel.BlendShape(stage.GetPrimAtPath(f"/Rig/Mesh/{names[model.n_identity]}"))
    assert 0 < len(expr.GetPointIndicesAttr().Get()) < model.topology.n_vertices
    topo = Usd.Stage.Open(str(dataset / "topology.usdc"))
    head = UsdGeom.Imageable(topo.GetPrimAtPath("/Head"))
    subsets = UsdGeom.Subset.GetGeomSubsets(head, "face", "part")
    assert sorted(s.GetPrim().GetName() for s in subsets) == sorted(PART_NAMES)


def test_written_stages_validate_clean(dataset, sample):
    for path in (dataset / "topology.usdc", dataset / "rig.usdc", sample[0]):
        assert usd.validate_usd(path) == [], path


def test_validate_reports_missing_reference(model, dataset):
    path, _ = make_sample(model, dataset, "broken_ref", np.random.default_rng(3))
    stage = Usd.Stage.Open(str(path))
    refs = stage.GetPrimAtPath("/World/Head").GetReferences()
    refs.ClearReferences()
    refs.AddReference("./does_not_exist.usdc")
    stage.Save()
    errors = usd.validate_usd(path)
    assert any("does_not_exist.usdc" in e for e in errors), errors


def test_validate_reports_bad_mesh_indices(tmp_path):
    path = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, "Y")
    mesh = UsdGeom.Mesh.Define(stage, "/Bad")
    stage.SetDefaultPrim(mesh.GetPrim())
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 7])  # 7 is past the last point
    stage.Save()
    errors = usd.validate_usd(path)
    assert any("MeshTopology" in e and "/Bad" in e for e in errors), errors


def test_validate_reports_unopenable_file(tmp_path):
    path = tmp_path / "garbage.usda"
    path.write_text("#usda 1.0\n(\n this is not usd\n")
    assert usd.validate_usd(path)


def test_usd_safe_names():
    assert usd.usd_safe_names(["a b", "a_b", "1x", "face"], reserved=["face"]) == \
        ["a_b", "a_b_1", "_1x", "face_1"]


def test_sample_is_small(sample, model):
    # Posed points dominate: 12 bytes a vertex, plus well under 64 KiB of everything else.
    assert sample[0].stat().st_size < model.topology.n_vertices * 12 + 65536


def test_rewrite_while_open(model, dataset):
    """Rewriting a sample whose layer is still open in this process replaces its content."""
    path, _ = make_sample(model, dataset, "rewrite", np.random.default_rng(11))
    held = Usd.Stage.Open(str(path))  # keeps the layer in Sdf's registry
    _, inputs = make_sample(model, dataset, "rewrite", np.random.default_rng(12))
    assert np.abs(usd.evaluate_rig(path) - inputs["points"]).max() < 1e-3
    np.testing.assert_array_equal(usd.read_sample_stage(path)["points"], inputs["points"])
    del held


def test_lights_accept_numpy_values(model, dataset):
    lights = [{"type": "point", "position": np.array([1.0, 2.0, 3.0]),
               "intensity_rgb": np.float32(5.0) * np.ones(3)}]
    path = dataset / "samples" / "np_lights.usdc"
    _, inputs = make_sample(model, dataset, "np_lights_src", np.random.default_rng(2))
    inputs["lights"] = lights
    usd.write_sample_stage(path, topology_relpath="../topology.usdc", rig_relpath="../rig.usdc",
                           **inputs)
    assert usd.read_sample_stage(path)["lights"][0]["position"] == [1.0, 2.0, 3.0]
    assert usd.validate_usd(path) == []


def test_lights_in_the_renderers_units(sample):
    """Point: radiant intensity I = L pi r^2 of the small sphere (a real sphere, unnormalized,
    not treatAsPoint); area: radiance as authored;
    directional: normalized, intensity = irradiance; textureless dome: tint x scale once."""
    from pxr import UsdLux

    path, _ = sample
    stage = Usd.Stage.Open(str(path))
    got = {}
    for prim in stage.GetPrimAtPath("/World/Lights").GetChildren():
        lux = UsdLux.LightAPI(prim)
        rgb = np.array(lux.GetColorAttr().Get()) * lux.GetIntensityAttr().Get()
        got[prim.GetName()] = (prim, rgb)
    prim, rgb = got["point_2"]
    r = UsdLux.SphereLight(prim).GetRadiusAttr().Get()
    assert np.allclose(rgb * np.pi * r * r, LIGHTS[2]["intensity_rgb"], rtol=1e-5)
    assert not UsdLux.SphereLight(prim).GetNormalizeAttr().Get()
    assert UsdLux.SphereLight(prim).GetTreatAsPointAttr().HasAuthoredValue()
    assert not UsdLux.SphereLight(prim).GetTreatAsPointAttr().Get()
    assert np.allclose(got["area_3"][1], LIGHTS[3]["radiance_rgb"])
    prim, rgb = got["directional_4"]
    assert UsdLux.DistantLight(prim).GetNormalizeAttr().Get()
    assert np.allclose(rgb, LIGHTS[4]["irradiance_rgb"])
    textured, plain = got["environment_0"], got["environment_1"]
    assert np.allclose(textured[1], 1.0)  # the image already holds map x tint x scale
    assert np.allclose(plain[1], np.array(LIGHTS[1]["tint_rgb"]) * LIGHTS[1]["radiance_scale"])


def test_parts_become_holes_with_face_ids_kept(model, dataset):
    rng = np.random.default_rng(5)
    path, inputs = make_sample(model, dataset, "parts_default", rng)
    stage = Usd.Stage.Open(str(path))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    shells = [PART_NAMES.index(p) + 1 for p in ("lacrimal_fluid", "eye_blend", "eye_occlusion")]
    expect = np.nonzero(np.isin(model.topology.tri_part, shells))[0]
    assert np.array_equal(np.asarray(head.GetHoleIndicesAttr().Get()), expect)
    assert len(expect) == 1224  # the count of shell faces
    inputs["parts"] = ["face", "head_neck"]
    out = dataset / "samples" / "parts_two.usdc"
    usd.write_sample_stage(out, topology_relpath="../topology.usdc", rig_relpath="../rig.usdc",
                           **inputs)
    stage = Usd.Stage.Open(str(out))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    holes = np.asarray(head.GetHoleIndicesAttr().Get())
    keep = np.isin(model.topology.tri_part, [1, 2])
    assert np.array_equal(holes, np.nonzero(~keep)[0])
    assert len(head.GetFaceVertexCountsAttr().Get()) == len(model.topology.triangles)
    assert usd.validate_usd(out, include_warnings=True) == []
    inputs["parts"] = ["face", "nose"]
    with pytest.raises(ValueError, match="nose"):
        usd.write_sample_stage(out, topology_relpath="../topology.usdc",
                               rig_relpath="../rig.usdc", **inputs)


def test_identity_rig_bakes_identity_and_animates_expressions(model, dataset):
    """The identity rig (what samples reference): identity in the rest shape, only expression
    shapes (weights in [0, 1]), weights and pose as time samples too; UsdSkel still reproduces
    the posed points, and the layer holds little more than the identity's points."""
    rng = np.random.default_rng(21)
    a_id = rng.normal(size=100) * 1.5
    neutral = (model.neutral.astype(np.float64)
               + np.tensordot(a_id, model.identity_basis[:100].astype(np.float64), 1))
    ident = dataset / "identities" / "id0"
    ident.mkdir(parents=True, exist_ok=True)
    usd.write_identity_mesh_stage(ident / "neutral.usdc", topology_relpath="../../topology.usdc",
                                  points=neutral, rig_relpath="../../rig.usdc",
                                  identity_names=model.identity_names,
                                  expression_names=model.expression_names)
    rig = ident / "rig.usdc"
    assert rig.stat().st_size < model.topology.n_vertices * 12 + 65536
    assert usd.validate_usd(rig, include_warnings=True) == []
    a_ex = rng.uniform(size=model.n_expression)
    R, t = random_rotation(rng), rng.normal(size=3) * 20
    points = ((neutral + np.tensordot(a_ex, model.expression_basis.astype(np.float64), 1))
              @ R.T + t).astype(np.float32)
    path = dataset / "samples" / "identity_rig.usdc"
    usd.write_sample_stage(path, topology_relpath="../topology.usdc",
                           rig_relpath="../identities/id0/rig.usdc", points=points,
                           identity_weights=a_id, expression_weights=a_ex, head_rotation=R,
                           head_translation=t, camera=make_camera(rng), lights=LIGHTS,
                           material=TEXTURES)
    assert usd.validate_usd(path, include_warnings=True) == []
    assert np.abs(usd.evaluate_rig(path) - points).max() < 1e-3
    back = usd.read_sample_stage(path)
    np.testing.assert_allclose(back["identity_weights"], a_id, rtol=1e-6)
    np.testing.assert_allclose(back["expression_weights"], a_ex, rtol=1e-6)
    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Rig/Anim"))
    w_attr = anim.GetBlendShapeWeightsAttr()
    assert w_attr.GetTimeSamples() == [usd.ANIM_FRAME]
    w = np.asarray(w_attr.Get(usd.ANIM_FRAME))
    assert len(w) == model.n_expression and w.min() >= 0 and w.max() <= 1
    assert anim.GetTranslationsAttr().GetTimeSamples() == [usd.ANIM_FRAME]
    assert anim.GetRotationsAttr().GetTimeSamples() == [usd.ANIM_FRAME]
    mesh = stage.GetPrimAtPath("/World/Rig/Mesh")
    assert len(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get()) == model.n_expression
