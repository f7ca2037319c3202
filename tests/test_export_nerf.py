"""`datagen export nerf`: a real sequence rendered by Mitsuba, exported, and read back by a reader
written here from nerfstudio's documented transforms.json format (json + PIL + numpy, no datagen
code): landmarks reproject through every frame's camera, depth back-projects onto the rendered
surface, and the Δ3DMM field maps the posed surface onto the canonical one. Handheld sequences
with a Brown-Conrady and a Kannala-Brandt lens reproject through OpenCV (cv2.projectPoints,
cv2.fisheye.projectPoints) from the exported coefficients; with `[calibration]` on the perturbed
cameras in transforms_noisy.json differ from the exact ones by exactly the recorded errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from datagen.executors.local import run_job
    from datagen.manifest import parse_manifest

    root = tmp_path_factory.mktemp("nerf")
    m = parse_manifest({"job": {"seed": 21, "samples": 5, "shard_size": 5}, "identity": {"count": 1},
                        "sequence": {"frames": 5, "vary": ["expression", "camera", "head_pose"], "keyframes": 2},
                        "camera": {"resolution": [64, 48], "principal_point_jitter_px": 3.0},
                        "head_pose": {"yaw_deg": [-20.0, 20.0], "translation_cm": [-2.0, 2.0]},
                        "render": {"spp": 2, "subsurface": False}})
    run_job(m, root / "ds", workers=1, progress=False)
    out = root / "export"
    cmd = [sys.executable, "-m", "datagen", "export", "nerf", str(root / "ds"), "--out", str(out),
           "--view-every", "2", "--no-progress"]
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True)
    return root / "ds", out / "sequence_0000"


# ------------------------------------------------------------------ the independent reader
def ns_read(scene: Path, name: str = "transforms.json") -> list[dict]:
    """nerfstudio's format: per-frame (or top-level) intrinsics, camera_model OPENCV (radial
    1 + k1 r^2 + k2 r^4 + k3 r^6 + k4 r^8, tangential p1 p2) or OPENCV_FISHEYE (k1..k4), a
    camera-to-world transform_matrix with OpenGL camera axes (x right, y up, z back), paths
    relative to the file; pixel coordinates with pixel centres at i + 0.5."""
    meta = json.loads((scene / name).read_text())
    frames = []
    for f in meta["frames"]:
        g = lambda k, d=None: f.get(k, meta.get(k, d))  # noqa: E731
        frames.append({"fx": g("fl_x"), "fy": g("fl_y"), "cx": g("cx"), "cy": g("cy"), "w": g("w"), "h": g("h"),
                       "model": g("camera_model"), "dist": [g(k, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2")],
                       "c2w": np.array(f["transform_matrix"], float),
                       "image": np.asarray(Image.open(scene / f["file_path"])),
                       "mask": np.asarray(Image.open(scene / f["mask_path"])),
                       "depth": np.asarray(Image.open(scene / f["depth_file_path"])).astype(np.float64) * 1e-3,
                       "file_path": f["file_path"]})
    return frames, meta


def ns_project(fr: dict, pts: np.ndarray) -> np.ndarray:
    w2c = np.linalg.inv(fr["c2w"])
    pc = pts @ w2c[:3, :3].T + w2c[:3, 3]  # OpenGL camera: looks along -z, y up
    k1, k2, k3, k4, p1, p2 = fr["dist"]
    if fr["model"] == "OPENCV_FISHEYE":  # equidistant: theta_d = theta (1 + k1 th^2 + ... + k4 th^8)
        rho = np.hypot(pc[:, 0], pc[:, 1])
        th = np.arctan2(rho, -pc[:, 2])
        t2 = th * th
        s = th * (1 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4) / rho
        xd, yd = pc[:, 0] * s, -pc[:, 1] * s
    else:
        x, y = pc[:, 0] / -pc[:, 2], -pc[:, 1] / -pc[:, 2]
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3 + k4 * r2**4
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fr["fx"] * xd + fr["cx"], fr["fy"] * yd + fr["cy"]], axis=1)


def cv_project(fr: dict, pts: np.ndarray) -> np.ndarray:
    """The same camera through OpenCV: OpenCV camera axes (y down, z forward), integer pixel
    centres (cx - 0.5, cy - 0.5), distCoeffs (k1, k2, p1, p2, k3) or fisheye D (k1..k4)."""
    import cv2

    w2c = np.linalg.inv(fr["c2w"] @ np.diag([1.0, -1.0, -1.0, 1.0]))
    rvec, _ = cv2.Rodrigues(w2c[:3, :3])
    K = np.array([[fr["fx"], 0, fr["cx"] - 0.5], [0, fr["fy"], fr["cy"] - 0.5], [0, 0, 1.0]])
    k1, k2, k3, k4, p1, p2 = fr["dist"]
    if fr["model"] == "OPENCV_FISHEYE":
        assert p1 == p2 == 0.0
        xy, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, w2c[:3, 3], K, np.array([k1, k2, k3, k4]))
    else:
        assert fr["model"] == "OPENCV" and k4 == 0.0  # OpenCV's 5-coefficient model has no r^8 term
        xy, _ = cv2.projectPoints(pts, rvec, w2c[:3, 3], K, np.array([k1, k2, p1, p2, k3]))
    return xy.reshape(-1, 2) + 0.5


def index_records(ds_dir: Path) -> dict[int, dict]:
    """The dataset's index records read as plain JSON, by sample index."""
    recs = {}
    for idx in sorted(ds_dir.glob("shards/*/index.json")):
        recs.update({r["index"]: r for r in json.loads(idx.read_text())["samples"]})
    return recs


