"""What hair costs the subsurface pass (issue 13 item 4): the skin's diffuse irradiance is traced
on the skin pixels only, the only ones the subsurface blur reads. Off the skin (hair, background)
nothing is traced and the subsurface result is unchanged; on the skin the pass differs from the
full-frame one by Monte Carlo noise alone (same sampler, same spp). Real face model, real groom,
real Mitsuba renders."""

from __future__ import annotations

import dataclasses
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


def test_one_shape_update_per_sample_with_area_lights(make_manifest):
    """A sample's area-light rectangles move in its geometry update (Mitsuba rebuilds the whole
    BVH, hair included, on every update that moves a shape): set_lights with the sample's own
    lights then moves no shape, and the scene is the same as when set_lights moved them itself
    (the same beauty bytes); other lights still move the rectangles."""
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 2}, "identity": {"count": 1}, "hair": HAIR,
                       "lights": {"area": {"count": [1, 1]}}, "camera": {"resolution": [64, 64]},
                       "render": {"parts": PARTS, "spp": 4, "denoise": False, "subsurface": False,
                                  "passes": ["beauty", "segmentation"]}})
    w = Worker(m, tempfile.mkdtemp())
    r = w.renderer
    s0, s1 = plan_sample(m, 0), plan_sample(m, 1)
    assert any(l["type"] == "area" for l in s1.lights)
    ident = w.geometry.identity(s1)
    head = w.geometry.pose(s1, ident)
    calls = []
    shape_update = r.ctx.update_shapes
    r.ctx.update_shapes = lambda: (calls.append(1), shape_update())[1]

    def load(spec_for_geometry, lights):
        r.set_identity(ident)
        r.set_geometry(head.points_world, spec_for_geometry)
        r.set_camera(s1.camera)
        calls.clear()
        r.set_lights(lights)
        return len(calls), np.array(r.render_beauty(4, 3))

    w.render_stage.load(s0, w.geometry.identity(s0), w.geometry.pose(s0, w.geometry.identity(s0)))
    n_new, new = load(s1, s1.lights)  # the rectangles moved with the geometry
    assert n_new == 0
    w.render_stage.load(s0, w.geometry.identity(s0), w.geometry.pose(s0, w.geometry.identity(s0)))
    n_old, old = load(dataclasses.replace(s1, lights=[]), s1.lights)  # set_lights moves them itself
    assert n_old == 1
    assert np.array_equal(new, old)
    n_other, _ = load(s1, s0.lights)  # other lights than the geometry's spec: moved again
    assert n_other == 1
    lights = r.lights
    want = lights._rectangles([l for l in s0.lights if l["type"] == "area"], lights.n_area)
    for k in range(lights.n_area):
        got = np.array(r.params[f"area{k}.to_world"].matrix, np.float64).reshape(4, 4)
        assert np.allclose(got, want[k], rtol=1e-5, atol=1e-3)
