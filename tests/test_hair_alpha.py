"""Strand coverage in the `alpha` pass (issue 13, item 5): pixels within 1 px of a strand (hair,
brows, lashes) or of a silhouette get the coverage of an 8 x 8 sub-pixel grid (64 positions),
the rest the 4 x 4 grid's. Real Mitsuba casts: a single 0.1-px B-spline strand in an otherwise
empty scene, and a real render of the face model with hair whose alpha `datagen validate`
re-derives from the USD curves."""

from __future__ import annotations

import shutil
import types

import numpy as np
import pytest
from conftest import first_sample_exr, hair_scene, rewrite_first_sample_exr

W = 64  # px; the strand lies at Z cm in front of a camera with fx = W: 1 px = Z / W cm there
Z = 100.0


def _single_strand(width_px: float):
    """A real renderer-like holder of a Mitsuba scene with one straight, slightly tilted strand
    of projected width `width_px` crossing the frame; and its centre line's projected length."""
    from datagen.core import CameraSpec
    from datagen.render.contributors.hair import curve_shape
    from datagen.render.jit_arrays import jit_array
    from datagen.render.mitsuba_env import mitsuba
    from datagen.render.orientation import bspline_point_tangent

    mi = mitsuba()
    px_cm, k = Z / W, 8
    xs = np.linspace(-60, 60, k)
    ys = (np.linspace(-1.5, 1.5, k) + 0.3) * px_cm  # 3 px of rise: the strand sweeps the sub-pixel rows
    cp = np.stack([xs, ys, np.full(k, Z), np.full(k, width_px * px_cm / 2)], 1)
    shape = curve_shape(mi, 1, k)
    scene = mi.load_dict({"type": "scene", "c": shape})
    p = mi.traverse(scene)
    p["c.control_points"] = jit_array(mi.Float, cp.astype(np.float32).ravel())
    p.update()
    cam = CameraSpec(width=W, height=W, fx=W, fy=W, cx=W / 2, cy=W / 2, world_from_camera=np.eye(4))
    r = types.SimpleNamespace(mi=mi, scene=scene, camera=cam, width=W, height=W,
                              ground_truth_labels=lambda: [(shape, 64, None)])
    # Its projected length in frame, from the B-spline itself (10k points per segment).
    u = np.tile(np.linspace(0, 1, 10000), k - 3)
    seg = np.repeat(np.arange(k - 3), 10000)
    c, _ = bspline_point_tangent(cp[seg[:, None] + np.arange(4), :3], u)
    xy, _ = cam.project(c)
    xy = xy[(xy[:, 0] >= 0) & (xy[:, 0] <= W)]
    return r, float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def _gt(r):
    from datagen.render.passes import _ray_test, pixel_rays

    hit = _ray_test(r, *pixel_rays(r.camera, r.width, r.height)).reshape(r.height, r.width)
    return {"hit": hit, "segmentation": np.where(hit, 64, 0).astype(np.int32)}


def test_a_tenth_pixel_strand_sums_to_its_width_times_its_length():
    from datagen.render.passes import coverage_alpha

    r, length = _single_strand(0.1)
    a = coverage_alpha(r, gt=_gt(r), strand_parts=[64], edge_grid=8)
    assert np.all((a >= 0) & (a <= 1))
    on = a > 0
    assert on.sum() >= 0.9 * length  # every column the strand crosses has some coverage
    assert np.all(a[on] < 0.5)  # fractional: a tenth of a pixel wide
    # Projected width x length (0.1 x 54.9 px): within 3 % (measured 0.7 % off at 8 x 8).
    assert abs(float(a.sum()) - 0.1 * length) < 0.03 * 0.1 * length, (a.sum(), 0.1 * length)
    # The 4 x 4 grid alone slips between such a strand in whole columns (values 0 or 1/16).
    a4 = coverage_alpha(r)
    assert (a4 > 0).sum() < 0.8 * (a > 0).sum()
    assert np.array_equal(a, coverage_alpha(r, gt=_gt(r), strand_parts=[64], edge_grid=8))  # deterministic


