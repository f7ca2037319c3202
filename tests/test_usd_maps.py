"""The sample's USD carries the two maps the renderer used beyond the identity's own: the
eyeball textures (eyes.textured: the identity's iris stretched to the sample's pupil) and the
wrinkled skin normal map (appearance.wrinkles). Read the stage back with pxr, follow each
look's UsdUVTexture asset path, decode the file and compare it with the map the Mitsuba scene
held for that sample (its parameters read back after a real render); nothing is written when
the features are off or no crease is active; 1 and 2 workers write the same bytes; `datagen
validate` checks the files the looks read."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import Usd, UsdGeom, UsdShade  # noqa: E402

from datagen.io import exr, usd  # noqa: E402
from datagen.io.shards import DatasetLayout  # noqa: E402

EYE_PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right"]
# 3 samples of 2 identities, every expression a preset: seed 7 gives sample 0 "surprise"
# (brows up: forehead creases) and samples 1-2 "neutral" (no crease driver active).
MAPS = {"job": {"samples": 3, "seed": 7}, "render": {"parts": EYE_PARTS},
        "eyes": {"texture_resolution": 128}, "appearance": {"wrinkles": {"enabled": True}},
        "expression": {"presets": ["neutral", "surprise"], "preset_probability": 1.0}}


@pytest.fixture(scope="module")
def maps_job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest(MAPS)
    root = tmp_path_factory.mktemp("usd_maps") / "dataset"
    run_job(m, root, workers=1)
    return m, root


def _records(root) -> list[tuple]:
    layout = DatasetLayout(root)
    out = []
    for shard in layout.committed_shards():
        sdir = layout.shard_dir(shard)
        out += [(sdir, r) for r in json.loads((sdir / "index.json").read_text())["samples"]]
    return sorted(out, key=lambda x: x[1]["index"])


def _texture_of(stage, material_path: str, surface_input: str):
    """(UsdUVTexture shader, its st primvar reader) feeding a look's surface input."""
    mat = UsdShade.Material(stage.GetPrimAtPath(material_path))
    surf = mat.ComputeSurfaceSource()[0]
    src = surf.GetInput(surface_input).GetConnectedSources()[0][0]
    tex = UsdShade.Shader(src.source.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    st_src = tex.GetInput("st").GetConnectedSources()[0][0]
    return tex, UsdShade.Shader(st_src.source.GetPrim())


def _asset(usd_path, shader) -> "Path":
    found = {s: p for s, _, p in usd.look_texture_assets(usd_path)}
    return found[str(shader.GetPath())]


@pytest.fixture(scope="module")
def rendered_maps(maps_job):
    """The Mitsuba scene's eyeball textures and skin normal map after rendering sample 0 (its
    own parameters read back: what the renderer shaded with)."""
    import tempfile

    from datagen.pipeline import Worker
    from datagen.render.contributors.eyes import SIDE
    from datagen.sampling import plan_sample

    m, _ = maps_job
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, 0)
    w.render(spec, complete=False)
    params = w.renderer.params
    cs = {c.name: c for c in w.render_stage.contributors}
    eyes = {SIDE[g.material]: np.array(params[f"{g.key}.bsdf.base_color.data"], np.float32)
            for g in cs["eyes"]._eyeballs()}
    normal = np.array(params[f"{cs['head'].prefix}.normalmap.data"], np.float32)
    ident = w.geometry.identity(spec)
    return {"eyes": eyes, "normal": normal, "identity": ident, "spec": spec}


