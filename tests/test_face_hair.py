"""Face-bound strands (datagen.groom.facial, render/contributors/face_hair.py): eyelashes that
follow the blink blendshapes, strand brows, moustache/beard; real face model, real Mitsuba
renders, real EXR/USD files."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

# Small scalp (cheap), every face-bound part on, a beard for every identity.
FACE_HAIR = {"enabled": True, "strands": [300, 400], "guides": 16, "points_per_strand": 8, "radius_cm": [0.02, 0.03],
             "lashes": {"enabled": True, "radius_cm": [0.01, 0.012]},
             "brows": {"enabled": True, "strands": [200, 250], "radius_cm": [0.012, 0.015]},
             "facial": {"enabled": True, "style_probabilities": {"beard": 1.0}, "strands": [800, 1000],
                        "radius_cm": [0.015, 0.02]}}
PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue", "eyelashes"]
# A close frontal camera: the eyes, brows and beard cover many pixels at 96 px.
CLOSE = {"resolution": [96, 96], "fov_deg": [9.0, 9.0], "distance_cm": [75.0, 75.0], "yaw_deg": [0.0, 0.0],
         "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}


def _with_expression(spec, model, **weights):
    e = np.zeros(model.n_expression, np.float32)
    for name, v in weights.items():
        e[model.expression_names.index(name)] = v
    return dataclasses.replace(spec, expression=e)


@pytest.fixture(scope="module")
def worker(make_manifest):
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 2}, "identity": {"count": 1}, "hair": FACE_HAIR, "camera": CLOSE,
                       "head_pose": POSE, "render": {"parts": PARTS, "spp": 4,
                                                    "passes": ["beauty", "segmentation", "skin_mask", "triangle_id",
                                                               "depth", "albedo", "part_masks"]}})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    return w


def test_lash_roots_sit_on_the_lid_margin_and_close_with_a_blink(worker, face_model):
    """Every lash root is a blend of two face-part vertices of the lid margin (where ICT's lash
    card roots lie), on the posed mesh of every sample: closing the eyes moves the upper roots
    down with the lid, by the lid's own motion, and the tips with them."""
    w = worker
    spec = plan_sample(w.m, 0)
    ident = w.geometry.identity(spec)
    lashes = ident.groom.face["lashes"]
    topo = face_model.topology
    face_verts = np.unique(topo.triangles[topo.tri_part == PART_ID["face"]])
    root_ids = lashes.idx[:, 0, :2]
    assert np.isin(root_ids, face_verts).all()
    assert np.allclose(lashes.w[:, 0, :2].sum(axis=1), 1.0) and np.all(lashes.w[:, 0, 2:] == 0)
    assert np.all(lashes.offset[:, 0] == 0)  # no jitter at the root
    upper_cards = {int(v) for sign, upper, grid, margin in w.geometry._face_rig.cards if upper for v in margin}
    upper = np.isin(root_ids, list(upper_cards)).all(axis=1)
    assert 2 * w.m.hair.lashes.upper[0] <= upper.sum() <= 2 * w.m.hair.lashes.upper[1]

    open_ = w.geometry.pose(_with_expression(spec, face_model), ident)
    shut = w.geometry.pose(_with_expression(spec, face_model, eyeBlink_L=1.0, eyeBlink_R=1.0), ident)
    for head in (open_, shut):
        p = lashes.posed(head.points_world)
        want = (lashes.w[:, 0, :1] * head.points_world[root_ids[:, 0]]
                + lashes.w[:, 0, 1:2] * head.points_world[root_ids[:, 1]])
        assert np.allclose(p[:, 0], want, atol=1e-5)
    p0, p1 = lashes.posed(open_.points_world), lashes.posed(shut.points_world)
    drop = p0[upper, 0, 1] - p1[upper, 0, 1]
    assert drop.min() > 0.2  # cm: the upper lid comes down over the eye
    assert np.median(p0[upper, -1, 1] - p1[upper, -1, 1]) > 0.3  # the tips follow the card

    # In the scene: the Mitsuba control points are the posed strands of the sample.
    rs_stage = w.render_stage
    c = next(c for c in rs_stage.contributors if c.name == "face_hair")
    rs_stage.load(spec, ident, shut)
    cp = np.array(w.renderer.params["lashes.control_points"]).reshape(c.slots["lashes"][0], -1, 4)
    assert np.array_equal(cp[: lashes.n_strands, :, :3], p1)
    assert np.all(cp[lashes.n_strands:, :, 1] < -1e4)  # unused slots parked


def test_lash_card_is_gone_and_strand_parts_are_in_the_ground_truth(worker):
    """With strand lashes, no pixel is ICT's eyelash card (nor is it in the scene); brows, lashes
    and beard each label pixels, have no triangle, match their visible masks and lie inside
    their amodal masks."""
    w = worker
    assert "eyelashes" not in w.m.rendered_parts and "eyelashes" in w.m.render.parts
    keys = {s.id() for s in w.renderer.scene.shapes()}
    assert not any(k.startswith("eyelashes") for k in keys)
    assert {"brows", "lashes", "beard"} <= keys
    rs = w.render(plan_sample(w.m, 0), complete=False)
    p = rs.passes
    seg = p["segmentation"]
    assert not np.any(seg == PART_ID["eyelashes"])
    for part, pid in (("brows", 65), ("lashes", 66), ("beard", 67)):
        on = seg == pid
        assert on.sum() >= 5, part
        assert np.all(p["triangle_id"][on] == -1) and np.all(p["skin_mask"][on] == 0)
        assert np.array_equal(p["visible"][part] > 0.5, on)
        assert np.all(p["amodal"][part][on] > 0.5)
        assert w.registry.part_id(part) == pid
    assert "eyelashes" not in p["visible"]
    # Skin under the beard: amodal face where the beard is what the camera sees.
    assert np.any((p["amodal"]["face"] > 0.5) & (seg == 67))


