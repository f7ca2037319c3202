"""Shoulders, torso and garment (datagen.body, render/contributors/body.py) and eyeglasses
(datagen.accessories, render/contributors/glasses.py): real Mitsuba renders of the ICT head with
its body, real files, the validator."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from datagen.body.torso import neck_loop_ids, surface
from datagen.core import euler_yxz_deg
from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

BODY = {"body": {"enabled": True}, "clothing": {"enabled": True}}
GLASSES = {"accessories": {"enabled": True, "glasses_probability": 1.0}}
# A frontal view far enough back that the shoulders are in frame.
FRONTAL = {"camera": {"resolution": [64, 64], "distance_cm": [120.0, 120.0], "fov_deg": [20.0, 20.0],
                      "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
           "head_pose": {"yaw_deg": [6.0, 14.0], "pitch_deg": [-5.0, 5.0], "roll_deg": [0.0, 0.0],
                         "translation_cm": [0.0, 0.0]},
           "lights": {"area": {"count": [0, 0]}}}
PASSES = ["beauty", "skin_mask", "segmentation", "depth", "triangle_id", "barycentric", "albedo", "normal",
          "part_masks"]
TORSO, GARMENT, FRAME, LENS = 80, 81, 82, 83


# ------------------------------------------------------------------------------------ manifest
@pytest.mark.parametrize("over, field", [
    ({"clothing": {"enabled": True}}, "clothing.enabled"),  # a garment needs the torso
    ({**BODY, "clothing": {"enabled": True, "necklines": {"turtle": 1.0}}}, "clothing.necklines.turtle"),
    ({**BODY, "clothing": {"enabled": True, "necklines": {"crew": 1.5}}}, "clothing.necklines.crew"),
    ({**BODY, "clothing": {"enabled": True, "necklines": {"crew": 0.5}}}, "clothing.necklines"),  # sum != 1
    ({**BODY, "clothing": {"enabled": True, "probability": 1.2}}, "clothing.probability"),
    ({**BODY, "clothing": {"enabled": True, "fabrics": ["denim"]}}, "clothing.fabrics[0]"),
    ({**BODY, "clothing": {"enabled": True, "fabrics": []}}, "clothing.fabrics"),
    ({"body": {"enabled": True, "shoulder_width_cm": [20.0, 40.0]}}, "body.shoulder_width_cm[0]"),
    ({"body": {"enabled": True, "torso_share": -0.1}}, "body.torso_share"),
    ({"accessories": {"enabled": True, "glasses_probability": 1.5}}, "accessories.glasses_probability"),
    ({"accessories": {"enabled": True, "sunglasses_probability": -0.5}}, "accessories.sunglasses_probability"),
    ({"accessories": {"enabled": True, "rim_shapes": ["cat_eye"]}}, "accessories.rim_shapes[0]"),
    ({"accessories": {"enabled": True, "lens_width_cm": [4.0, 9.0]}}, "accessories.lens_width_cm[1]"),
])
def test_bad_body_and_clothing_fields_name_the_field(make_manifest, over, field):
    with pytest.raises(ManifestError) as e:
        make_manifest(over)
    assert e.value.path == field


# ------------------------------------------------------------------------------------ scene
@pytest.fixture(scope="module")
def body_worker(make_manifest):
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({**BODY, **GLASSES, **FRONTAL, "job": {"samples": 4}, "identity": {"count": 2},
                       "render": {"passes": PASSES}})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    return w


def _body(w):
    return next(c for c in w.render_stage.contributors if c.name == "body")


def test_parts_are_registered_with_their_ids(body_worker):
    reg = body_worker.registry
    assert reg.part_id("torso") == TORSO and reg.part_id("garment") == GARMENT
    assert reg.owner_of_part("torso") == reg.owner_of_part("garment") == "body"
    assert reg.part_id("glasses_frame") == FRAME and reg.part_id("glasses_lens") == LENS


def test_torso_starts_exactly_on_the_posed_neck_and_shoulders_turn_less_than_the_head(body_worker):
    """Row 0 of the torso in the scene is the posed head's own loop (bit for bit: no crack); the
    wall far below turns by torso_share of the head's yaw about the neck, not with the head."""
    w = body_worker
    c = _body(w)
    for i in (0, 3):
        spec = plan_sample(w.m, i)
        ident = w.geometry.identity(spec)
        head = w.geometry.pose(spec, ident)
        w.render_stage.load(spec, ident, head)
        pts = np.array(w.renderer.params["torso.vertex_positions"]).reshape(c.n, c.rows, 3)
        assert np.array_equal(pts[:, 0], head.points_world[ident.body.loop])
        # The rotation that takes the model-space wall bottom to the scene's (Kabsch fit).
        model = surface(ident.body.frame, np.array([2.0]))[:, 0]
        a, b = model - model.mean(0), pts[:, -1] - pts[:, -1].mean(0)
        u, _, vt = np.linalg.svd(b.T @ a)
        r_fit = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
        share = w.m.body.torso_share
        want = euler_yxz_deg(*[share * e for e in spec.head_euler_deg])
        assert np.abs(r_fit - want).max() < 1e-4
        head_angle = np.degrees(np.arccos((np.trace(spec.head_rotation) - 1) / 2))
        body_angle = np.degrees(np.arccos(np.clip((np.trace(r_fit) - 1) / 2, -1, 1)))
        assert head_angle > 5.0 and body_angle == pytest.approx(share * head_angle, rel=0.05)


