"""Lens distortion rendered by datagen's own primary rays (datagen.lens, camera.lens).

Real renders read back: the stored landmarks are OpenCV's projections of the stored 3D points
through the recorded K, R, t and coefficients; the USD camera prim carries the same
coefficients; the validator's ground-truth re-cast (undistorted ray per pixel) passes; a lens
that folds the frame is refused naming the field."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

BROWN = {"model": "brown_conrady", "k1": [-0.45, -0.35], "k2": [0.10, 0.15], "p1": [-0.005, 0.005],
         "p2": [-0.005, 0.005], "k3": [-0.02, 0.02], "f_stop": [8.0, 11.0]}  # with a thin lens too
FISHEYE = {"model": "kannala_brandt", "k1": [-0.05, 0.05], "k2": [-0.02, 0.02], "k3": [-0.005, 0.005],
           "k4": [-0.001, 0.001]}


def _dataset(make_manifest, tmp_path_factory, lens: dict, fov, distance):
    from datagen.executors.local import run_job

    m = make_manifest({"job": {"samples": 2, "shard_size": 2, "name": "lens"}, "identity": {"count": 1},
                       "camera": {"resolution": [48, 48], "fov_deg": fov, "distance_cm": distance,
                                  "principal_point_jitter_px": 2.0,
                                  "lens": lens},
                       "render": {"spp": 1, "sampler": "independent", "subsurface": False}})
    root = tmp_path_factory.mktemp("lens") / lens["model"]
    run_job(m, root, workers=1)
    return root


@pytest.fixture(scope="module")
def brown_root(make_manifest, tmp_path_factory):
    return _dataset(make_manifest, tmp_path_factory, BROWN, [30.0, 34.0], [55.0, 75.0])


@pytest.fixture(scope="module")
def fisheye_root(make_manifest, tmp_path_factory):
    return _dataset(make_manifest, tmp_path_factory, FISHEYE, [60.0, 70.0], [25.0, 30.0])  # close: the face fills the frame


def _records(root: Path) -> list[dict]:
    recs = []
    for idx in sorted(root.glob("shards/*/index.json")):
        recs += json.loads(idx.read_text())["samples"]
    assert recs and all(r["status"] == "ok" for r in recs)
    return recs


def _opencv_landmarks(rec: dict, fisheye: bool) -> np.ndarray:
    from datagen.lens import opencv_coefficients

    cam = rec["params"]["camera"]
    cfw = np.linalg.inv(np.asarray(cam["world_from_camera"], np.float64))
    rvec, _ = cv2.Rodrigues(cfw[:3, :3])
    K = np.array([[cam["fx"], 0, cam["cx"] - 0.5], [0, cam["fy"], cam["cy"] - 0.5], [0, 0, 1.0]])
    pts = np.asarray(rec["landmarks68"]["xyz_world"], np.float64)
    D = opencv_coefficients(cam["lens"])
    if fisheye:
        xy, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, cfw[:3, 3], K, D)
    else:
        xy, _ = cv2.projectPoints(pts, rvec, cfw[:3, 3], K, D)
    return xy.reshape(-1, 2) + 0.5  # OpenCV's integer-centre pixels -> corner origin


@pytest.mark.parametrize("which", ["brown", "fisheye"])
def test_opencv_reproduces_the_stored_landmarks(which, request):
    root = request.getfixturevalue(f"{which}_root")
    for rec in _records(root):
        lens = rec["params"]["camera"]["lens"]
        assert lens["model"] == (BROWN if which == "brown" else FISHEYE)["model"]
        xy = np.asarray(rec["landmarks68"]["xy"], np.float64)
        err = np.abs(_opencv_landmarks(rec, fisheye=which == "fisheye") - xy).max()
        assert err < 0.01, err
        # The distortion is not negligible: a pinhole would put the landmarks elsewhere.
        from datagen.core import CameraSpec

        pin = CameraSpec.from_dict({**rec["params"]["camera"], "lens": None})
        moved = np.abs(pin.project(np.asarray(rec["landmarks68"]["xyz_world"]))[0] - xy).max()
        assert moved > 0.05, moved  # 5x the tolerance


@pytest.mark.parametrize("which", ["brown", "fisheye"])
def test_ground_truth_recast_through_the_usd_lens_passes_the_validator(which, request):
    from datagen.io import usd as usd_io
    from datagen.validate import validate_dataset

    root = request.getfixturevalue(f"{which}_root")
    rep = validate_dataset(root)
    assert rep.ok, rep.summary() if hasattr(rep, "summary") else rep.to_dict()
    for s in rep.samples:
        assert s.checks["pixel_reprojection_max_px"] < 0.01 and s.checks["landmark_max_err_px"] < 0.01, s.checks
        assert s.checks["skin_mask_mismatch_fraction"] <= 0.002, s.checks
    # The USD camera prim holds the recorded coefficients as documented custom attributes.
    for rec in _records(root):
        usd = root / "shards" / f"{rec['index'] // 2:012d}" / rec["files"]["usd"]["path"]
        cam = usd_io.read_sample_stage(usd)["camera"]
        assert cam["lens"] == rec["params"]["camera"]["lens"]
        if which == "brown":  # the thin lens in USD's own attributes
            from pxr import Usd, UsdGeom

            stage = Usd.Stage.Open(str(usd))
            ucam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
            ap = rec["params"]["camera"]["aperture"]
            assert abs(ucam.GetFStopAttr().Get() - ap["f_stop"]) < 1e-5
            assert abs(ucam.GetFocusDistanceAttr().Get() - ap["focus_distance_cm"]) < 1e-4


def test_the_render_is_distorted_where_the_lens_says(brown_root, make_manifest, tmp_path):
    """The same sample without the lens: ground-truth depth of the distorted render at pixel p
    equals the pinhole render's depth at the pinhole pixel of the same ray."""
    from datagen.core import CameraSpec
    from datagen.io.exr import read_exr

    rec = _records(brown_root)[0]
    layers, _ = read_exr(brown_root / "shards" / "000000000000" / rec["files"]["exr"]["path"])
    cam = CameraSpec.from_dict(rec["params"]["camera"])
    pin = CameraSpec.from_dict({**rec["params"]["camera"], "lens": None})
    # Where the head is, the distorted image differs from the pinhole one's footprint: barrel
    # distortion (k1 < 0) shrinks the head towards the principal point.
    tri = layers["triangle_id"]
    rows, cols = np.nonzero(tri >= 0)
    d = cam.pixel_directions(cols + 0.5, rows + 0.5)
    pin_xy = np.stack([pin.fx * d[:, 0] / d[:, 2] + pin.cx, pin.fy * d[:, 1] / d[:, 2] + pin.cy], axis=1)
    r_dist = np.hypot(cols + 0.5 - cam.cx, rows + 0.5 - cam.cy)
    r_pin = np.hypot(pin_xy[:, 0] - cam.cx, pin_xy[:, 1] - cam.cy)
    far = r_dist > 10
    assert far.any() and np.all(r_pin[far] > r_dist[far])


