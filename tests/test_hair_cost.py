"""What hair costs the subsurface pass (issue 13 item 4): the skin's diffuse irradiance is traced
on the skin pixels only, the only ones the subsurface blur reads. Off the skin (hair, background)
nothing is traced and the subsurface result is unchanged; on the skin the pass differs from the
full-frame one by Monte Carlo noise alone (same sampler, same spp). Real face model, real groom,
real Mitsuba renders."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest

from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
HAIR = {"enabled": True, "strands": [3000, 3000], "guides": 64, "points_per_strand": 8, "styles": ["medium"],
        "pattern_probabilities": {"none": 1.0}}
SPP = 16  # the irradiance pass traces max(4, spp // 4) = 4 per pixel, as in the quickstart


@pytest.fixture(scope="module")
def warm(make_manifest):
    """A warm 64 px scene with hair and subsurface on, after one rendered sample."""
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "hair": HAIR,
                       "camera": {"resolution": [64, 64]},
                       "render": {"parts": PARTS, "spp": SPP, "denoise": False, "subsurface": True,
                                  "passes": ["beauty", "segmentation", "depth", "albedo"]}})
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, 0)
    rs = w.render(spec, complete=False)
    skin = np.isin(rs.passes["segmentation"], (PART_ID["face"], PART_ID["head_neck"]))
    return w.renderer, rs, skin


def test_skin_only_irradiance_traces_nothing_off_the_skin_and_is_deterministic(warm):
    import drjit as dr

    r, rs, skin = warm
    assert (rs.passes["segmentation"] == 64).sum() > 50 and skin.sum() > 200  # hair and skin in view
    px = np.flatnonzero(skin)
    a = r.render_diffuse_irradiance(4, 7, pixels=px)
    assert a.shape == (64, 64, 3) and (a[~skin] == 0).all() and (a[skin].sum(axis=1) > 0).mean() > 0.9
    threads = dr.thread_count()
    dr.set_thread_count(1)
    try:
        b = r.render_diffuse_irradiance(4, 7, pixels=px)
    finally:
        dr.set_thread_count(threads)
    assert np.array_equal(a, b)  # bit-identical at any thread count
    assert not np.array_equal(a, r.render_diffuse_irradiance(4, 8, pixels=px))  # the seed matters
    assert r.render_diffuse_irradiance(4, 7, pixels=px[:0]).sum() == 0  # no skin: nothing traced


def test_skin_only_irradiance_matches_the_full_frame_pass_within_its_noise(warm):
    """Per skin pixel, skin-only minus full-frame (seed a) is as far apart as two full-frame
    renders (seeds a, b): the same estimator, new noise; the skin's mean agrees within its
    standard error; the subsurface result off the skin is byte-identical."""
    from datagen.render.subsurface import apply_subsurface

    r, rs, skin = warm
    px = np.flatnonzero(skin)
    fa, fb = r.render_diffuse_irradiance(4, 21), r.render_diffuse_irradiance(4, 22)
    sa = r.render_diffuse_irradiance(4, 21, pixels=px)
    rms = lambda x, y: float(np.sqrt(((x[skin] - y[skin]) ** 2).mean()))  # noqa: E731
    seed_noise, change = rms(fa, fb), rms(sa, fa)
    print(f"skin px {skin.sum()}: RMS full a-b {seed_noise:.4f}, skin-only a vs full a {change:.4f}")
    assert 0.8 * seed_noise < change < 1.2 * seed_noise
    d = (sa[skin] - fa[skin]).mean(axis=1)
    assert abs(d.mean()) < 4 * d.std() / np.sqrt(d.size)
    alb, mask = rs.passes["albedo"], skin.astype(np.float32)
    out_full = apply_subsurface(rs.passes["beauty"], fa, alb, mask, 2.0)
    out_skin = apply_subsurface(rs.passes["beauty"], sa, alb, mask, 2.0)
    assert np.array_equal(out_full[~skin], out_skin[~skin])
