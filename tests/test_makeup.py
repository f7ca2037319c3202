"""Makeup: layers worn with their probability, in named shades, painted over the skin albedo;
bad probabilities and unknown shades exit naming the field."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.parametrize("field,value", [("lipstick", 1.5), ("blush", -0.1), ("eyeliner", "often"),
                                         ("lipstick_shades", ["mauve"]), ("eyeliner_shades", [3])])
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