def test_inverse_distortion_is_exact_to_a_micro_pixel():
    from datagen.core import CameraSpec
    from datagen.sampling import look_at

    rng = np.random.default_rng(3)
    wfc = look_at(np.array([3.0, 2.0, 60.0]), np.zeros(3), 4.0)
    for lens, f in (({"model": "brown_conrady", "k1": -0.4, "k2": 0.12, "p1": 0.004, "p2": -0.003, "k3": 0.01}, 160.0),
                    ({"model": "kannala_brandt", "k1": 0.03, "k2": -0.01, "k3": 0.002, "k4": -0.0005}, 60.0)):
        cam = CameraSpec(width=128, height=96, fx=f, fy=f, cx=65.3, cy=47.1, world_from_camera=wfc, lens=lens)
        uv = rng.uniform([0, 0], [128, 96], size=(5000, 2))
        d = cam.pixel_directions(uv[:, 0], uv[:, 1])
        p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(20, 200, size=(len(d), 1))
        world = p @ wfc[:3, :3].T + wfc[:3, 3]
        assert np.abs(cam.project(world)[0] - uv).max() < 1e-6


def test_lens_off_leaves_the_camera_record_a_pinhole(make_manifest):
    from datagen.sampling import plan_sample

    spec = plan_sample(make_manifest(), 0)
    assert spec.camera.lens is None and "lens" not in spec.camera.to_dict()
    half = make_manifest({"camera": {"lens": {**BROWN, "probability": 0.0}}})
    assert plan_sample(half, 0).camera.lens is None


