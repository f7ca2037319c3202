"""Denoised strands must not speckle (issue 13): long dark hair and strand brows at a realistic
radius (0.1-0.3 px wide here), 16 spp + OIDN, read with datagen.bench.hair.speckle_fraction against
the same sample traced at 144 spp without the denoiser. Real face model, real Mitsuba renders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.bench.hair import speckle_fraction
from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue", "eyelashes"]
# Long black scalp hair (thin enough that the background shows between strands at its edge) and
# the default brows and lashes, frontal and close: the brows span ~30 px at 96 px.
HAIR = {"enabled": True, "strands": [3000, 3000], "guides": 32, "points_per_strand": 8, "styles": ["long"],
        "colour_probabilities": {"black": 1.0}, "brows": {"enabled": True}, "lashes": {"enabled": True}}
CAMERA = {"resolution": [96, 96], "fov_deg": [12.0, 12.0], "distance_cm": [75.0, 75.0], "yaw_deg": [0.0, 0.0],
          "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}
REF_SPP = 144  # the multijitter sampler takes squares


@pytest.fixture(scope="module")
def renders(make_manifest):
    """{name: (beauty, segmentation)} of one sample: as the manifest renders it (16 spp, denoised),
    and the reference (REF_SPP, no denoiser)."""
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "hair": HAIR, "camera": CAMERA,
                       "head_pose": POSE,
                       "render": {"parts": PARTS, "spp": 16, "denoise": True, "passes": ["beauty", "segmentation"]}})
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, 0)

    def render(**over):
        w.render_stage.m = dataclasses.replace(m, render=dataclasses.replace(m.render, **over))
        p = w.render(spec, complete=False).passes
        return p["beauty"], p["segmentation"]

    out = {"default": render(), "reference": render(spp=REF_SPP, denoise=False)}
    out["render"] = render  # for variants
    return out


def test_denoised_hair_and_brows_speckle_no_more_than_a_converged_render(renders):
    """The speckle share of the hair region (fireflies, dark dots, off-colour specks) of the
    denoised 16-spp render stays at the reference's (the real strands' own contrast). With the
    pixel-centre guides (main before this test) it was ~1.8x the reference's."""
    b, seg = renders["default"]
    ref, _ = renders["reference"]
    s, n = speckle_fraction(b, seg)
    s_ref, _ = speckle_fraction(ref, seg)
    assert n > 1500  # hair, brows and lashes cover a good part of the image
    assert s <= 1.2 * s_ref, (s, s_ref)


def test_pixel_centre_guides_speckle_and_the_metric_sees_it(renders):
    """The same sample denoised with the pixel-centre ground-truth passes as guides
    (render.denoise_guide_grid = 1): the metric reads clearly more speckle than the reference, and
    the averaged guides are closer to the reference on the hair region."""
    b1, seg = renders["render"](denoise_guide_grid=1)
    b, _ = renders["default"]
    ref, _ = renders["reference"]
    s1, _ = speckle_fraction(b1, seg)
    s_ref, _ = speckle_fraction(ref, seg)
    assert s1 > 1.5 * s_ref, (s1, s_ref)
    hair = np.isin(seg, (64, 65, 66, 67))
    lum = np.array([0.2126, 0.7152, 0.0722])

    def err(x):
        return float(np.abs(np.log((x @ lum + 1e-3) / (ref @ lum + 1e-3)))[hair].mean())

    assert err(b) < err(b1)
