"""Identity sampling: plausibility bounds on the shape spread, skin tone across the Fitzpatrick
types, and (with dlib's real-face recognition model, the bench extra) identities a recogniser
trained on real people tells apart while it recognises each across views."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from datagen.appearance import FITZPATRICK_MELANIN

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("field,value", [("spread", 3.5), ("leading_spread", 3.2), ("max_sigma", 4.5),
                                         ("max_sigma", 0.1), ("spread", -0.5), ("leading_modes", 101)])
def test_implausible_identity_spreads_exit_2_naming_the_field(cli_in_process, field, value):
    rc, err = cli_in_process({"job": {"samples": 1}, "identity": {"count": 1, field: value}})
    assert rc == 2
    assert f"identity.{field}" in err and str(value) in err


def test_shape_draws_are_clipped_to_max_sigma(make_manifest):
    from datagen.sampling import sample_identity

    m = make_manifest({"identity": {"count": 2, "spread": 2.5, "max_sigma": 2.0}})
    a = np.stack([sample_identity(m, i) for i in range(2)])
    assert np.abs(a).max() == pytest.approx(2.0)  # clipped, not rescaled: the bound is reached
    assert np.mean(np.abs(a[:, :100]) == np.float32(2.0)) > 0.2  # 2.5 sigma draws past 2 sigma: ~42 %
    free = make_manifest({"identity": {"count": 2, "spread": 2.5, "max_sigma": 4.0}})
    assert np.abs(np.stack([sample_identity(free, i) for i in range(2)])).max() > 2.0


def test_leading_modes_take_the_leading_spread(make_manifest):
    from datagen.sampling import sample_identity

    m = make_manifest({"job": {"samples": 40}, "identity": {"count": 40, "spread": 0.0, "leading_modes": 10,
                                                            "leading_spread": 2.5, "max_sigma": 4.0}})
    a = np.stack([sample_identity(m, i) for i in range(40)])
    assert not a[:, 10:].any()
    assert 2.0 < a[:, :10].std() < 3.0


def test_skin_tone_covers_every_fitzpatrick_type_and_keeps_explicit_ranges(make_manifest):
    from datagen.sampling import sample_appearance

    n = 120
    m = make_manifest({"job": {"samples": n}, "identity": {"count": n}})
    mel = np.array([sample_appearance(m, i)["melanin"] for i in range(n)])
    counts = [int(np.sum((mel >= lo) & (mel < hi if hi < 0.45 else mel <= hi))) for lo, hi in FITZPATRICK_MELANIN]
    assert sum(counts) == n
    assert min(counts) >= 8, counts  # ~20 each; a uniform melanin draw gave types I-II ~3 % of 120
    pinned = make_manifest({"job": {"samples": 4}, "identity": {"count": 4},
                            "appearance": {"ranges": {"melanin": [0.3, 0.3]}}})
    assert {sample_appearance(pinned, i)["melanin"] for i in range(4)} == {0.3}


def _dlib_or_skip():
    from datagen.bench.realface import available

    why = available()
    if why:
        if os.environ.get("CI"):  # setup.sh installs the bench extra: its absence is a failure
            pytest.fail(why)
        pytest.skip(why)


def test_identities_are_told_apart_and_recognised_by_a_real_face_model(face_model_path):
    """Bench-sized: 3 identities x 2 views (head yaw +-20 degrees) of the quickstart's look at
    128x128 (hair off, 4 spp), seed fixed: each view's nearest neighbour is its own identity, every
    same-identity pair is below the recogniser's 0.6 and every different pair further apart."""
    _dlib_or_skip()
    from datagen.bench.identity import bench_manifest, render_views, separability
    from datagen.bench.realface import embed
    from datagen.manifest import load_manifest

    r_ = dataclasses.replace
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = r_(q, face_model=r_(q.face_model, path=str(face_model_path)), hair=r_(q.hair, enabled=False),
           appearance=r_(q.appearance, texture_resolution=256), render=r_(q.render, spp=4))
    m = bench_manifest(q, identities=3, views=2, yaw=20.0, resolution=128, seed=5)
    views = render_views(m)
    emb = np.stack([embed(v["image"], v["landmarks_xy"])[0] for v in views])
    r = separability(emb, np.array([v["identity"] for v in views]))
    assert r["rank1"] == 1.0, r
    assert r["same_below"] == 1.0, r["same"]
    assert r["same"]["max"] < r["diff"]["min"], (r["same"], r["diff"])
