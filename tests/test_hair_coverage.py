"""Long dark hair must not let the background through at its sides (issue 13): a groom of ~10k
strands stands for a scalp of ~100k hairs, so at the drawn radius the hair hanging beside the face
covered a third of what real hair covers and the background showed between strands as grey/white
streaks. hair.min_width_px widens strands to a pixel-footprint floor (capped at a real head's
coverage). Real face model, real Mitsuba ray casts (segmentation at the pixel centres)."""

from __future__ import annotations

import dataclasses
import tempfile

import pytest

from datagen.bench.hair import background_through, side_hair_band
from datagen.groom.groom import lod_radius_cm, pixel_footprint_cm
from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
# Long straight black hair at the quickstart's strand count and radius, framed as the quickstart
# frames a face (mid fov and distance), frontal, against the environment, at 128 px.
HAIR = {"enabled": True, "strands": [6000, 6000], "guides": 128, "points_per_strand": 12, "styles": ["long"],
        "textures": ["straight"], "radius_cm": [0.0095, 0.0095], "pattern_probabilities": {"none": 1.0},
        "colour_probabilities": {"black": 1.0}}
CAMERA = {"resolution": [128, 128], "fov_deg": [19.0, 19.0], "distance_cm": [77.5, 77.5], "yaw_deg": [0.0, 0.0],
          "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}
# The reference: the same groom as DENSE times as many strands of the drawn radius and no width
# floor, i.e. what the widened strands stand for.
DENSE = 4


def through(make_manifest, hair: dict) -> tuple[float, int, dict]:
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "hair": hair, "camera": CAMERA,
                       "head_pose": POSE, "render": {"parts": PARTS, "spp": 4, "denoise": False,
                                                     "passes": ["segmentation"]}})
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, 0)
    seg = w.render(spec, complete=False).passes["segmentation"]
    groom = w.geometry.identity(spec).groom
    frac, n = background_through(seg)
    return frac, n, groom.params


@pytest.fixture(scope="module")
def fractions(make_manifest):
    out = {"lod": through(make_manifest, HAIR),
            "drawn": through(make_manifest, {**HAIR, "min_width_px": 0.0}),
            "dense": through(make_manifest, {**HAIR, "min_width_px": 0.0,
                                             "strands": [DENSE * HAIR["strands"][0]] * 2})}
    return out


def test_side_hair_hides_the_background_as_a_denser_groom_does(fractions):
    """At the drawn radius ~10 % of the side band's pixel centres see the background (main before
    this test); widened to the 0.4 px floor it is at most what DENSE x the strands give."""
    lod, n, p = fractions["lod"]
    drawn, n_drawn, _ = fractions["drawn"]
    dense, _, _ = fractions["dense"]
    assert n > 1500 and n_drawn > 1500  # long hair on both sides of the face
    assert p["radius_lod_cm"] > 1.5 * p["radius_cm"]
    assert lod <= max(1.1 * dense, 0.01), (lod, dense, drawn)
    assert drawn > 2.0 * lod, (lod, dense, drawn)


def test_lod_radius_floor_and_cap():
    """Half the floor's width at the footprint, never under the drawn radius, never above a real
    head's summed width over the strands."""
    cam = dataclasses.make_dataclass("C", ["distance_cm", "fov_deg", "focal_length_mm", "resolution"])
    f = pixel_footprint_cm(cam([77.5, 77.5], [19.0, 19.0], [], [128, 128]))
    assert f == pytest.approx(2 * 77.5 * 0.167343 / 128, rel=1e-4)
    assert lod_radius_cm(0.0095, 6000, 0.4, f) == pytest.approx(0.2 * f)
    assert lod_radius_cm(0.0095, 6000, 0.0, f) == 0.0095
    assert lod_radius_cm(0.05, 6000, 0.4, f) == 0.05
    assert lod_radius_cm(0.0095, 100_000, 0.4, f) == pytest.approx(0.0095)  # cap 0.0035 < drawn
