"""Face masks (datagen.accessories.face_mask, render/contributors/face_mask.py): real Mitsuba
renders of the ICT head wearing a mask, the mask's surface against the skin it covers, real
files and the validator."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

MASK = 86
# Frontal-ish views, close enough that the mask is large in a 64² image.
VIEW = {"camera": {"resolution": [64, 64], "distance_cm": [60.0, 60.0], "fov_deg": [22.0, 22.0],
                   "yaw_deg": [-10.0, 10.0], "pitch_deg": [-5.0, 5.0], "roll_deg": [0.0, 0.0]},
        "head_pose": {"yaw_deg": [-15.0, 15.0], "pitch_deg": [-5.0, 5.0], "roll_deg": [0.0, 0.0],
                      "translation_cm": [0.0, 0.0]},
        "expression": {"presets": ["neutral", "jaw_open", "smile"], "preset_probability": 1.0}}
PASSES = ["beauty", "segmentation", "depth", "normal", "albedo", "triangle_id", "barycentric", "part_masks",
          "mesh_triangle_id"]
ON = {"accessories": {"enabled": True, "glasses_probability": 0.0, "face_mask_probability": 1.0}}


@pytest.mark.parametrize("over, field", [
    ({"accessories": {"enabled": True, "face_mask_probability": 1.5}}, "accessories.face_mask_probability"),
    ({"accessories": {"enabled": True, "face_mask_probability": -0.1}}, "accessories.face_mask_probability"),
    ({"accessories": {"enabled": True, "mask_kinds": ["n95"]}}, "accessories.mask_kinds[0]"),
    ({"accessories": {"enabled": True, "mask_kinds": []}}, "accessories.mask_kinds"),
])
def test_bad_mask_fields_name_the_field(make_manifest, over, field):
    with pytest.raises(ManifestError) as e:
        make_manifest(over)
    assert e.value.path == field


def test_bad_probability_exits_2_naming_the_field(cli_refuses):
    cli_refuses("[accessories]\nenabled = true\nface_mask_probability = 2.0\n", "accessories.face_mask_probability")


@pytest.fixture(scope="module")
def mask_worker(make_manifest):
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({**ON, **VIEW, "job": {"samples": 3}, "identity": {"count": 3},
                       "render": {"passes": PASSES}})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    return w


def test_mask_covers_mouth_and_nose_tip_not_the_eyes(mask_worker):
    """Every sample: the mouth's and the nose tip's landmarks fall on mask pixels and count as
    occluded; the eyes' landmarks are visible; the face under the mask is in its amodal mask."""
    w = mask_worker
    assert w.registry.part_id("face_mask") == MASK
    for i in range(3):
        rs = w.render(plan_sample(w.m, i), complete=False)
        seg = rs.passes["segmentation"]
        xy = np.floor(rs.landmarks_2d).astype(int)
        on = seg[xy[:, 1], xy[:, 0]]
        mouth_nose = list(range(48, 68)) + [30, 33]
        assert np.mean(on[mouth_nose] == MASK) > 0.9, (i, on[mouth_nose])
        assert not rs.landmarks_visible[mouth_nose].any(), i
        assert not np.any(on[36:48] == MASK) and rs.landmarks_visible[36:48].mean() > 0.8, (i, on[36:48])
        under = (seg == MASK) & (rs.passes["amodal"]["face"] > 0.5)
        assert under.sum() > 0.5 * (seg == MASK).sum()
        assert rs.passes["visible"]["face_mask"].sum() == (seg == MASK).sum()
        # Fabric: albedo from the dye, depth in front of the skin it hides.
        assert np.all(rs.passes["albedo"][seg == MASK] > 0)
        assert (rs.passes["mesh_triangle_id"][seg == MASK] >= 0).all()
        # The fit the renderer used travels to the writer with the sample: the same surface as a
        # fresh fit of this sample's posed face (the fit is deterministic).
        from datagen.accessories.assets import posed_face_mask
        from datagen.accessories.names import FACE_MASK_PRIM

        spec = plan_sample(w.m, i)
        ident = w.geometry.identity(spec)
        fresh = posed_face_mask(ident.accessories.face_mask, spec, w.geometry.pose(spec, ident).points_world)
        assert np.array_equal(rs.posed_meshes[FACE_MASK_PRIM].points, fresh.points)
        assert np.array_equal(rs.posed_meshes[FACE_MASK_PRIM].faces, fresh.faces)


