"""Identity look levers (datagen.identity_look, `[identity.look]`): eye size and canthal tilt move
each eye assembly as a similarity about its eyeball's centre; brow thickness and arch shape the
strand brows. Each is seeded per identity on its own stage (no other draw shifts), and at zero
amplitude the rendered sample is byte-identical to the look off. Real face model, real Mitsuba
renders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

# Close frontal camera, a cheap scalp, strand brows (as tests/test_face_hair.py).
HAIR = {"enabled": True, "strands": [300, 400], "guides": 16, "points_per_strand": 8, "radius_cm": [0.02, 0.03],
        "brows": {"enabled": True, "strands": [150, 400], "radius_cm": [0.012, 0.015]}}
CLOSE = {"resolution": [96, 96], "fov_deg": [9.0, 9.0], "distance_cm": [75.0, 75.0], "yaw_deg": [0.0, 0.0],
         "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}
PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
PASSES = ["beauty", "segmentation", "skin_mask", "triangle_id", "depth", "albedo", "part_masks"]


def _manifest(make_manifest, look: dict):
    return make_manifest({"job": {"samples": 1}, "identity": {"count": 1, "look": look, "proportions": {"enabled": False}}, "hair": HAIR, "camera": CLOSE,
                          "head_pose": POSE, "expression": {"sparsity": 1.0, "preset_probability": 0.0},
                          "render": {"spp": 4, "parts": PARTS, "passes": PASSES}})


def _render(m, look_values: dict | None = None):
    """The sample's render passes, with the identity's look replaced by `look_values` if given."""
    import tempfile

    from datagen.pipeline import Worker

    spec = plan_sample(m, 0)
    if look_values is not None:
        spec = dataclasses.replace(spec, look=look_values)
    w = Worker(m, tempfile.mkdtemp())
    rs = w.render(spec, complete=False)
    return rs.passes, w.geometry.identity(spec)


ZERO = {"eye_size": 0.0, "canthal_tilt_deg": 0.0, "brow_thickness": 1.0, "brow_arch_cm": 0.0}


@pytest.fixture(scope="module")
def renders(make_manifest):
    """Look off; on with zero amplitude; eyes 12 % larger; brows 1.8x as thick; twice the big eyes."""
    off = _manifest(make_manifest, {"enabled": False})
    on = _manifest(make_manifest, {"enabled": True})
    big_eyes = {**ZERO, "eye_size": 0.12}
    return {"off": _render(off), "zero": _render(on, ZERO), "eyes": _render(on, big_eyes),
            "eyes_again": _render(on, big_eyes), "brows": _render(on, {**ZERO, "brow_thickness": 1.8})}


def test_zero_amplitude_renders_byte_identical_to_the_look_off(renders):
    off, zero = renders["off"][0], renders["zero"][0]
    for name in ("beauty", "segmentation", "depth", "albedo"):
        assert np.asarray(off[name]).tobytes() == np.asarray(zero[name]).tobytes(), name
    assert np.array_equal(renders["off"][1].mesh, renders["zero"][1].mesh)


def test_eye_size_enlarges_the_rendered_eyes_deterministically(renders, face_model):
    """A 12 % larger eye assembly: the eyeballs' own vertices are scaled by 1.12 about their
    centres (a similarity: the lids stay on the eyeball), and the rendered eyeball area grows by
    about that squared; rendering it twice gives the same bytes."""
    off_mesh, eyes_mesh = renders["off"][1].mesh.astype(np.float64), renders["eyes"][1].mesh.astype(np.float64)
    scale = 1.0  # proportions off: the eye similarity alone, inside the check (Jacobian ~0.35)
    for name in ("M_IrisLeft", "M_IrisRight"):
        v = face_model.topology.eye_rims[name][0]
        r0 = np.linalg.norm(off_mesh[v] - off_mesh[v].mean(0), axis=1)
        r1 = np.linalg.norm(eyes_mesh[v] - eyes_mesh[v].mean(0), axis=1)
        assert np.allclose(r1, (1 + 0.12 * scale) * r0, rtol=1e-4)
        assert np.linalg.norm(eyes_mesh[v].mean(0) - off_mesh[v].mean(0)) < 1e-4  # scaled about the centre
    seg0, seg1 = renders["off"][0]["segmentation"], renders["eyes"][0]["segmentation"]
    eye_ids = [PART_ID["eye_left"], PART_ID["eye_right"]]
    a0, a1 = np.isin(seg0, eye_ids).sum(), np.isin(seg1, eye_ids).sum()
    assert a0 > 20 and (1 + 0.1 * scale) < a1 / a0 < 1.6, (a0, a1)
    for name in ("beauty", "segmentation", "depth"):
        assert np.asarray(renders["eyes"][0][name]).tobytes() == np.asarray(renders["eyes_again"][0][name]).tobytes()


def test_canthal_tilt_raises_the_outer_corners_on_both_sides(face_model):
    from datagen.proportions import LEVERS, deform, make_rig

    rig = make_rig(face_model.topology, face_model.neutral)
    zero = {"levers": dict.fromkeys(LEVERS, 0.0), "sag": 0.0}
    L = face_model.topology.landmarks68
    base = face_model.neutral.astype(np.float64)
    out, rec = deform(face_model.neutral, rig, zero, {"eye_size": 0.0, "canthal_tilt_deg": 5.0})
    out = out.astype(np.float64)
    assert rec["scale"] == 1.0 and rec["look_scale"] == 1.0
    for outer, inner in ((36, 39), (45, 42)):  # the outer corner rises against the inner one
        rise = (out[L[outer], 1] - out[L[inner], 1]) - (base[L[outer], 1] - base[L[inner], 1])
        width = np.linalg.norm(base[L[outer], :2] - base[L[inner], :2])
        assert rise == pytest.approx(width * np.sin(np.radians(5.0)), rel=0.1)


def test_a_folding_eye_look_is_given_up_before_the_proportions(face_model, make_manifest):
    """An eye similarity that would break the fold check is halved (to 0 at worst) while the
    proportions' own draw keeps its full scale."""
    from datagen.proportions import deform, make_rig

    rig = make_rig(face_model.topology, face_model.neutral)
    spec = plan_sample(make_manifest({"job": {"samples": 1}, "identity": {"count": 1}}), 0)
    base = face_model.identity_mesh(spec.identity)
    _, alone = deform(base, rig, spec.proportions)
    out, rec = deform(base, rig, spec.proportions, {"eye_size": 0.4, "canthal_tilt_deg": 0.0})
    assert alone["scale"] == 1.0 and rec["scale"] == 1.0
    assert rec["look_scale"] < 1.0 and rec["max_jacobian"] < 0.5


