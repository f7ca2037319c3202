"""Scalp hair in the scene (render/contributors/hair.py) and the ground truth with hair: real grooms,
real Mitsuba renders, real files."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from datagen.facemodel import pose_points
from datagen.sampling import plan_sample

# Small enough for 64x64 renders on a shared machine, dense enough that hair covers pixels.
HAIR = {"enabled": True, "strands": [1500, 2500], "guides": 64, "points_per_strand": 10, "radius_cm": [0.02, 0.03]}


# ------------------------------------------------------------------------------------ scene
@pytest.fixture(scope="module")
def hair_worker(make_manifest):
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 4}, "identity": {"count": 2}, "hair": HAIR,
                       "render": {"passes": ["beauty", "skin_mask", "segmentation", "depth", "triangle_id",
                                             "barycentric", "uv", "albedo", "normal", "part_masks"]}})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    return w


def test_hair_part_is_registered_above_the_face_model_ids(hair_worker):
    assert hair_worker.registry.part_id("hair") == 64
    assert hair_worker.registry.owner_of_part("hair") == "hair"


def test_strands_follow_the_head_pose_exactly(hair_worker):
    """The control points in the Mitsuba scene are R p + t of the groom's model-space points
    (bit for bit, as the head mesh is posed), for two samples with different poses."""
    w = hair_worker
    hair = next(c for c in w.render_stage.contributors if c.name == "hair")
    for i in (0, 1):
        spec = plan_sample(w.m, i)
        ident = w.geometry.identity(spec)
        w.render_stage.load(spec, ident, w.geometry.pose(spec, ident))
        cp = np.array(w.renderer.params["hair.control_points"]).reshape(hair.slots, hair.k, 4)
        g = ident.groom
        want = pose_points(g.points.reshape(-1, 3), spec.head_rotation, spec.head_translation).reshape(g.points.shape)
        assert np.array_equal(cp[: g.n_strands, :, :3], want)
        assert np.array_equal(cp[: g.n_strands, :, 3], g.radius)
        assert np.all(cp[g.n_strands:, :, 1] < -1e4)  # unused slots parked far below


def test_identity_change_reuses_the_scene(hair_worker):
    w = hair_worker
    specs = [plan_sample(w.m, i) for i in range(4)]
    assert len({s.identity_index for s in specs}) == 2
    builds = w.renderer.stats.scene_builds
    for s in specs:
        ident = w.geometry.identity(s)
        w.render_stage.load(s, ident, w.geometry.pose(s, ident))
    assert w.renderer.stats.scene_builds == builds == 1


def test_hair_ground_truth(hair_worker):
    """Hair pixels: the hair id in segmentation and visible.hair, inside amodal.hair; no triangle
    (-1), barycentrics and uv 0, not in the skin mask; a real surface (depth > 0) of the fibre
    colour. Everything else is what the face-model casts give."""
    w = hair_worker
    rs = w.render(plan_sample(w.m, 0), complete=False)
    p = rs.passes
    hair = p["segmentation"] == 64
    assert hair.sum() > 50
    assert np.all(p["triangle_id"][hair] == -1)
    assert np.all(p["skin_mask"][hair] == 0) and np.all(p["uv"][hair] == 0) and np.all(p["barycentric"][hair] == 0)
    assert np.all(p["depth"][hair] > 0)
    hc = next(c for c in w.render_stage.contributors if c.name == "hair")
    assert np.allclose(p["albedo"][hair], hc.albedo)
    assert np.array_equal(p["visible"]["hair"] > 0.5, hair)
    assert np.all(p["amodal"]["hair"][hair] > 0.5)
    # Skin behind the hair: amodal face/head_neck under hair pixels.
    assert np.any((p["amodal"]["head_neck"] > 0.5) & hair)
    # No other pixel lost its triangle: every non-hair surface pixel has one.
    assert np.all((p["triangle_id"] >= 0) == ((p["depth"] > 0) & ~hair))


def test_hair_pixels_are_left_out_of_the_subsurface_pass(hair_worker, make_manifest):
    """Beauty with and without subsurface differs on skin only, never on hair pixels."""
    import dataclasses

    w = hair_worker
    spec = plan_sample(w.m, 0)
    on = w.render(spec, complete=False).passes
    stage = w.render_stage
    stage.m = dataclasses.replace(w.m, render=dataclasses.replace(w.m.render, subsurface=False))
    try:
        off = w.render(spec, complete=False).passes
    finally:
        stage.m = w.m
    hair = on["segmentation"] == 64
    skin = np.isin(on["segmentation"], [1, 2])
    assert np.array_equal(on["beauty"][hair], off["beauty"][hair])
    assert not np.array_equal(on["beauty"][skin], off["beauty"][skin])


# ------------------------------------------------------------------------------------ jobs
@pytest.fixture(scope="module")
def hair_job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest({"hair": HAIR, "render": {"passes": ["beauty", "alpha", "skin_mask", "segmentation", "depth",
                                                           "triangle_id", "barycentric", "part_masks",
                                                           "hair_orientation"]}})
    root = tmp_path_factory.mktemp("hair") / "d1"
    run_job(m, root, workers=1)
    return m, root


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def test_hair_job_is_the_same_bytes_with_two_workers(hair_job, tmp_path):
    from datagen.executors.local import run_job

    m, root = hair_job
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)


def test_hair_job_validates_and_reports_hair_pixels(hair_job):
    from datagen.io.exr import read_exr
    from datagen.validate import validate_dataset

    m, root = hair_job
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["hair"] == 64 and "hair" in header["legend"]
    assert "visible.hair" in header["legend"]["part_mask_layers"]["visible"]["channels"]
    ident = json.loads(next(root.glob("identities/*/identity.json")).read_text())
    assert ident["hair"]["strands"] > 0
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    # Hair pixels are re-derived from the USD's curves (no pixel left out of the re-cast).
    assert all("skin_mask_hair_pixels_not_rederived" not in s.checks for s in rep.samples)
    assert all(s.checks["segmentation_rederived_mismatch_fraction"] <= 0.002 for s in rep.samples)
    assert any("labelled_shape_depth_max_err_cm" in s.checks for s in rep.samples)
    exr = next(root.glob("shards/*/000000000000.exr"))
    layers, _ = read_exr(exr)
    assert np.array_equal(layers["visible"]["hair"] > 0.5, layers["segmentation"] == 64)
    assert np.any(layers["segmentation"] == 64)


def test_validator_catches_a_skin_mask_on_hair_and_off_hair(hair_job, tmp_path):
    """The mask is re-derived with the strands as occluders: a mask that keeps a hair pixel fails,
    and so does one that drops kept skin away from the hair; a segmentation that calls hair
    pixels background fails against the labels re-cast from the USD's curves."""
    import shutil

    from datagen.io.exr import read_exr, write_exr
    from datagen.io.shards import sha256_file
    from datagen.validate import validate_dataset

    m, root = hair_job
    for case in ("on_hair", "off_hair", "seg_off_hair"):
        d = tmp_path / case
        shutil.copytree(root, d)
        sdir = d / "shards" / "000000000000"
        index = json.loads((sdir / "index.json").read_text())
        exr = sdir / index["samples"][0]["files"]["exr"]["path"]
        layers, header = read_exr(exr)
        seg, mask = layers["segmentation"], layers["skin_mask"].copy()
        if case == "on_hair":
            mask[seg == 64] = 1.0
        elif case == "seg_off_hair":
            layers["segmentation"] = np.where(seg == 64, 0, seg).astype(seg.dtype)
            if "visible" in layers:  # consistent with the new labels: only the re-cast can object
                layers["visible"]["hair"] = np.zeros_like(layers["visible"]["hair"])
        else:
            rows, cols = np.nonzero((mask > 0.5) & (seg != 64))
            mask[rows[: len(rows) // 3], cols[: len(rows) // 3]] = 0.0
        layers["skin_mask"] = mask
        assert np.any(seg == 64)
        write_exr(exr, layers, header)
        f = index["samples"][0]["files"]["exr"]
        f["sha256"], f["bytes"] = sha256_file(exr), exr.stat().st_size
        (sdir / "index.json").write_text(json.dumps(index))
        rep = validate_dataset(d)
        errs = " ".join(e for s in rep.samples for e in s.errors)
        assert not rep.ok
        want = "re-cast from the USD" if case == "seg_off_hair" else "skin mask differs"
        assert want in errs, errs


def test_the_groom_is_in_the_usd_once_per_identity_and_follows_the_head(hair_job):
    """identities/<id>/groom.usdc holds the strands as B-spline BasisCurves (widths = 2 × radius);
    each sample's /World/Hair references it under the head's transform, so a USD consumer sees
    the strands exactly where the renderer traced them, and no sample copies the strands."""
    from pxr import Usd, UsdGeom

    from datagen.io.usd import read_groom_world_points, validate_usd
    from datagen.render.contributors.hair import HairContributor
    from datagen.sampling import plan_sample

    m, root = hair_job
    hair = HairContributor(m.hair)
    seen = set()
    for idx in sorted(root.glob("shards/*/index.json")):
        for rec in json.loads(idx.read_text())["samples"]:
            if rec["status"] != "ok":
                continue
            spec = plan_sample(m, rec["index"])
            ident_dir = root / rec["identity_assets"]
            stage = Usd.Stage.Open(str(ident_dir / "groom.usdc"))
            assert stage.GetPrimAtPath("/Groom/Strands").IsValid(), [str(p.GetPath()) for p in stage.Traverse()]
            groom = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/Strands"))
            assert groom.GetBasisAttr().Get() == "bspline" and groom.GetTypeAttr().Get() == "cubic"
            info = json.loads((ident_dir / "identity.json").read_text())["hair"]
            n, k = len(groom.GetCurveVertexCountsAttr().Get()), info["points_per_strand"]
            model = np.asarray(groom.GetPointsAttr().Get(), np.float32).reshape(n, k, 3)
            widths = np.asarray(groom.GetWidthsAttr().Get(), np.float32).reshape(n, k)
            # The renderer's control points for this sample, from the same groom record.
            hair._model[:n, :, :3], hair._model[:n, :, 3], hair._n = model, widths / 2, n
            want = hair.posed(spec)[:n]
            got = read_groom_world_points(root / idx.parent.relative_to(root) / rec["files"]["usd"]["path"])
            assert got.shape == (n, k, 3)
            assert np.abs(got - want[..., :3]).max() < 1e-4  # cm, float32 through a 4x4 transform
            sample_usd = idx.parent / rec["files"]["usd"]["path"]
            from pxr import Sdf

            assert Sdf.Layer.FindOrOpen(str(sample_usd)).GetPrimAtPath("/World/Hair/Strands") is None  # referenced only
            if rec["identity_assets"] not in seen:
                seen.add(rec["identity_assets"])
                assert validate_usd(ident_dir / "groom.usdc") == []
            assert validate_usd(sample_usd) == []
    assert seen
