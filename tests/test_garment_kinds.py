"""Garment kinds beyond the T-shirt (datagen.body.garment_kinds): collared shirt, hoodie, sweater,
jacket (datagen.body.jacket).

Real Mitsuba renders of the ICT head with its body, real EXR/USD files read back, the validator;
the trims' geometry posed at the quickstart's head-pose extremes against the posed head and
torso; the defaults' outputs against the code before the kinds existed."""

from __future__ import annotations

import hashlib
import itertools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.sampling import plan_sample

REPO = Path(__file__).resolve().parent.parent
# The last commit before garment kinds: its code writes what the defaults must still write.
PRE_GARMENT_KINDS = "45e22f5"
KINDS = ("collared_shirt", "hoodie", "sweater", "jacket")
ALL = {"tshirt": 0.25, "collared_shirt": 0.25, "hoodie": 0.25, "sweater": 0.25}
MIXED_SEED = 30  # its 4 identities draw tshirt, sweater, hoodie, collared_shirt (test below checks)
BODY = {"body": {"enabled": True}, "clothing": {"enabled": True}}
FRONTAL = {"camera": {"resolution": [64, 64], "distance_cm": [120.0, 120.0], "fov_deg": [20.0, 20.0],
                      "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
           "head_pose": {"yaw_deg": [-10.0, 10.0], "pitch_deg": [-5.0, 5.0], "roll_deg": [0.0, 0.0],
                         "translation_cm": [0.0, 0.0]},
           "lights": {"area": {"count": [0, 0]}}}
PASSES = ["beauty", "segmentation", "depth", "triangle_id", "barycentric", "mesh_triangle_id", "albedo", "normal",
          "part_masks"]
GARMENT = 81
JACKET_SEED = 2026  # the quickstart's: identity 0 draws a bomber jacket, identity 1 a blazer (tests check)


def _with_kinds(kinds: dict, **over) -> dict:
    return {**BODY, **FRONTAL, "clothing": {"enabled": True, "kinds": kinds}, **over}


# ------------------------------------------------------------------------------------ manifest
@pytest.mark.parametrize("kinds, field", [
    ({"cardigan": 1.0}, "clothing.kinds.cardigan"),
    ({"hoodie": 1.5}, "clothing.kinds.hoodie"),
    ({"hoodie": -0.5, "sweater": 1.5}, "clothing.kinds.hoodie"),
    ({"hoodie": 0.5}, "clothing.kinds"),  # sums to 0.5
    ({}, "clothing.kinds"),
])
def test_bad_garment_kinds_name_the_field(make_manifest, kinds, field):
    with pytest.raises(ManifestError) as e:
        make_manifest({**BODY, "clothing": {"enabled": True, "kinds": kinds}})
    assert e.value.path == field


def test_bad_garment_kind_exits_2_in_the_cli(cli_refuses):
    err = cli_refuses("[body]\nenabled = true\n[clothing]\nenabled = true\nkinds = {cardigan = 1.0}\n",
                      "clothing.kinds.cardigan")
    assert all(k in err for k in ("tshirt", "collared_shirt", "hoodie", "sweater", "jacket")), err[-2000:]


# ------------------------------------------------------------------------------------ geometry
def _identity_body(m, face_model, index):
    from datagen.body.assets import make_body
    from datagen.body.torso import neck_loop_ids

    spec = plan_sample(m, index)
    mesh = face_model.identity_mesh(spec.identity)
    return mesh, make_body(m, spec.identity_index, mesh, face_model.topology,
                           loop_ids=neck_loop_ids(face_model.topology, face_model.neutral))


@pytest.mark.parametrize("kind", KINDS)
def test_trims_stay_outside_the_neck_and_torso_at_the_quickstart_pose_extremes(make_manifest, face_model, kind):
    """Every trim vertex, posed with the pose blend at each corner of the quickstart's head-pose
    box (yaw +-20, pitch +-10, roll +-5; torso_share 0.35), lies outside the posed head (the
    face and neck skin) and, where it sits on the torso (t > 0.02), outside the posed torso: its
    offset from the nearest skin vertex along that vertex's normal is positive (the neck's cut
    vertices, whose normals belong to neither surface, are left to the torso's test)."""
    from scipy.spatial import cKDTree

    from datagen.body.assets import posed_torso, posed_trim
    from datagen.core import euler_yxz_deg
    from datagen.facemodel import PART_ID
    from datagen.render.scene import vertex_normals

    seed = {"job": {"seed": JACKET_SEED}} if kind == "jacket" else {}  # both sub-styles
    m = make_manifest(_with_kinds({kind: 1.0}, identity={"count": 2}, **seed))
    topo = face_model.topology
    skin_tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    for index in (0, 1):
        mesh, body = _identity_body(m, face_model, index)
        assert body.style is not None and body.style.kind == kind and body.trims
        for yaw, pitch, roll in itertools.product((-20.0, 20.0), (-10.0, 10.0), (-5.0, 5.0)):
            rot = euler_yxz_deg(yaw, pitch, roll)

            class Spec:  # the three pose fields posed_* read
                head_euler_deg, head_rotation, head_translation = (yaw, pitch, roll), rot, np.zeros(3)

            head = (np.asarray(mesh, np.float64) @ rot.T).astype(np.float32)
            hn = vertex_normals(head, skin_tris.astype(np.int64))
            used = np.unique(skin_tris)
            head_tree = cKDTree(head[used])
            torso = posed_torso(body, Spec, head)
            tn = vertex_normals(torso, body.torso_faces.astype(np.int64))
            torso_tree = cKDTree(torso)
            for trim in body.trims:
                p = posed_trim(body, trim, Spec).astype(np.float64)
                _, i = head_tree.query(p)
                v = used[i]
                # The neck's cut has no outward normal of its own: points nearest it are the torso's.
                on_skin = ~np.isin(v, body.loop)
                off_head = np.einsum("ij,ij->i", p[on_skin] - head[v[on_skin]], hn[v[on_skin]])
                below = trim.t > 0.02  # on the torso (up the neck, t = 0, the head's test holds)
                _, j = torso_tree.query(p[below])
                off_torso = np.einsum("ij,ij->i", p[below] - torso[j], tn[j])
                assert off_head.min(initial=1.0) > 0.0, (kind, trim.name, index, (yaw, pitch, roll), off_head.min(initial=1.0))
                assert off_torso.min(initial=1.0) > 0.0, (kind, trim.name, index, (yaw, pitch, roll), off_torso.min(initial=1.0))


def test_trims_fill_their_scene_slots_and_are_closed_meshes(make_manifest, face_model):
    """Each trim fits its fixed slot; every edge of a closed trim is shared by exactly two of its
    faces (a closed shell with thickness: both faces exist, so it shades and casts a shadow)."""
    from datagen.body.garment_kinds import slot_sizes

    for kind in KINDS:
        m = make_manifest(_with_kinds({kind: 1.0}))
        _, body = _identity_body(m, face_model, 0)
        for trim in body.trims:
            nv, nf = slot_sizes(trim.name)
            assert len(trim.points) <= nv and len(trim.faces) <= nf and len(trim.t) == len(trim.points)
            assert len(trim.uv) == len(trim.points) and np.isfinite(trim.points).all()
            f = trim.faces.astype(np.int64)
            e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
            _, count = np.unique(e, axis=0, return_counts=True)
            assert np.all(count == 2), (kind, trim.name, np.bincount(count))


# ------------------------------------------------------------------------------------ renders
@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_renders_its_trims_as_garment_pixels(make_manifest, kind, tmp_path):
    """A frontal render: garment pixels match the garment's visible mask, some of them are the
    kind's trims (mesh_triangle_id past the body's faces), carry the fabric's albedo, no face
    triangle and a real depth."""
    from datagen.pipeline import Worker

    m = make_manifest(_with_kinds({kind: 1.0}, job={"samples": 1}, identity={"count": 1},
                                  render={"passes": PASSES}))
    w = Worker(m, str(tmp_path))
    spec = plan_sample(m, 0)
    rs = w.render(spec, complete=False)
    p = rs.passes
    seg = p["segmentation"]
    garment = seg == GARMENT
    assert garment.sum() > 150
    assert np.array_equal(p["visible"]["garment"] > 0.5, garment)
    body = w.geometry.identity(spec).body
    trim_px = garment & (p["mesh_triangle_id"] >= len(body.garment_faces))
    assert trim_px.sum() > 10, kind
    assert np.all(p["triangle_id"][garment] == -1) and np.all(p["depth"][garment] > 0)
    assert np.all(p["albedo"][trim_px] >= 0) and p["albedo"][trim_px].max() > 0


def test_the_default_kinds_add_nothing_to_the_scene_or_the_record(make_manifest, tmp_path):
    from datagen.pipeline import Worker

    m = make_manifest({**BODY, **FRONTAL, "job": {"samples": 1}, "identity": {"count": 1}})
    assert m.clothing.kinds == {"tshirt": 1.0}
    w = Worker(m, str(tmp_path))
    c = next(c for c in w.render_stage.contributors if c.name == "body")
    assert c.trims == () and c.mesh_triangle_keys == ("torso", "garment")
    body = w.geometry.identity(plan_sample(m, 0)).body
    assert body.style is None and body.trims == () and "garment_kind" not in body.record()


def test_tshirts_in_a_mixed_manifest_draw_what_the_default_draws(make_manifest, face_model):
    """The kinds' own stream (STAGE_GARMENT_EXTRA) leaves the T-shirt draws where they were."""
    mixed = make_manifest(_with_kinds(ALL, job={"seed": MIXED_SEED, "samples": 4}, identity={"count": 4}))
    plain = make_manifest({**BODY, **FRONTAL, "job": {"seed": MIXED_SEED, "samples": 4}, "identity": {"count": 4}})
    kinds = []
    for i in range(4):
        _, a = _identity_body(mixed, face_model, i)
        _, b = _identity_body(plain, face_model, i)
        kinds.append(a.style.kind if a.style else "tshirt")
        if a.style is None:
            assert a.record() == b.record() and np.array_equal(a.fabric, b.fabric)
            assert np.array_equal(a.garment_points, b.garment_points)
        else:  # the same colour draw, the kind's own fabric
            assert a.garment.rgb == b.garment.rgb and a.garment.fabric != b.garment.fabric
    assert sorted(kinds) == sorted(ALL), kinds


# ------------------------------------------------------------------------------------ jacket
JACKET_VIEW = {"camera": {**FRONTAL["camera"], "resolution": [96, 96], "distance_cm": [160.0, 160.0],
                          "fov_deg": [24.0, 24.0]}}


@pytest.mark.parametrize("index, sub_style", [(0, "bomber"), (1, "blazer")])
def test_jacket_renders_open_over_the_t_shirt(make_manifest, tmp_path, index, sub_style):
    """A frontal render of each sub-style: the shell and its collar are garment pixels, and the
    T-shirt under it (the garment body's triangles) shows in the front opening: inner pixels
    have shell pixels to their left and right on their row; no inner pixel outside it."""
    from datagen.pipeline import Worker
    from datagen.render.contributors.body import trim_offsets

    m = make_manifest(_with_kinds({"jacket": 1.0}, job={"samples": 2, "seed": JACKET_SEED}, identity={"count": 2},
                                  render={"passes": PASSES}, **JACKET_VIEW))
    w = Worker(m, str(tmp_path))
    spec = plan_sample(m, index)
    body = w.geometry.identity(spec).body
    assert body.style.kind == "jacket" and body.style.jacket_style == sub_style
    assert [t.name for t in body.trims] == ["Jacket", "JacketCollar"]
    p = w.render(spec, complete=False).passes
    garment = p["segmentation"] == GARMENT
    assert np.array_equal(p["visible"]["garment"] > 0.5, garment)
    tri = p["mesh_triangle_id"].astype(np.int64)
    first = trim_offsets(body)
    inner = garment & (tri < len(body.garment_faces))
    shell = garment & (tri >= first["Jacket"]) & (tri < first["JacketCollar"])
    collar = garment & (tri >= first["JacketCollar"])
    assert shell.sum() > 400 and collar.sum() > 15 and inner.sum() > 40, (shell.sum(), collar.sum(), inner.sum())
    cols = np.arange(garment.shape[1])
    flanked = [shell[r, :c].any() and shell[r, c + 1:].any() for r, c in zip(*np.nonzero(inner))]
    assert np.mean(flanked) > 0.97, np.mean(flanked)
    # The opening is at the front: the inner layer's columns straddle the body's middle.
    mid = cols[garment.any(axis=0)].mean()
    assert abs(np.nonzero(inner)[1].mean() - mid) < 6
    assert np.all(p["depth"][garment] > 0) and np.all(p["triangle_id"][garment] == -1)
    assert p["albedo"][shell].max() > 0


def test_jacket_leaves_the_t_shirt_under_it_as_drawn(make_manifest, face_model):
    """The inner layer is the identity's T-shirt: the same draws, fabric tile and mesh as with the
    default kinds (the jacket's own draws come from the kinds' stream, after every other kind's)."""
    jacket = make_manifest(_with_kinds({"jacket": 1.0}, job={"seed": JACKET_SEED, "samples": 2}, identity={"count": 2}))
    plain = make_manifest({**BODY, **FRONTAL, "job": {"seed": JACKET_SEED, "samples": 2}, "identity": {"count": 2}})
    for i in (0, 1):
        _, a = _identity_body(jacket, face_model, i)
        _, b = _identity_body(plain, face_model, i)
        assert a.record()["garment"] == b.record()["garment"] and np.array_equal(a.fabric, b.fabric)
        assert np.array_equal(a.garment_points, b.garment_points) and a.style.kind == "jacket"
        assert a.jacket_fabric is not None and not np.array_equal(a.jacket_fabric, a.fabric)


def test_jacket_job_validates_with_its_prims_in_the_usd(make_manifest, tmp_path):
    """A two-identity jacket job (bomber, blazer): validate re-casts every label and re-projects
    every mesh_triangle_id, the USD holds the shell and collar prims numbered after the T-shirt."""
    import json

    from datagen.executors.local import run_job
    from datagen.io.usd import read_indexed_meshes
    from datagen.validate import validate_dataset

    m = make_manifest(_with_kinds({"jacket": 1.0}, job={"seed": JACKET_SEED, "samples": 2, "shard_size": 1},
                                  identity={"count": 2}, render={"passes": PASSES}, **JACKET_VIEW))
    root = tmp_path / "jk"
    run_job(m, root, workers=1)
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert all(s.checks["segmentation_rederived_mismatch_fraction"] <= 0.002 for s in rep.samples)
    assert sum(s.checks.get("mesh_triangle_pixels", 0) for s in rep.samples) > 0
    styles = set()
    for index_path in sorted(root.glob("shards/*/index.json")):
        for rec in json.loads(index_path.read_text())["samples"]:
            kind = rec["body"]["garment_kind"]
            assert kind["kind"] == "jacket"
            styles.add(kind["jacket_style"])
            prims = read_indexed_meshes(index_path.parent / rec["files"]["usd"]["path"])[GARMENT]
            assert [p for p, _, _, _ in prims] == ["/World/Body/Garment", "/World/Body/GarmentJacket",
                                                   "/World/Body/GarmentJacketCollar"]
            sizes = [len(faces) for _, _, _, faces in prims]
            assert [f for _, f, _, _ in prims] == list(np.cumsum([0] + sizes[:-1]))
    assert styles == {"bomber", "blazer"}
    legend = json.loads((root / "dataset.json").read_text())["legend"]["mesh_triangle_id"]["prims"]
    assert legend["garment"] == ["/World/Body/Garment", "/World/Body/GarmentJacket", "/World/Body/GarmentJacketCollar"]
    run_job(m, tmp_path / "jk2", workers=2)  # the same bytes with two workers
    assert _tree_hashes(tmp_path / "jk2") == _tree_hashes(root)


# ------------------------------------------------------------------------------------ jobs
@pytest.fixture(scope="module")
def mixed_job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest(_with_kinds(ALL, job={"seed": MIXED_SEED, "samples": 4, "shard_size": 2},
                                  identity={"count": 4}, render={"passes": PASSES}))
    root = tmp_path_factory.mktemp("kinds") / "d1"
    run_job(m, root, workers=1)
    return m, root


def _tree_hashes(root, skip=("timings.json",)):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip}