# ------------------------------------------------------------------ tests
def test_landmarks_reproject_through_every_exported_camera(exported):
    from datagen.io.dataset import Dataset

    ds_dir, scene = exported
    frames, meta = ns_read(scene)
    params = np.load(scene / "face_params.npz")
    ds = Dataset(ds_dir)
    assert len(frames) == len(ds) == 5
    assert meta["camera_model"] == "OPENCV" and all(f["model"] == "OPENCV" for f in frames)
    for k, fr in enumerate(frames):
        ref = ds.get(int(params["sample_index"][k]))  # the renderer's own 2D landmarks
        xy = ns_project(fr, params["landmarks68_world_m"][k])
        assert np.abs(xy - ref["landmarks68_xy"]).max() < 0.01
        assert fr["image"].shape == (fr["h"], fr["w"], 3) and fr["image"].dtype == np.uint8
        # The camera really is OpenGL: the head is in front of it (negative z).
        w2c = np.linalg.inv(fr["c2w"])
        assert np.all((params["landmarks68_world_m"][k] @ w2c[:3, :3].T + w2c[:3, 3])[:, 2] < 0)
    # Nerfstudio's world is +Z up: the head's up axis (model +Y) points along +Z.
    up = params["head_rotation"][0] @ np.array([0.0, 1.0, 0.0])
    assert up[2] > 0.9
    # Splits: the end of the performance is novel_expression, every 2nd other frame novel_view.
    assert meta["test_filenames"] == [frames[-1]["file_path"]]
    assert meta["val_filenames"] == [frames[1]["file_path"], frames[3]["file_path"]]
    assert set(meta["train_filenames"]) == {frames[0]["file_path"], frames[2]["file_path"]}