def test_frontal_render_has_no_gap_between_neck_and_body(body_worker):
    """Below the neck's lowest pixel in every column through the neck comes torso or garment,
    never background; torso and garment pixels lie below the neck, carry no triangle, a real
    depth, and their own part masks; the validator's GT layers agree."""
    w = body_worker
    rs = w.render(plan_sample(w.m, 0), complete=False)
    p = rs.passes
    seg = p["segmentation"]
    neck = seg == PART_ID["head_neck"]
    body = np.isin(seg, [TORSO, GARMENT])
    assert (seg == GARMENT).sum() > 100 and body.sum() > 150
    rows = np.nonzero(neck.any(axis=1))[0]
    assert np.nonzero(body.any(axis=1))[0].mean() > rows.mean()
    cols = np.nonzero(neck.any(axis=0))[0]
    mid = cols[len(cols) // 4: 3 * len(cols) // 4]  # the neck's columns (its flanks meet the shoulders)
    checked = 0
    for col in mid:
        low = np.nonzero(neck[:, col])[0].max()
        if low + 1 < seg.shape[0]:
            assert seg[low + 1, col] in (TORSO, GARMENT), (col, low, seg[low + 1, col])
            checked += 1
    assert checked > 5
    assert np.all(p["triangle_id"][body] == -1) and np.all(p["depth"][body] > 0)
    assert np.all(p["skin_mask"][body] == 0)
    assert np.array_equal(p["visible"]["garment"] > 0.5, seg == GARMENT)
    assert np.all(p["amodal"]["torso"][seg == GARMENT] > 0.5) or (p["amodal"]["torso"] > 0.5).sum() > body.sum() * 0.5
    # The garment's albedo is its fabric's (the BSDF's), not a constant.
    g = p["albedo"][seg == GARMENT]
    assert np.all(g >= 0) and np.ptp(g[:, 0]) > 0
    # Outward normals: the body faces the camera (+Z world) where it is seen from the front.
    assert np.median(p["normal"][body][:, 2]) > 0.3
    # The torso is skin: subsurface blurs it with the head (it is in the skin set).
    assert TORSO in _body(w).skin_part_ids


def test_glasses_sit_in_front_of_the_eyes_clear_of_the_face(body_worker):
    """Frontal render: the eye landmarks fall on lens pixels, the rims on frame pixels; the
    eyes behind the lenses are in their amodal masks; no frame or lens vertex comes within the
    clearance of the identity's own face (nothing pokes through)."""
    from scipy.spatial import cKDTree

    w = body_worker
    spec = plan_sample(w.m, 0)
    rs = w.render(spec, complete=False)
    seg = rs.passes["segmentation"]
    assert (seg == FRAME).sum() > 20 and (seg == LENS).sum() > 40
    xy = np.floor(rs.landmarks_2d[36:48]).astype(int)
    on_lens = seg[xy[:, 1], xy[:, 0]] == LENS
    assert on_lens.mean() > 0.8, seg[xy[:, 1], xy[:, 0]]
    assert not rs.landmarks_visible[36:48][on_lens].any()  # behind a lens counts as occluded
    assert np.any((rs.passes["amodal"]["face"] > 0.5) & (seg == LENS))
    ident = w.geometry.identity(spec)
    g = ident.accessories.glasses
    topo = w.model.topology
    face = np.unique(topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])])
    tree = cKDTree(ident.mesh[face])
    # The temples run along the head's side by design; the rims, bridge and lenses must clear it.
    n_front = 2 * 48 * 6 + 10 * 6
    d_front, _ = tree.query(g.frame_points[:n_front])
    d_lens, _ = tree.query(g.lens_points)
    assert d_front.min() > 0.1 and d_lens.min() > 0.2, (d_front.min(), d_lens.min())
    d_temple, _ = tree.query(g.frame_points[n_front:])
    assert np.median(d_temple) < 1.5  # the temples follow the side of the head