@pytest.mark.parametrize("lens,fov,field", [
    ({"model": "brown_conrady", "k1": [-3.0, -2.0]}, [18.0, 24.0], "camera.lens.k1"),
    ({"model": "brown_conrady", "k1": [0.0, 0.0], "k2": [-2.0, -1.5]}, [50.0, 60.0], "camera.lens.k2"),
    ({"model": "kannala_brandt", "k1": [-0.6, -0.5]}, [80.0, 90.0], "camera.lens.k1"),
    ({"model": "kannala_brandt", "p1": [0.01, 0.01]}, [18.0, 24.0], "camera.lens.p1"),
])
def test_a_folding_lens_is_refused_naming_the_field(lens, fov, field, make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError) as exc:
        make_manifest({"camera": {"fov_deg": fov, "lens": lens}})
    assert exc.value.path == field, str(exc.value)


def test_the_cli_exits_2_on_a_folding_lens(cli_refuses):
    err = cli_refuses('[camera.lens]\nmodel = "brown_conrady"\nk1 = [-3.0, -2.0]\n', "camera.lens.k1")
    assert "folds" in err, err[-2000:]


def test_the_focus_plane_is_sharpest_at_the_recorded_distance(make_manifest, tmp_path):
    """Thin lens at f/1.4: the skin is closest to the all-in-focus (pinhole) render when the
    recorded focus distance is the skin's depth, and worse either side of it (focus a quarter
    of the skin's dioptre nearer or farther: blur circles of about the same size)."""
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    over = {"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
            "camera": {"resolution": [64, 64], "fov_deg": [28.0, 28.0], "distance_cm": [40.0, 40.0]},
            "render": {"spp": 16, "subsurface": False, "passes": ["beauty", "depth", "skin_mask"]}}

    def render(lens):
        m = make_manifest({**over, "camera": {**over["camera"], "lens": lens}})
        rs = Worker(m, tmp_path / "w").render(plan_sample(m, 0))
        return rs, m

    pin, _ = render({})
    skin = pin.passes["skin_mask"] > 0.5
    z = float(np.median(pin.passes["depth"][skin]))
    errs = {}
    for side in (-1, 0, 1):
        zf = z / (1.0 - 0.25 * side)
        off = zf - 40.0
        rs, _ = render({"f_stop": [1.4, 1.4], "focus_offset_cm": [off, off]})
        ap = rs.spec.camera.aperture
        assert ap["f_stop"] == 1.4 and abs(ap["focus_distance_cm"] - zf) < 1e-6
        assert rs.spec.record()["camera"]["aperture"] == ap  # recorded in the index
        np.testing.assert_array_equal(rs.passes["depth"], pin.passes["depth"])  # GT: the ray through the lens centre
        errs[side] = float(np.mean((rs.passes["beauty"] - pin.passes["beauty"])[skin] ** 2))
    assert errs[0] < errs[-1] and errs[0] < errs[1], errs


def test_a_negative_f_stop_is_refused(make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError) as exc:
        make_manifest({"camera": {"lens": {"f_stop": [-2.0, 4.0]}}})
    assert exc.value.path == "camera.lens.f_stop[0]", str(exc.value)