def test_eyeball_looks_read_the_rendered_eyeball_texture_through_st(maps_job, rendered_maps, face_model):
    from datagen.eyes import IRIS_RADIUS_CM, eye_axes

    m, root = maps_job
    sdir, rec = _records(root)[0]
    usd_path = sdir / rec["files"]["usd"]["path"]
    stage = Usd.Stage.Open(str(usd_path))
    # The renderer's colours, not the untextured per-vertex ones, are what the looks carry.
    assert not UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Head")).GetPrimvar("eyeColor")
    topo = face_model.topology
    for side, mat in (("left", "M_IrisLeft"), ("right", "M_IrisRight")):
        tex, reader = _texture_of(stage, f"/World/Looks/{mat}", "diffuseColor")
        assert reader.GetInput("varname").Get() == "st"
        path = _asset(usd_path, tex)
        assert path.name == rec["files"][f"eye_{side}"]["path"] and path.is_file()
        img = exr.read_texture(path)
        want = rendered_maps["eyes"][side]
        assert img.shape == want.shape == (128, 128, 3)
        # Texel for texel the renderer's texture (stored in half floats).
        np.testing.assert_array_equal(img, want.astype(np.float16).astype(np.float32))
        # The eyeball's st maps the texture as the renderer does: at its front vertices inside the
        # sample's pupil the USD lookup is the painted pupil, beyond the limbus the sclera (a
        # flipped v or a shifted tile would not be).
        tri = np.nonzero(topo.tri_material == topo.material_names.index(mat))[0]
        st = topo.uvs[topo.tri_uvs[tri].ravel()].astype(np.float64)
        _, centre, axis = eye_axes(face_model.neutral, topo, mat)
        d = face_model.neutral[topo.triangles[tri].ravel()].astype(np.float64) - centre
        ax = d @ axis
        rho = np.linalg.norm(d - ax[:, None] * axis, axis=1)
        H, W = img.shape[:2]
        texel = img[np.clip(((1 - st[:, 1]) * H).astype(int), 0, H - 1), np.clip((st[:, 0] * W).astype(int), 0, W - 1)]
        lum = texel.astype(np.float64).mean(axis=1)
        r_p = 0.05 * rendered_maps["spec"].pupil_mm
        pupil, sclera = (ax > 0) & (rho < r_p - 0.02), (ax > 0) & (rho > IRIS_RADIUS_CM + 0.1)
        assert pupil.sum() > 5 and sclera.sum() > 50
        assert np.median(lum[pupil]) < 0.03, np.median(lum[pupil])
        assert np.median(lum[sclera]) > 0.3, np.median(lum[sclera])
    # And it is this sample's: another pupil gives another texture.
    look, spec = rendered_maps["identity"].eyes, rendered_maps["spec"]
    assert not np.array_equal(look.texture("left", spec.pupil_mm + 1.0), rendered_maps["eyes"]["left"])


def test_wrinkled_sample_reads_its_own_normal_map_and_idle_ones_the_identitys(maps_job, rendered_maps):
    m, root = maps_job
    recs = _records(root)
    assert recs[0][1]["params"]["expression_preset"] == "surprise" and recs[0][1]["wrinkles"]["activations"]
    sdir, rec = recs[0]
    usd_path = sdir / rec["files"]["usd"]["path"]
    stage = Usd.Stage.Open(str(usd_path))
    tex, _ = _texture_of(stage, "/World/Looks/skin", "normal")
    assert tuple(tex.GetInput("scale").Get()) == (2, 2, 2, 1) and tuple(tex.GetInput("bias").Get()) == (-1, -1, -1, 0)
    path = _asset(usd_path, tex)
    assert path.parent == sdir and path.name == rec["files"]["normal"]["path"]
    img = exr.read_texture(path)
    used = rendered_maps["normal"]  # the [0, 1]-encoded map the scene shaded with (float32)
    # Stored in half floats, encoded from the unit vectors in float64 as the identity's map is:
    # equal to the scene's map rounded to half, but for a double rounding of at most one half ulp.
    half = used.astype(np.float16).astype(np.float32)
    assert np.abs(img - used).max() <= 2.0 ** -11 and np.mean(img != half) < 1e-3
    ident_dir = root / rec["identity_assets"]
    neutral = exr.read_texture(ident_dir / "normal_encoded.exr")
    diff = np.any(img != neutral, axis=-1)
    assert diff.sum() > 100  # the creases are in it
    # ... and only where the active creases reach (the forehead templates), nowhere else.
    w = rendered_maps["identity"].wrinkles
    from datagen.wrinkles import WRINKLE_KINDS

    act = w.activations(rendered_maps["spec"].expression)
    assert {k for k, a in zip(WRINKLE_KINDS, act) if a > 0} == {"forehead_l", "forehead_r"}
    reach = np.zeros(diff.shape, bool)
    r0, r1, c0, c1 = w.window
    reach[r0:r1, c0:c1] = w.reach[act > 0].any(0)
    assert not (diff & ~reach).any()
    for sdir, rec in recs[1:]:  # no driver active: the identity's map, no file of its own
        assert rec["params"]["expression_preset"] == "neutral" and not rec["wrinkles"]["activations"]
        assert "normal" not in rec["files"] and not list(sdir.glob(f"{rec['files']['usd']['path'][:-5]}_normal*"))
        stage = Usd.Stage.Open(str(sdir / rec["files"]["usd"]["path"]))
        tex, _ = _texture_of(stage, "/World/Looks/skin", "normal")
        p = _asset(sdir / rec["files"]["usd"]["path"], tex)
        assert p.resolve() == (root / rec["identity_assets"] / "normal_encoded.exr").resolve()