def test_brow_thickness_widens_the_rendered_brows(renders):
    """1.8x as thick brows: 1.8x the strands (the same draw, up to the scene's slots) on a wider
    band, more brow pixels in the render."""
    thin, thick = renders["off"][1].groom.face["brows"], renders["brows"][1].groom.face["brows"]
    assert thick.n_strands == min(round(thin.n_strands * 1.8), 2 * HAIR["brows"]["strands"][1])
    assert thick.n_strands > 1.2 * thin.n_strands
    b0 = (renders["off"][0]["segmentation"] == 65).sum()
    b1 = (renders["brows"][0]["segmentation"] == 65).sum()
    assert b0 > 10 and b1 > 1.3 * b0, (b0, b1)


def test_brow_arch_lifts_the_outer_brow(face_model):
    from datagen.groom.facial import _brow_band

    mesh = face_model.neutral
    L = np.asarray(mesh, np.float64)[face_model.topology.landmarks68]
    p = np.asarray(mesh, np.float64)
    flat, arched = _brow_band(mesh, L, 1.0, 0.0), _brow_band(mesh, L, 1.0, 0.3)
    outer = np.abs(p[:, 0]) > 0.5 * (np.abs(L[17, 0]) + np.abs(L[21, 0]))  # the outer half of each brow
    y = lambda w: np.average(p[outer, 1], weights=w[outer])  # noqa: E731
    assert y(arched) - y(flat) > 0.15  # cm


def test_look_is_its_own_stream_and_off_draws_nothing(make_manifest):
    """On or off, every other draw of a sample is the same; the look itself is a pure function
    of (job seed, identity index), inside its bounds."""
    off = make_manifest({"job": {"samples": 4}, "identity": {"count": 4}})
    on = make_manifest({"job": {"samples": 4}, "identity": {"count": 4, "look": {"enabled": True}}})
    for i in range(4):
        a, b = plan_sample(off, i).record(), plan_sample(on, i).record()
        assert "look" not in a and set(b["look"]) == {"eye_size", "canthal_tilt_deg", "brow_thickness", "brow_arch_cm"}
        assert {k: v for k, v in b.items() if k != "look"} == a
        assert plan_sample(on, i).look == b["look"]
        s = on.identity.look
        assert abs(b["look"]["eye_size"]) <= s.max_sigma * s.eye_size
        assert abs(np.log(b["look"]["brow_thickness"])) <= s.max_sigma * s.brow_thickness + 1e-12


@pytest.mark.parametrize("field,value", [("eye_size", 0.2), ("canthal_tilt_deg", -1.0), ("brow_thickness", 0.9),
                                         ("brow_arch_cm", 1.0), ("max_sigma", 4.0)])
def test_look_out_of_bounds_is_refused_naming_the_field(make_manifest, field, value):
    with pytest.raises(ManifestError, match=rf"identity\.look\.{field}"):
        make_manifest({"identity": {"look": {"enabled": True, field: value}}})
