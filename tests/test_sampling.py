"""The sample plan: SampleSpec i is a pure function of (seed, i); identities are contiguous
blocks; every draw respects the manifest; cameras look at the face; property tests over the
manifest space."""

from __future__ import annotations

import json
import math
import random
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datagen.manifest import parse_manifest
from datagen.sampling import (EXPRESSION_NAMES, EXPRESSION_PRESETS, FACE_CENTRE_CM, identity_of,
                              plan_sample)


def _m(**sections):
    base = {"job": {"seed": 5, "samples": 12, "shard_size": 4}, "identity": {"count": 3},
            "camera": {"resolution": [96, 64], "principal_point_jitter_px": 3.0}}
    for k, v in sections.items():
        base[k] = {**base.get(k, {}), **v}
    return base


def _rec(m, i) -> str:
    return json.dumps(plan_sample(m, i).record(), sort_keys=True)


def test_record_depends_only_on_seed_and_index():
    m = parse_manifest(_m())
    forward = {i: _rec(m, i) for i in range(m.job.samples)}
    order = list(range(m.job.samples))
    random.Random(3).shuffle(order)
    shuffled = {i: _rec(m, i) for i in order}
    assert shuffled == forward
    # ... and on nothing else in the job: more samples, other shard sizes leave early samples alone
    m2 = parse_manifest(_m(job={"samples": 12, "shard_size": 1}))
    assert _rec(m2, 7) == forward[7]
    assert len(set(forward.values())) == m.job.samples


