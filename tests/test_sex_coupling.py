"""identity.sex_coupling (datagen.sex_coupling): hair, brows and makeup lean with the identity's
proportions' structure axis, from the same draws; off, every draw is the independent one."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.groom.facial import draw_facial_params
from datagen.groom.groom import draw_params
from datagen.manifest import parse_manifest
from datagen.sampling import STAGE_HAIR, STAGE_SEX_COUPLING, sample_look, sample_makeup, sample_proportions, stage_rng

REPO = Path(__file__).resolve().parent.parent
N = 800  # identity keys


def _manifest(coupling: float):
    return parse_manifest({"job": {"samples": N, "seed": 5}, "identity": {"count": N, "sex_coupling": coupling,
                                                                         "look": {"enabled": True}},
                           "hair": {"enabled": True, "facial": {"enabled": True}},
                           "makeup": {"lipstick": 0.4, "blush": 0.3, "eyeliner": 0.3}})


def _draws(coupling: float) -> list[dict]:
    """Per identity: its axis, facial style, scalp groom params, log brow thickness, makeup."""
    m = _manifest(coupling)
    out = []
    for i in range(N):
        s = sample_proportions(m, i)["sex_axis"]
        ref = float(stage_rng(m.job.seed, STAGE_SEX_COUPLING, i).uniform())
        out.append({"sex": s, "facial": draw_facial_params(m.hair, m.job.seed, i, s, coupling),
                    "groom": draw_params(m.hair, stage_rng(m.job.seed, STAGE_HAIR, i), s, coupling, ref),
                    "brow": math.log(sample_look(m, i)["brow_thickness"]), "makeup": sample_makeup(m, i)})
    return out


@pytest.fixture(scope="module")
def off():
    return _draws(0.0)


@pytest.fixture(scope="module")
def on():
    return _draws(1.0)


def _share(rows, pred, masculine: bool) -> float:
    half = [r for r in rows if (r["sex"] > 0) == masculine]
    return sum(map(pred, half)) / len(half)


def _beard(r):
    return r["facial"]["facial_style"] in ("beard", "moustache")


def _long(r):
    return r["groom"]["style"] == "long"


def _lipstick(r):
    return "lipstick" in r["makeup"]


def test_coupled_beards_short_hair_and_thick_brows_sit_on_the_masculine_half(on):
    assert _share(on, _beard, True) > _share(on, _beard, False) + 0.3
    assert _share(on, _long, False) > _share(on, _long, True) + 0.25
    assert _share(on, _lipstick, False) > _share(on, _lipstick, True) + 0.2
    masc = np.mean([r["groom"]["length_cm"] for r in on if r["sex"] > 0])
    fem = np.mean([r["groom"]["length_cm"] for r in on if r["sex"] <= 0])
    assert fem > masc + 8.0
    assert np.mean([r["brow"] for r in on if r["sex"] > 0]) > np.mean([r["brow"] for r in on if r["sex"] <= 0]) + 0.1


def test_coupling_forbids_nothing(on):
    for masculine in (True, False):
        half = [r for r in on if (r["sex"] > 0) == masculine]
        assert {r["facial"]["facial_style"] for r in half} == {"none", "stubble", "moustache", "beard"}
        assert {r["groom"]["style"] for r in half} == {"buzz", "short", "medium", "long"}


def test_without_coupling_the_halves_draw_alike(off):
    # Binomial: |difference| < 4 standard errors of two halves of ~N/2 identities.
    for pred in (_beard, _long, _lipstick):
        a, b = _share(off, pred, True), _share(off, pred, False)
        p = 0.5 * (a + b)
        assert abs(a - b) < 4.0 * math.sqrt(p * (1 - p) * 4.0 / N), pred.__name__


def test_without_coupling_the_axis_is_never_read(off):
    m = _manifest(0.0)
    for i, r in enumerate(off[:200]):
        assert r["facial"] == draw_facial_params(m.hair, m.job.seed, i)
        assert r["groom"] == draw_params(m.hair, stage_rng(m.job.seed, STAGE_HAIR, i))


def test_coupling_changes_the_mapping_only_and_is_deterministic(off, on):
    again = _draws(1.0)
    assert json.dumps(again, sort_keys=True) == json.dumps(on, sort_keys=True)
    moved = 0
    for a, b in zip(off, on):
        moved += a["facial"]["facial_style"] != b["facial"]["facial_style"]
        # Every other draw of the same streams is where it was: colour, hairline, parting, ...
        for key in ("colour", "eumelanin", "pheomelanin", "texture", "hairline_offset_cm", "parting_x_cm", "clumping",
                    "strands_full"):
            assert a["groom"][key] == b["groom"][key], key
        for key in ("beard_length_cm", "brow_lift", "lash_length_scale"):
            assert a["facial"][key] == b["facial"][key], key
        for layer in a["makeup"].keys() & b["makeup"].keys():  # worn either way: the same shade and opacity
            assert a["makeup"][layer] == b["makeup"][layer]
    assert moved > N // 10


def test_cli_sex_coupling_out_of_bounds_exits_2_naming_the_field(tmp_path, face_model_path):
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"job": {"samples": 1}, "identity": {"count": 1, "sex_coupling": 1.5},
                             "face_model": {"path": str(face_model_path)}}))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "datagen.cli", "run", str(m), "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "identity.sex_coupling" in r.stderr and "1.5" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


def test_the_geometry_stage_hands_the_proportions_axis_to_the_hair(face_model):
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage

    m = _manifest(1.0)
    # Identities whose coupled facial style differs from the independent one: the stage's is the coupled.
    stage = GeometryStage(m, face_model)
    checked = 0
    for i in range(60):
        spec = plan_sample(m, i)
        s = spec.proportions["sex_axis"]
        assert stage.sex_coupling(spec) == (s, 1.0)
        coupled = draw_facial_params(m.hair, m.job.seed, spec.identity_index, s, 1.0)["facial_style"]
        if coupled != draw_facial_params(m.hair, m.job.seed, spec.identity_index)["facial_style"]:
            assert stage.facial_params(spec)["facial_style"] == coupled
            checked += 1
    assert checked >= 3
    import dataclasses

    plain = dataclasses.replace(m, identity=dataclasses.replace(m.identity, proportions=dataclasses.replace(
        m.identity.proportions, enabled=False)))
    assert GeometryStage(plain, face_model).sex_coupling(plan_sample(plain, 0)) == (None, 0.0)
