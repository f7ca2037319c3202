"""Scalp hair pressed under the glasses' temples (datagen.accessories.temple_press, issues 13 and 17):
real ICT heads, real grooms and glasses, a real Mitsuba render and a real job through the validator."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.accessories.names import GLASSES_FRAME_PART_ID
from datagen.sampling import plan_sample

HAIR = {"enabled": True, "strands": [3000, 3000], "guides": 64, "points_per_strand": 16, "radius_cm": [0.02, 0.03],
        "styles": ["long"]}
GLASSES = {"enabled": True, "glasses_probability": 1.0, "headwear_probability": 0.0}
ROOM_CM = 0.2  # the arm's part that clears the skin by this much: hair has room under it (by the ear it sits on the skin)


def _arm_hits(points, glasses, col) -> tuple[int, int]:
    """(inside, over) the arms where they clear the skin by ROOM_CM (temple_press.arm_hits)."""
    from datagen.accessories.temple_press import arm_hits

    return arm_hits(points, glasses, col, ROOM_CM)


@pytest.fixture(scope="module")
def pressed(make_manifest, tmp_path_factory):
    """Three identities with long hair and glasses: (manifest, worker, [(spec, identity, groom before the press)])."""
    from datagen.pipeline import Worker

    m = make_manifest({"accessories": GLASSES, "hair": HAIR, "job": {"seed": 2026, "samples": 3},
                       "identity": {"count": 3}, "camera": {"resolution": [96, 96]}})
    w = Worker(m, str(tmp_path_factory.mktemp("w")))
    out = []
    for i in range(3):
        spec = plan_sample(m, i)
        ident = w.geometry.identity(spec)
        before = w.geometry.groom(spec, ident.mesh, None, ident.body)  # the same groom, not pressed
        out.append((spec, ident, before))
    return m, w, out


def test_no_strand_passes_through_a_temple_and_roots_stay(pressed):
    """After the press no sample of any scalp strand's curve lies inside a temple's tube or over it
    (where the arm clears the skin); before it some did (the test can fail). Strand count, roots and the face's
    strands are unchanged; pressed strands keep their lengths within 15 %."""
    from datagen.groom.groom import HeadCollider, _skin_triangles

    _, w, out = pressed
    hits_before = 0
    for spec, ident, before in out:
        g, glasses = ident.groom, ident.accessories.glasses
        col = HeadCollider(ident.mesh, _skin_triangles(w.model.topology))
        hits_before += sum(_arm_hits(before.points, glasses, col))
        assert _arm_hits(g.points, glasses, col) == (0, 0)
        assert g.points.shape == before.points.shape
        assert np.array_equal(g.points[:, :2], before.points[:, :2])  # the repeated root
        assert g.face.keys() == before.face.keys()
        for part in g.face:
            assert np.array_equal(g.face[part].points, before.face[part].points)
        moved = np.abs(g.points - before.points).max(axis=(1, 2)) > 0
        assert moved.sum() == g.params["under_glasses"]["pressed_strands"] > 100
        length = lambda p: np.linalg.norm(np.diff(p.astype(np.float64), axis=1), axis=2).sum(axis=1)  # noqa: E731
        ratio = length(g.points[moved]) / length(before.points[moved])
        assert 0.85 < ratio.min() and ratio.max() < 1.15, (ratio.min(), ratio.max())
    assert hits_before > 0


def test_the_arm_is_seen_on_the_hair(pressed, tmp_path):
    """A real render seen from the side: the temple's pixels (segmentation glasses_frame) are no fewer
    with the press than without it (hair covered the arm), and more in at least one sample."""
    import dataclasses

    from datagen.pipeline import Worker

    m, _, out = pressed
    side = dataclasses.replace(m, camera=dataclasses.replace(m.camera, yaw_deg=[70.0, 70.0], pitch_deg=[0.0, 0.0]),
                               head_pose=dataclasses.replace(m.head_pose, yaw_deg=[0.0, 0.0]))
    after = Worker(side, str(tmp_path / "a"))
    before = Worker(side, str(tmp_path / "b"))
    before.geometry.hair_under_glasses = lambda groom, accessories, mesh: groom  # the state before the press
    gained = []
    for i in range(3):
        spec = plan_sample(side, i)
        px = [int((wk.render(spec, complete=False).passes["segmentation"] == GLASSES_FRAME_PART_ID).sum())
              for wk in (before, after)]
        assert px[1] >= px[0], (i, px)
        gained.append(px[1] - px[0])
    assert max(gained) > 0, gained


def test_job_with_glasses_and_long_hair_validates(make_manifest, tmp_path):
    """A tiny job (glasses and long hair on every identity) writes files the validator re-derives."""
    from datagen.executors.local import run_job
    from datagen.validate import validate_dataset

    m = make_manifest({"accessories": GLASSES, "hair": HAIR, "job": {"seed": 2026, "samples": 2},
                       "identity": {"count": 2}, "camera": {"resolution": [64, 64]}})
    run_job(m, tmp_path / "d", workers=1)
    rep = validate_dataset(tmp_path / "d")
    assert rep.ok, rep.summary()
