"""Light through thin tissue (render.translucency, render/translucency.py): real face model,
real Mitsuba renders at 64^2. Under a point light behind the ear the ear's pixels get brighter
and redder with the term on; a front-lit face barely changes; the term is deterministic."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest

from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket"]
CAMERA = {"resolution": [64, 64], "fov_deg": [19.0, 19.0], "distance_cm": [77.5, 77.5], "yaw_deg": [0.0, 0.0],
          "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}


def _render(make_manifest, on: bool, head_yaw: float, light_az: float, seed: int = 5):
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 1, "seed": seed}, "identity": {"count": 1}, "camera": CAMERA,
                       "head_pose": {"yaw_deg": [head_yaw, head_yaw], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0],
                                     "translation_cm": [0.0, 0.0]},
                       "lights": {"environment": {"intensity": [0.0, 0.0], "sources": ["studio"]}, "area": {"count": [0, 0]},
                                  "point": {"count": [1, 1], "intensity": [3000.0, 3000.0], "azimuth_deg": [light_az, light_az],
                                            "elevation_deg": [15.0, 15.0], "distance_cm": [80.0, 80.0],
                                            "color_temperature_k": [6500.0, 6500.0]}},
                       "render": {"parts": PARTS, "spp": 8, "sampler": "independent", "denoise": False,
                                  "translucency": on, "passes": ["beauty", "segmentation", "triangle_id", "albedo"]}})
    w = Worker(m, tempfile.mkdtemp())
    rs = w.render(plan_sample(m, 0), complete=False)
    return w, rs


def _ear(w, rs) -> np.ndarray:
    from datagen.groom.groom import EAR_HEIGHT_CM, Scalp

    topo, neutral = w.model.topology, w.model.neutral
    ear_v = Scalp(topo, neutral).ear.copy()
    for side in (1.0, -1.0):  # the pinna alone (the ear mask also holds the neck's flare)
        on = ear_v & (np.sign(neutral[:, 0]) == side)
        ear_v[on] &= neutral[on, 1] > neutral[on, 1].max() - EAR_HEIGHT_CM
    return np.isin(rs.passes["triangle_id"], np.nonzero(ear_v[topo.triangles].all(axis=1))[0])


@pytest.fixture(scope="module")
def backlit(make_manifest):
    return {on: _render(make_manifest, on, -50.0, 130.0) for on in (False, True)}


def test_a_backlit_ear_gets_redder_and_brighter(backlit):
    (w, off), (_, on) = backlit[False], backlit[True]
    ear = _ear(w, off)
    assert ear.sum() > 20, ear.sum()
    a, b = off.passes["beauty"][ear][:, :3].mean(0), on.passes["beauty"][ear][:, :3].mean(0)
    print(f"ear mean off {a}, on {b}; thin pixels {on.timings['translucency_thin_pixels']}")
    assert b[0] > 1.05 * a[0]  # brighter in red
    assert b[0] / b[1] > 1.05 * a[0] / a[1]  # and redder
    assert (on.passes["beauty"] >= off.passes["beauty"] - 1e-7).all()  # the term only adds light
    assert 0 < on.timings["translucency_thin_pixels"] < on.timings["translucency_skin_pixels"]


def test_a_front_lit_face_is_nearly_unchanged(make_manifest):
    (w, off), (_, on) = (_render(make_manifest, v, 0.0, 0.0) for v in (False, True))
    face = off.passes["segmentation"] > 0
    a, b = off.passes["beauty"][face][:, :3], on.passes["beauty"][face][:, :3]
    rel = np.abs(b - a).sum() / a.sum()
    print(f"front-lit: mean relative change {rel:.4f}")
    assert rel < 0.01


def test_the_term_is_deterministic(backlit, make_manifest):
    _, again = _render(make_manifest, True, -50.0, 130.0)
    assert np.array_equal(again.passes["beauty"], backlit[True][1].passes["beauty"])


def test_bad_translucency_fields_name_the_field(make_manifest):
    from datagen.errors import ManifestError

    for field, value in (("translucency_scale", -1.0), ("translucency_samples", 0)):
        with pytest.raises(ManifestError, match=f"render.{field}"):
            make_manifest({"render": {field: value}})