def test_mixed_kinds_job_validates_with_the_trims_in_the_usd(mixed_job):
    """validate re-casts every label (the trims' prims included) and re-projects every
    mesh_triangle_id through its prim's triangles; the USD holds one prim per worn trim, numbered
    after the garment body."""
    import json

    from datagen.io.usd import read_indexed_meshes
    from datagen.validate import validate_dataset

    m, root = mixed_job
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert all(s.checks["segmentation_rederived_mismatch_fraction"] <= 0.002 for s in rep.samples)
    seen = set()
    for index_path in sorted(root.glob("shards/*/index.json")):
        for rec in json.loads(index_path.read_text())["samples"]:
            kind = rec["body"].get("garment_kind", {"kind": "tshirt"})["kind"]
            seen.add(kind)
            prims = read_indexed_meshes(index_path.parent / rec["files"]["usd"]["path"])[GARMENT]
            names = [p for p, _, _, _ in prims]
            assert names[0] == "/World/Body/Garment"
            want = {"tshirt": [], "collared_shirt": ["Yoke", "Collar", "Buttons"], "sweater": ["Yoke", "Band"],
                    "hoodie": ["Yoke", "Hood"] + (["Cords"] if rec["body"].get("garment_kind", {}).get("drawstrings")
                                                  else [])}[kind]
            assert names[1:] == [f"/World/Body/Garment{n}" for n in want]
            first = [f for _, f, _, _ in prims]
            sizes = [len(faces) for _, _, _, faces in prims]
            assert first == list(np.cumsum([0] + sizes[:-1]))
    assert seen == set(ALL)
    legend = json.loads((root / "dataset.json").read_text())["legend"]["mesh_triangle_id"]["prims"]
    assert legend["garment"] == ["/World/Body/Garment"] + [f"/World/Body/Garment{n}" for n in
                                                           ("Yoke", "Collar", "Buttons", "Hood", "Cords", "Band")]
    assert sum(s.checks.get("mesh_triangle_pixels", 0) for s in rep.samples) > 0