def test_strand_lines_sampled_near_a_gap_are_those_of_every_segment():
    """strand_line_pixels(within=...) samples only the pieces of centre line whose hull comes
    near `within`; on the pixels within 1 px of it (all edge_pixels reads) it equals sampling
    every segment, and it adds nothing elsewhere."""
    from scipy.ndimage import binary_dilation

    from datagen.render.passes import strand_line_pixels

    r, _ = _single_strand(0.1)
    every = strand_line_pixels(r, [64])
    within = np.zeros((W, W), bool)
    within[:, : W // 3] = True  # a band at the strand's left end, and one pixel on its path
    cols = np.flatnonzero(every.any(axis=0))
    within[np.flatnonzero(every[:, cols[-5]])[0], cols[-5]] = True
    near = strand_line_pixels(r, [64], within=within)
    reach = binary_dilation(within, iterations=1)
    assert every.sum() > 50
    assert np.array_equal(near & reach, every & reach)
    assert not np.any(near & ~every)
    assert (near & ~reach).sum() < 0.5 * (every & ~reach).sum()  # the far pieces were not sampled


def _run(make_manifest, root):
    from datagen.executors.local import run_job

    run_job(make_manifest(hair_scene(2000, 64, ["alpha", "segmentation", "depth"])), root, workers=1)
    return root


@pytest.fixture(scope="module")
def job(make_manifest, tmp_path_factory):
    return _run(make_manifest, tmp_path_factory.mktemp("alpha") / "d")


def test_strand_pixels_carry_a_64_position_coverage(job):
    _, _, _, layers, _ = first_sample_exr(job)
    a, seg = layers["alpha"], layers["segmentation"]
    assert np.all((a >= 0) & (a <= 1))
    strand = np.isin(seg, [64, 65, 66])
    assert strand.sum() > 100
    frac = (a > 0) & (a < 1)
    # Over the face a strand pixel is covered anyway (alpha counts every part); at the hair's
    # silhouette thin strands cover part of their pixels.
    assert frac[strand].sum() >= 20, frac[strand].sum()
    assert np.all(np.abs(a * 64 - np.round(a * 64)) < 1e-4)  # counts over 64 positions (or 16)
    assert np.any(np.abs(a[strand] * 16 - np.round(a[strand] * 16)) > 1e-3)  # not the 4 x 4 grid's


def test_alpha_is_deterministic(job, make_manifest, tmp_path):
    a = first_sample_exr(job)[3]["alpha"]
    b = first_sample_exr(_run(make_manifest, tmp_path / "again"))[3]["alpha"]
    assert np.array_equal(a, b)


def test_validator_rederives_the_strand_alpha_from_the_usd_curves(job):
    from datagen.validate import ALPHA_BUDGET, validate_dataset

    rep = validate_dataset(job)
    assert rep.ok, rep.summary()
    s = rep.samples[0].checks
    assert s["alpha_strand_grid"] == 8 and s["alpha_strand_checked_pixels"] > 100
    assert s["alpha_strand_differing_fraction"] <= ALPHA_BUDGET


@pytest.mark.parametrize("case", ["out_of_range", "coarse"])
def test_validator_fails_a_corrupted_alpha(job, tmp_path, case):
    from datagen.validate import validate_dataset

    d = tmp_path / case
    shutil.copytree(job, d)
    layers = first_sample_exr(d)[3]
    a = layers["alpha"].copy()
    strand = np.isin(layers["segmentation"], [64, 65, 66])
    if case == "out_of_range":
        a[np.nonzero(strand)[0][:3], np.nonzero(strand)[1][:3]] = 1.5
    else:  # the strand pixels' coverage rounded to the 4 x 4 grid's sixteenths
        a[strand] = np.round(a[strand] * 16) / 16
    layers["alpha"] = a.astype(np.float32)
    rewrite_first_sample_exr(d, layers)
    rep = validate_dataset(d)
    errs = " ".join(e for s in rep.samples for e in s.errors)
    assert not rep.ok and "alpha" in errs, errs