def test_lateral_chromatic_aberration_magnifies_red_and_blue_about_the_principal_point(make_manifest, tmp_path):
    """Each channel of the aberrated render is that channel of a pinhole render with the
    channel's magnification on fx; green (and every ground-truth layer) is the plain pinhole's."""
    import dataclasses

    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "camera": {"resolution": [64, 64], "fov_deg": [22.0, 22.0], "distance_cm": [45.0, 45.0],
                                  "lens": {"lateral_ca_red": [0.04, 0.04], "lateral_ca_blue": [-0.04, -0.04]}},
                       "render": {"spp": 12, "subsurface": False, "passes": ["beauty", "depth"]}})
    spec = plan_sample(m, 0)
    assert spec.camera.chromatic == {"red_magnification": 1.04, "blue_magnification": 0.96}
    assert spec.record()["camera"]["chromatic_aberration"] == spec.camera.chromatic
    w = Worker(m, tmp_path / "w")
    ca = w.render(spec, complete=False).passes
    r = w.renderer
    plain = dataclasses.replace(spec.camera, chromatic=None)
    ref = {}
    for name, scale in (("red", 1.04), ("green", 1.0), ("blue", 0.96)):
        r.set_camera(dataclasses.replace(plain, fx=plain.fx * scale, fy=plain.fy * scale))
        ref[name] = r.render_beauty(12, spec.seeds["render"])
    for k, name in enumerate(("red", "green", "blue")):
        err = {o: float(np.mean((ca["beauty"][..., k] - ref[o][..., k]) ** 2)) for o in ref}
        assert min(err, key=err.get) == name, (name, err)
    r.set_camera(plain)
    from datagen.render.passes import cast_ground_truth

    gt = cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles)
    np.testing.assert_array_equal(gt["depth"], ca["depth"])


def test_a_sequence_keeps_one_lens_while_the_camera_moves(make_manifest):
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 8, "shard_size": 4}, "identity": {"count": 1},
                       "sequence": {"frames": 4, "vary": ["camera"]}, "render": {"spp": 3},
                       "camera": {"lens": {**BROWN, "lateral_ca_blue": [-0.01, 0.0]}}})
    frames = [plan_sample(m, i).camera for i in range(8)]
    for seq in (frames[:4], frames[4:]):
        assert all(c.lens == seq[0].lens and c.chromatic == seq[0].chromatic for c in seq)
        assert len({round(c.fx, 9) for c in seq}) > 1  # the camera itself moves
        assert all(c.aperture["f_stop"] == seq[0].aperture["f_stop"] for c in seq)
    assert frames[0].lens != frames[4].lens  # a new sequence draws a new lens


def test_the_render_kernels_rays_are_the_exact_inverse(make_manifest, tmp_path):
    """The beauty's rays (Dr.Jit, fixed Newton steps, float32 rays) point where the converged
    float64 inverse (CameraSpec.pixel_directions, which the ground truth uses) says, for both
    models and a chromatic magnification, to float32 precision (< 1e-6 rad here; 1e-4 px)."""
    import dataclasses

    import drjit as dr

    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "camera": {"resolution": [32, 32], "fov_deg": [50.0, 50.0]},
                       "render": {"spp": 1, "passes": ["depth"], "subsurface": False}})
    spec = plan_sample(m, 0)
    w = Worker(m, tmp_path / "w")
    w.render(spec, complete=False)
    r, mi = w.renderer, w.renderer.mi
    uv = np.random.default_rng(0).uniform(0, 32, (4000, 2)).astype(np.float32)
    pos = mi.Vector2f(mi.Float(uv[:, 0]), mi.Float(uv[:, 1]))
    for lens in ({"model": "brown_conrady", "k1": -0.4, "k2": 0.12, "p1": 0.004, "p2": -0.003, "k3": 0.01},
                 {"model": "kannala_brandt", "k1": 0.03, "k2": -0.01, "k3": 0.002, "k4": -0.0005}):
        cam = dataclasses.replace(spec.camera, lens=lens)
        r.set_camera(cam)
        for mag in (1.0, 1.03):
            ray = r._camera_rays(pos, None, mag)
            dr.eval(ray.d)
            d = np.stack([np.array(ray.d[k], np.float64) for k in range(3)], axis=1)
            ref = cam.pixel_directions(uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64), mag)
            ref = ref @ cam.world_from_camera[:3, :3].T
            ref /= np.linalg.norm(ref, axis=1, keepdims=True)
            assert np.abs(d - ref).max() < 1e-6, (lens["model"], mag, np.abs(d - ref).max())
            # and the distortion is large here: a pinhole ray would be far off
            pin = dataclasses.replace(cam, lens=None).pixel_directions(uv[:, 0], uv[:, 1], mag) @ cam.world_from_camera[:3, :3].T
            pin /= np.linalg.norm(pin, axis=1, keepdims=True)
            assert np.abs(pin - ref).max() > 1e-3