def test_depth_and_mask_back_project_onto_the_rendered_surface(exported):
    from datagen.io.dataset import Dataset

    ds_dir, scene = exported
    frames, meta = ns_read(scene)
    params = np.load(scene / "face_params.npz")
    ds = Dataset(ds_dir, layers=["position", "segmentation"])
    # The export world -> datagen world map the file documents (no datagen code to read it).
    W = np.array(meta["datagen_world_from_export"])
    for k, fr in enumerate(frames):
        ref = ds.get(int(params["sample_index"][k]))
        assert np.array_equal(fr["mask"] > 0, ref["segmentation"] != 0)
        j, i = np.nonzero(fr["depth"] > 0)
        z = fr["depth"][j, i]
        # A ray through the pixel centre (i + 0.5), OpenGL camera axes, scaled to the z-depth.
        d = np.stack([(i + 0.5 - fr["cx"]) / fr["fx"], -(j + 0.5 - fr["cy"]) / fr["fy"], -np.ones_like(z)], 1)
        p = (d * z[:, None]) @ fr["c2w"][:3, :3].T + fr["c2w"][:3, 3]
        p_cm = p @ W[:3, :3].T + W[:3, 3]
        assert np.abs(p_cm - ref["position"][j, i]).max() < 0.06  # 16-bit mm quantisation: 0.05 cm


def test_delta3dmm_maps_posed_surface_points_to_canonical_points(exported):
    from datagen.export.deform import Delta3DMM

    ds_dir, scene = exported
    tri = np.load(scene / "meshes" / "triangles.npy")
    canonical = np.load(scene / "meshes" / "canonical.npy").astype(np.float64)
    topo = json.loads((ds_dir / "dataset.json").read_text())["legend"]["landmarks68_vertex_indices"]
    params = np.load(scene / "face_params.npz")
    rng = np.random.default_rng(0)
    for k in (0, 4):
        posed = np.load(scene / "meshes" / f"frame_{k:05d}.npy").astype(np.float64)
        assert np.abs(posed[topo] - params["landmarks68_world_m"][k]).max() < 1e-6
        field = Delta3DMM(posed, canonical, tri, falloff=0.01)
        t = rng.integers(len(tri), size=400)
        b = rng.dirichlet([1, 1, 1], size=400)
        x = np.einsum("nk,nkd->nd", b, posed[tri[t]])
        want = np.einsum("nk,nkd->nd", b, canonical[tri[t]])
        delta, dist = field(x)
        assert dist.max() < 1e-9
        assert np.abs(x + delta - want).max() * 100 < 1e-4  # metres -> cm
        # Off the surface: the closest point is the true one (brute force over every triangle).
        from datagen.export.deform import closest_points_on_triangles

        probe = x[:12] + rng.normal(0, 0.01, size=(12, 3))
        _, _, _, dq = field.closest(probe)
        for p, dd in zip(probe, dq):
            P = np.repeat(p[None], len(tri), axis=0)
            q, _ = closest_points_on_triangles(P, posed[tri[:, 0]], posed[tri[:, 1]], posed[tri[:, 2]])
            assert dd == pytest.approx(np.linalg.norm(q - P, axis=1).min(), abs=1e-12)
        # Off the surface the correction fades with the distance to the mesh.
        far = x + np.array([0.0, 0.0, 0.5])
        fd, fdist = field(far)
        assert np.all(fdist > 0.1) and np.all(np.linalg.norm(fd, axis=1) <= np.linalg.norm(delta, axis=1) * np.exp(-10) + 1e-12)
        # The per-pixel layer is the same field at the visible surface of every pixel.
        layer = np.load(scene / "deformation" / f"frame_{k:05d}.npy")
        from datagen.io.dataset import Dataset

        ref = Dataset(ds_dir, layers=["position"]).get(int(params["sample_index"][k]))
        W = np.array(json.loads((scene / "transforms.json").read_text())["datagen_world_from_export"])
        fg = np.abs(layer).sum(-1) > 0
        pos = ref["position"][fg].astype(np.float64)
        pos_m = (pos - W[:3, 3]) @ np.linalg.inv(W[:3, :3]).T
        d2, _ = field(pos_m)
        assert fg.sum() > 50 and np.abs(d2 - layer[fg]).max() * 100 < 1e-3