def test_mixed_kinds_job_is_the_same_bytes_with_two_workers(mixed_job, tmp_path):
    from datagen.executors.local import run_job

    m, root = mixed_job
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(root)


@pytest.mark.slow
def test_default_clothing_writes_the_bytes_it_wrote_before_garment_kinds(tmp_path, face_model_path):
    """A body + clothing job with the default kinds: every sample file (EXR, USD, index, env
    maps, identity assets) is byte-identical to what the code before garment kinds wrote;
    dataset.json differs only by the resolved manifest's new field (and its legend's prims)."""
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", PRE_GARMENT_KINDS, "datagen"], check=True,
                                 capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"needs the repository's git history: {exc}")
    old = tmp_path / "old-code"
    old.mkdir()
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    manifest = tmp_path / "m.toml"
    manifest.write_text(
        f'[face_model]\npath = "{face_model_path}"\n[job]\nseed = 11\nsamples = 2\nshard_size = 1\n'
        '[identity]\ncount = 2\n[camera]\nresolution = [64, 64]\ndistance_cm = [110.0, 120.0]\n'
        '[appearance]\ntexture_resolution = 128\n[render]\nspp = 2\npasses = ["beauty", "segmentation", '
        '"depth", "normal", "albedo", "triangle_id", "barycentric", "mesh_triangle_id", "part_masks"]\n'
        '[body]\nenabled = true\n[clothing]\nenabled = true\n')
    outs = {}
    for name, code in (("old", old), ("new", REPO)):
        env = {**os.environ, "PYTHONPATH": str(code)}
        proc = subprocess.run([sys.executable, "-m", "datagen.cli", "run", str(manifest), "--out",
                               str(tmp_path / name), "--no-progress"], env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs[name] = _tree_hashes(tmp_path / name, skip=("timings.json", "dataset.json"))
    assert outs["new"] == outs["old"]