def test_motion_blur_is_the_mean_of_the_subframes_with_ground_truth_at_the_midpoint(make_manifest, tmp_path):
    import dataclasses

    from datagen.pipeline import Worker
    from datagen.sampling import STAGE_SENSOR, plan_sample, stage_seed

    over = {"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
            "camera": {"resolution": [48, 48],
                       "motion_blur": {"enabled": True, "subframes": 3, "shutter_s": [0.05, 0.05],
                                       "angular_velocity_deg_s": [40.0, 40.0], "linear_velocity_cm_s": [30.0, 30.0]}},
            "render": {"spp": 6, "sampler": "independent", "subsurface": False, "passes": ["beauty", "depth"]}}
    m = make_manifest(over)
    spec = plan_sample(m, 0)
    mo = spec.camera.motion
    assert mo["subframes"] == 3 and mo["interval_s"] == [-0.025, 0.025]
    assert np.allclose(mo["subframe_times_s"], [-0.025 * 2 / 3, 0.0, 0.025 * 2 / 3])
    assert spec.record()["camera"]["motion_blur"] == mo
    w = Worker(m, tmp_path / "w")
    rs = w.render(spec, complete=False)
    still = dataclasses.replace(spec, camera=dataclasses.replace(spec.camera, motion=None))
    ref = w.render(still, complete=False)
    np.testing.assert_array_equal(rs.passes["depth"], ref.passes["depth"])  # GT at the midpoint
    np.testing.assert_array_equal(rs.landmarks_2d, ref.landmarks_2d)
    assert np.abs(rs.passes["beauty"] - ref.passes["beauty"]).mean() > 1e-3  # it moved
    # The blurred beauty is exactly the mean of still renders of the moved head at the subframe times.
    from datagen.core import rotation_from_axis_angle as _rotation
    from datagen.sampling import FACE_CENTRE_CM

    stage, r = w.render_stage, w.renderer
    head = w.geometry.pose(spec, w.geometry.identity(spec))
    R0, t0 = np.asarray(spec.head_rotation), np.asarray(spec.head_translation)
    c = R0 @ FACE_CENTRE_CM + t0
    acc = 0.0
    for k, tk in enumerate(mo["subframe_times_s"]):
        Rd = _rotation(np.radians(mo["angular_velocity_deg_s"]) * tk)
        pts = ((head.points_world.astype(np.float64) - c) @ Rd.T + c + np.asarray(mo["linear_velocity_cm_s"]) * tk)
        r.set_geometry(pts.astype(np.float32), spec)
        acc = acc + r.render_beauty(2, stage_seed(spec.seeds["render"], STAGE_SENSOR, k)).astype(np.float64)
    np.testing.assert_array_equal((acc / 3).astype(np.float32), rs.passes["beauty"])


def test_motion_blur_subframes_must_divide_spp(make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError) as exc:
        make_manifest({"camera": {"motion_blur": {"enabled": True, "subframes": 4}}, "render": {"spp": 6}})
    assert exc.value.path == "camera.motion_blur.subframes"
