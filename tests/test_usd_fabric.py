"""The fabrics' prints in the USD: the garment, its trims, the hat and the mask are rendered with
repeating bitmap tiles; each sample's USD look reads the identity's tile (identities/<id>/
<key>_fabric.exr) through the mesh's own texture coordinates with wrap "repeat", so a DCC shows
the print the renderer shows, not a mean colour. Real job, files read back with pxr and OpenEXR."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdShade

from datagen.io.exr import read_texture
from datagen.io.shards import DatasetLayout

PRIMS = {"/World/Body/Garment": "garment", "/World/Body/GarmentYoke": "garment",
         "/World/Body/GarmentBand": "band", "/World/Accessories/Headwear": "headwear",
         "/World/Accessories/FaceMask": "face_mask"}


# The scene parameter holding each prim's bitmap (the renderer's own, read back after a render).
SCENE_BITMAPS = {"/World/Body/Garment": "garment.bsdf.base_color.data",
                 "/World/Body/GarmentYoke": "garment_yoke.bsdf.base_color.data",
                 "/World/Body/GarmentBand": "garment_band.bsdf.base_color.data",
                 "/World/Accessories/Headwear": "headwear.bsdf.brdf_0.base_color.data",
                 "/World/Accessories/FaceMask": "face_mask.bsdf.brdf_0.base_color.data"}


@pytest.fixture(scope="module")
def fabric_job(make_manifest, tmp_path_factory):
    """(dataset root, sample 0's USD, its identity, {prim: the Mitsuba scene's bitmap after
    rendering sample 0 again in a fresh worker})."""
    from datagen.executors.local import run_job
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "shard_size": 1, "seed": 3}, "identity": {"count": 1},
                       "camera": {"resolution": [48, 48]}, "render": {"spp": 1},
                       "body": {"enabled": True},
                       "clothing": {"enabled": True, "kinds": {"sweater": 1.0}, "stripe_probability": 1.0},
                       "accessories": {"enabled": True, "glasses_probability": 0.0, "headwear_probability": 1.0,
                                       "headwear_kinds": ["beanie"], "face_mask_probability": 1.0}})
    root = tmp_path_factory.mktemp("fabric") / "ds"
    run_job(m, root, workers=1)
    sdir = DatasetLayout(root).shard_dir(0)
    rec = json.loads((sdir / "index.json").read_text())["samples"][0]
    w = Worker(m, tmp_path_factory.mktemp("w"))
    spec = plan_sample(m, 0)
    w.render(spec, complete=False)
    params = w.renderer.params
    bitmaps = {prim: np.array(params[key], np.float32) for prim, key in SCENE_BITMAPS.items()}
    return root, sdir / rec["files"]["usd"]["path"], w.geometry.identity(spec), bitmaps


def _diffuse_texture(stage, prim: str) -> UsdShade.Shader:
    mat = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(prim)).ComputeBoundMaterial()[0]
    surf = UsdShade.Shader(stage.GetPrimAtPath(f"{mat.GetPath()}/PreviewSurface"))
    src = surf.GetInput("diffuseColor").GetConnectedSources()[0]
    assert src, f"{prim}: diffuseColor is not read from a texture"
    return UsdShade.Shader(src[0].source.GetPrim())


def test_fabric_looks_read_the_renderers_tiles_at_the_renderers_uvs(fabric_job):
    root, usd_path, ident, bitmaps = fabric_job
    stage = Usd.Stage.Open(str(usd_path))
    uvs = {"/World/Body/Garment": ident.body.garment_uv, "/World/Accessories/Headwear": ident.accessories.headwear.uv,
           **{f"/World/Body/Garment{t.name}": t.uv for t in ident.body.trims}}
    for prim, key in PRIMS.items():
        tex = _diffuse_texture(stage, prim)
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        assert tex.GetInput("wrapS").Get() == tex.GetInput("wrapT").Get() == "repeat"
        f = usd_path.parent / tex.GetInput("file").Get().path
        assert f.resolve() == (root / "identities" / ident_dir(root) / f"{key}_fabric.exr").resolve()
        img = read_texture(f)
        np.testing.assert_array_equal(img, bitmaps[prim])  # what the renderer shaded with
        st = np.asarray(UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(prim)).GetPrimvar("st").Get())
        if prim in uvs:
            np.testing.assert_array_equal(st, np.asarray(uvs[prim], np.float32))
        assert np.ptp(img) > 0.02 * img.mean()  # a weave or print, not a flat colour


def ident_dir(root) -> str:
    (d,) = [p.name for p in (root / "identities").iterdir() if p.is_dir()]
    return d


def test_the_dataset_validates_and_lists_the_tiles(fabric_job):
    from datagen.validate import validate_dataset

    root, _, _, _ = fabric_job
    info = json.loads((root / "identities" / ident_dir(root) / "identity.json").read_text())
    assert set(info["fabric_tiles"]) >= {"garment", "band", "headwear", "face_mask"}
    report = validate_dataset(root)
    assert report.ok, report.summary()


def test_a_missing_tile_fails_validation(fabric_job, tmp_path):
    import shutil

    from datagen.validate import validate_dataset

    root, _, _, _ = fabric_job
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / "identities" / ident_dir(copy) / "garment_fabric.exr").unlink()
    report = validate_dataset(copy)
    assert not report.ok and "garment_fabric.exr" in report.summary()
