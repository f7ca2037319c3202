"""The look a USD renderer gets from a sample's stage is the one datagen rendered: read the
stage back with pxr and check every authored value against what the renderer actually used
(the EXR's albedo ground truth at visible skin, the environment image, the rendered parts).

Runs on the session's tiny dataset (real Mitsuba renders, see conftest.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import Usd, UsdGeom, UsdLux, UsdShade  # noqa: E402

from datagen.facemodel import PART_ID, PART_NAMES, REALTIME_SHELLS  # noqa: E402
from datagen.io import exr, usd  # noqa: E402
from datagen.io.shards import DatasetLayout  # noqa: E402

SKIN_SHADED = ("face", "head_neck", "eye_socket")


@pytest.fixture(scope="module")
def first_sample(tiny_root):
    layout = DatasetLayout(tiny_root)
    shard = layout.committed_shards()[0]
    sdir = layout.shard_dir(shard)
    rec = json.loads((sdir / "index.json").read_text())["samples"][0]
    usd_path = sdir / rec["files"]["usd"]["path"]
    layers, _ = exr.read_exr(sdir / rec["files"]["exr"]["path"])
    manifest = json.loads(layout.dataset_json.read_text())["manifest"]
    return usd_path, layers, rec, manifest


def _surface_inputs(material: UsdShade.Material) -> dict:
    surf = material.ComputeSurfaceSource()[0]
    return {i.GetBaseName(): i for i in surf.GetInputs()}


def _upstream(inp: UsdShade.Input) -> UsdShade.Shader:
    src = inp.GetConnectedSources()[0][0]
    return UsdShade.Shader(src.source.GetPrim())


def _bilinear_usd(img: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Sample an image at USD texture coordinates (t = 0 is the bottom row), clamp to edge,
    texel centres at (i + 1/2) / size: what UsdUVTexture (and Mitsuba's bitmap) do."""
    h, w = img.shape[:2]
    x = st[:, 0] * w - 0.5
    y = (1.0 - st[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    def at(yy, xx):
        return img[np.clip(yy, 0, h - 1).astype(int), np.clip(xx, 0, w - 1).astype(int)]
    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


def test_skin_st_and_transform_sample_the_rendered_albedo(first_sample):
    """Interpolate the topology's authored st at every visible skin pixel (triangle id +
    barycentrics from the EXR), push it through the material's UsdTransform2d, sample the
    authored albedo file there: that is the renderer's albedo ground truth. Without the
    transform (what the stage used to say) the same lookup is far off."""
    usd_path, layers, _, _ = first_sample
    stage = Usd.Stage.Open(str(usd_path))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    subsets = {s.GetPrim().GetName(): s for s in UsdGeom.Subset.GetGeomSubsets(head)}
    mat, _ = UsdShade.MaterialBindingAPI(subsets["look_skin"].GetPrim()).ComputeBoundMaterial()
    assert mat.GetPath() == "/World/Looks/skin"
    tex = _upstream(_surface_inputs(mat)["diffuseColor"])
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    xform = _upstream(tex.GetInput("st"))
    assert xform.GetIdAttr().Get() == "UsdTransform2d"
    scale = np.array(xform.GetInput("scale").Get(), np.float64)
    trans = np.array(xform.GetInput("translation").Get(), np.float64)
    assert xform.GetInput("rotation").Get() == 0.0
    reader = _upstream(xform.GetInput("in"))
    assert reader.GetInput("varname").Get() == "st"
    albedo_file = tex.GetInput("file").Get().resolvedPath
    assert albedo_file, "albedo texture path does not resolve"
    img = exr.read_texture(albedo_file)

    st = UsdGeom.PrimvarsAPI(head).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    values = np.asarray(st.Get(), np.float64)
    corners = np.asarray(st.GetIndices(), np.int64).reshape(-1, 3)

    seg, tri, bary = layers["segmentation"], layers["triangle_id"], layers["barycentric"]
    vis = np.isin(seg, [PART_ID[p] for p in SKIN_SHADED]) & (tri >= 0)
    assert vis.sum() > 200
    t, b = tri[vis], bary[vis].astype(np.float64)
    w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
    uv = np.einsum("nk,nkc->nc", w, values[corners[t]])
    assert np.abs(uv - layers["uv"][vis]).max() < 1e-4  # the authored st is the render's uv
    assert uv[:, 0].max() > 1.0  # the skin spans two UDIM tiles

    gt = layers["albedo"][vis]
    got = _bilinear_usd(img, uv * scale + trans)
    rel = np.abs(got - gt).mean() / gt.mean()
    assert rel < 0.01, f"albedo through the authored transform differs by {rel:.2%}"
    wrong = np.abs(_bilinear_usd(img, uv) - gt).mean() / gt.mean()
    print(f"skin albedo vs GT on {vis.sum()} px: {rel:.3%} with the transform, {wrong:.2%} without")
    assert wrong > 5 * max(rel, 0.005), f"the check is blind: untransformed st gives {wrong:.2%}"


def test_texture_colour_spaces(first_sample):
    """EXR textures are linear: every sourceColorSpace is raw; the colour one (albedo) also
    says its primaries (colorSpace lin_rec709_scene); data textures carry no colour space."""
    usd_path = first_sample[0]
    stage = Usd.Stage.Open(str(usd_path))
    seen = {}
    for prim in stage.Traverse():
        shader = UsdShade.Shader(prim)
        if not shader or shader.GetIdAttr().Get() != "UsdUVTexture":
            continue
        name = prim.GetName()
        assert shader.GetInput("sourceColorSpace").Get() == "raw", name
        assert shader.GetInput("sourceColorSpace").Get() in ("raw", "sRGB", "auto")
        seen[name] = shader.GetInput("file").GetAttr().GetColorSpace()
    assert seen["AlbedoTexture"] == "lin_rec709_scene"
    for data in ("RoughnessTexture", "SpecularTexture", "NormalTexture"):
        assert seen[data] == "", data
    # The normal map the stage reads is the [0, 1]-encoded one, decoded by scale 2 / bias -1.
    normal = UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/skin/NormalTexture"))
    assert normal.GetInput("file").Get().path.endswith("normal_encoded.exr")
    assert tuple(normal.GetInput("scale").Get()) == (2, 2, 2, 1)
    assert tuple(normal.GetInput("bias").Get()) == (-1, -1, -1, 0)
    enc = exr.read_texture(normal.GetInput("file").Get().resolvedPath)
    raw = exr.read_texture(normal.GetInput("file").Get().resolvedPath.replace("_encoded", ""))
    assert np.abs(enc.astype(np.float64) * 2 - 1 - raw).max() < 1.1e-3  # half floats
    surf = _surface_inputs(UsdShade.Material(stage.GetPrimAtPath("/World/Looks/skin")))
    assert surf["useSpecularWorkflow"].Get() == 1
    spec = _upstream(surf["specularColor"])
    assert np.allclose(spec.GetInput("scale").Get(), (0.08, 0.08, 0.08, 1.0))  # F0 = 0.08 s
    assert _upstream(surf["roughness"]).GetPrim().GetName() == "RoughnessTexture"


def test_environment_applied_once(first_sample):
    """DomeLight radiance = intensity x colour x texture must equal the renderer's environment
    image, which is map x tint x scale (render/environment.py): intensity and colour are 1."""
    from datagen.render.environment import environment_image

    usd_path, _, _, manifest = first_sample
    stage = Usd.Stage.Open(str(usd_path))
    domes = [UsdLux.DomeLight(p) for p in stage.Traverse() if p.IsA(UsdLux.DomeLight)]
    assert len(domes) == 1
    dome = domes[0]
    record = json.loads(dome.GetPrim().GetCustomDataByKey("datagen:light"))
    tex = exr.read_texture(dome.GetTextureFileAttr().Get().resolvedPath)
    authored = tex * dome.GetIntensityAttr().Get() * np.array(dome.GetColorAttr().Get())
    authored *= 2.0 ** dome.GetExposureAttr().Get()
    h, w = tex.shape[:2]
    expected = environment_image(record, w, h)
    assert np.allclose(authored, expected, rtol=1e-5, atol=1e-6)
    assert dome.GetTextureFormatAttr().Get() == UsdLux.Tokens.latlong
    assert dome.GetTextureFileAttr().GetColorSpace() == "lin_rec709_scene"
    rot = dome.GetPrim().GetAttribute("xformOp:rotateY").Get()
    assert rot == pytest.approx(record["rotation_deg"], abs=1e-4)
    for prim in stage.GetPrimAtPath("/World/Lights").GetChildren():
        light = json.loads(prim.GetCustomDataByKey("datagen:light"))
        if light["type"] == "area":  # radiance, unnormalized, as the renderer's emitter
            lux = UsdLux.RectLight(prim)
            got = np.array(lux.GetColorAttr().Get()) * lux.GetIntensityAttr().Get()
            assert not lux.GetNormalizeAttr().Get()
            assert np.allclose(got, light["radiance_rgb"], rtol=1e-5)


def test_looks_bound_per_subset_and_unrendered_parts_are_holes(first_sample, face_model):
    """One material per look subset (family materialBind, a partition), bound on the subset;
    faces of every part the render did not show are holeIndices; face ids are the topology's
    (so triangle_id in the EXR and the validator's re-cast still index the same faces)."""
    usd_path, layers, _, manifest = first_sample
    stage = Usd.Stage.Open(str(usd_path))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    topo = face_model.topology
    faces = np.asarray(head.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert np.array_equal(faces, topo.triangles)
    looks = UsdGeom.Subset.GetGeomSubsets(head, UsdGeom.Tokens.face, "materialBind")
    assert UsdGeom.Subset.GetFamilyType(head, "materialBind") == UsdGeom.Tokens.partition
    ok, why = UsdGeom.Subset.ValidateFamily(head, UsdGeom.Tokens.face, "materialBind")
    assert ok, why
    owner = np.full(len(faces), "", dtype=object)
    for sub in looks:
        mat, rel = UsdShade.MaterialBindingAPI(sub.GetPrim()).ComputeBoundMaterial()
        assert mat, f"{sub.GetPath()} has no bound material"
        look = sub.GetPrim().GetName().removeprefix("look_")
        assert mat.GetPrim().GetName() == look
        owner[np.asarray(sub.GetIndicesAttr().Get())] = look
    expected = usd.triangle_looks(topo)
    for look, idx in expected.items():
        assert set(owner[idx]) == {look}
    for part in ("face", "head_neck", "eye_socket"):
        assert set(owner[topo.tri_part == PART_ID[part]]) == {"skin"}
    assert set(owner[topo.tri_part == PART_ID["teeth"]]) == {"teeth"}
    # Rendered parts in the EXR are never holes; everything else is.
    rendered = manifest["render"]["parts"]
    holes = np.asarray(head.GetHoleIndicesAttr().Get())
    expect = np.nonzero(~np.isin(topo.tri_part, [PART_ID[p] for p in rendered]))[0]
    assert np.array_equal(np.sort(holes), expect)
    assert set(REALTIME_SHELLS) <= set(PART_NAMES) - set(rendered)
    seen = np.unique(layers["triangle_id"][layers["triangle_id"] >= 0])
    assert not np.isin(seen, holes).any()
    # Looks the renderer never shades are transparent (for importers that ignore holes).
    for shell in REALTIME_SHELLS:
        mat = UsdShade.Material(stage.GetPrimAtPath(f"/World/Looks/{shell}"))
        assert _surface_inputs(mat)["opacity"].Get() == 0.0
    teeth = _surface_inputs(UsdShade.Material(stage.GetPrimAtPath("/World/Looks/teeth")))
    from datagen.render.materials import PART_MATERIALS

    assert np.allclose(teeth["diffuseColor"].Get(), PART_MATERIALS["teeth"]["base_color"])
    f0 = ((teeth["ior"].Get() - 1) / (teeth["ior"].Get() + 1)) ** 2
    assert f0 == pytest.approx(0.08 * PART_MATERIALS["teeth"]["specular"], rel=1e-4)


def test_sample_stages_validate_clean_with_warnings(tiny_root):
    layout = DatasetLayout(tiny_root)
    paths = [layout.topology, layout.rig, *sorted(tiny_root.glob("shards/*/*.usdc")),
             *sorted(tiny_root.glob("identities/*/neutral.usdc"))]
    assert len(paths) >= 4
    for p in paths:
        assert usd.validate_usd(p, include_warnings=True) == [], p


def test_eyeball_colours_are_the_renderers(first_sample, face_model):
    """primvars:eyeColor holds the renderer's per-vertex eyeball colours for this identity's
    iris (recomputed from the topology's eye angles), and the eyeball look reads it."""
    from datagen.render.materials import eyeball_colours
    from datagen.sampling import IRIS_PALETTE

    usd_path, _, rec, _ = first_sample
    stage = Usd.Stage.Open(str(usd_path))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    pv = UsdGeom.PrimvarsAPI(head).GetPrimvar("eyeColor")
    assert pv.GetInterpolation() == UsdGeom.Tokens.vertex
    colours = np.asarray(pv.ComputeFlattened(), np.float64)
    angle = face_model.topology.eye_angle_deg
    eye = np.isfinite(angle)
    iris = IRIS_PALETTE[rec["params"]["iris"]["name"]]
    np.testing.assert_allclose(colours[eye], eyeball_colours(angle[eye], iris), atol=1e-6)
    for side in ("Left", "Right"):
        mat = UsdShade.Material(stage.GetPrimAtPath(f"/World/Looks/M_Iris{side}"))
        reader = _upstream(_surface_inputs(mat)["diffuseColor"])
        assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float3"
        assert reader.GetInput("varname").Get() == "eyeColor"