def test_record_identical_in_a_fresh_process():
    data = _m()
    m = parse_manifest(data)
    idx = [11, 0, 6]
    code = ("import json, sys; from datagen.manifest import parse_manifest; from datagen.sampling import plan_sample; "
            "m = parse_manifest(json.loads(sys.argv[1])); "
            "print(json.dumps([json.dumps(plan_sample(m, i).record(), sort_keys=True) for i in json.loads(sys.argv[2])]))")
    r = subprocess.run([sys.executable, "-c", code, json.dumps(data), json.dumps(idx)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == [_rec(m, i) for i in idx]


def test_different_seeds_differ():
    a = plan_sample(parse_manifest(_m(job={"seed": 1})), 0)
    b = plan_sample(parse_manifest(_m(job={"seed": 2})), 0)
    assert not np.array_equal(a.identity, b.identity)
    assert a.camera.fx != b.camera.fx
    assert a.head_euler_deg != b.head_euler_deg
    assert a.seeds["render"] != b.seeds["render"]


@pytest.mark.parametrize("samples, count", [(12, 3), (5, 4), (9, 4), (10, 3), (7, 7), (1, 1), (100, 7)])
def test_identities_are_contiguous_blocks_covering_every_identity(samples, count):
    m = parse_manifest({"job": {"samples": samples}, "identity": {"count": count}})
    ids = [identity_of(m, i) for i in range(samples)]
    assert ids == sorted(ids)  # contiguous blocks in index order
    assert set(ids) == set(range(count))  # every identity appears
    sizes = np.bincount(ids)
    assert sizes.max() - sizes.min() <= 1


def test_identity_and_appearance_shared_within_a_block_only():
    m = parse_manifest(_m())
    specs = [plan_sample(m, i) for i in range(m.job.samples)]
    for a, b in zip(specs, specs[1:]):
        same = a.identity_index == b.identity_index
        assert np.array_equal(a.identity, b.identity) == same
        assert (a.appearance == b.appearance) == same
    assert [s.identity_index for s in specs] == [0] * 4 + [1] * 4 + [2] * 4
    assert specs[0].identity.shape == (100,) and specs[0].identity.dtype == np.float32


def test_identity_modes_and_spread():
    m = parse_manifest(_m(identity={"count": 3, "modes": 10, "spread": 0.0, "leading_spread": 0.0}))
    assert not plan_sample(m, 0).identity.any()
    m = parse_manifest(_m(identity={"count": 3, "modes": 10, "spread": 2.0}))
    a = plan_sample(m, 0).identity
    assert a[:10].all() and not a[10:].any()


def test_expression_weights_respect_configured_ranges():
    ranges = {"jawOpen": [0.2, 0.3], "mouthSmile_L": [0.5, 0.6], "eyeBlink_R": [0.9, 0.9]}
    m = parse_manifest(_m(expression={"ranges": ranges, "sparsity": 0.0, "preset_probability": 0.0}))
    for i in range(m.job.samples):
        s = plan_sample(m, i)
        assert s.expression_preset == "random"
        assert s.expression.shape == (len(EXPRESSION_NAMES),) and s.expression.dtype == np.float32
        got = {EXPRESSION_NAMES[k]: float(w) for k, w in enumerate(s.expression) if w != 0}
        assert set(got) == set(ranges)
        for name, w in got.items():
            lo, hi = ranges[name]
            assert lo - 1e-6 <= w <= hi + 1e-6
        assert s.record()["expression"] == pytest.approx(got)


def test_expression_presets_and_sparsity():
    m = parse_manifest(_m(job={"samples": 40}, expression={"preset_probability": 1.0, "presets": ["smile", "blink"],
                                                         "preset_strength": [1.0, 1.0]}))
    for i in range(40):
        s = plan_sample(m, i)
        assert s.expression_preset in ("smile", "blink")
        want = EXPRESSION_PRESETS[s.expression_preset]
        got = {EXPRESSION_NAMES[k]: float(w) for k, w in enumerate(s.expression) if w != 0}
        assert got == pytest.approx(want)
    m = parse_manifest(_m(job={"samples": 40}, expression={"preset_probability": 0.0, "sparsity": 1.0}))
    assert all(not plan_sample(m, i).expression.any() for i in range(40))


def test_random_expressions_are_faces_that_can_be_made():
    """datagen.expression_rules on every random draw: conjugate gaze, no antagonist pair both on,
    mouthClose <= jawOpen, sideways shapes capped, the mouth budget; coherent = false keeps the
    independent draws, and shapes bounded in expression.ranges keep their drawn weight."""
    from datagen.expression_rules import ANTAGONISTS, CAPS, MOUTH, MOUTH_BUDGET

    ix = {n: i for i, n in enumerate(EXPRESSION_NAMES)}
    free = parse_manifest(_m(job={"samples": 200}, expression={"preset_probability": 0.0, "sparsity": 0.3}))
    raw = parse_manifest(_m(job={"samples": 200}, expression={"preset_probability": 0.0, "sparsity": 0.3,
                                                            "coherent": False}))
    broken = 0
    for i in range(200):
        w = plan_sample(free, i).expression
        v = plan_sample(raw, i).expression
        broken += bool(v[ix["mouthClose"]] > v[ix["jawOpen"]] or (v[ix["eyeLookIn_L"]] > 0 and v[ix["eyeLookIn_R"]] > 0))
        assert w[ix["eyeLookOut_L"]] == w[ix["eyeLookIn_R"]] and w[ix["eyeLookIn_L"]] == w[ix["eyeLookOut_R"]]
        assert w[ix["eyeLookUp_L"]] == w[ix["eyeLookUp_R"]] and w[ix["eyeLookDown_L"]] == w[ix["eyeLookDown_R"]]
        assert min(w[ix["eyeLookIn_L"]], w[ix["eyeLookOut_L"]]) == 0 and min(w[ix["eyeLookUp_L"]], w[ix["eyeLookDown_L"]]) == 0
        assert all(min(w[ix[a]], w[ix[b]]) == 0 for a, b in ANTAGONISTS)
        assert w[ix["mouthClose"]] <= w[ix["jawOpen"]]
        assert all(w[ix[n]] <= c for n, c in CAPS.items())
        assert sum(w[ix[n]] for n in MOUTH) <= MOUTH_BUDGET + 1e-5
        assert w.min() >= 0 and w.max() <= free.expression.max_weight + 1e-6
    assert broken > 50  # the independent draws do make such faces: the rules have work to do
    bounded = parse_manifest(_m(expression={"preset_probability": 0.0, "sparsity": 0.0,
                                            "ranges": {"mouthClose": [0.6, 0.7], "jawOpen": [0.0, 0.1]}}))
    for i in range(bounded.job.samples):
        assert 0.6 <= plan_sample(bounded, i).expression[ix["mouthClose"]] <= 0.7


def test_camera_looks_at_the_face():
    m = parse_manifest(_m(camera={"resolution": [96, 64], "principal_point_jitter_px": 3.0,
                                  "distance_cm": [50.0, 60.0]}))
    for i in range(m.job.samples):
        s = plan_sample(m, i)
        c = s.camera
        centre = s.head_rotation @ FACE_CENTRE_CM + s.head_translation
        xy, z = c.project(centre[None])
        np.testing.assert_allclose(xy[0], [c.cx, c.cy], atol=1e-6)
        assert 50.0 - 1e-6 <= z[0] <= 60.0 + 1e-6
        assert abs(c.cx - 48) <= 3 and abs(c.cy - 32) <= 3
        # the rest of the face lies in front of the camera and near the centre of the frame
        assert np.linalg.norm(c.world_from_camera[:3, 3] - centre) == pytest.approx(z[0])


def _finite(x) -> bool:
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return all(_finite(v) for v in x)
    if isinstance(x, float):
        return math.isfinite(x)
    return True


def _range(lo_min, hi_max):
    return st.tuples(st.floats(lo_min, hi_max), st.floats(lo_min, hi_max)).map(lambda t: [min(t), max(t)])


@st.composite
def manifests(draw):
    samples = draw(st.integers(1, 60))
    data = {
        "job": {"seed": draw(st.integers(0, 2**63 - 1)), "samples": samples},
        "identity": {"count": draw(st.integers(1, samples)), "modes": draw(st.integers(0, 100)),
                     "spread": draw(st.floats(0.0, 3.0))},
        "expression": {"sparsity": draw(st.floats(0, 1)), "max_weight": draw(st.floats(0, 1)),
                       "preset_probability": draw(st.floats(0, 1)), "preset_strength": draw(_range(0, 1))},
        "head_pose": {"yaw_deg": draw(_range(-90, 90)), "pitch_deg": draw(_range(-60, 60)),
                      "roll_deg": draw(_range(-45, 45)), "translation_cm": draw(_range(-5, 5))},
        "camera": {"resolution": [draw(st.integers(16, 512)), draw(st.integers(16, 512))],
                   "fov_deg": draw(_range(1.0, 150.0)), "distance_cm": draw(_range(1.0, 10000.0)),
                   "yaw_deg": draw(_range(-180, 180)), "pitch_deg": draw(_range(-89, 89)),
                   "roll_deg": draw(_range(-180, 180)), "principal_point_jitter_px": draw(st.floats(0, 50))},
        "lights": {"point": {"count": sorted([draw(st.integers(0, 8)), draw(st.integers(0, 8))])},
                   "area": {"count": sorted([draw(st.integers(0, 3)), draw(st.integers(0, 3))])}},
    }
    if draw(st.booleans()):
        data["camera"]["focal_length_mm"] = draw(_range(1.0, 2000.0))
    if draw(st.booleans()):
        data["camera"]["framing"] = draw(st.floats(0.05, 1.0))
    if draw(st.booleans()):
        names = draw(st.lists(st.sampled_from(EXPRESSION_NAMES), min_size=1, max_size=6, unique=True))
        data["expression"]["ranges"] = {n: draw(_range(0, 1)) for n in names}
    return data


def _orthonormal(R):
    R = np.asarray(R, np.float64)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=manifests(), pick=st.integers(0, 10**9))
def test_sampler_properties(data, pick):
    m = parse_manifest(data)
    n = m.job.samples
    for i in sorted({0, n - 1, pick % n}):
        s = plan_sample(m, i)
        rec = s.record()
        assert _finite(rec)
        assert json.loads(json.dumps(rec)) == rec
        assert 0 <= s.identity_index < m.identity.count
        assert s.identity_index == identity_of(m, i)
        assert np.all(np.isfinite(s.identity)) and not s.identity[m.identity.modes:].any()
        assert np.all((s.expression >= 0) & (s.expression <= 1))
        if s.expression_preset == "random" and m.expression.ranges:
            for name, (lo, hi) in m.expression.ranges.items():
                w = s.expression[EXPRESSION_NAMES.index(name)]
                assert w == 0 or lo - 1e-6 <= w <= hi + 1e-6
        hp = m.head_pose
        for v, (lo, hi) in zip(s.head_euler_deg, (hp.yaw_deg, hp.pitch_deg, hp.roll_deg)):
            assert lo - 1e-9 <= v <= hi + 1e-9
        assert np.all((s.head_translation >= hp.translation_cm[0]) & (s.head_translation <= hp.translation_cm[1]))
        _orthonormal(s.head_rotation)
        c = s.camera
        _orthonormal(c.world_from_camera[:3, :3])
        np.testing.assert_array_equal(c.world_from_camera[3], [0, 0, 0, 1])
        assert (c.width, c.height) == tuple(m.camera.resolution)
        assert c.fx > 0 and c.fx == c.fy
        w = m.camera.resolution[0]
        if m.camera.focal_length_mm:
            f_mm = c.fx * 36.0 / w
            assert m.camera.focal_length_mm[0] * (1 - 1e-9) <= f_mm <= m.camera.focal_length_mm[1] * (1 + 1e-9)
        else:
            fov = math.degrees(2 * math.atan(w / 2 / c.fx))
            assert m.camera.fov_deg[0] - 1e-6 <= fov <= m.camera.fov_deg[1] + 1e-6
        assert abs(c.cx - w / 2) <= m.camera.principal_point_jitter_px + 1e-9
        centre = s.head_rotation @ FACE_CENTRE_CM + s.head_translation
        dist = np.linalg.norm(c.world_from_camera[:3, 3] - centre)
        assert dist >= m.camera.distance_cm[0] * (1 - 1e-9)
        if m.camera.framing == 0:
            assert dist <= m.camera.distance_cm[1] * (1 + 1e-9)
        xy, z = c.project(centre[None])
        np.testing.assert_allclose(xy[0], [c.cx, c.cy], atol=1e-6 * max(1.0, c.fx))
        assert z[0] > 0
        lights = s.lights
        assert lights[0]["type"] == "environment"
        n_point = sum(l["type"] == "point" for l in lights)
        n_area = sum(l["type"] == "area" for l in lights)
        assert m.lights.point.count[0] <= n_point <= m.lights.point.count[1]
        assert m.lights.area.count[0] <= n_area <= m.lights.area.count[1]
        for l in lights:
            if l["type"] == "area":
                _orthonormal(np.asarray(l["to_world"])[:3, :3])


def test_expression_names_match_the_model_file(face_model_path):
    with np.load(face_model_path) as data:
        names = [str(s) for s in data["expression_names"]]
    assert list(EXPRESSION_NAMES) == names
    assert len(EXPRESSION_NAMES) == 57


@pytest.mark.parametrize("count, splits", [(10, {"train": 0.8, "val": 0.1, "test": 0.1}),
                                           (7, {"train": 0.5, "test": 0.5}), (3, {"a": 0.34, "b": 0.33, "c": 0.33})])
def test_splits_are_identity_disjoint_and_follow_the_fractions(count, splits):
    m = parse_manifest(_m(job={"samples": count * 3}, identity={"count": count, "splits": splits}))
    recs = [plan_sample(m, i) for i in range(m.job.samples)]
    by_identity = {}
    for s in recs:
        by_identity.setdefault(s.identity_index, set()).add(s.split)
    assert all(len(v) == 1 for v in by_identity.values())  # no identity in two splits
    assert set().union(*by_identity.values()) == set(splits)  # every split is used
    counts = {k: sum(1 for v in by_identity.values() if k in v) for k in splits}
    for k, frac in splits.items():
        assert abs(counts[k] - frac * count) <= 1


def test_split_fractions_must_sum_to_one():
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match="identity.splits"):
        parse_manifest(_m(identity={"count": 3, "splits": {"train": 0.5, "test": 0.4}}))


def test_area_lights_never_stand_between_camera_and_face():
    from datagen.sampling import FACE_CENTRE_CM, rectangle_blocks_view

    m = parse_manifest(_m(job={"samples": 200}, lights={"area": {"count": [1, 2], "size_cm": [60.0, 100.0],
                                                                  "azimuth_deg": [-60.0, 60.0],
                                                                  "distance_cm": [40.0, 90.0]}}))
    for i in range(m.job.samples):
        s = plan_sample(m, i)
        eye = s.camera.world_from_camera[:3, 3]
        target = s.head_rotation @ FACE_CENTRE_CM + s.head_translation
        for light in s.lights:
            if light["type"] == "area":
                assert not rectangle_blocks_view(np.array(light["to_world"]), light["width"], light["height"],
                                                 eye, target)
