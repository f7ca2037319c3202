"""Final compositing (§3.4): alpha from the eroded, blurred kept mask; no leaks; quality checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from datagen.composite import QualityThresholds, assess, blend_radius, composite, composite_alpha


def _disc_mask(H=128, W=128, r=40, cx=64, cy=60):
    yy, xx = np.mgrid[0:H, 0:W]
    return ((xx - cx) ** 2 + (yy - cy) ** 2) <= r * r


def test_blend_radius():
    assert blend_radius(1024) == 30 and blend_radius(256) == 8 and blend_radius(64) == 2
    assert blend_radius(16) == 0


@pytest.mark.parametrize("W", [64, 128, 256])
def test_alpha_zero_outside_one_inside(W):
    m = _disc_mask(W, W, r=W // 3, cx=W // 2, cy=W // 2)
    a = composite_alpha(m)
    r = blend_radius(W)
    assert a.dtype == np.float32 and a.min() >= 0 and a.max() <= 1
    assert (a[~m] == 0).all()
    deep = ndimage.binary_erosion(m, np.ones((3, 3), bool), iterations=2 * r + 1)
    assert deep.any() and (a[deep] == 1).all()
    band = (a > 0) & (a < 1)
    assert band.any() and (band & m).sum() == band.sum()


def test_alpha_at_image_border_and_mask_touching_edge():
    m = np.zeros((64, 64), bool)
    m[:, :40] = True  # touches the left, top and bottom borders
    a = composite_alpha(m)
    assert (a[:, 40:] == 0).all()
    assert a[:, 0].max() < 1  # outside the image counts as not kept: blended at the frame
    assert (a[10:54, 6:30] == 1).all()


def test_composite_takes_render_and_projection_exactly():
    rng = np.random.default_rng(0)
    m = _disc_mask()
    I = rng.random((128, 128, 3)).astype(np.float32)
    P = rng.random((128, 128, 3)).astype(np.float32)
    out, a = composite(I, P, m)
    assert np.array_equal(out[a == 1], I[a == 1])
    assert np.array_equal(out[a == 0], P[a == 0])
    mid = (a > 0) & (a < 1)
    lo = np.minimum(I, P)[mid] - 1e-6
    hi = np.maximum(I, P)[mid] + 1e-6
    assert ((out[mid] >= lo) & (out[mid] <= hi)).all()


def test_no_black_leaks_from_outside_the_render():
    rng = np.random.default_rng(1)
    m = _disc_mask()
    I = rng.random((128, 128, 3)).astype(np.float32)
    I[~m] = 0.0  # the render is black where the skin is not
    P = rng.random((128, 128, 3)).astype(np.float32) * 0.5 + 0.25
    out, a = composite(I, P, m)
    assert np.array_equal(out[~m], P[~m])
    # a soft (antialiased) mask edge does not leak either: everything below 0.5 is outside
    soft = ndimage.gaussian_filter(m.astype(np.float64), 1.0)
    out2, a2 = composite(I, P, soft)
    assert np.array_equal(out2[soft <= 0.5], P[soft <= 0.5])


def test_valid_mask_keeps_render_where_no_projection():
    m = _disc_mask()
    I = np.full((128, 128, 3), 0.3, np.float32)
    P = np.full((128, 128, 3), 0.7, np.float32)
    valid = np.ones((128, 128), bool)
    valid[:, 100:] = False
    out, a = composite(I, P, m, valid=valid)
    assert (a[:, 100:] == 1).all() and np.array_equal(out[:, 100:], I[:, 100:])


def test_assess_skin_fit_and_seam():
    m = _disc_mask()
    I = np.full((128, 128, 3), 0.5, np.float32)
    good = I + 0.01
    out, a = composite(I, good, m)
    q = assess(I, good, m, a)
    assert q["ok"] and q["skin_fit_error"] == pytest.approx(0.01, abs=1e-6)
    assert q["seam_error"] == pytest.approx(0.01, abs=1e-6) and q["band_pixels"] > 0
    bad = I.copy()
    bad[a < 1] += 0.3  # a projection that disagrees around the seam
    q = assess(I, bad, m, a, QualityThresholds(max_skin_fit=0.05, max_seam=0.1))
    assert not q["ok"] and "seam" in q["reason"] and "skin" not in q["reason"]
    q = assess(I, I + 0.2, m, a, QualityThresholds(max_skin_fit=0.05, max_seam=0.5))
    assert not q["ok"] and "skin-fit" in q["reason"]