def test_export_params_carry_ict_and_arkit_names(exported):
    from datagen.core import EXPRESSION_NAMES
    from datagen.export.arkit import ARKIT_NAMES, ict_to_arkit, ict_to_arkit_mapping

    _, scene = exported
    doc = json.loads((scene / "face_params.json").read_text())
    params = np.load(scene / "face_params.npz")
    assert doc["ict_expression_names"] == list(EXPRESSION_NAMES) and len(doc["arkit_names"]) == 52
    mapping = ict_to_arkit_mapping()
    assert {v for v in mapping.values() if v} <= set(ARKIT_NAMES)
    assert set(ARKIT_NAMES) - {v for v in mapping.values() if v} == {"tongueOut"}
    ex = params["ict_expression"]
    ar = params["arkit_expression"]
    assert ex.shape == (5, 57) and ar.shape == (5, 52) and np.abs(ex[0] - ex[-1]).max() > 0.05
    i, j = EXPRESSION_NAMES.index("jawOpen"), ARKIT_NAMES.index("jawOpen")
    assert np.allclose(ar[:, j], ex[:, i])
    bl, br = EXPRESSION_NAMES.index("browInnerUp_L"), EXPRESSION_NAMES.index("browInnerUp_R")
    assert np.allclose(ar[:, ARKIT_NAMES.index("browInnerUp")], (ex[:, bl] + ex[:, br]) / 2)
    assert np.allclose(ict_to_arkit(ex), ar, atol=1e-6)


def test_a_rig_sequence_exports_its_held_out_camera_as_novel_view(tmp_path):
    from datagen.executors.local import run_job
    from datagen.export.nerf import export_nerf
    from datagen.io.dataset import Dataset
    from datagen.manifest import parse_manifest

    m = parse_manifest({"job": {"seed": 4, "samples": 6, "shard_size": 6}, "identity": {"count": 1},
                        "sequence": {"frames": 6, "capture": "rig", "rig_cameras": 3, "performance": True,
                                     "arc_deg": [60.0, 60.0]},
                        "camera": {"resolution": [48, 48]}, "render": {"spp": 1, "subsurface": False}})
    run_job(m, tmp_path / "ds", workers=1, progress=False)
    export_nerf(tmp_path / "ds", tmp_path / "x", novel_expression=0.0, meshes=False)
    frames, meta = ns_read(tmp_path / "x" / "sequence_0000")
    params = np.load(tmp_path / "x" / "sequence_0000" / "face_params.npz")
    ds = Dataset(tmp_path / "ds")
    held = [f["file_path"] for f, r in zip(frames, json.loads((tmp_path / "x" / "sequence_0000" / "transforms.json")
                                                              .read_text())["frames"]) if r["camera_index"] == 2]
    assert meta["val_filenames"] == held and len(held) == 2 and not meta["test_filenames"]
    for k, fr in enumerate(frames):
        ref = ds.get(int(params["sample_index"][k]))
        assert np.abs(ns_project(fr, params["landmarks68_world_m"][k]) - ref["landmarks68_xy"]).max() < 0.01
    # One instant, three views: the same expression, three different camera centres.
    assert np.array_equal(params["ict_expression"][0], params["ict_expression"][2])
    assert len({tuple(np.round(f["c2w"][:3, 3], 6)) for f in frames[:3]}) == 3


def test_preview_shows_every_frame_with_its_landmarks(exported):
    from datagen.export.preview import write_preview, write_trajectories
    from PIL import ImageSequence

    _, scene = exported
    path = write_preview(scene, fps=10.0)
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(path))]
    meta = json.loads((scene / "transforms.json").read_text())
    params = np.load(scene / "face_params.npz")
    assert len(frames) == len(meta["frames"]) == 5
    s = frames[0].shape[0] // meta["frames"][0]["h"]
    for k, img in enumerate(frames):
        assert img.shape == (meta["frames"][k]["h"] * s, 3 * meta["frames"][k]["w"] * s, 3)
        xy = ns_project(ns_read(scene)[0][k], params["landmarks68_world_m"][k]) * s
        vis = params["landmarks68_visible"][k]
        px = img[np.clip(xy[vis, 1].astype(int), 0, img.shape[0] - 1), np.clip(xy[vis, 0].astype(int), 0, img.shape[1] - 1)]
        assert np.mean(np.all(px == (60, 230, 60), axis=1)) > 0.8  # the visible landmarks' green dots
    fig = write_trajectories(scene)
    assert Image.open(fig).size[0] > 300


