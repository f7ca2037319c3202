"""Expression wrinkles (datagen/wrinkles.py): crease templates per identity, blended into the
normal map by the blendshape weights; nothing changes (bytes) when no driver is active; a real
render of raised brows shows horizontal furrows on the forehead; bad settings exit 2."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
BROWS_UP = {"browInnerUp_L": 0.9, "browInnerUp_R": 0.9, "browOuterUp_L": 0.8, "browOuterUp_R": 0.8}


def _weights(d: dict) -> np.ndarray:
    from datagen.core import EXPRESSION_NAMES

    e = np.zeros(len(EXPRESSION_NAMES), np.float32)
    for k, v in d.items():
        e[EXPRESSION_NAMES.index(k)] = v
    return e


@pytest.mark.parametrize("field,value", [("strength", [0.5, 3.0]), ("strength", [0.9, 0.2]), ("age_depth", 1.5),
                                         ("enabled", "yes"), ("resting", -0.2), ("resting", 1.5)])
def test_bad_wrinkle_settings_name_their_field(make_manifest, field, value):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=rf"appearance\.wrinkles\.{field}"):
        make_manifest({"appearance": {"wrinkles": {field: value}}})


def test_cli_exits_2_naming_the_wrinkle_field(tmp_path):
    mf = tmp_path / "m.toml"
    mf.write_text("[appearance.wrinkles]\nenabled = true\nstrength = [0.2, 5.0]\n")
    r = subprocess.run([sys.executable, "-m", "datagen", "run", str(mf), "--out", str(tmp_path / "out"), "--no-progress"],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 2, r.stderr[-2000:]
    assert "appearance.wrinkles.strength" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]


@pytest.fixture(scope="module")
def templates(face_model):
    from datagen.manifest import parse_manifest
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage

    m = parse_manifest({"appearance": {"texture_resolution": 256, "wrinkles": {"enabled": True}}})
    g = GeometryStage(m, face_model)
    spec = plan_sample(m, 0)
    ident = g.identity(spec)
    return ident, g._atlas.with_vertices(ident.mesh)


def test_drivers_select_their_creases_and_idle_samples_cost_nothing(templates):
    from datagen.wrinkles import WRINKLE_KINDS

    w = templates[0].wrinkles
    for idle in ({}, {"jawOpen": 0.8, "eyeBlink_L": 1.0, "mouthPucker": 0.6}):
        a = w.activations(_weights(idle))
        assert not a.any() and w.normal_map(a) is None
    a = dict(zip(WRINKLE_KINDS, w.activations(_weights(BROWS_UP))))
    assert a["forehead_l"] > 0.7 and a["forehead_r"] > 0.7
    assert all(v == 0 for k, v in a.items() if not k.startswith("forehead"))
    a = dict(zip(WRINKLE_KINDS, w.activations(_weights({"mouthSmile_L": 0.9, "eyeSquint_L": 0.5}))))
    assert a["nasolabial_l"] > 0.5 and a["crows_feet_l"] > 0.3 and a["nasolabial_r"] == a["crows_feet_r"] == 0


def test_older_faces_keep_their_lines_at_rest(face_model):
    # With appearance.wrinkles.resting an aged identity's creases stay when the face is idle (the
    # static lines of age); a young one, or resting = 0, keeps today's idle face to the byte.
    from datagen.manifest import parse_manifest
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage
    from datagen.wrinkles import RESTING_ONSET, WRINKLE_KINDS, resting_activations

    young, old = resting_activations(RESTING_ONSET - 0.05, 1.0), resting_activations(0.9, 1.0)
    assert not young.any() and not resting_activations(0.9, 0.0).any()
    rest = dict(zip(WRINKLE_KINDS, old))
    assert min(rest[k] for k in ("forehead_l", "crows_feet_r", "nasolabial_l", "glabella")) > 0.3
    assert rest["bunny_l"] == rest["bunny_r"] == 0.0
    assert np.all(resting_activations(0.95, 1.0) >= old) and np.allclose(resting_activations(0.9, 0.5), 0.5 * old)

    m = parse_manifest({"job": {"samples": 40}, "identity": {"count": 40},
                        "appearance": {"texture_resolution": 256, "wrinkles": {"enabled": True, "resting": 1.0}}})
    g = GeometryStage(m, face_model)
    spec = next(s for s in map(lambda i: plan_sample(m, i), range(40)) if s.proportions["age"] > 0.7)
    w = g.identity(spec).wrinkles
    idle = w.activations(_weights({}))
    assert np.array_equal(idle, resting_activations(spec.proportions["age"], 1.0)) and idle.max() > 0.3
    nm = w.normal_map(idle)
    assert nm is not None and (nm != w.base_normal).any(-1).sum() > 200
    # a driven crease still deepens past its resting floor, and a floor is never lowered
    smile = w.activations(_weights({"mouthSmile_L": 1.0, "cheekSquint_L": 1.0}))
    k = WRINKLE_KINDS.index("nasolabial_l")
    assert smile[k] > idle[k] and np.all(smile >= idle)


def test_only_the_active_creases_texels_change_and_on_the_forehead(templates):
    from datagen.wrinkles import WRINKLE_KINDS

    (ident, atlas), maps = templates, templates[0].maps
    w = ident.wrinkles
    nm = w.normal_map(w.activations(_weights(BROWS_UP)))
    changed = (nm != maps.normal).any(-1)
    assert changed.sum() > 200
    r0, r1, c0, c1 = w.window
    outside = changed.copy()
    outside[r0:r1, c0:c1] &= ~w.reach[[WRINKLE_KINDS.index("forehead_l"), WRINKLE_KINDS.index("forehead_r")]].any(0)
    assert not outside.any()  # every other texel keeps the identity's bytes
    p, L = atlas.position[changed], atlas.landmarks  # on the identity's neutral head, cm
    assert (p[:, 1] > L[17:27, 1].min()).all() and (np.abs(p[:, 0]) < 0.45 * (L[16, 0] - L[0, 0])).all()
    assert np.mean(maps.regions["forehead"][changed] > 0.5) > 0.35  # appearance's forehead is narrower
    # the furrows run across the forehead: the normals tilt up/down (Y), not sideways (X)
    d = nm[changed] - maps.normal[changed]
    assert np.abs(d[:, 1]).mean() > 2.0 * np.abs(d[:, 0]).mean()


def _forehead_energy(img, lm) -> tuple[float, float]:
    """(vertical, horizontal) derivative energy of a band-passed luminance in a box over the brows."""
    from scipy import ndimage

    y = img @ np.array([0.2126, 0.7152, 0.0722])
    band = ndimage.gaussian_filter(y, 0.7) - ndimage.gaussian_filter(y, 2.5)
    S = img.shape[0]
    brow_y = lm[17:27, 1].min()
    x0, x1 = int(lm[19, 0]), int(lm[24, 0])
    y0, y1 = int(brow_y - 0.14 * S), int(brow_y - 0.04 * S)
    assert y0 >= 0 and x1 - x0 > 8, (y0, x0, x1)  # the forehead is in the frame
    box = band[y0:y1, x0:x1]
    return float((np.diff(box, axis=0) ** 2).mean()), float((np.diff(box, axis=1) ** 2).mean())


def test_raised_brows_render_forehead_furrows_and_neutral_is_byte_identical(make_manifest, tmp_path):
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    def manifest(on):
        return make_manifest({
            "job": {"samples": 1}, "identity": {"count": 1},
            "camera": {"resolution": [128, 128], "fov_deg": [16.0, 16.0], "distance_cm": [75.0, 75.0],
                       "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "principal_point_jitter_px": 0.0},
            "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [10.0, 10.0], "roll_deg": [0.0, 0.0]},
            # a key light from above the face, as a ceiling light: creases shade under a directional light
            "lights": {"environment": {"intensity": [0.3, 0.3]}, "area": {"count": [0, 0]},
                       "point": {"count": [1, 1], "intensity": [2500.0, 2500.0], "distance_cm": [80.0, 80.0],
                                 "elevation_deg": [50.0, 50.0], "azimuth_deg": [10.0, 10.0]}},
            "appearance": {"texture_resolution": 256, "wrinkles": {"enabled": on}},
            "render": {"spp": 16, "denoise": True, "passes": ["beauty"],
                       "parts": ["face", "head_neck", "eye_socket", "eye_left", "eye_right"]}})

    out = {}
    for on in (False, True):
        m = manifest(on)
        w = Worker(m, tmp_path / f"ds{on}")
        spec = plan_sample(m, 0)
        for name, ex in (("raised", BROWS_UP), ("neutral", {}), ("raised_again", BROWS_UP)):
            rs = w.render(dataclasses.replace(spec, expression=_weights(ex)), complete=False)
            out[name, on] = (rs.passes["beauty"], rs.landmarks_2d, rs)
    if os.environ.get("WRINKLES_DEBUG_PNG"):
        from datagen.display import write_png

        tiles = [np.clip(out[k][0] / out[k][0].max(), 0, 1) ** (1 / 2.2) for k in out]
        write_png(os.environ["WRINKLES_DEBUG_PNG"], np.round(np.concatenate(tiles, 1) * 255).astype(np.uint8))
    # no driver active: the very bytes of the feature switched off (also after a wrinkled sample)
    assert out["neutral", True][0].tobytes() == out["neutral", False][0].tobytes()
    assert "wrinkles" not in out["neutral", False][2].timings and "wrinkles" not in out["raised", False][2].extra_records
    assert out["neutral", True][2].extra_records["wrinkles"]["activations"] == {}
    assert out["raised_again", True][0].tobytes() == out["raised", True][0].tobytes()  # restored and re-applied
    rec = out["raised", True][2].extra_records["wrinkles"]
    assert rec["activations"]["forehead_l"] > 0.7 and "wrinkles" in out["raised", True][2].timings
    lm = out["raised", True][1]
    v_on, h_on = _forehead_energy(out["raised", True][0], lm)
    v_off, h_off = _forehead_energy(out["raised", False][0], lm)
    v_neu, _ = _forehead_energy(out["neutral", True][0], out["neutral", True][1])
    assert v_on > 1.5 * v_off and v_on > 1.5 * v_neu, (v_on, v_off, v_neu)
    assert v_on / v_off > h_on / h_off  # horizontal lines: mostly vertical-derivative energy
