"""Hair that reaches the ears is tucked behind them (issue 13): long hair hugging the side of the
head over the ear cut the helix diagonally, so the rounded ear top read as a pointed one
(quickstart samples 4-7). Real face model, real groom, real Mitsuba casts (segmentation and
triangle ids at the pixel centres)."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest

from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
HAIR = {"enabled": True, "strands": [6000, 6000], "guides": 128, "points_per_strand": 12, "styles": ["long"],
        "textures": ["straight"], "pattern_probabilities": {"none": 1.0}, "colour_probabilities": {"black": 1.0}}
# The head turned so its left ear faces the camera.
CAMERA = {"resolution": [96, 96], "fov_deg": [19.0, 19.0], "distance_cm": [77.5, 77.5], "yaw_deg": [0.0, 0.0],
          "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [-75.0, -75.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}


def _render(make_manifest, tuck: bool):
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "hair": {**HAIR, "tuck_behind_ears": tuck},
                       "camera": CAMERA, "head_pose": POSE,
                       "render": {"parts": PARTS, "spp": 1, "denoise": False,
                                  "passes": ["segmentation", "triangle_id"]}})
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, 0)
    rs = w.render(spec, complete=False)
    return w, spec, rs


@pytest.fixture(scope="module")
def renders(make_manifest):
    return {tuck: _render(make_manifest, tuck) for tuck in (False, True)}


def _over_ear(w, spec, band=(-5.0, 0.0)) -> tuple[int, int]:
    """(control points beside an ear (out to where the tuck holds fully), at heights y_top + band
    (cm; default: over its height), between its back and front edge; strands) of the identity's
    groom, in model space."""
    from datagen.groom.groom import TUCK_REACH_CM, Scalp, ear_boxes

    ident = w.geometry.identity(spec)
    pts = ident.groom.points[:, 1:].astype(np.float64)
    scalp = Scalp(w.model.topology, w.model.neutral)
    n = 0
    for ear in ear_boxes(ident.mesh, scalp):
        x, y, z = pts[..., 0] * ear["side"], pts[..., 1], pts[..., 2]
        n += int(np.sum((x > ear["x_in"]) & (x < ear["x_out"] + 0.5 * TUCK_REACH_CM) & (y < ear["y_top"] + band[1]) & (y > ear["y_top"] + band[0])
                        & (z > ear["z_back"]) & (z < ear["z_front"])))
    return n, len(pts)


def test_no_strand_lies_over_the_ears_when_tucked(renders):
    """Untucked, long straight hair has control points over the ears (the test can fail); tucked,
    none: they pass behind the ear's back edge."""
    over_off, _ = _over_ear(*renders[False][:2])
    over_on, strands = _over_ear(*renders[True][:2])
    print(f"control points over the ears: untucked {over_off}, tucked {over_on} ({strands} strands)")
    assert over_off > 300, over_off  # measured 759
    assert over_on == 0, over_on
    assert strands > 1000


def test_no_strand_crosses_the_ear_top_when_tucked(renders):
    """At the ear top's own height (1 cm below it to 0.8 cm above) no control point lies beside
    the ear between its back and front edges: with the tuck ramping out from the top itself,
    strands there crossed the helix's upper back edge and cut the rounded top into a point
    (quickstart samples 4-7; TUCK_ABOVE_TOP_CM)."""
    over_off, _ = _over_ear(*renders[False][:2], band=(-1.0, 0.8))
    over_on, _ = _over_ear(*renders[True][:2], band=(-1.0, 0.8))
    print(f"control points at the ear tops: untucked {over_off}, tucked {over_on}")
    assert over_off > 50, over_off  # measured 334
    # measured 1 (a point the push-out moved back), 50 with the tuck ramping out from the top
    assert over_on <= 3, over_on


def test_the_ear_shows_whole_when_hair_is_tucked(renders):
    """The ear turned to the camera: the share of its triangles' pixels that hair hides falls,
    and most of the ear is visible."""
    from datagen.groom.groom import Scalp

    def ear_pixels(w, rs):
        topo = w.model.topology
        ear_v = Scalp(topo, w.model.neutral).ear
        ear_tri = np.nonzero(ear_v[topo.triangles].all(axis=1))[0]
        tri = rs.passes["triangle_id"].astype(np.int64)
        return int(np.isin(tri, ear_tri).sum())

    vis_off = ear_pixels(renders[False][0], renders[False][2])
    vis_on = ear_pixels(renders[True][0], renders[True][2])
    print(f"ear pixels visible: untucked {vis_off}, tucked {vis_on}")
    assert vis_on > 3 * vis_off, (vis_off, vis_on)  # measured 13 -> 92 px (69 before TUCK_ABOVE_TOP_CM)
    assert vis_on > 40, vis_on


def test_tucking_keeps_strands_outside_the_head(renders):
    from datagen.groom.groom import head_clearance

    w, spec, _ = renders[True]
    ident = w.geometry.identity(spec)
    d = head_clearance(ident.groom.points, ident.mesh, w.model.topology)
    assert d[:, 1:].min() > -1e-3, d.min()


def test_the_manifest_records_the_choice(renders):
    w, _, _ = renders[True]
    assert w.m.hair.tuck_behind_ears is True
    assert renders[False][0].m.hair.tuck_behind_ears is False