# ------------------------------------------------------------------ lenses and calibration noise
# One handheld sequence per lens model (4 frames at 64², 1 spp). The Brown-Conrady one also has
# `[calibration]` on; the fisheye one has it off.
LENSES = {
    "brown_conrady": ({"model": "brown_conrady", "k1": [-0.30, -0.25], "k2": [0.05, 0.08], "p1": [-0.004, 0.004],
                       "p2": [-0.004, 0.004], "k3": [-0.01, 0.01]}, [40.0, 45.0], [40.0, 50.0]),
    "kannala_brandt": ({"model": "kannala_brandt", "k1": [-0.05, 0.05], "k2": [-0.02, 0.02], "k3": [-0.005, 0.005],
                        "k4": [-0.001, 0.001]}, [60.0, 70.0], [25.0, 30.0]),
}
CALIBRATION = {"enabled": True, "focal_rel_sigma": 0.05, "principal_point_px": 3.0, "rotation_deg": 1.0,
               "translation_cm": 1.0, "expression_sigma": 0.1}


@pytest.fixture(scope="module", params=sorted(LENSES))
def lens_exported(request, tmp_path_factory):
    from datagen.executors.local import run_job
    from datagen.export.nerf import export_nerf
    from datagen.manifest import parse_manifest

    lens, fov, dist = LENSES[request.param]
    root = tmp_path_factory.mktemp(request.param)
    doc = {"job": {"seed": 19, "samples": 4, "shard_size": 4}, "identity": {"count": 1},
           "sequence": {"frames": 4, "capture": "handheld", "arc_deg": [30.0, 40.0], "vary": ["expression"]},
           "camera": {"resolution": [64, 64], "fov_deg": fov, "distance_cm": dist, "principal_point_jitter_px": 2.0,
                      "lens": lens},
           "render": {"spp": 1, "subsurface": False}}
    if request.param == "brown_conrady":
        doc["calibration"] = CALIBRATION
    run_job(parse_manifest(doc), root / "ds", workers=1, progress=False)
    export_nerf(root / "ds", root / "x", meshes=False)
    return request.param, root / "ds", root / "x" / "sequence_0000"


def test_lens_landmarks_reproject_through_opencv(lens_exported):
    pytest.importorskip("cv2")
    model, ds_dir, scene = lens_exported
    frames, meta = ns_read(scene)
    params = np.load(scene / "face_params.npz")
    recs = index_records(ds_dir)
    want = {"brown_conrady": "OPENCV", "kannala_brandt": "OPENCV_FISHEYE"}[model]
    assert len(frames) == 4 and meta["camera_model"] == want and all(f["model"] == want for f in frames)
    for k, fr in enumerate(frames):
        rec = recs[int(meta["frames"][k]["datagen_sample_index"])]
        lens = rec["params"]["camera"]["lens"]  # what the renderer used
        assert lens["model"] == model and rec["params"]["sequence"]["capture"] == "handheld"
        named = dict(zip(("k1", "k2", "k3", "k4", "p1", "p2"), fr["dist"]))
        assert all(named[c] == lens[c] for c in lens if c != "model")
        assert abs(named["k1"]) > 1e-4  # really distorted
        pts = params["landmarks68_world_m"][k]
        stored = np.asarray(rec["landmarks68"]["xy"], np.float64)
        assert np.abs(cv_project(fr, pts) - stored).max() < 0.01
        assert np.abs(ns_project(fr, pts) - stored).max() < 0.01  # nerfstudio's own formula agrees
        # The coefficients matter: without them the projection misses by many times the tolerance
        # (a fraction of a pixel at 64², the face near the frame's centre).
        pinhole = ns_project({**fr, "model": "OPENCV", "dist": [0.0] * 6}, pts)
        assert np.abs(pinhole - stored).max() > 0.05
    # The handheld camera moves around the face.
    assert len({tuple(np.round(f["c2w"][:3, 3], 6)) for f in frames}) == 4
    if model == "kannala_brandt":  # no [calibration]: no estimate anywhere
        assert not (scene / "transforms_noisy.json").exists()
        assert "ict_expression_estimated" not in params.files


