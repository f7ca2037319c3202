"""Eyes: the textured iris's pupil sits on the gaze axis, pupils follow the light, bad [eyes]
input names its field, and the extra eye samples lower the iris noise (real renders)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import ndimage


@pytest.fixture(scope="module")
def atlas(face_model):
    from datagen.eyes import eye_atlas

    return eye_atlas(face_model.topology, face_model.neutral, 128)


@pytest.mark.parametrize("family", ["blue", "dark_brown", "hazel"])
def test_painted_pupil_is_centred_on_the_gaze_axis_and_has_the_sampled_size(face_model, atlas, family):
    from datagen.eyes import PUPIL_RGB, eye_axes, make_eye_look
    from datagen.sampling import IRIS_PALETTE

    look = make_eye_look(np.random.default_rng(3), family, IRIS_PALETTE[family], atlas)
    counts = []
    for d_mm in (3.5, 7.0):
        for side, mat in (("left", "M_IrisLeft"), ("right", "M_IrisRight")):
            tex, tx = look.texture(side, d_mm), atlas[side]
            _, _, axis = eye_axes(face_model.neutral, face_model.topology, mat)
            front = tx.axial > 0.8  # the front surface (the cornea side)
            dark = front & np.all(np.abs(tex - np.asarray(PUPIL_RGB)) < 1e-3, axis=-1)
            inside = front & (tx.rho < 0.05 * d_mm - 0.01)
            outside = front & (tx.rho > 0.05 * d_mm + 0.01)
            assert dark[inside].all() and not dark[outside].any()
            # the pupil's mean direction is the axis the gaze ground truth uses
            mean = tx.direction[dark].mean(axis=0)
            assert np.degrees(np.arccos(mean @ axis / np.linalg.norm(mean))) < 1.0
            counts.append(int(dark.sum()))
    assert counts[2] > 3 * counts[0]  # the painted ring round the 2.7 mm aperture grows with the pupil


def test_iris_textures_are_seeded_and_differ_between_identities(atlas):
    from datagen.eyes import make_eye_look
    from datagen.sampling import IRIS_PALETTE

    a = make_eye_look(np.random.default_rng(1), "green", IRIS_PALETTE["green"], atlas).texture("left", 4.0)
    b = make_eye_look(np.random.default_rng(1), "green", IRIS_PALETTE["green"], atlas).texture("left", 4.0)
    c = make_eye_look(np.random.default_rng(2), "green", IRIS_PALETTE["green"], atlas).texture("left", 4.0)
    assert np.array_equal(a, b) and np.abs(a - c).max() > 0.05


def test_pupil_narrows_in_bright_light_and_stays_in_range():
    from datagen.eyes import pupil_diameter_mm

    def env(scale):
        return [{"type": "environment", "source": "studio", "radiance_scale": scale, "tint_rgb": [1, 1, 1]}]

    at = np.zeros(3)
    d = [pupil_diameter_mm(env(s), at, np.random.default_rng(0), 100.0, 0.0, 1.0, 9.0) for s in (1e-5, 0.1, 10, 1000)]
    assert all(a > b for a, b in zip(d, d[1:])), d
    assert 6.5 < d[0] < 8.0 and 1.9 < d[-1] < 3.0  # Moon & Spencer's dark and bright ends
    assert pupil_diameter_mm(env(1e-6), at, np.random.default_rng(0), 100.0, 0.0, 2.0, 5.0) == 5.0


def test_plan_sample_draws_the_pupil_only_with_textured_eyes(make_manifest):
    from datagen.sampling import plan_sample

    off = plan_sample(make_manifest({"eyes": {"textured": False}}), 0)
    on = make_manifest({})
    s = plan_sample(on, 0)
    assert off.pupil_mm is None and "pupil_diameter_mm" not in off.record()["iris"]
    assert 3.0 <= s.pupil_mm <= 8.0 and s.record()["iris"]["pupil_diameter_mm"] == s.pupil_mm
    assert plan_sample(on, 0).pupil_mm == s.pupil_mm


def test_iris_colour_follows_the_skin_tone_and_the_allowed_families(make_manifest):
    """Brown irises for almost every dark-skinned identity, light ones mostly in light skin; an
    identity's iris is seeded; a restricted `eyes.families` is honoured even where its weights
    are 0 for that tone."""
    from datagen.sampling import sample_appearance, sample_iris, skin_tone_group

    m = make_manifest({})
    counts = {"light": [], "intermediate": [], "dark": []}
    for i in range(300):
        counts[skin_tone_group(sample_appearance(m, i)["melanin"])].append(sample_iris(m, i))
    assert all(len(v) > 50 for v in counts.values()), {k: len(v) for k, v in counts.items()}
    brown = {g: np.mean([f in ("brown", "dark_brown") for f in v]) for g, v in counts.items()}
    light = {g: np.mean([f in ("blue", "grey", "green") for f in v]) for g, v in counts.items()}
    assert brown["dark"] > 0.85 and light["dark"] < 0.05, (brown, light)
    assert light["light"] > 0.3 and light["light"] > 3 * light["intermediate"], light
    assert sample_iris(m, 7) == sample_iris(m, 7)
    only_blue = make_manifest({"eyes": {"families": ["blue"]}})
    assert {sample_iris(only_blue, i) for i in range(40)} == {"blue"}


@pytest.mark.parametrize("field,value", [("families", ["violet"]), ("families", []), ("pupil_jitter", 1.5),
                                         ("pupil_diameter_mm", [0.5, 8.0]), ("extra_spp", -1)])
def test_bad_eye_settings_name_their_field(make_manifest, field, value):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=rf"eyes\.{field}"):
        make_manifest({"eyes": {field: value}})


def _eye_render(face_model, make_manifest, tmp_path, extra_spp, seeds, expression="neutral", textured=False,
                parts=("face", "head_neck", "eye_socket", "eye_left", "eye_right"), size=96, fov=6.0):
    from datagen.core import EXPRESSION_NAMES, EXPRESSION_PRESETS
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    # The mean head (no identity shape): the eye's own geometry, not how one drawn face shades it.
    m = make_manifest({"identity": {"spread": 0.0, "leading_spread": 0.0},
                       "camera": {"resolution": [size, size], "fov_deg": [fov, fov], "distance_cm": [70.0, 70.0],
                                  "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0]},
                       "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
                       "render": {"spp": 4, "sampler": "independent", "subsurface": False, "denoise": False,
                                  "passes": ["beauty", "segmentation"],
                                  "parts": list(parts)},
                       "eyes": {"extra_spp": extra_spp, "textured": textured}})
    w = Worker(m, tmp_path / f"ds{extra_spp}")
    w.model = face_model
    ex = np.zeros(len(EXPRESSION_NAMES), np.float32)
    for n, v in EXPRESSION_PRESETS[expression].items():
        ex[EXPRESSION_NAMES.index(n)] = v
    out = []
    for seed in seeds:
        s = plan_sample(m, 0)
        s = dataclasses.replace(s, expression=ex, seeds={**s.seeds, "render": seed, "eyes": seed + 1})
        out.append(w.render(s, complete=False))
    return out


def test_extra_eye_samples_lower_the_iris_noise_and_scale_with_the_visible_eye(face_model, make_manifest, tmp_path):
    from datagen.facemodel import PART_ID

    base = _eye_render(face_model, make_manifest, tmp_path, 0, (11, 12))
    more = _eye_render(face_model, make_manifest, tmp_path, 60, (11, 12))
    eye = np.isin(base[0].passes["segmentation"], (PART_ID["eye_left"], PART_ID["eye_right"]))
    assert eye.sum() > 50

    def noise(pair):  # two seeds: their difference is noise only
        return float(np.sqrt(np.mean((pair[0].passes["beauty"] - pair[1].passes["beauty"])[eye] ** 2)))

    assert noise(more) < 0.5 * noise(base)  # 64 vs 4 samples: ~1/4 the noise, allow half
    skin = ~eye & (base[0].passes["segmentation"] > 0)  # pixels without an eye are untouched
    assert np.array_equal(more[0].passes["beauty"][skin], base[0].passes["beauty"][skin])
    assert more[0].timings["eye_pixels"] == int(eye.sum())
    # no eye in view, no extra pass
    none = _eye_render(face_model, make_manifest, tmp_path, 60, (11,), parts=("face", "head_neck", "eye_socket"))[0]
    assert none.timings["eye_pixels"] == 0 and "eyes" not in none.timings


def test_rendered_pupil_lies_on_the_gaze_ground_truth(face_model, make_manifest, tmp_path):
    """The darkest blob of each rendered eye (the pupil, seen through the cornea) is where the
    gaze record's line from the eyeball's centre meets the front of the eye."""
    from datagen.facemodel import PART_ID

    rs = _eye_render(face_model, make_manifest, tmp_path, 60, (5,), textured=True, size=192, fov=10.0)[0]
    from datagen.stages.writer import WriterStage  # its gaze is what datasets record

    gaze = WriterStage.gaze(type("W", (), {"model": face_model})(), rs.points_world, rs.spec)
    lum = rs.passes["beauty"] @ np.array([0.2126, 0.7152, 0.0722])
    seg = rs.passes["segmentation"]
    for side, part in (("left", "eye_left"), ("right", "eye_right")):
        g = gaze[side]
        tip = np.asarray(g["centre_world_cm"]) + 1.0 * np.asarray(g["direction_world"])
        (u, v), = rs.spec.camera.project(tip[None])[0]
        eye = seg == PART_ID[part]
        dark, _ = ndimage.label(eye & (lum < np.quantile(lum[eye], 0.04)))
        ys, xs = np.nonzero(dark == np.argmax(np.bincount(dark.ravel())[1:]) + 1)  # the largest blob
        assert np.hypot(xs.mean() + 0.5 - u, ys.mean() + 0.5 - v) < 1.5, (side, xs.mean(), ys.mean(), u, v)
