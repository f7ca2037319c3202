"""The backplate in the USD and under a thin lens (issue 17, backgrounds): each backplate
sample's stage holds a card that fills the frame at the plate's depth and carries the plate's
radiance; a thin-lens camera defocuses the plate as it would a wall at that depth (the disk
here is the test's own, not the renderer's). Real Mitsuba renders at 64², real EXR and USD files read back."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest

from test_backgrounds import write_plate

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right"]
PASSES = ["beauty", "alpha", "segmentation", "depth", "normal", "albedo", "triangle_id", "barycentric", "uv",
          "position", "part_masks"]


@pytest.fixture(scope="module")
def plates():
    d = Path(tempfile.mkdtemp(prefix="datagen-card-plates-"))
    write_plate(d / "checker.png", w=192, h=144)
    return d


def _job(make_manifest, plates, out: Path, **lens):
    from datagen.executors.local import run_job

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1}, "camera": {"resolution": [64, 64], "lens": lens},
                       "render": {"spp": 64, "parts": PARTS, "passes": PASSES}, "hair": {"enabled": False},
                       "background": {"kinds": {"backplate": 1.0}, "backplate_dir": str(plates),
                                      "plate_zoom": [1.0, 1.0]}})
    summary = run_job(m, out)
    assert summary.samples_quarantined == 0
    sdir = next((out / "shards").iterdir())
    rec = json.loads((sdir / "index.json").read_text())["samples"][0]
    return sdir, rec


def _clear(layers, margin: int) -> np.ndarray:
    """Plate pixels at least `margin` px from any pixel the subject covers at all."""
    from scipy.ndimage import binary_erosion

    clear = (layers["alpha"] == 0) & (layers["segmentation"] == 87)
    return binary_erosion(clear, iterations=margin, border_value=1)


def _box(texture: np.ndarray) -> np.ndarray:
    """The 2x supersampled plate averaged over each film pixel."""
    h, w = texture.shape[0] // 2, texture.shape[1] // 2
    return texture.reshape(h, 2, w, 2, 3).mean(axis=(1, 3))


def test_the_card_fills_the_frame_and_holds_the_radiance_the_camera_saw(make_manifest, plates, tmp_path):
    from datagen.io import exr as exr_io
    from datagen.io import usd as usd_io
    from datagen.validate import validate_dataset

    sdir, rec = _job(make_manifest, plates, tmp_path / "ds")
    report = validate_dataset(tmp_path / "ds")
    assert report.ok, report
    usd = sdir / rec["files"]["usd"]["path"]
    card = usd_io.read_backplate(usd)
    assert card is not None and card["texture"].name == rec["files"]["plate"]["path"]
    # The pinhole sees the card as exactly the frame, at the recorded depth behind the head.
    xy = usd_io.project_points(usd, card["points"])
    np.testing.assert_allclose(xy, [[0, 0], [64, 0], [64, 64], [0, 64]], atol=1e-3)
    assert card["depth_cm"] == pytest.approx(rec["params"]["background"]["depth_cm"])
    layers, _ = exr_io.read_exr(sdir / rec["files"]["exr"]["path"])
    assert card["depth_cm"] > layers["depth"].max() + 200  # 250 cm behind the head by default
    # Its texture is the plate radiance the missed camera samples took (exposure included).
    tex = exr_io.read_texture(card["texture"])
    assert tex.shape == (128, 128, 3)
    clear = _clear(layers, 1)
    assert clear.sum() > 300
    ref = _box(tex)[clear]
    rel = np.abs(layers["beauty"][clear] - ref).sum(axis=1) / np.maximum(ref.sum(axis=1), 1e-6)
    assert np.median(rel) < 0.03, np.median(rel)
    # st maps film x to s and film y to 1 - t (texture row 0 at the frame's top).
    np.testing.assert_allclose(card["st"], [[0, 1], [1, 1], [1, 0], [0, 0]])


def _disk_blur(img: np.ndarray, radius: float) -> np.ndarray:
    """img convolved with a uniform disk of `radius` texels, edges extended."""
    from scipy.ndimage import convolve

    r = int(np.ceil(radius))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    # Each kernel cell's share of the disk, sampled 8x8 within the cell (a soft rim).
    sub = (np.arange(8) + 0.5) / 8 - 0.5
    inside = ((xx[..., None, None] + sub[:, None]) ** 2 + (yy[..., None, None] + sub[None, :]) ** 2) <= radius ** 2
    k = inside.mean(axis=(2, 3))
    k /= k.sum()
    return np.stack([convolve(img[..., c], k, mode="nearest") for c in range(3)], axis=-1)


def test_a_thin_lens_defocuses_the_plate_as_a_wall_at_its_depth(make_manifest, plates, tmp_path):
    from datagen.io import exr as exr_io
    from datagen.io import usd as usd_io

    sdir, rec = _job(make_manifest, plates, tmp_path / "ds", f_stop=[2.0, 2.0])
    cam, depth = rec["params"]["camera"], rec["params"]["background"]["depth_cm"]
    a = cam["aperture"]
    # The circle of confusion of a plane at the plate's depth, in film pixels.
    radius_px = cam["fx"] * a["aperture_radius_cm"] * abs(1.0 / depth - 1.0 / a["focus_distance_cm"])
    assert 2.5 < radius_px < 8, radius_px
    layers, _ = exr_io.read_exr(sdir / rec["files"]["exr"]["path"])
    tex = exr_io.read_texture(usd_io.read_backplate(sdir / rec["files"]["usd"]["path"])["texture"])
    clear = _clear(layers, int(np.ceil(radius_px)) + 1)
    assert clear.sum() > 150, clear.sum()
    beauty = layers["beauty"][clear]
    sharp = _box(tex)[clear]
    blurred = _box(_disk_blur(tex, 2 * radius_px))[clear]
    err_blurred = float(np.abs(beauty - blurred).mean())
    err_sharp = float(np.abs(beauty - sharp).mean())
    # The checker is gone as the disk predicts.
    print(f"radius {radius_px:.2f} px, |beauty - disk-blurred| {err_blurred:.5f}, |beauty - sharp| {err_sharp:.5f}")
    assert err_blurred < 0.01 * err_sharp, (err_blurred, err_sharp)
    assert rec["backplate_defocus_px"] == pytest.approx(radius_px)
    assert abs(float(beauty.mean()) - float(blurred.mean())) < 0.02 * float(blurred.mean())
