"""Makeup: layers worn with their probability, in named shades, painted over the skin albedo;
bad probabilities and unknown shades exit naming the field."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.parametrize("field,value", [("lipstick", 1.5), ("blush", -0.1), ("eyeliner", "often"),
                                         ("lipstick_shades", ["mauve"]), ("eyeliner_shades", [3]),
                                         ("eyeshadow", 1.2), ("foundation", -0.1), ("eyeshadow_shades", ["teal"]),
                                         ("foundation_shades", ["olive"])])
def test_bad_makeup_settings_name_their_field(make_manifest, field, value):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=rf"makeup\.{field}"):
        make_manifest({"makeup": {field: value}})


def test_makeup_is_worn_with_its_probability_and_allowed_shades(make_manifest):
    from datagen.sampling import plan_sample

    assert plan_sample(make_manifest({}), 0).makeup is None and "makeup" not in plan_sample(make_manifest({}), 0).record()
    m = make_manifest({"job": {"samples": 200}, "identity": {"count": 200},
                       "makeup": {"lipstick": 0.3, "blush": 1.0, "lipstick_shades": ["red", "nude"]}})
    drawn = [plan_sample(m, i).makeup for i in range(200)]
    worn = np.mean(["lipstick" in d for d in drawn])
    assert 0.2 < worn < 0.4 and all("blush" in d and "eyeliner" not in d for d in drawn)
    assert {d["lipstick"]["shade"] for d in drawn if "lipstick" in d} == {"red", "nude"}
    assert plan_sample(m, 7).makeup == drawn[7]  # seeded


def test_lipstick_and_eyeliner_paint_only_their_regions(face_model, make_manifest):
    from datagen.makeup import LIPSTICK_SHADES, eyeliner_mask
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage

    plain = make_manifest({"appearance": {"texture_resolution": 128}})
    made = make_manifest({"appearance": {"texture_resolution": 128}, "makeup": {
        "lipstick": 1.0, "eyeliner": 1.0, "lipstick_shades": ["red"], "eyeliner_shades": ["black"]}})
    a = GeometryStage(plain, face_model).identity(plan_sample(plain, 0)).maps
    g = GeometryStage(made, face_model)
    b = g.identity(plan_sample(made, 0)).maps
    lips = a.regions["lips"] > 0.9
    red = np.asarray(LIPSTICK_SHADES["red"])
    assert np.linalg.norm(b.albedo[lips] - red, axis=1).mean() < 0.6 * np.linalg.norm(a.albedo[lips] - red, axis=1).mean()
    liner = eyeliner_mask(g._atlas.with_vertices(face_model.identity_mesh(plan_sample(made, 0).identity))) > 0.5
    assert liner.sum() > 5 and b.albedo[liner].mean() < 0.6 * a.albedo[liner].mean()
    untouched = (a.regions["lips"] == 0) & (a.regions["cheeks"] == 0) & ~liner
    untouched &= np.abs(b.albedo - a.albedo).max(axis=-1) > 0  # what changed outside the layers
    assert untouched.sum() < 0.001 * untouched.size


def test_new_layers_leave_the_old_layers_draws_alone(make_manifest):
    # eyeshadow and foundation are drawn after lipstick, blush and eyeliner: turning them on moves
    # none of an identity's existing layers
    from datagen.sampling import plan_sample

    base = {"job": {"samples": 50}, "identity": {"count": 50}}
    old = make_manifest({**base, "makeup": {"lipstick": 0.5, "blush": 0.5, "eyeliner": 0.5}})
    new = make_manifest({**base, "makeup": {"lipstick": 0.5, "blush": 0.5, "eyeliner": 0.5, "eyeshadow": 0.5, "foundation": 0.5}})
    for i in range(50):
        a, b = plan_sample(old, i).makeup, plan_sample(new, i).makeup
        assert {k: v for k, v in b.items() if k in ("lipstick", "blush", "eyeliner")} == a
    worn = [plan_sample(new, i).makeup for i in range(50)]
    assert 10 < sum("eyeshadow" in d for d in worn) < 40 and 10 < sum("foundation" in d for d in worn) < 40


def test_eyeshadow_on_the_lids_and_foundation_evens_the_face(face_model, make_manifest):
    from datagen.colour import REC709_LUMA
    from datagen.makeup import EYESHADOW_SHADES, eyeshadow_mask, foundation_mask
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage

    plain = make_manifest({"appearance": {"texture_resolution": 256}})
    a = GeometryStage(plain, face_model).identity(plan_sample(plain, 0))
    shadow = make_manifest({"appearance": {"texture_resolution": 256},
                            "makeup": {"eyeshadow": 1.0, "eyeshadow_shades": ["plum"]}})
    g = GeometryStage(shadow, face_model)
    b = g.identity(plan_sample(shadow, 0))
    atlas = g._atlas.with_vertices(b.mesh)
    lid = eyeshadow_mask(atlas) > 0.5
    assert lid.sum() > 20
    # on the lids: above the upper lid contour, below the brows
    p, L = atlas.position[lid], atlas.landmarks
    assert (p[:, 1] > L[[36, 37, 38, 39, 42, 43, 44, 45], 1].min() - 0.05).all() and (p[:, 1] < L[17:27, 1].max()).all()
    plum = np.asarray(EYESHADOW_SHADES["plum"])
    assert np.linalg.norm(b.maps.albedo[lid] - plum, axis=1).mean() < 0.8 * np.linalg.norm(a.maps.albedo[lid] - plum, axis=1).mean()
    changed = np.abs(b.maps.albedo - a.maps.albedo).max(-1) > 0
    assert not (changed & (eyeshadow_mask(atlas) == 0)).any()  # nothing outside the lids
    # foundation: the face's albedo evens out (mottling, spots, flush, dark circles), its colour stays
    base = make_manifest({"appearance": {"texture_resolution": 256, "ranges": {"mottling": [0.9, 0.9]}}})
    worn = make_manifest({"appearance": {"texture_resolution": 256, "ranges": {"mottling": [0.9, 0.9]}},
                          "makeup": {"foundation": 1.0, "foundation_shades": ["matched"]}})
    c = GeometryStage(base, face_model).identity(plan_sample(base, 0)).maps
    d = GeometryStage(worn, face_model).identity(plan_sample(worn, 0)).maps
    face = foundation_mask(c, atlas) > 0.5
    lc, ld = c.albedo[face].astype(np.float64) @ REC709_LUMA, d.albedo[face].astype(np.float64) @ REC709_LUMA
    assert ld.std() / ld.mean() < 0.75 * lc.std() / lc.mean()
    assert abs(np.median(ld) / np.median(lc) - 1) < 0.03
    lips = c.regions["lips"] >= 0.5
    assert lips.sum() > 100 and np.array_equal(c.albedo[lips], d.albedo[lips])
