"""identity.ageing (datagen.ageing): the proportions' age puts sun spots on the face and greys
the hair; off, nothing is drawn and nothing changes."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.ageing import GREYING_WEIGHTS, exposure_map
from datagen.groom.groom import draw_params
from datagen.errors import ManifestError
from datagen.manifest import parse_manifest
from datagen.sampling import STAGE_HAIR, plan_sample, sample_ageing, sample_proportions, stage_rng

N = 400  # identity keys for the draw statistics


def _keys(enabled: bool, **ageing):
    return parse_manifest({"job": {"samples": N, "seed": 3}, "identity": {"count": N, "ageing": {"enabled": enabled, **ageing}},
                           "hair": {"enabled": True}})


def test_off_draws_nothing_and_records_nothing():
    m = _keys(False)
    assert sample_ageing(m, 0) is None
    assert "ageing" not in plan_sample(m, 0).record()


def test_without_proportions_there_is_no_age_and_nothing_is_drawn():
    m = parse_manifest({"identity": {"ageing": {"enabled": True}, "proportions": {"enabled": False}}})
    assert sample_ageing(m, 0) is None


def test_spots_begin_with_age_and_grow_with_it():
    m = _keys(True)
    rec = [sample_ageing(m, i) for i in range(N)]
    ages = np.array([r["age"] for r in rec])
    spots = np.array([r["spots"] for r in rec])
    assert np.allclose(ages, [sample_proportions(m, i)["age"] for i in range(N)])  # the proportions' age
    assert spots[ages < 0.35].max() == 0
    old, middle = spots[ages > 0.8].mean(), spots[(ages > 0.45) & (ages < 0.6)].mean()
    assert old > 2.5 * middle > 0, (old, middle)
    assert sample_ageing(m, 7) == rec[7]  # deterministic
    assert [sample_ageing(_keys(True, age_spots=0.0), i)["spots"] for i in range(N)] == [0] * N


def test_greying_leans_with_age_and_swaps_nothing_else():
    m = _keys(True)
    grey = set(GREYING_WEIGHTS)
    rows = []
    for i in range(N):
        r = sample_ageing(m, i)
        tilted = draw_params(m.hair, stage_rng(m.job.seed, STAGE_HAIR, i), ageing=r)
        plain = draw_params(m.hair, stage_rng(m.job.seed, STAGE_HAIR, i))
        rows.append((r["age"], tilted["colour"] in grey, plain["colour"] in grey, tilted, plain))
    age = np.array([r[0] for r in rows])
    t_grey, p_grey = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    assert t_grey[age > 0.7].mean() > 2 * p_grey[age > 0.7].mean()
    assert t_grey[age < 0.3].mean() < 0.5 * p_grey[age < 0.3].mean() + 1e-9
    # The age only greys (older) or un-greys (younger): an old brunette never turns blond, and
    # every other draw of the groom is the same.
    for a, *_, tilted, plain in rows:
        if tilted["colour"] == plain["colour"]:
            assert tilted == plain
            continue
        assert (tilted["colour"] in grey) if a > 0.5 else (plain["colour"] in grey and tilted["colour"] not in grey)
        assert {k for k in tilted if tilted[k] != plain[k]} <= {"colour", "eumelanin", "pheomelanin"}


@pytest.mark.parametrize("field, value", [("age_spots", -0.5), ("age_spots", 3.5), ("greying", 2.5)])
def test_out_of_bounds_fields_name_the_field(make_manifest, field, value):
    with pytest.raises(ManifestError) as e:
        make_manifest({"identity": {"ageing": {"enabled": True, field: value}}})
    assert e.value.path == f"identity.ageing.{field}"


@pytest.fixture(scope="module")
def old_identity(make_manifest):
    """(manifest on, manifest off, sample index) of the oldest of 12 identities."""
    over = {"job": {"samples": 12, "shard_size": 12}, "identity": {"count": 12, "ageing": {"enabled": True}},
            "appearance": {"texture_resolution": 256},
            "camera": {"resolution": [96, 96], "distance_cm": [45.0, 45.0], "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0]},
            "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}}
    on = make_manifest(over)
    off = make_manifest({**over, "identity": {"count": 12, "ageing": {"enabled": False}}})
    index = max(range(12), key=lambda i: plan_sample(on, i).ageing["age"])
    return on, off, index


def test_spots_darken_only_exposed_skin_and_blue_most(old_identity, tmp_path):
    from datagen.pipeline import Worker

    on, off, i = old_identity
    w_on, w_off = Worker(on, tmp_path / "on"), Worker(off, tmp_path / "off")
    spec_on, spec_off = plan_sample(on, i), plan_sample(off, i)
    assert spec_on.ageing["spots"] >= 10
    a_on, a_off = w_on.geometry.identity(spec_on).maps, w_off.geometry.identity(spec_off).maps
    ratio = a_on.albedo.astype(np.float64) / a_off.albedo
    changed = np.abs(ratio - 1).max(axis=-1) > 1e-6
    assert changed.any()
    assert (ratio <= 1 + 1e-6).all()  # spots only darken
    expo = exposure_map(a_off.regions)
    assert expo[changed].min() > 0.0 and a_off.coverage[changed].all()  # on exposed, covered skin only
    # Pigment absorbs blue most: at the spots, blue drops more than green, green more than red.
    lr = np.log(ratio[changed])
    assert (lr[:, 2] <= lr[:, 1] + 1e-9).all() and (lr[:, 1] <= lr[:, 0] + 1e-9).all()
    # Everything else of the identity is the same.
    assert np.array_equal(a_on.normal, a_off.normal) and np.array_equal(a_on.roughness, a_off.roughness)

    # The render's albedo pass carries them: darker on face pixels, equal elsewhere.
    from datagen.facemodel import PART_ID

    r_on, r_off = w_on.render(spec_on, complete=False), w_off.render(spec_off, complete=False)
    seg = r_on.passes["segmentation"]
    assert np.array_equal(seg, r_off.passes["segmentation"])
    d = r_on.passes["albedo"][..., :3].astype(np.float64) - r_off.passes["albedo"][..., :3]
    face = seg == PART_ID["face"]
    assert (d[face] < -1e-4).any() and (d <= 1e-6).all()
    assert np.abs(d[~np.isin(seg, [PART_ID["face"], PART_ID["head_neck"]])]).max() == 0.0
