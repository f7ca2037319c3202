"""Sequence jobs (sequence.frames > 1) and inpainting variants (projection.variants > 1).

Sampling tests are pure functions of the manifest; the pipeline tests run real Mitsuba renders
and the tiny generator the tests ship (random weights: plumbing and consistency rules, not image
quality)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.manifest import parse_manifest
from datagen.sampling import plan_sample

TINY_G = Path(__file__).parent / "data" / "sg2_tiny_weights.safetensors"


def _seq(frames=6, vary=("expression",), keyframes=2, samples=12, count=2, **over):
    d = {"job": {"seed": 11, "samples": samples, "shard_size": frames * 2},
         "identity": {"count": count},
         "sequence": {"frames": frames, "vary": list(vary), "keyframes": keyframes}}
    d.update(over)
    return parse_manifest(d)


def test_a_sequence_is_one_identity_with_fixed_parameters_except_what_varies():
    m = _seq(vary=["expression"])
    specs = [plan_sample(m, i) for i in range(6)]
    assert {s.identity_index for s in specs} == {0}
    assert {s.sequence["index"] for s in specs} == {0} and [s.sequence["frame"] for s in specs] == list(range(6))
    for s in specs[1:]:  # camera, lights and head pose are keyframe 0's draw for every frame
        assert np.array_equal(s.camera.world_from_camera, specs[0].camera.world_from_camera)
        assert s.lights == specs[0].lights and s.head_euler_deg == specs[0].head_euler_deg
    ex = np.stack([s.expression for s in specs])
    assert not np.allclose(ex[0], ex[-1])  # the expression moves ...
    assert np.all(ex >= 0) and np.all(ex <= 1)  # ... and stays a valid blendshape weight
    # ... monotonically from keyframe 0 to keyframe 1 (two keyframes: one eased segment)
    d = np.diff(ex, axis=0)
    assert np.all(d * np.sign(ex[-1] - ex[0]) >= -1e-7)
    assert plan_sample(m, 6).identity_index == 1 and plan_sample(m, 6).sequence["index"] == 1


def test_sequence_frames_hit_their_keyframes_and_move_smoothly():
    m = _seq(frames=9, vary=["head_pose", "camera", "lights"], keyframes=3, samples=18, count=1)
    specs = [plan_sample(m, i) for i in range(9)]
    assert [s.sequence["keyframe"] for s in specs] == [0, 0, 0, 0, 1, 1, 1, 1, 1]
    assert specs[0].sequence["weight"] == 0.0 and specs[4].sequence["weight"] == 0.0
    assert specs[-1].sequence["weight"] == 1.0
    yaw = np.array([s.head_euler_deg[0] for s in specs])
    cam = np.array([s.camera.world_from_camera[:3, 3] for s in specs])
    rot = np.array([s.lights[0]["rotation_deg"] for s in specs])
    # No frame-to-frame step is larger than the whole keyframe-to-keyframe change.
    assert np.abs(np.diff(yaw)).max() <= np.abs(yaw[4] - yaw[0]) + np.abs(yaw[8] - yaw[4]) + 1e-9
    assert len({tuple(np.round(c, 6)) for c in cam}) == 9  # the camera moves every frame
    step = np.abs((np.diff(rot) + 180) % 360 - 180)  # environment turns along the shorter arc
    assert step.max() < 180
    assert len({len(s.lights) for s in specs}) == 1  # one rig shape along the sequence
    # Deterministic: the same frame planned twice (or in another process) is the same.
    again = plan_sample(m, 5)
    assert np.array_equal(again.expression, specs[5].expression) and again.lights == specs[5].lights


def test_single_frame_jobs_are_unchanged_by_the_sequence_code():
    a = parse_manifest({"job": {"seed": 3, "samples": 4}})
    b = parse_manifest({"job": {"seed": 3, "samples": 4}, "sequence": {"frames": 1, "vary": ["camera"]}})
    for i in range(4):
        sa, sb = plan_sample(a, i), plan_sample(b, i)
        assert sa.record() == sb.record() and "sequence" not in sa.record()


@pytest.mark.parametrize("over, field", [
    ({"job": {"samples": 10, "shard_size": 12}}, "job.samples"),
    ({"job": {"samples": 12, "shard_size": 4}}, "job.shard_size"),
    ({"identity": {"count": 3}}, "identity.count"),
    ({"sequence": {"frames": 6, "vary": []}}, "sequence.vary"),
    ({"sequence": {"frames": 6, "vary": ["hair"]}}, "sequence.vary[0]"),
    ({"sequence": {"frames": 6, "keyframes": 1}}, "sequence.keyframes"),
    ({"projection": {"lambda_temp": -1.0}}, "projection.lambda_temp"),
    ({"projection": {"variants": 0}}, "projection.variants"),
])
def test_bad_sequence_settings_name_the_field(over, field):
    d = {"job": {"samples": 12, "shard_size": 12}, "identity": {"count": 2}, "sequence": {"frames": 6}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v}
    with pytest.raises(ManifestError) as e:
        parse_manifest(d)
    assert e.value.path == field


def _neural(make_manifest, seq=None, **proj):
    over = {"job": {"samples": 4, "shard_size": 4}, "identity": {"count": 1}, "camera": {"resolution": [64, 64]},
            "projection": {"enabled": True, "generator": str(TINY_G), "iterations": 2, "basis_size": 8,
                           "max_skin_fit": 1.0, "max_seam": 1.0, **proj}}
    if seq:
        over["sequence"] = seq
    return make_manifest(over)


def _records(root):
    out = []
    for p in sorted((root / "shards").glob("*/index.json")):
        out += json.loads(p.read_text())["samples"]
    return out


def test_sequence_frames_are_projected_jointly_and_variants_get_their_own_layers(make_manifest, tmp_path):
    from datagen.executors.local import run_job
    from datagen.io.dataset import Dataset
    from datagen.validate import validate_dataset

    m = _neural(make_manifest, seq={"frames": 4, "vary": ["expression"]}, variants=2, identity_consistent=False,
                lambda_temp=1e-3)
    summary = run_job(m, tmp_path)
    assert summary.samples_ok == 4
    recs = _records(tmp_path)
    group = recs[0]["neural"]["group"]
    assert group["samples"] == [0, 1, 2, 3] and group["ordered"] and not group["camera_motion"]
    assert group["iterations_run"]["windows"] == [2, 2]  # two windows of two frames
    assert group["noise"] == "const"
    assert group["lambdas"] == {"rend": 1.0, "seg": 0.01, "mean": 1e-4, "temp": 1e-3, "inpt": 0.1, "bg": 0.1}
    seeds = [[v["basis_seed"] for v in r["neural"]["variants"]] for r in recs]
    assert all(s == seeds[0] for s in seeds) and len(set(seeds[0])) == 2  # per sequence, per variant
    ds = Dataset(tmp_path, layers=["composite", "composite_v1", "neural_alpha", "skin_mask", "beauty"])
    s = ds[0]
    assert s["composite"].shape == s["composite_v1"].shape == (64, 64, 3)
    inpainted = s["neural_alpha"] < 0.01
    assert inpainted.sum() > 50
    # Variants differ where the generator paints and agree where the render is kept.
    assert np.abs(s["composite"] - s["composite_v1"])[inpainted].mean() > 1e-3
    keep = s["neural_alpha"] >= 1.0  # fully kept pixels: the render alone
    assert keep.sum() > 20
    assert np.array_equal(s["composite"][keep], s["composite_v1"][keep])
    assert validate_dataset(tmp_path).ok
    # validate's neural check catches a variant that lost its layer or repainted kept skin.
    from datagen.io.exr import read_exr
    from datagen.validate import SampleReport, _check_neural

    rec = recs[0]
    layers, _ = read_exr(next((tmp_path / "shards").glob("*")) / rec["files"]["exr"]["path"])
    sr = SampleReport(0, 0)
    _check_neural(sr, layers, rec)
    assert sr.ok and sr.checks["seam_ratio"] <= 2.0  # kept pixels are compared bit for bit
    bad = dict(layers)
    bad["composite_v1"] = layers["composite_v1"].copy()
    y, x = np.argwhere(keep & np.all(layers["beauty"] * rec["neural"]["exposure"] < 0.9, axis=-1))[0]
    bad["composite_v1"][y, x] += 0.5
    sr = SampleReport(0, 0)
    _check_neural(sr, bad, rec)
    assert any("alpha = 1" in e for e in sr.errors)
    del bad["composite_v1"]
    sr = SampleReport(0, 0)
    _check_neural(sr, bad, rec)
    assert any("lacks composite_v1" in e for e in sr.errors)


def test_camera_motion_turns_noise_off_and_independent_mode_solves_frames_alone(make_manifest, tmp_path):
    from datagen.executors.local import run_job

    m = _neural(make_manifest, seq={"frames": 2, "vary": ["camera"]}, identity_consistent=False)
    run_job(m, tmp_path / "joint")
    g = _records(tmp_path / "joint")[0]["neural"]["group"]
    assert g["camera_motion"] and g["noise"] == "none" and "camera motion" in g["anchor"]
    m = _neural(make_manifest, seq={"frames": 2, "vary": ["camera"], "joint": False}, identity_consistent=False)
    run_job(m, tmp_path / "alone")
    recs = _records(tmp_path / "alone")
    assert [r["neural"]["group"]["samples"] for r in recs] == [[0], [1], [2], [3]]


def test_identity_consistent_samples_share_the_basis_and_the_solve(make_manifest, tmp_path):
    from datagen.executors.local import run_job

    m = _neural(make_manifest, identity_consistent=True)
    run_job(m, tmp_path)
    recs = _records(tmp_path)
    assert {r["neural"]["basis_seed"] for r in recs} == {recs[0]["neural"]["basis_seed"]}
    assert recs[0]["neural"]["group"]["samples"] == [0, 1, 2, 3]
    assert recs[0]["neural"]["group"]["camera_motion"]  # different views of one identity


def test_sequence_bytes_do_not_depend_on_worker_count(make_manifest, tmp_path):
    from datagen.executors.local import run_job

    m = make_manifest({"job": {"samples": 4, "shard_size": 2}, "identity": {"count": 1},
                       "camera": {"resolution": [48, 48]}, "sequence": {"frames": 2, "vary": ["lights", "head_pose"]},
                       "projection": {"enabled": True, "generator": str(TINY_G), "iterations": 2, "basis_size": 4,
                                      "max_skin_fit": 1.0, "max_seam": 1.0}})
    run_job(m, tmp_path / "w1", workers=1)
    run_job(m, tmp_path / "w2", workers=2)
    for a in sorted((tmp_path / "w1" / "shards").rglob("*")):
        if a.is_file() and a.name != "timings.json":
            b = tmp_path / "w2" / a.relative_to(tmp_path / "w1")
            assert a.read_bytes() == b.read_bytes(), a.name
