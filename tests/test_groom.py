"""The procedural groom (datagen.groom) and the [hair] manifest section, on the real face model."""

from __future__ import annotations

import pytest

from datagen.errors import ManifestError
from datagen.sampling import sample_identity

# Small enough for 64x64 renders on a shared machine, dense enough that hair covers pixels.
HAIR = {"enabled": True, "strands": [1500, 2500], "guides": 64, "points_per_strand": 10, "radius_cm": [0.02, 0.03]}


def _groom(make_manifest, face_model, identity, hair=None, seed=7):
    from datagen.groom.groom import make_groom

    m = make_manifest({"job": {"seed": seed, "samples": 8}, "identity": {"count": 8}, "hair": {**HAIR, **(hair or {})}})
    mesh = face_model.identity_mesh(sample_identity(m, identity))
    return m, mesh, make_groom(m.hair, m.job.seed, identity, mesh, face_model.topology, face_model.neutral)


# ------------------------------------------------------------------------------------ groom
def test_groom_is_a_pure_function_of_seed_and_identity(make_manifest, face_model):
    _, _, a = _groom(make_manifest, face_model, 3)
    _, _, b = _groom(make_manifest, face_model, 3)
    assert a.n_strands > 0 and a.to_bytes() == b.to_bytes() and a.params == b.params
    _, _, c = _groom(make_manifest, face_model, 3, seed=8)
    assert c.to_bytes() != a.to_bytes()


def test_grooms_vary_across_identities(make_manifest, face_model):
    grooms = [_groom(make_manifest, face_model, i)[2] for i in range(8)]
    assert len({g.to_bytes() for g in grooms}) == 8
    for key in ("style", "texture", "colour"):
        assert len({g.params[key] for g in grooms}) >= 2, key
    assert len({round(g.params["length_cm"], 3) for g in grooms}) == 8
    assert len({g.eumelanin for g in grooms}) == 8


@pytest.mark.parametrize("style,texture", [("long", "curly"), ("medium", "wavy"), ("short", "straight"),
                                           ("buzz", "curly")])
def test_no_control_point_inside_the_head(make_manifest, face_model, style, texture):
    """Every control point's signed distance along the normal of the nearest head sample point
    (skin vertices and triangle centroids of the identity's mesh) is >= 0; long hair reaches
    below the ears, so it must have been pushed around the head."""
    from datagen.groom.groom import head_clearance

    for ident in (0, 1):
        _, mesh, g = _groom(make_manifest, face_model, ident, {"styles": [style], "textures": [texture]})
        c = head_clearance(g.points, mesh, face_model.topology)
        assert c.min() >= 0.0, (style, texture, ident, c.min())
        if style == "long":
            assert g.points[:, -1, 1].min() < 0.0  # tips hang below the ears (model y < 0)


def test_baldness_patterns_thin_the_scalp(make_manifest, face_model):
    counts = {}
    for pattern in ("none", "receding", "crown_thinning", "bald"):
        _, _, g = _groom(make_manifest, face_model, 2, {"pattern_probabilities": {pattern: 1.0},
                                                      "strands": [2000, 2000]})
        assert g.params["pattern"] == pattern
        counts[pattern] = g.n_strands
    assert counts["bald"] < counts["crown_thinning"] < counts["none"]
    assert counts["receding"] < counts["none"]
    # A bald head keeps only its fringe: no root above the fringe top on the generic mesh.
    _, _, g = _groom(make_manifest, face_model, 2, {"pattern_probabilities": {"bald": 1.0}})
    assert g.points[:, 0, 1].max() < g.params["fringe_top_cm"] + 1.0 + 1.5  # ramp + identity shape


def test_colour_families_set_melanin(make_manifest, face_model):
    from datagen.groom import families

    for colour in ("black", "blond", "red", "white"):
        _, _, g = _groom(make_manifest, face_model, 1, {"colour_probabilities": {colour: 1.0}})
        lo, hi = families.COLOURS[colour]["eumelanin"]
        assert g.params["colour"] == colour and lo <= g.eumelanin <= hi


# ------------------------------------------------------------------------------------ manifest
@pytest.mark.parametrize("hair,field,allowed", [
    ({"styles": ["afro"]}, "hair.styles[0]", "one of ['buzz', 'short', 'medium', 'long']"),
    ({"textures": []}, "hair.textures", "at least one of"),
    ({"strands": [10, 5]}, "hair.strands", "lo <= hi"),
    ({"strands": [1, 10**6]}, "hair.strands[1]", "[1, 200000]"),
    ({"colour_probabilities": {"black": 0.5}}, "hair.colour_probabilities", "sum to 1"),
    ({"pattern_probabilities": {"mohawk": 1.0}}, "hair.pattern_probabilities.mohawk", "one of ['none'"),
    ({"styles": ["long"], "length_cm": [0.5, 3.0]}, "hair.styles[0]", "meet hair.length_cm"),
    ({"enabled": "yes"}, "hair.enabled", "true or false"),
])
def test_hair_manifest_errors_name_field_value_allowed(make_manifest, hair, field, allowed):
    with pytest.raises(ManifestError) as e:
        make_manifest({"hair": hair})
    assert e.value.path == field and allowed in str(e.value)


def test_hair_is_off_by_default_and_adds_no_contributor(tiny_manifest, face_model):
    from datagen.render.contributors import build_contributors

    assert tiny_manifest.hair.enabled is False
    assert "hair" not in [c.name for c in build_contributors(tiny_manifest, face_model.topology)]