def test_no_skin_vertex_of_the_mask_region_is_in_front_of_the_mask(mask_worker):
    """Ray from the mask's centre through every face/neck vertex inside the mask's outline: the
    ray meets the mask beyond the vertex (Mitsuba ray casts against the fitted mesh)."""
    from datagen.accessories.assets import posed_face_mask
    from datagen.accessories.face_mask import N_PHI, N_THETA, mask_centre
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    w = mask_worker
    topo = w.model.topology
    for i in range(3):
        spec = plan_sample(w.m, i)
        ident = w.geometry.identity(spec)
        head = w.geometry.pose(spec, ident)
        g = posed_face_mask(ident.accessories.face_mask, spec, head.points_world)
        nv = N_THETA * N_PHI
        sheet_f = g.faces[np.all(g.faces < nv, axis=1)]
        mesh = mi.Mesh("m", nv, len(sheet_f))
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(g.points[:nv].ravel())
        p["faces"] = mi.UInt32(sheet_f.ravel())
        p.update()
        scene = mi.load_dict({"type": "scene", "m": mesh})
        R, t = np.asarray(spec.head_rotation), np.asarray(spec.head_translation)
        c = R @ mask_centre((head.points_world[topo.landmarks68] - t) @ R) + t
        skin = np.unique(topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])])
        v = head.points_world[skin].astype(np.float64) - c
        dist = np.linalg.norm(v, axis=1)
        d = v / dist[:, None]
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.full(len(d), x, np.float32)) for x in c]),
                       mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
        si = scene.ray_intersect(ray)
        hit = np.asarray(si.is_valid())
        t_hit = np.asarray(si.t)
        assert hit.sum() > 300, hit.sum()  # the mask's outline holds hundreds of skin vertices
        gap = t_hit[hit] - dist[hit]
        assert gap.min() > 0.02, (i, gap.min())
        # Taut, not floating: most of the skin is within a centimetre or two of the fabric (the
        # largest gaps are under the chin and inside an open mouth, which the fabric bridges).
        assert np.median(gap) < 1.2 and np.percentile(gap, 95) < 2.5 and gap.max() < 7.0, \
            (i, np.median(gap), np.percentile(gap, 95), gap.max())


