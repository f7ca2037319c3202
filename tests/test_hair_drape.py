"""Long hair rests on the body (issues 13 and 17, hair.drape_on_body): without the drape, long
strands hung through the shoulders, the garment and its trims and fanned out sideways at the
neck's cut. Real face model, real groom, real body; the job tests are real renders validated
from the written files."""

from __future__ import annotations

import dataclasses
import hashlib
import tempfile

import numpy as np
import pytest

from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
HAIR = {"enabled": True, "strands": [5000, 5000], "guides": 128, "points_per_strand": 12, "styles": ["long"],
        "textures": ["straight"], "length_cm": [38.0, 40.0], "pattern_probabilities": {"none": 1.0},
        "colour_probabilities": {"brown": 1.0}}
BODY = {"body": {"enabled": True}, "clothing": {"enabled": True, "probability": 1.0,
                                                "kinds": {"tshirt": 0.34, "hoodie": 0.33, "collared_shirt": 0.33}}}
# Quickstart-like head poses: what the per-identity drape has to survive.
POSE = {"yaw_deg": [-20.0, 20.0], "pitch_deg": [-10.0, 10.0], "roll_deg": [-5.0, 5.0]}


def _worker(make_manifest, drape: bool, **over):
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 6, "seed": 11}, "identity": {"count": 3},
                       "hair": {**HAIR, "drape_on_body": drape}, **BODY, "head_pose": POSE,
                       "camera": {"resolution": [64, 64]},
                       "render": {"parts": PARTS, "spp": 1, "denoise": False}, **over})
    return Worker(m, tempfile.mkdtemp()), m


def _inside_fraction(w, m) -> tuple[float, float, set]:
    """(share of the hair's B-spline points inside the posed torso / garment / trims over the
    job's samples, the same at the identity's neutral pose, garment kinds seen)."""
    from datagen.groom.drape import BodyCollider, posed_penetration
    from datagen.groom.groom import HeadCollider, _bspline_basis, _skin_triangles, pose_groom

    posed, neutral, kinds = [], [], set()
    for i in range(m.job.samples):
        spec = plan_sample(m, i)
        ident = w.geometry.identity(spec)
        g = ident.groom
        k = g.points.shape[1]
        curve = np.einsum("mk,nkc->nmc", _bspline_basis(k, np.linspace(0, 1, 4 * (k - 3) + 1)),
                          g.points.astype(np.float64))
        world = pose_groom(dataclasses.replace(g, points=curve.astype(np.float32)), spec.head_rotation,
                           spec.head_translation)
        posed.append(np.mean(posed_penetration(world, ident.body, spec) < 0))
        col = BodyCollider(HeadCollider(ident.mesh, _skin_triangles(w.model.topology)), ident.body, 0.0)
        d, _, j = col.nearest(curve.reshape(-1, 3))
        neutral.append(np.mean((d < 0) & col.on_body[j]))
        kinds.add(ident.body.style.kind if ident.body.style else "tshirt")
    return float(np.mean(posed)), float(np.mean(neutral)), kinds


@pytest.fixture(scope="module")
def fractions(make_manifest):
    return {on: _inside_fraction(*_worker(make_manifest, on)) for on in (False, True)}


def test_draped_hair_stays_out_of_the_body(fractions):
    """Undraped, long hair runs through the shoulders and the garment (the test can fail); draped,
    hardly any point of the rendered curves is inside the posed body."""
    off, on = fractions[False], fractions[True]
    print(f"hair curve points inside the posed body: off {off[0]:.4f}, on {on[0]:.4f}; "
          f"at the neutral pose: off {off[1]:.4f}, on {on[1]:.4f}; kinds {sorted(on[2])}")
    assert off[0] > 0.08, off  # measured 0.128 (neutral pose 0.129)
    # The drape is made at the neutral pose: there almost nothing is inside (measured 0.004); at
    # the sampled head poses the body turns against the hair (measured 0.043, see README).
    assert on[1] < 0.01, on
    assert on[0] < 0.5 * off[0], (off, on)
    assert len(on[2]) >= 2


def test_draped_hair_has_no_flyaways_at_the_neck(make_manifest):
    """The undraped groom's strands fanned out sideways at the neck's cut: their tips run
    horizontally in the air (off the body) below the neck's cut. Draped, tips hang or lie on it."""
    from datagen.groom.drape import BodyCollider
    from datagen.groom.groom import HeadCollider, _skin_triangles

    def flyaways(drape):
        w, m = _worker(make_manifest, drape)
        share = []
        for i in (0, 2, 4):  # the job's three identities
            ident = w.geometry.identity(plan_sample(m, i))
            p = ident.groom.points.astype(np.float64)
            seg = p[:, -1] - p[:, -3]
            flat = np.abs(seg[:, 1]) < 0.3 * np.linalg.norm(seg, axis=1)
            low = p[:, -1, 1] < ident.body.frame.p0[:, 1].mean()
            col = BodyCollider(HeadCollider(ident.mesh, _skin_triangles(w.model.topology)), ident.body, 0.0)
            in_air = col.clearance(p[:, -1])[0] > 2.0
            share.append(np.mean(flat & low & in_air))
        return float(np.mean(share))

    off, on = flyaways(False), flyaways(True)
    print(f"strands whose tips stick out horizontally in the air below the neck's cut: off {off:.4f}, on {on:.4f}")
    assert off > 0.01, off  # measured 0.022
    assert on < 0.25 * off, (off, on)


def test_drape_is_off_without_a_body_and_by_switch(make_manifest):
    """No body: the groom is the head-only groom, byte for byte; drape_on_body = false keeps the
    groom of the code before the drape."""
    from datagen.pipeline import Worker

    base = {"job": {"samples": 1, "seed": 11}, "identity": {"count": 1}, "hair": HAIR,
            "camera": {"resolution": [64, 64]}, "render": {"parts": PARTS, "spp": 1}}
    no_body = Worker(make_manifest(base), tempfile.mkdtemp())
    w_off, m_off = _worker(make_manifest, False)
    w_on, m_on = _worker(make_manifest, True)
    g0 = no_body.geometry.identity(plan_sample(no_body.m, 0)).groom
    g_off = w_off.geometry.identity(plan_sample(m_off, 0)).groom
    g_on = w_on.geometry.identity(plan_sample(m_on, 0)).groom
    assert g0.to_bytes() == g_off.to_bytes()
    assert g_on.to_bytes() != g_off.to_bytes()
    assert m_on.hair.drape_on_body and not m_off.hair.drape_on_body


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def test_draped_job_validates_and_is_the_same_bytes_with_two_workers(make_manifest, tmp_path):
    from datagen.executors.local import run_job
    from datagen.validate import validate_dataset

    m = make_manifest({"job": {"samples": 2, "seed": 11, "shard_size": 1}, "identity": {"count": 2},
                       "hair": {**HAIR, "strands": [2000, 2000]}, **BODY,
                       "camera": {"resolution": [48, 48], "distance_cm": [120.0, 120.0]},
                       "render": {"parts": PARTS, "spp": 1, "denoise": False}})
    assert m.hair.drape_on_body
    run_job(m, tmp_path / "d1", workers=1)
    rep = validate_dataset(tmp_path / "d1")
    assert rep.ok, rep.summary()
    run_job(m, tmp_path / "d2", workers=2)
    assert _tree_hashes(tmp_path / "d2") == _tree_hashes(tmp_path / "d1")