def test_glasses_temples_never_enter_the_skin(face_model):
    """On eight random heads (half of them cut the straight arm into the head by the ear before
    the fit kept it out), every temple point past the hinge has its tube's surface outside the
    skin: signed distance to the skin triangles minus the tube radius >= 0.02 cm."""
    from datagen.accessories.assets import sample_glasses
    from datagen.accessories.glasses import fit_glasses
    from datagen.accessories.skin_distance import SkinDistance
    from datagen.manifest import parse_manifest

    topo = face_model.topology
    tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    m = parse_manifest({"accessories": {"enabled": True, "glasses_probability": 1.0}})
    cut_before = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        pts = face_model.evaluate(rng.normal(0.0, 1.0, face_model.n_identity) * 0.8, np.zeros(face_model.n_expression))
        params = sample_glasses(m.accessories, 7, seed)
        dist = SkinDistance(pts, tris)
        for triangles in (None, tris):
            g = fit_glasses(params, pts, topo.landmarks68, np.unique(tris), triangles)
            clear = min(float(dist(t[1:]).min()) - r for t, r in g.temple_paths())
            if triangles is None:
                cut_before += clear < 0.0
            else:
                assert clear >= 0.02, (seed, clear)
    assert cut_before >= 2  # the heads do test the fit


def test_glasses_temples_run_straight_back_from_the_hinge(face_model):
    """Seen from above, each temple runs straight from the hinge to the ear (turning by at most 3
    degrees between segments in front of the ear; on these heads the fit that splayed the arm to
    clear the ear's helix within 3 cm of the hinge turned by 7.5-28 degrees there, a "<" beyond
    the far cheek at three-quarter views, and now 0-1.1), splays outwards by less than 15 degrees
    over that run (was 6-17, now -0.2-8.9), and passes the skull beside it."""
    from datagen.accessories.assets import sample_glasses
    from datagen.accessories.glasses import TEMPLE_EAR_Z_CM, fit_glasses
    from datagen.accessories.skin_distance import SkinDistance
    from datagen.manifest import parse_manifest

    topo = face_model.topology
    tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    m = parse_manifest({"accessories": {"enabled": True, "glasses_probability": 1.0}})
    for seed in range(8):
        rng = np.random.default_rng(seed)
        pts = face_model.evaluate(rng.normal(0.0, 1.0, face_model.n_identity) * 0.8, np.zeros(face_model.n_expression))
        g = fit_glasses(sample_glasses(m.accessories, 7, seed), pts, topo.landmarks68, np.unique(tris), tris)
        dist = SkinDistance(pts, tris)
        for path, r in g.temple_paths():
            run = path[path[:, 2] >= TEMPLE_EAR_Z_CM][:, [0, 2]]
            seg = np.diff(run, axis=0)
            seg /= np.linalg.norm(seg, axis=1, keepdims=True)
            turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seg[1:], seg[:-1]), -1.0, 1.0)))
            assert turn.max() <= 3.0, (seed, np.round(turn, 1))
            splay = np.degrees(np.arctan2(abs(run[-1, 0]) - abs(run[0, 0]), run[0, 1] - run[-1, 1]))
            assert -5.0 < splay < 15.0, (seed, splay)
            assert float(dist(path[1:][path[1:, 2] >= TEMPLE_EAR_Z_CM]).min()) - r >= 0.02, seed


def test_no_garment_parks_it_and_no_body_costs_nothing(make_manifest):
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({**FRONTAL, "body": {"enabled": True}, "clothing": {"enabled": True, "probability": 0.0},
                       "accessories": {"enabled": True, "glasses_probability": 0.0},
                       "job": {"samples": 1}, "identity": {"count": 1}, "render": {"passes": ["segmentation"]}})
    w = Worker(m, tempfile.mkdtemp())
    rs = w.render(plan_sample(m, 0), complete=False)
    seg = rs.passes["segmentation"]
    assert (seg == TORSO).sum() > 100 and not np.any(np.isin(seg, [GARMENT, FRAME, LENS]))
    assert w.geometry.identity(plan_sample(m, 0)).body.garment is None
    off = make_manifest({})
    w2 = Worker(off, tempfile.mkdtemp())
    assert not any(c.name == "body" for c in w2.render_stage.contributors)
    assert w2.geometry.identity(plan_sample(off, 0)).body is None
    assert "torso" not in w2.registry.parts and "glasses_lens" not in w2.registry.parts