# Only the Brown-Conrady dataset has [calibration] on (the fisheye one checks its absence above).
@pytest.mark.parametrize("lens_exported", ["brown_conrady"], indirect=True)
def test_calibration_noise_exports_flagged_cameras_off_by_the_recorded_errors(lens_exported):
    cv2 = pytest.importorskip("cv2")
    model, ds_dir, scene = lens_exported
    exact, meta = ns_read(scene)
    noisy, nmeta = ns_read(scene, "transforms_noisy.json")
    recs = index_records(ds_dir)
    assert nmeta["datagen_estimated"] is True and "datagen_estimated" not in meta
    assert nmeta["datagen_error_model"]["focal_rel_sigma"] == CALIBRATION["focal_rel_sigma"]
    assert [f["file_path"] for f in noisy] == [f["file_path"] for f in exact]
    assert nmeta["train_filenames"] == meta["train_filenames"] and nmeta["camera_model"] == meta["camera_model"]
    W = np.array(meta["datagen_world_from_export"])  # export (m) -> datagen world (cm)
    F = np.diag([1.0, -1.0, -1.0])  # OpenGL <-> OpenCV camera axes
    params = np.load(scene / "face_params.npz")
    for k, (e, n) in enumerate(zip(exact, noisy)):
        fj = nmeta["frames"][k]
        rec = recs[int(fj["datagen_sample_index"])]
        est = rec["calibration_estimate"]
        err = est["errors"]
        assert fj["datagen_estimated"] is True and est["estimated"] is True and fj["datagen_calibration_errors"] == err
        assert err["focal_scale"] != 1.0 and min(map(abs, err["principal_point_px"] + err["translation_cm"])) > 0
        assert n["fx"] == pytest.approx(e["fx"] * err["focal_scale"], rel=1e-12)
        assert n["fy"] == pytest.approx(e["fy"] * err["focal_scale"], rel=1e-12)
        assert n["cx"] == pytest.approx(e["cx"] + err["principal_point_px"][0], abs=1e-9)
        assert n["cy"] == pytest.approx(e["cy"] + err["principal_point_px"][1], abs=1e-9)
        assert n["dist"] == e["dist"] and (n["w"], n["h"]) == (e["w"], e["h"])  # the lens is not perturbed
        # Rotation: R_opencv turned about its own axes by the recorded axis-angle.
        turn = F @ e["c2w"][:3, :3].T @ n["c2w"][:3, :3] @ F
        R_err, _ = cv2.Rodrigues(np.array(err["rotation_axis_angle_rad"]))
        assert np.abs(turn - R_err).max() < 1e-9 and np.abs(turn - np.eye(3)).max() > 1e-4
        # Translation: the camera centre moved by the recorded cm, in the export world's metres.
        moved_cm = W[:3, :3] @ (n["c2w"][:3, 3] - e["c2w"][:3, 3])
        assert np.abs(moved_cm - np.array(err["translation_cm"])).max() < 1e-9
        # The perturbed camera no longer reproduces the stored landmarks.
        stored = np.asarray(rec["landmarks68"]["xy"], np.float64)
        assert np.abs(cv_project(n, params["landmarks68_world_m"][k]) - stored).max() > 0.5
        # The estimated expression sits beside the exact one.
        assert np.allclose(params["ict_expression_estimated"][k], est["expression"], atol=1e-6)
        assert np.abs(params["ict_expression_estimated"][k] - params["ict_expression"][k]).max() > 0.01
    doc = json.loads((scene / "face_params.json").read_text())
    assert "ESTIMATED" in doc["arrays"]["ict_expression_estimated"] and doc["calibration_estimate"].startswith("present")
    assert params["arkit_expression_estimated"].shape == (4, 52)