def test_strand_brows_fade_the_painted_brows_and_stubble_is_albedo(make_manifest, face_model):
    """The painted brows keep a faint tint (BROW_TINT of their darkness) under strand brows; the
    beard shadow follows the facial-hair style."""
    from datagen.groom.facial import BROW_TINT
    from datagen.stages.geometry import GeometryStage

    base = {"job": {"samples": 1}, "identity": {"count": 1}, "appearance": {"texture_resolution": 128}}
    off = make_manifest({**base, "hair": {"enabled": True, "strands": [50, 60], "guides": 8}})
    on = make_manifest({**base, "hair": {"enabled": True, "strands": [50, 60], "guides": 8,
                                         "brows": {"enabled": True},
                                         "facial": {"enabled": True, "style_probabilities": {"stubble": 1.0}}}})
    spec = plan_sample(off, 0)
    a = GeometryStage(off, face_model).appearance(spec, {"facial_style": "none", "beard_shadow": 0.0})
    g_on = GeometryStage(on, face_model)
    facial = g_on.facial_params(spec)
    b = g_on.appearance(spec, facial)
    assert facial["facial_style"] == "stubble" and 0.7 <= b.beard_density <= 1.0
    assert b.brow_darkness == pytest.approx(a.brow_darkness * BROW_TINT)
    assert a.beard_density == spec.appearance["beard_density"]


def test_facial_hair_manifest_bounds(make_manifest):
    with pytest.raises(ManifestError, match=r"hair\.facial\.style_probabilities\.goatee"):
        make_manifest({"hair": {"enabled": True, "facial": {"style_probabilities": {"goatee": 1.0}}}})
    with pytest.raises(ManifestError, match=r"hair\.facial\.style_probabilities"):
        make_manifest({"hair": {"enabled": True, "facial": {"style_probabilities": {"beard": 0.5}}}})
    with pytest.raises(ManifestError, match=r"hair\.lashes\.upper"):
        make_manifest({"hair": {"enabled": True, "lashes": {"upper": [-1, 10]}}})
    with pytest.raises(ManifestError, match=r"hair\.brows\.radius_cm"):
        make_manifest({"hair": {"enabled": True, "brows": {"radius_cm": [0.0, 0.01]}}})


# ------------------------------------------------------------------------------------ jobs
@pytest.fixture(scope="module")
def face_hair_job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest({"hair": FACE_HAIR, "camera": {"resolution": [64, 64]}, "expression": {"presets": ["blink"]},
                       "render": {"parts": PARTS, "passes": ["beauty", "alpha", "skin_mask", "segmentation", "depth",
                                                             "triangle_id", "barycentric", "part_masks"]}})
    root = tmp_path_factory.mktemp("face_hair") / "d1"
    run_job(m, root, workers=1)
    return m, root


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def test_face_hair_job_is_the_same_bytes_with_two_workers(face_hair_job, tmp_path):
    from datagen.executors.local import run_job

    m, root = face_hair_job
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)


def test_face_hair_job_validates_and_writes_the_strands_per_sample(face_hair_job, face_model):
    """The validator stays green (strand pixels left out of the skin re-cast); every sample's USD
    holds its lashes, brows and beard in world space, equal to the strands rebuilt from the USD's
    own posed points; the lash card is a hole in the USD mesh."""
    import json

    from pxr import Usd, UsdGeom

    from datagen.io import usd as usd_io
    from datagen.validate import validate_dataset

    m, root = face_hair_job
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["lashes"] == 66 and "eyelashes" not in header["legend"]["rendered_parts"]
    assert header["legend"]["hair"]["strand_parts"] == ["hair", "brows", "lashes", "beard"]
    usd = next(root.glob("shards/*/000000000000.usdc"))
    stage = Usd.Stage.Open(str(usd))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Head"))
    points = np.asarray(head.GetPointsAttr().Get(), np.float32)
    holes = set(np.asarray(head.GetHoleIndicesAttr().Get()).tolist())
    sub = {s.GetPrim().GetName(): s for s in UsdGeom.Subset.GetGeomSubsets(head, UsdGeom.Tokens.face, "part")}
    lash_faces = set(np.asarray(sub["eyelashes"].GetIndicesAttr().Get()).tolist())
    assert lash_faces and lash_faces <= holes
    from datagen.sampling import plan_sample as plan
    from datagen.stages.geometry import GeometryStage

    ident = GeometryStage(m, face_model).identity(plan(m, 0))
    for part, prim in (("lashes", "/World/FaceHair/Lashes/Strands"), ("brows", "/World/FaceHair/Brows/Strands"),
                       ("beard", "/World/FaceHair/Beard/Strands")):
        got = usd_io.read_face_strands(usd, prim)
        assert got is not None and len(got) == ident.groom.face[part].n_strands > 0
        assert np.allclose(got, ident.groom.face[part].posed(points), atol=1e-4)