# ------------------------------------------------------------------------------------ jobs
@pytest.fixture(scope="module")
def body_job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest({**BODY, **GLASSES, **FRONTAL, "render": {"passes": PASSES}})
    root = tmp_path_factory.mktemp("body") / "d1"
    run_job(m, root, workers=1)
    return m, root


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def test_body_job_is_the_same_bytes_with_two_workers(body_job, tmp_path):
    from datagen.executors.local import run_job

    m, root = body_job
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)


def test_body_job_validates_and_the_usd_holds_the_body_where_it_was_rendered(body_job):
    from datagen.body.assets import make_body, posed_torso
    from datagen.facemodel import FaceModel
    from datagen.io.usd import read_extra_mesh, read_sample_stage, validate_usd
    from datagen.validate import validate_dataset

    m, root = body_job
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["torso"] == TORSO and header["legend"]["parts"]["garment"] == GARMENT
    assert "body" in header["legend"]
    model = FaceModel(m.face_model.path)
    index_path = sorted(root.glob("shards/*/index.json"))[-1]
    rec = json.loads(index_path.read_text())["samples"][0]
    usd = index_path.parent / rec["files"]["usd"]["path"]
    assert validate_usd(usd) == []
    torso = read_extra_mesh(usd, "/World/Body/Torso")
    garment = read_extra_mesh(usd, "/World/Body/Garment")
    assert torso is not None and garment is not None
    spec = plan_sample(m, rec["index"])
    body = make_body(m, spec.identity_index, model.identity_mesh(spec.identity), model.topology,
                     loop_ids=neck_loop_ids(model.topology, model.neutral))
    pts = read_sample_stage(usd)["points"]
    assert np.allclose(torso[0], posed_torso(body, spec, pts), atol=1e-5)
    assert rec["body"]["torso"]["shoulder_width_cm"] == pytest.approx(body.params.shoulder_width_cm)
    lens = read_extra_mesh(usd, "/World/Accessories/GlassesLens")
    assert lens is not None and rec["accessories"]["glasses"]["rim"] in m.accessories.rim_shapes
    assert "accessories" in header["legend"] and header["legend"]["parts"]["glasses_lens"] == LENS


def test_validator_recasts_body_and_glasses_labels_from_the_usd(body_job, tmp_path):
    """The validator re-derives torso, garment and glasses pixels from the stage's meshes (every
    pixel's label, and their depth); a stage whose torso moved 1.5 cm fails it, with the index
    rewritten so that only the re-cast can object."""
    import shutil

    from pxr import Gf, Usd, UsdGeom, Vt

    from datagen.io.shards import sha256_file
    from datagen.validate import validate_dataset

    m, root = body_job
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert all(s.checks["segmentation_rederived_mismatch_fraction"] <= 0.002 for s in rep.samples)
    assert all(s.checks["labelled_shape_depth_max_err_cm"] < 1e-3 for s in rep.samples)
    # Sideways 1.5 cm: the labels move; 3 cm away from the camera (+z of the camera): the depth does.
    for case, shift, want in (("sideways", [1.5, 0.0, 0.0], "re-cast from the USD"), ("back", None, "depth of")):
        d = tmp_path / case
        shutil.copytree(root, d)
        sdir = d / "shards" / "000000000000"
        index = json.loads((sdir / "index.json").read_text())
        rec = index["samples"][0]
        f = rec["files"]["usd"]
        usd = sdir / f["path"]
        if shift is None:  # along the camera's viewing axis, from the sample's own camera
            wfc = np.asarray(rec["params"]["camera"]["world_from_camera"], np.float64)
            shift = (3.0 * wfc[:3, 2]).tolist()
        stage = Usd.Stage.Open(str(usd))
        for prim in ("/World/Body/Torso", "/World/Body/Garment"):
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(prim))
            pts = np.asarray(mesh.GetPointsAttr().Get(), np.float32) + np.float32(shift)
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))
            mesh.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())]))
        stage.GetRootLayer().Save()
        f["sha256"], f["bytes"] = sha256_file(usd), usd.stat().st_size
        (sdir / "index.json").write_text(json.dumps(index))
        rep = validate_dataset(d)
        errs = " ".join(e for s in rep.samples for e in s.errors)
        assert not rep.ok and want in errs, (case, errs)
