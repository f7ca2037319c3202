"""The sensor and image pipeline (datagen.isp, stages/sensor.py): real renders read back.

The clean linear render is the same with the pipeline on; the processed `image` is an 8-bit
sRGB JPEG decode recorded with every parameter; the raw noise of a flat patch has the model's
variance; bad ISO and JPEG quality are refused naming the field."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _run(make_manifest, root, sensor: dict | None):
    from datagen.executors.local import run_job

    over = {"job": {"samples": 2, "shard_size": 2, "name": "sensor"}, "identity": {"count": 1},
            "camera": {"resolution": [48, 48]}, "render": {"spp": 2, "sampler": "independent", "subsurface": False}}
    if sensor is not None:
        over["sensor"] = sensor
    run_job(make_manifest(over), root, workers=1)
    recs = json.loads((root / "shards" / "000000000000" / "index.json").read_text())["samples"]
    return recs


@pytest.fixture(scope="module")
def pair(make_manifest, tmp_path_factory):
    base = tmp_path_factory.mktemp("sensor")
    off = _run(make_manifest, base / "off", None)
    on = _run(make_manifest, base / "on", {"enabled": True, "iso": [800.0, 800.0], "jpeg_quality": [80, 80],
                                          "downscale_probability": 1.0, "downscale_factor": [0.5, 0.5]})
    return base, off, on


def test_the_clean_render_is_unchanged_by_the_pipeline(pair):
    from datagen.io.exr import read_exr

    base, off, on = pair
    for a, b in zip(off, on):
        la, _ = read_exr(base / "off" / "shards" / "000000000000" / a["files"]["exr"]["path"])
        lb, meta = read_exr(base / "on" / "shards" / "000000000000" / b["files"]["exr"]["path"])
        assert "image" not in la and "image" in lb
        for k in la:  # every layer of the pipeline-off run, bit for bit
            if isinstance(la[k], dict):
                continue
            assert np.array_equal(la[k], lb[k]), k
        img = lb["image"]
        assert img.shape == (48, 48, 3) and np.abs(np.rint(img * 255.0) - img * 255.0).max() < 1e-3  # k / 255
        # Not the display transform of the beauty: the pipeline did something.
        assert np.abs(img - np.clip(lb["beauty"], 0, 1)).mean() > 0.01


def test_every_parameter_is_recorded_and_reproduces_the_image(pair):
    """Re-running datagen.isp from the record (and its seeded stream) gives the same bytes."""
    from datagen import isp
    from datagen.io.exr import read_exr
    from datagen.sampling import STAGE_SENSOR, stage_rng

    base, _, on = pair
    for rec in on:
        s = rec["sensor"]
        for k in ("exposure", "ev_error", "cam_from_rgb", "bayer", "iso", "lambda_shot", "lambda_read", "wb_true",
                  "wb_applied", "tone_strength", "sharpen_amount", "jpeg_quality", "chroma_subsampling", "downscale"):
            assert k in s, k
        assert s["iso"] == 800.0 and s["jpeg_quality"] == 80 and s["downscale"] == [24, 24]
        layers, _ = read_exr(base / "on" / "shards" / "000000000000" / rec["files"]["exr"]["path"])
        rng = stage_rng(7, STAGE_SENSOR, rec["index"])
        from datagen.manifest import SensorSection
        from datagen.stages.sensor import draw_sensor

        draw_sensor(SensorSection(iso=[800.0, 800.0], jpeg_quality=[80, 80], downscale_probability=1.0,
                                  downscale_factor=[0.5, 0.5]), rng, 48, 48)  # the same draws, in order
        again, _ = isp.process(layers["beauty"], s, rng)
        assert np.array_equal(again, layers["image"])


def test_flat_patch_noise_variance_matches_the_model():
    from datagen import isp

    rng = np.random.default_rng(0)
    for iso in (100.0, 1600.0, 6400.0):
        p = {"exposure": 1.0, "cam_from_rgb": np.eye(3).tolist(), "wb_true": [2.0, 1.7], "bayer": "RGGB",
             "lambda_shot": 1e-4 * iso / 100, "lambda_read": 1e-8 * (iso / 100) ** 2}
        flat = np.full((256, 256, 3), 0.3)
        raw, masks = isp.to_raw(flat, p)
        noisy = isp.add_noise(raw, p, rng)
        g = masks[..., 1] > 0
        x = raw[g][0]
        var = float(np.var(noisy[g]))
        want = isp.noise_variance(x, p)
        assert abs(var / want - 1) < 0.05, (iso, var, want)
        assert abs(float(np.mean(noisy[g])) - x) < 4 * np.sqrt(want / g.sum())


def test_a_neutral_pipeline_is_the_srgb_of_the_exposed_render():
    """No noise, no colour mixing, exact white balance, no tone curve or sharpening, JPEG 100 at
    4:4:4: on a smooth image the camera's output is sRGB(exposure x input) up to demosaicing
    and 8-bit rounding."""
    from datagen import isp
    from datagen.colour import srgb_encode

    yy, xx = np.mgrid[0:64, 0:64] / 64.0
    img = np.stack([0.2 + 0.3 * xx, 0.15 + 0.2 * yy, 0.1 + 0.1 * xx * yy], axis=-1)
    p = {"exposure": 1.5, "cam_from_rgb": isp.cam_from_rgb([0.0] * 6).tolist(), "wb_true": [2.1, 1.6],
         "wb_applied": [2.1, 1.6], "bayer": "GRBG", "noise": False, "lambda_shot": 0.0, "lambda_read": 0.0,
         "tone_strength": 0.0, "sharpen_amount": 0.0, "sharpen_sigma_px": 1.0, "jpeg_quality": 100,
         "chroma_subsampling": "4:4:4", "downscale": None}
    out, _ = isp.process(img, p, np.random.default_rng(0))
    want = srgb_encode(np.clip(img * 1.5, 0, 1))
    err = np.abs(out - want)[2:-2, 2:-2]
    assert err.max() < 5 / 255 and err.mean() < 1 / 255, (err.max() * 255, err.mean() * 255)  # JPEG 100's rounding
    # Before the JPEG it is exact: bilinear demosaicing reproduces a linear gradient.
    raw, masks = isp.to_raw(img, p)
    rgb = isp.demosaic_bilinear(raw * np.sum(masks * [2.1, 1.0, 1.6], axis=-1), masks)
    assert np.abs(rgb - img * 1.5)[2:-2, 2:-2].max() < 1e-12


@pytest.mark.parametrize("field,value,path", [("iso", [0.0, 100.0], "sensor.iso[0]"),
                                              ("iso", [-100.0, 100.0], "sensor.iso[0]"),
                                              ("jpeg_quality", [0, 90], "sensor.jpeg_quality[0]"),
                                              ("jpeg_quality", [90, 101], "sensor.jpeg_quality[1]")])
def test_bad_iso_and_jpeg_quality_are_refused(field, value, path, make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError) as exc:
        make_manifest({"sensor": {"enabled": True, field: value}})
    assert exc.value.path == path, str(exc.value)


def test_vignetting_is_cos4_of_the_chief_ray():
    from datagen import isp
    from datagen.core import CameraSpec

    cam = CameraSpec(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, world_from_camera=np.eye(4))
    g = isp.vignetting_gain(cam, 0.7)
    r2 = ((np.arange(64) + 0.5 - 32.0)[None, :] ** 2 + (np.arange(48) + 0.5 - 24.0)[:, None] ** 2) / 50.0**2
    np.testing.assert_allclose(g, 0.3 + 0.7 / (1 + r2) ** 2, rtol=1e-12)
    assert g[0, 0] < g[24, 32] < 1.0


def test_calibration_estimate_is_a_recorded_pure_function(make_manifest, tmp_path):
    from datagen import calibration
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "camera": {"resolution": [32, 32]}, "render": {"spp": 1, "sampler": "independent",
                                                                      "subsurface": False, "passes": ["depth"]},
                       "calibration": {"enabled": True, "focal_rel_sigma": 0.05, "rotation_deg": 1.0}})
    spec = plan_sample(m, 0)
    rs = Worker(m, tmp_path / "w").render(spec)
    est = rs.extra_records["calibration_estimate"]
    assert est["estimated"] is True and est["error_model"]["focal_rel_sigma"] == 0.05
    again = calibration.estimate(spec.camera.to_dict(), spec.expression, est["error_model"],
                                 calibration.calibration_rng(m.job.seed, 0))
    assert again["camera"] == est["camera"] and again["expression"] == est["expression"]
    assert est["camera"]["fx"] != spec.camera.fx and spec.record()["camera"]["fx"] == spec.camera.fx  # exact kept
    R = np.asarray(est["camera"]["world_from_camera"])[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_every_camera_effect_gives_the_same_bytes_on_one_or_two_workers(make_manifest, tmp_path):
    """Distortion, thin lens, chromatic aberration, sensor pipeline and calibration record: a
    dataset written by 1 worker and by 2 (two shards in parallel) is the same, file for file."""
    import hashlib

    from datagen.executors.local import run_job

    m = make_manifest({"job": {"samples": 2, "shard_size": 1, "name": "camera-det"}, "identity": {"count": 1},
                       "camera": {"resolution": [40, 40], "fov_deg": [30.0, 34.0],
                                  "lens": {"model": "brown_conrady", "k1": [-0.3, -0.1], "f_stop": [2.0, 4.0],
                                           "lateral_ca_red": [0.01, 0.02]}},
                       "render": {"spp": 3, "sampler": "independent", "subsurface": False},
                       "sensor": {"enabled": True, "downscale_probability": 0.5},
                       "calibration": {"enabled": True}})

    def hashes(root):
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"
                and not (p.parent == root and p.name.startswith("."))}

    run_job(m, tmp_path / "w1", workers=1)
    run_job(m, tmp_path / "w2", workers=2, threads_per_worker=1)
    a, b = hashes(tmp_path / "w1"), hashes(tmp_path / "w2")
    assert any(k.endswith(".exr") for k in a) and a == b, sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