def test_validate_checks_the_textures_the_looks_read(maps_job, tmp_path):
    from datagen.validate import SampleReport, _check_look_textures, validate_dataset

    _, root = maps_job
    rep = validate_dataset(root)
    assert rep.ok, [s.errors for s in rep.samples if s.errors]
    assert all(s.checks["look_textures"] == 6 for s in rep.samples)  # 4 skin maps + 2 eyeballs
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    sdir, rec = _records(copy)[0]
    usd_path = sdir / rec["files"]["usd"]["path"]
    (sdir / rec["files"]["eye_left"]["path"]).unlink()
    p = sdir / rec["files"]["normal"]["path"]
    p.write_bytes(p.read_bytes()[:200])
    sr = SampleReport(shard=0, index=0)
    _check_look_textures(sr, usd_path)
    assert any("M_IrisLeft" in e and "missing" in e for e in sr.errors), sr.errors
    assert any("/skin/" in e and "does not decode" in e for e in sr.errors), sr.errors
    assert len(sr.errors) == 2, sr.errors


def test_two_workers_write_the_same_map_bytes(maps_job, tmp_path):
    from datagen.executors.local import run_job

    m, root = maps_job
    run_job(m, tmp_path / "two", workers=2)
    one, two = _records(root), _records(tmp_path / "two")
    extra = 0
    for (_, a), (_, b) in zip(one, two):
        assert a["files"].keys() == b["files"].keys()
        for key in a["files"]:
            assert a["files"][key]["sha256"] == b["files"][key]["sha256"], (a["index"], key)
        extra += sum(k in a["files"] for k in ("eye_left", "eye_right", "normal"))
    assert extra == 7  # two eyes a sample, one wrinkled map


def test_off_writes_no_maps_and_keeps_the_vertex_eye_colours(make_manifest, tmp_path, face_model):
    from datagen.executors.local import run_job
    from datagen.render.materials import eyeball_colours
    from datagen.sampling import IRIS_PALETTE

    m = make_manifest({"job": {"samples": 1, "seed": 7}, "identity": {"count": 1}, "render": {"parts": EYE_PARTS},
                       "eyes": {"textured": False}, "appearance": {"wrinkles": {"enabled": False}},
                       "expression": {"presets": ["surprise"], "preset_probability": 1.0}})
    run_job(m, tmp_path / "off", workers=1)
    (sdir, rec), = _records(tmp_path / "off")
    assert set(rec["files"]) == {"exr", "usd", "env"}
    assert sorted(p.name for p in sdir.iterdir() if p.suffix == ".exr") == ["000000000000.exr", "000000000000_env.exr"]
    stage = Usd.Stage.Open(str(sdir / rec["files"]["usd"]["path"]))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Head")).GetPrimvar("eyeColor")
    angle = face_model.topology.eye_angle_deg
    eye = np.isfinite(angle)
    np.testing.assert_allclose(np.asarray(pv.ComputeFlattened(), np.float64)[eye],
                               eyeball_colours(angle[eye], IRIS_PALETTE[rec["params"]["iris"]["name"]]), atol=1e-6)
    tex, _ = _texture_of(stage, "/World/Looks/skin", "normal")
    assert _asset(sdir / rec["files"]["usd"]["path"], tex).name == "normal_encoded.exr"