def test_the_mask_follows_the_open_jaw(face_model):
    """Fitted per posed face: opening the jaw moves the mask's bottom edge down with the chin
    while its top edge stays on the nose bridge (fabric stretched, not a rigid shell)."""
    from datagen.accessories.face_mask import N_PHI, N_THETA, FaceMaskParams, fit_face_mask
    from datagen.core import EXPRESSION_NAMES, EXPRESSION_PRESETS

    topo = face_model.topology
    tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    skin = np.unique(tris)
    params = FaceMaskParams(kind="surgical", colour="white", rgb=(0.7, 0.7, 0.7), print="none")
    ident = np.zeros(face_model.n_identity)
    sheets = {}
    for name in ("neutral", "jaw_open"):
        w = np.zeros(len(EXPRESSION_NAMES))
        for k, v in EXPRESSION_PRESETS[name].items():
            w[EXPRESSION_NAMES.index(k)] = v
        pts = face_model.evaluate(ident, w[:face_model.n_expression])
        g = fit_face_mask(params, pts, topo.landmarks68, skin, tris)
        sheets[name] = (g.points[:N_THETA * N_PHI].reshape(N_THETA, N_PHI, 3), pts[topo.landmarks68[8]])
    (a, chin_a), (b, chin_b) = sheets["neutral"], sheets["jaw_open"]
    mid = N_THETA // 2
    assert chin_b[1] < chin_a[1] - 0.5  # the preset does open the jaw
    assert b[mid, -1, 1] < a[mid, -1, 1] - 0.4 * (chin_a[1] - chin_b[1])
    assert abs(b[mid, 0, 1] - a[mid, 0, 1]) < 0.3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ear_loops_go_over_the_ear_and_behind_it_clear_of_the_skin(face_model, seed):
    """Each side's upper loop passes over the ear's root and the lower one under the lobe; both
    end in the groove behind the ear, where they meet; no loop point (but its start on the mask)
    is inside or on the skin: signed distance to the skin triangles (earrings.SkinDistance)."""
    from datagen.accessories.earrings import SkinDistance
    from datagen.accessories.face_mask import (LOOP_GAP_CM, LOOP_POINTS, LOOP_RADIUS_CM, N_PHI, N_THETA,
                                               FaceMaskParams, ear_frame, fit_face_mask)

    topo = face_model.topology
    tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    skin = np.unique(tris)
    rng = np.random.default_rng(seed)
    pts = face_model.evaluate(rng.normal(0.0, 1.0, face_model.n_identity) * 0.8, np.zeros(face_model.n_expression))
    g = fit_face_mask(FaceMaskParams(kind="cloth", colour="black", rgb=(0.02,) * 3, print="none"), pts,
                      topo.landmarks68, skin, tris)
    # The loops' centre lines: the mean of each tube ring.
    rings = g.points[N_THETA * N_PHI:].astype(np.float64).reshape(4, LOOP_POINTS, -1, 3).mean(axis=2)
    dist = SkinDistance(pts, tris)
    for k, line in enumerate(rings):
        side = float(np.sign(line[0, 0]))
        f = ear_frame(pts[skin], side)
        d = dist(line[1:])
        assert d.min() > LOOP_RADIUS_CM + 0.5 * LOOP_GAP_CM, (k, d.min())
        end = line[-1]
        assert end[2] < f["back"] and side * end[0] < f["skull"] + 0.3, (k, end, f)  # behind the ear, on the skull
        if k % 2 == 0:  # over the ear's root: it rises above the ear's mid-height, beside the ear
            over = line[np.argmax(line[:, 1])]
            assert over[1] > f["top"] - 0.8 and f["back"] - 0.5 < over[2] < f["front"] + 0.5, (k, over, f)
        else:  # under the lobe
            assert line[:, 1].min() < f["bottom"], (k, line[:, 1].min(), f)
    for upper, lower in ((0, 1), (2, 3)):
        assert np.linalg.norm(rings[upper, -1] - rings[lower, -1]) < 0.3


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def test_mask_job_validates_is_the_same_bytes_with_two_workers_and_the_usd_holds_the_mask(make_manifest, tmp_path):
    import json

    from datagen.executors.local import run_job
    from datagen.io.usd import read_extra_mesh
    from datagen.validate import validate_dataset

    m = make_manifest({**ON, **VIEW, "job": {"samples": 2, "shard_size": 2}, "render": {"passes": PASSES}})
    root = tmp_path / "d"
    run_job(m, root, workers=1)
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert all(s.checks["segmentation_rederived_mismatch_fraction"] <= 0.002 for s in rep.samples)
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["face_mask"] == MASK
    assert "face_mask" in header["legend"]["accessories"]["parts"] and "face_mask" in header["legend"]["accessories"]
    assert header["legend"]["mesh_triangle_id"]["prims"]["face_mask"] == ["/World/Accessories/FaceMask"]
    index_path = sorted(root.glob("shards/*/index.json"))[0]
    rec = json.loads(index_path.read_text())["samples"][0]
    assert rec["accessories"]["face_mask"]["kind"] in m.accessories.mask_kinds
    got = read_extra_mesh(index_path.parent / rec["files"]["usd"]["path"], "/World/Accessories/FaceMask")
    assert got is not None and len(got[1]) > 1000


def test_off_is_the_same_bytes_as_the_field_absent(make_manifest, tmp_path):
    """face_mask_probability = 0 (the default) adds nothing: the same bytes as a manifest
    without the field, glasses draws included; no contributor and no part in the registry."""
    from datagen.executors.local import run_job
    from datagen.pipeline import Worker

    base = {"accessories": {"enabled": True, "glasses_probability": 1.0}, "job": {"samples": 1},
            "identity": {"count": 1}}
    absent = make_manifest(base)
    zero = make_manifest({**base, "accessories": {**base["accessories"], "face_mask_probability": 0.0}})
    run_job(absent, tmp_path / "a", workers=1)
    run_job(zero, tmp_path / "b", workers=1)
    assert _tree_hashes(tmp_path / "a") == _tree_hashes(tmp_path / "b")
    w = Worker(zero, str(tmp_path / "w"))
    assert not any(c.name == "face_mask" for c in w.render_stage.contributors)
    assert "face_mask" not in w.registry.parts
