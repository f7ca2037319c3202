"""The 2D strand-orientation map (issue 13, item 5): a real render of long straight hair, the
EXR read back, the angle re-derived by `datagen validate` from the USD curves. Real face model,
real Mitsuba casts; nothing about the angles is hard-coded but the physics (long straight hair
hangs under gravity, so beside the face its strands run down the image)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import first_sample_exr, hair_scene, rewrite_first_sample_exr

PASSES = ["segmentation", "depth", "skin_mask", "hair_orientation"]
STRANDS, RESOLUTION = 3000, 80  # a little further out than a portrait: the hair beside the face in frame


@pytest.fixture(scope="module")
def job(make_manifest, tmp_path_factory):
    from datagen.executors.local import run_job

    root = tmp_path_factory.mktemp("orient") / "d"
    run_job(make_manifest(hair_scene(STRANDS, RESOLUTION, PASSES)), root, workers=1)
    return root


def test_orientation_layer_is_defined_on_strands_and_zero_elsewhere(job):
    _, _, _, layers, _ = first_sample_exr(job)
    a, c = layers["hair_orientation"][..., 0], layers["hair_orientation"][..., 1]
    seg = layers["segmentation"]
    strand = np.isin(seg, [64, 65, 66, 67])
    assert np.sum(seg == 64) > 300 and np.any(seg == 65)  # scalp hair and brows in view
    assert np.all((a >= 0) & (a < np.pi)) and np.all((c >= 0) & (c <= 1))
    assert np.all(a[~strand] == 0) and np.all(c[~strand] == 0)
    assert np.all(c[strand] > 0)  # the centre hit a strand: at least one grid sample near it does
    assert 0.3 < float(np.median(c[seg == 64])) <= 1.0  # many parallel strands: coherent
    # Straight long hair beside the face hangs down: the image angle near pi/2 (vertical) on the
    # hair pixels of the outer columns and the lower half of the image.
    h, w = seg.shape
    cols = np.zeros(seg.shape, bool)
    cols[h // 2:, : w // 4] = True
    cols[h // 2:, -w // 4:] = True
    side = (seg == 64) & cols
    assert side.sum() > 30
    dev = np.abs(a[side] - np.pi / 2)  # 0 = vertical; pi/2 = horizontal
    assert float(np.median(dev)) < np.radians(20), np.degrees(np.median(dev))
    # The brows run across the face: near horizontal (angle near 0 or pi).
    brow = seg == 65
    assert float(np.median(np.minimum(a[brow], np.pi - a[brow]))) < np.radians(35)


def test_validator_rederives_the_angle_from_the_usd_curves(job):
    from datagen.validate import ORIENTATION_TOL_RAD, validate_dataset

    rep = validate_dataset(job)
    assert rep.ok, rep.summary()
    s = rep.samples[0].checks
    assert s["hair_orientation_checked_pixels"] > 300
    assert s["hair_orientation_max_err_rad"] <= ORIENTATION_TOL_RAD
    # The confidence too: re-cast on the 4 x 4 grid through the USD camera, against the USD curves.
    from datagen.validate import ORIENTATION_CONF_BUDGET

    assert s["hair_orientation_confidence_checked_pixels"] > 300
    assert s["hair_orientation_confidence_differing_fraction"] <= ORIENTATION_CONF_BUDGET
    assert s["hair_orientation_confidence_median_err"] < 1e-4


def test_one_outlier_pixel_is_budgeted_and_counted(job, tmp_path):
    """A single strand pixel off (two strands crossing at one depth: the re-cast may meet the
    other) is within ORIENTATION_OUTLIER_BUDGET and counted; "rotated" below shows many are not."""
    from datagen.validate import validate_dataset

    d = tmp_path / "one"
    shutil.copytree(job, d)
    layers = first_sample_exr(d)[3]
    o = layers["hair_orientation"].copy()
    hair = np.flatnonzero(layers["segmentation"].reshape(-1) == 64)
    flat = o.reshape(-1, 2)
    flat[hair[len(hair) // 2], 0] = np.mod(flat[hair[len(hair) // 2], 0] + 0.5, np.pi).astype(np.float32)
    layers["hair_orientation"] = o
    rewrite_first_sample_exr(d, layers)
    rep = validate_dataset(d)
    assert rep.ok, [e for s in rep.samples for e in s.errors]
    assert rep.samples[0].checks["hair_orientation_outlier_pixels"] == 1


@pytest.mark.parametrize("case", ["rotated", "off_strand", "confidence", "confidence_value"])
def test_validator_fails_a_corrupted_orientation(job, tmp_path, case):
    from datagen.validate import validate_dataset

    d = tmp_path / case
    shutil.copytree(job, d)
    layers = first_sample_exr(d)[3]
    o = layers["hair_orientation"].copy()
    seg = layers["segmentation"]
    hair = np.flatnonzero(seg.reshape(-1) == 64)
    flat = o.reshape(-1, 2)
    if case == "rotated":  # a few strand pixels 0.01 rad off (mod pi): ten times the tolerance
        flat[hair[::10], 0] = np.mod(flat[hair[::10], 0] + 0.01, np.pi).astype(np.float32)
    elif case == "off_strand":
        flat[np.flatnonzero(seg.reshape(-1) == 0)[:5], 0] = 1.0
    elif case == "confidence":
        flat[hair[:3], 1] = 1.5
    else:  # in range but wrong on one hair pixel in ten: coherent hair reads as crossing strands
        flat[hair[::10], 1] = (0.5 * flat[hair[::10], 1]).astype(np.float32)
    layers["hair_orientation"] = o
    rewrite_first_sample_exr(d, layers)
    rep = validate_dataset(d)
    errs = " ".join(e for s in rep.samples for e in s.errors)
    assert not rep.ok and "hair_orientation" in errs, errs


def test_reusing_the_denoiser_guides_grid_matches_its_own_cast(make_manifest):
    """With the denoiser on, the confidence reuses denoise_guides' 4x4 hits; cast on its own it
    agrees: the same angles, the same confidence but for sub-samples grazing a strand's edge."""
    import tempfile

    from datagen.pipeline import Worker
    from datagen.render.orientation import hair_orientation
    from datagen.render.passes import cast_ground_truth
    from datagen.sampling import plan_sample

    m = make_manifest(hair_scene(STRANDS, RESOLUTION, ["beauty", *PASSES], denoise=True))
    w = Worker(m, tempfile.mkdtemp())
    rs = w.render(plan_sample(m, 0), complete=False)
    stage = w.render_stage
    gt = cast_ground_truth(w.renderer, w.model.topology, stage.keep_triangles)
    own = hair_orientation(w.renderer, gt, stage.strand_part_ids)
    shared = rs.passes["hair_orientation"]
    assert np.any(own[..., 1] > 0)
    assert np.array_equal(own[..., 0], shared[..., 0])
    assert np.mean(own[..., 1] != shared[..., 1]) < 0.01
    assert np.abs(own[..., 1] - shared[..., 1]).max() <= 2 / 17 + 1e-6


def test_orientation_through_a_distorted_lens_validates(make_manifest, tmp_path):
    """Barrel distortion bends the image of a strand: the angle is taken through the camera's
    lens model, and the validator (USD camera + datagen:lens) re-derives it to the tolerance."""
    from datagen.executors.local import run_job
    from datagen.validate import ORIENTATION_TOL_RAD, validate_dataset

    lens = {"model": "brown_conrady", "k1": [-0.4, -0.4], "k2": [0.1, 0.1]}
    m = make_manifest(hair_scene(STRANDS, RESOLUTION, PASSES, camera={"lens": lens}))
    run_job(m, tmp_path / "d", workers=1)
    rec = json.loads(next((tmp_path / "d" / "shards").glob("*/index.json")).read_text())["samples"][0]
    assert rec["params"]["camera"]["lens"]["k1"] == -0.4  # the sample was drawn with the lens
    rep = validate_dataset(tmp_path / "d")
    assert rep.ok, rep.summary()
    c = rep.samples[0].checks
    assert c["hair_orientation_checked_pixels"] > 300 and c["hair_orientation_max_err_rad"] <= ORIENTATION_TOL_RAD
