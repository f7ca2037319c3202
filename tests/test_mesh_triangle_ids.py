"""Dense correspondence on the torso, garment and glasses (EXR layer `mesh_triangle_id`): a real
small render of a head with its body, a garment and eyeglasses, read back from the EXR and the
sample's USD; the validator's reprojection check and a corrupted id it must catch."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

TORSO, GARMENT, FRAME, LENS = 80, 81, 82, 83
INDEXED = (TORSO, GARMENT, FRAME, LENS)
MANIFEST = {"body": {"enabled": True}, "clothing": {"enabled": True, "probability": 1.0},
            "accessories": {"enabled": True, "glasses_probability": 1.0},
            "job": {"samples": 2, "shard_size": 2}, "identity": {"count": 2},
            # Frontal and far enough back that shoulders, garment and glasses are all in frame.
            "camera": {"resolution": [80, 80], "distance_cm": [110.0, 110.0], "fov_deg": [22.0, 22.0],
                       "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
            "head_pose": {"yaw_deg": [-15.0, 15.0], "pitch_deg": [-5.0, 5.0], "roll_deg": [0.0, 0.0],
                          "translation_cm": [0.0, 0.0]},
            "lights": {"area": {"count": [0, 0]}}}


@pytest.fixture(scope="module")
def job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    m = make_manifest(MANIFEST)
    assert "mesh_triangle_id" in m.render.passes  # on by default
    root = tmp_path_factory.mktemp("meshtri") / "d"
    run_job(m, root, workers=1)
    return m, root


def _samples(root):
    from datagen.io.exr import read_exr

    for index_path in sorted(root.glob("shards/*/index.json")):
        for rec in json.loads(index_path.read_text())["samples"]:
            assert rec["status"] == "ok"
            layers, _ = read_exr(index_path.parent / rec["files"]["exr"]["path"])
            yield index_path.parent, rec, layers, index_path.parent / rec["files"]["usd"]["path"]


def test_every_body_clothing_and_glasses_pixel_names_a_usd_triangle_that_lands_on_it(job):
    """Read back with plain pxr: the legend's prim of the pixel's part, its faceVertexIndices row
    `mesh_triangle_id`, the barycentrics -> the EXR's world position (and, through the USD
    camera, the pixel centre). Head pixels keep their triangle_id and have no mesh id."""
    from pxr import Usd, UsdGeom

    from datagen.io.usd import project_points

    m, root = job
    legend = json.loads((root / "dataset.json").read_text())["legend"]
    prims = legend["mesh_triangle_id"]["prims"]
    assert prims == {"torso": ["/World/Body/Torso"], "garment": ["/World/Body/Garment"],
                     "glasses_frame": ["/World/Accessories/GlassesFrame"],
                     "glasses_lens": ["/World/Accessories/GlassesLens"]}
    assert legend["exr_layers"]["mesh_triangle_id"]["dtype"] == "uint32"
    seen = {pid: 0 for pid in INDEXED}
    for _, rec, layers, usd in _samples(root):
        seg, mt, tri, bary = (layers[k] for k in ("segmentation", "mesh_triangle_id", "triangle_id", "barycentric"))
        on = np.isin(seg, INDEXED)
        assert np.array_equal(mt >= 0, on)  # exactly the indexed parts' pixels
        assert np.all(tri[on] == -1) and np.all(mt[tri >= 0] == -1)  # the head's ids are untouched
        stage = Usd.Stage.Open(str(usd))
        for name, (path,) in prims.items():
            pid = legend["parts"][name]
            px = seg == pid
            seen[pid] += int(px.sum())
            if not px.any():
                continue
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
            assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get()).tolist()) == {3}
            faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
            pts = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
            assert mesh.GetPrim().GetCustomDataByKey("datagen:meshTriangleIdLayer") == "mesh_triangle_id"
            assert mesh.GetPrim().GetCustomDataByKey("datagen:meshTriangleIdFirst") == 0
            t = mt[px]
            assert t.max() < len(faces)
            b = bary[px].astype(np.float64)
            assert np.all(b >= -1e-6) and np.all(b.sum(axis=1) <= 1 + 1e-6)
            v = pts[faces[t]]
            p = (1 - b[:, :1] - b[:, 1:]) * v[:, 0] + b[:, :1] * v[:, 1] + b[:, 1:] * v[:, 2]
            assert np.abs(p - layers["position"][px]).max() < 1e-3, name
            rows, cols = np.nonzero(px)
            xy = project_points(usd, p)
            assert np.hypot(xy[:, 0] - cols - 0.5, xy[:, 1] - rows - 0.5).max() < 0.01, name
    assert all(n > 20 for n in seen.values()), seen


def test_validate_rebuilds_the_parts_from_the_usd_and_catches_one_wrong_id(job, tmp_path):
    from datagen.io.exr import read_exr, write_exr
    from datagen.io.shards import sha256_file
    from datagen.validate import validate_dataset

    m, root = job
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    for s in rep.samples:
        assert s.checks["mesh_triangle_pixels"] > 0
        assert s.checks["mesh_triangle_reprojection_max_px"] < 0.01
        assert s.checks["mesh_triangle_depth_max_err_cm"] < 1e-3
    # One garment pixel's id moved to the neighbouring triangle: only that id differs.
    d = tmp_path / "bad"
    shutil.copytree(root, d)
    sdir, rec, layers, _ = next(_samples(d))
    exr = sdir / rec["files"]["exr"]["path"]
    mt = layers["mesh_triangle_id"]
    r, c = np.argwhere(layers["segmentation"] == GARMENT)[0]
    mt[r, c] = mt[r, c] + 1 if mt[r, c] > 0 else 1
    _, meta = read_exr(exr)
    write_exr(exr, layers, {"sample_index": meta["sample_index"]})
    index_path = sdir / "index.json"
    index = json.loads(index_path.read_text())
    f = index["samples"][0]["files"]["exr"]
    assert index["samples"][0]["index"] == rec["index"]
    f["sha256"], f["bytes"] = sha256_file(exr), exr.stat().st_size
    index_path.write_text(json.dumps(index))
    rep = validate_dataset(d)
    errs = [e for s in rep.samples for e in s.errors]
    assert not rep.ok and errs and all("mesh_triangle_id" in e for e in errs), errs
    assert any(e.startswith("1 pixels: surface point from mesh_triangle_id") for e in errs), errs


def test_mitsubas_rectangle_is_the_two_triangles_the_usd_window_repeats():
    """The set's window is a Mitsuba rectangle, which Mitsuba meshes itself: its hit faces index
    the USD window only while its corners and faces are background.WINDOW_CORNERS / WINDOW_FACES."""
    from datagen.render.contributors.background import WINDOW_CORNERS, WINDOW_FACES
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    rect = mi.load_dict({"type": "scene", "r": {"type": "rectangle"}}).shapes()[0]
    assert rect.is_mesh() and rect.vertex_count() == 4 and rect.face_count() == 2
    corners = np.array([np.array(rect.vertex_position(i)).ravel() for i in range(4)])
    faces = np.array([np.array(rect.face_indices(i)).ravel() for i in range(2)])
    assert np.array_equal(corners[:, :2], WINDOW_CORNERS) and np.all(corners[:, 2] == 0)
    assert np.array_equal(faces, WINDOW_FACES)


def test_the_sets_room_and_window_are_numbered_in_turn(make_manifest, tmp_path):
    """The procedural set (part 88): room and box pixels index /World/Set/Room (the scene's room
    mesh has spare box slots after the sample's boxes, so the USD's faces are its prefix); window
    pixels continue after the room's triangles into /World/Set/Window; validate passes, and the
    two USD prims rebuild every set pixel onto its pixel centre."""
    from pxr import Usd, UsdGeom

    from datagen.executors.local import run_job
    from datagen.io.usd import project_points
    from datagen.validate import validate_dataset

    # A wide view from the back of the room: the window is in frame.
    m = make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "camera": {"resolution": [64, 64],
                       "fov_deg": [60.0, 60.0]},
                       "background": {"kinds": {"set": 1.0}, "set_boxes": [2, 3]}})
    root = tmp_path / "set"
    run_job(m, root, workers=1)
    legend = json.loads((root / "dataset.json").read_text())["legend"]
    assert legend["mesh_triangle_id"]["prims"] == {"set": ["/World/Set/Room", "/World/Set/Window"]}
    _, rec, layers, usd = next(_samples(root))
    seg, mt, bary = layers["segmentation"], layers["mesh_triangle_id"], layers["barycentric"]
    on = mt >= 0
    assert np.array_equal(on, seg == 88) and np.all(layers["triangle_id"][on] == -1)
    stage = Usd.Stage.Open(str(usd))  # held: a prim outlives no stage
    p = np.zeros((int(on.sum()), 3))
    first = 0
    for path in legend["mesh_triangle_id"]["prims"]["set"]:
        prim = stage.GetPrimAtPath(path)
        assert prim.GetCustomDataByKey("datagen:meshTriangleIdFirst") == first
        mesh = UsdGeom.Mesh(prim)
        faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
        pts = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
        t = mt[on]
        mine = (t >= first) & (t < first + len(faces))
        assert mine.sum() > (200 if path.endswith("Room") else 0), path
        b = bary[on][mine].astype(np.float64)
        v = pts[faces[t[mine] - first]]
        p[mine] = (1 - b[:, :1] - b[:, 1:]) * v[:, 0] + b[:, :1] * v[:, 1] + b[:, 1:] * v[:, 2]
        first += len(faces)
    assert first == 2 * (5 + 6 * len(rec["params"]["background"]["boxes"])) + 2 and mt.max() < first
    rows, cols = np.nonzero(on)
    xy = project_points(usd, p)
    assert np.hypot(xy[:, 0] - cols - 0.5, xy[:, 1] - rows - 0.5).max() < 0.01
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert rep.samples[0].checks["mesh_triangle_pixels"] == int(on.sum())
    # The window's emission is a UsdLux RectLight too (a DCC lights the room with it): its size,
    # radiance and facing are the record's; it is not one of the sample's lights.
    from pxr import UsdLux

    from datagen.io.usd import read_sample_stage

    w = rec["params"]["background"]["window"]
    lux = UsdLux.RectLight(stage.GetPrimAtPath("/World/Set/WindowLight"))
    assert lux and lux.GetWidthAttr().Get() == pytest.approx(w["width"]) and lux.GetHeightAttr().Get() == pytest.approx(w["height"])
    colour = np.array(lux.GetColorAttr().Get()) * lux.GetIntensityAttr().Get()
    assert np.allclose(colour, w["radiance_rgb"], rtol=1e-5)
    m_usd = np.array(UsdGeom.Xformable(lux.GetPrim()).ComputeLocalToWorldTransform(0)).T  # column vectors
    to_world = np.asarray(w["to_world"], np.float64)
    emits = -m_usd[:3, 2] / np.linalg.norm(m_usd[:3, 2])  # a RectLight emits along its -Z
    assert np.allclose(emits, to_world[:3, 2], atol=1e-6)  # into the room, as the renderer's rectangle
    gap = (m_usd[:3, 3] - to_world[:3, 3]) @ to_world[:3, 2]
    assert 0 < gap < 0.1 and np.allclose(m_usd[:3, 3] - gap * to_world[:3, 2], to_world[:3, 3], atol=1e-5)
    assert len(read_sample_stage(usd)["lights"]) == len(rec["params"]["lights"])


def test_two_workers_write_the_same_bytes(job, tmp_path):
    import hashlib

    from datagen.executors.local import run_job

    m, root = job
    run_job(m, tmp_path / "d2", workers=2)

    def tree(r):
        return {str(p.relative_to(r)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(r.rglob("*")) if p.is_file() and p.name != "timings.json"}

    assert tree(tmp_path / "d2") == tree(root)
