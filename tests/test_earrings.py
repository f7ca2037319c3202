"""Earrings (datagen.accessories.earrings, render/contributors/earrings.py): the lobes found on
the ICT head, the pair's attachment against real Mitsuba ray casts, real renders with the ear in
view, real files and the validator."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

EARRINGS = 85
# The head turned so its left ear (+x) faces the camera and sits in the frame, close enough for
# a stud to cover a few pixels at 96².
VIEW = {"camera": {"resolution": [96, 96], "distance_cm": [45.0, 45.0], "fov_deg": [22.0, 22.0],
                   "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
        "head_pose": {"yaw_deg": [-88.0, -80.0], "pitch_deg": [-3.0, 3.0], "roll_deg": [0.0, 0.0],
                      "translation_cm": [0.0, 0.0]}}
PASSES = ["beauty", "segmentation", "depth", "normal", "albedo", "triangle_id", "barycentric", "part_masks",
          "mesh_triangle_id"]
ON = {"accessories": {"enabled": True, "glasses_probability": 0.0, "earring_probability": 1.0}}


def _skin(topo):
    return topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]


@pytest.mark.parametrize("over, field", [
    ({"accessories": {"enabled": True, "earring_probability": 1.5}}, "accessories.earring_probability"),
    ({"accessories": {"enabled": True, "earring_probability": -0.1}}, "accessories.earring_probability"),
    ({"accessories": {"enabled": True, "earring_kinds": ["chandelier"]}}, "accessories.earring_kinds[0]"),
    ({"accessories": {"enabled": True, "earring_kinds": []}}, "accessories.earring_kinds"),
])
def test_bad_earring_fields_name_the_field(make_manifest, over, field):
    with pytest.raises(ManifestError) as e:
        make_manifest(over)
    assert e.value.path == field


def test_bad_probability_exits_2_naming_the_field(cli_refuses):
    cli_refuses("[accessories]\nenabled = true\nearring_probability = 1.01\n", "accessories.earring_probability")


def test_lobes_are_the_bottom_of_each_ear(face_model):
    """On the generic head the anchors sit on the ears' outer faces, a few mm above each ear's
    lowest point, mirror images of each other, normals outward."""
    from datagen.accessories.earrings import find_lobes
    from datagen.landmarks import vertex_normals

    topo = face_model.topology
    pts = face_model.evaluate(np.zeros(face_model.n_identity), np.zeros(face_model.n_expression))
    tris = _skin(topo)
    right, left = find_lobes(pts, vertex_normals(pts, tris), np.unique(tris))
    for lobe, side in ((right, 1.0), (left, -1.0)):
        a = lobe.anchor
        assert side * a[0] > 7.0 and -3.0 < a[1] < 0.0 and -1.0 < a[2] < 2.5, a  # beside the jaw's hinge
        assert side * lobe.normal[0] > 0.6 and abs(lobe.normal[1]) < 0.4, lobe.normal
        # Below the anchor at most a centimetre of ear remains (it is the lobe, not the ear's middle).
        ear = np.unique(tris)[(side * pts[np.unique(tris), 0] > a[0] * side - 1.0)
                              & (np.linalg.norm(pts[np.unique(tris)] - a, axis=1) < 1.5)]
        assert 0.2 < a[1] - pts[ear, 1].min() < 1.0
    assert np.allclose(right.anchor * [-1, 1, 1], left.anchor, atol=0.05)


@pytest.mark.parametrize("kind, radius", [("stud", 0.6), ("hoop", 0.6), ("hoop", 1.5)])
def test_earrings_touch_the_lobe_and_never_enter_the_head(face_model, kind, radius):
    """A stud meets its lobe within 2 mm of the skin (ray casts along the lobe normal); a hoop's
    wire passes through the lobe at its piercing, inside the lobe; and no earring vertex is
    inside the head (a hoop's: away from the piercing): a ray from it along the lobe's normal
    never meets the skin's back face first."""
    from datagen.accessories.earrings import MAX_THROUGH_ARC_CM, EarringParams, N_U, N_V, fit_earrings
    from datagen.landmarks import vertex_normals
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    topo = face_model.topology
    rng = np.random.default_rng(3)
    ident = rng.normal(0.0, 1.0, face_model.n_identity) * 0.8
    pts = face_model.evaluate(ident, np.zeros(face_model.n_expression))
    tris = _skin(topo)
    params = EarringParams(kind=kind, metal="Ag", roughness=0.1, stud_radius_cm=0.25, hoop_radius_cm=radius,
                           wire_radius_cm=0.07)
    e = fit_earrings(params, pts, vertex_normals(pts, tris), tris)
    mesh = mi.Mesh("skin", len(pts), len(tris))
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(pts.astype(np.float32).ravel())
    p["faces"] = mi.UInt32(tris.astype(np.uint32).ravel())
    p.update()
    scene = mi.load_dict({"type": "scene", "skin": mesh})

    def cast(origins, d):
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(origins[:, k].astype(np.float32)) for k in range(3)]),
                       mi.Vector3f(*[mi.Float(np.full(len(origins), d[k], np.float32)) for k in range(3)]))
        si = scene.ray_intersect(ray)
        n = np.stack([np.array(si.n[k]) for k in range(3)], 1)
        return np.array(si.is_valid()), np.array(si.t), n

    n_one = N_U * N_V
    for i, lobe in enumerate(e.lobes):
        v = e.points[i * n_one:(i + 1) * n_one].astype(np.float64)
        if kind == "stud":
            # Attachment: the skin, seen from the attachment point along -N, is within 2 mm.
            hit, t, _ = cast(e.attach[i:i + 1] + 0.5 * lobe.normal, -lobe.normal)
            assert hit[0] and abs(t[0] - 0.5) < 0.2, (kind, i, t)
        else:
            # The piercing is inside the lobe: along N it leaves the lobe's outer face within
            # the lobe's half-thickness, and along -N its back face (or the head it joins).
            for d, most in ((lobe.normal, 0.65), (-lobe.normal, 1.3)):
                hit, t, n = cast(e.attach[i:i + 1], d)
                assert hit[0] and t[0] < most and float(n[0] @ d) > 0, (kind, i, d, t)
        hit, t, n = cast(v, lobe.normal)
        inside = hit & (np.einsum("ij,j->i", n, lobe.normal) > 0)  # leaves the skin: it started inside
        if kind == "hoop":
            # The wire runs through the lobe: the ring sections (u) inside the skin are one
            # stretch through the piercing (u = 0), no longer than the lobe allows.
            sections = inside.reshape(N_U, N_V).any(axis=1)
            assert sections[0], (kind, i)
            rolled = np.roll(sections, N_U // 2)  # the piercing in the middle
            idx = np.flatnonzero(rolled)
            assert np.all(np.diff(idx) == 1), (kind, i, np.flatnonzero(sections))
            step = 2 * np.pi * radius / N_U
            assert len(idx) * step <= MAX_THROUGH_ARC_CM + 2 * step, (kind, i, len(idx) * step)
            continue
        assert not inside.any(), (kind, i, int(inside.sum()))


def test_metal_constants_are_mitsubas_au_and_ag():
    from datagen.accessories.earrings import METAL_ETA_K, metal_f0
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    for metal, (eta, k) in METAL_ETA_K.items():
        p = mi.traverse(mi.load_dict({"type": "roughconductor", "material": metal}))
        assert np.allclose(np.ravel(p["eta.value"]), eta, rtol=1e-4) and np.allclose(np.ravel(p["k.value"]), k, rtol=1e-4)
    gold, silver = metal_f0("Au"), metal_f0("Ag")
    assert gold[0] > 0.9 and gold[2] < 0.5 and min(silver) > 0.85  # yellow gold, neutral silver


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


@pytest.mark.parametrize("kind", ["stud", "hoop"])
def test_earring_job_shows_the_earring_validates_and_is_the_same_bytes_with_two_workers(make_manifest, tmp_path, kind):
    import json

    from datagen.accessories.earrings import metal_f0
    from datagen.executors.local import run_job
    from datagen.io.usd import read_extra_mesh, read_labelled_shapes
    from datagen.pipeline import Worker
    from datagen.validate import validate_dataset

    over = {"accessories": {**ON["accessories"], "earring_kinds": [kind]}, **VIEW,
            "job": {"samples": 2, "shard_size": 2}, "identity": {"count": 2},
            "render": {"passes": PASSES}}
    m = make_manifest(over)
    w = Worker(m, str(tmp_path / "w"))
    w.ensure_dataset_files()
    assert w.registry.part_id("earrings") == EARRINGS
    for i in range(2):
        rs = w.render(plan_sample(m, i), complete=False)
        seg = rs.passes["segmentation"]
        on = seg == EARRINGS
        assert on.sum() >= 3, (i, on.sum())
        assert rs.passes["visible"]["earrings"].sum() == on.sum()
        assert (rs.passes["mesh_triangle_id"][on] >= 0).all()
        # Metal: depth finite, albedo the worn metal's F0 (gold's blue channel is far below its red).
        f0 = metal_f0(w.geometry.identity(plan_sample(m, i)).accessories.earrings.params.metal)
        assert np.isfinite(rs.passes["depth"][on]).all()
        assert np.allclose(rs.passes["albedo"][on], f0, atol=1e-5)
    root = tmp_path / "d"
    run_job(m, root, workers=1)
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["earrings"] == EARRINGS
    assert "earrings" in header["legend"]["accessories"]["parts"]
    assert header["legend"]["mesh_triangle_id"]["prims"]["earrings"] == ["/World/Accessories/Earrings"]
    index_path = sorted(root.glob("shards/*/index.json"))[0]
    recs = json.loads(index_path.read_text())["samples"]
    assert [r["status"] for r in recs] == ["ok", "ok"], [r.get("reason") for r in recs]
    rec = recs[0]
    assert rec["accessories"]["earrings"]["kind"] == kind
    got = read_extra_mesh(index_path.parent / rec["files"]["usd"]["path"], "/World/Accessories/Earrings")
    assert got is not None and len(got[1]) == 2 * 2 * 32 * 10
    shapes = read_labelled_shapes(index_path.parent / rec["files"]["usd"]["path"])["meshes"]
    assert [(s[0], s[1], s[2]) for s in shapes if s[2] == EARRINGS] == [("/World/Accessories/Earrings", "earrings",
                                                                        EARRINGS)]


def test_off_is_the_same_bytes_as_the_field_absent(make_manifest, tmp_path):
    """earring_probability = 0 (the default) adds nothing: the same bytes as a manifest without
    the field, glasses draws included; no contributor and no part in the registry."""
    from datagen.executors.local import run_job
    from datagen.pipeline import Worker

    base = {"accessories": {"enabled": True, "glasses_probability": 1.0}, "job": {"samples": 1},
            "identity": {"count": 1}}
    absent = make_manifest(base)
    zero = make_manifest({**base, "accessories": {**base["accessories"], "earring_probability": 0.0}})
    run_job(absent, tmp_path / "a", workers=1)
    run_job(zero, tmp_path / "b", workers=1)
    assert _tree_hashes(tmp_path / "a") == _tree_hashes(tmp_path / "b")
    w = Worker(zero, str(tmp_path / "w"))
    assert not any(c.name == "earrings" for c in w.render_stage.contributors)
    assert "earrings" not in w.registry.parts
