"""Capture modes (handheld phone, multi-camera rig) and the procedural facial performance.

Pure functions of the manifest: no renderer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.core import EXPRESSION_NAMES
from datagen.errors import ManifestError
from datagen.manifest import parse_manifest
from datagen.performance import blink_at, expression_at, gaze_at, make_performance
from datagen.sampling import FACE_CENTRE_CM, STAGE_CAPTURE, STAGE_PERFORMANCE, plan_sample

IDX = {n: i for i, n in enumerate(EXPRESSION_NAMES)}


def _m(frames=24, **sq):
    return parse_manifest({"job": {"seed": 7, "samples": frames * 2, "shard_size": frames}, "identity": {"count": 2},
                           "sequence": {"frames": frames, **sq}})


def _orbit_yaw(spec) -> float:
    target = spec.head_rotation @ FACE_CENTRE_CM + spec.head_translation  # the head barely moves
    d = spec.camera.world_from_camera[:3, 3] - target
    return math.degrees(math.atan2(d[0], d[2]))


def test_stage_numbers_are_the_assigned_ones():
    assert (STAGE_PERFORMANCE, STAGE_CAPTURE) == (28, 29)


def test_keyframe_sequences_keep_their_records():
    m = _m(vary=["expression"])
    assert m.sequence.capture == "keyframes" and not m.sequence.performance
    rec = plan_sample(m, 3).record()["sequence"]
    assert set(rec) == {"index", "frame", "frames", "t", "keyframe", "weight", "vary", "joint"}


def test_handheld_camera_sweeps_around_a_still_head_smoothly():
    m = _m(frames=30, capture="handheld", vary=["expression"], smoothness=[1.0, 1.0], arc_deg=[60.0, 60.0],
           fps=[30.0, 30.0])
    specs = [plan_sample(m, i) for i in range(30)]
    assert len({s.head_euler_deg for s in specs}) == 1  # no performance: the head is keyframe 0's
    yaw = np.array([_orbit_yaw(s) for s in specs])
    assert abs(abs(yaw[-1] - yaw[0]) - 60.0) < 3.0  # the arc (pitch drift bends it a little)
    step = np.diff(yaw)
    assert np.all(step * np.sign(step.sum()) > -1e-9)  # one way round, eased ...
    assert abs(step[0]) < abs(step[len(step) // 2]) and abs(step[-1]) < abs(step[len(step) // 2])
    assert [s.sequence["time_s"] for s in specs[:3]] == [0.0, 1 / 30, 2 / 30]
    # Hand shake: a shaky hand's path has larger second differences than a steady one's.
    shaky = _m(frames=30, capture="handheld", vary=["expression"], smoothness=[0.0, 0.0], arc_deg=[60.0, 60.0],
               fps=[30.0, 30.0])
    def jerk(mm):
        p = np.array([plan_sample(mm, i).camera.world_from_camera[:3, 3] for i in range(30)])
        return np.abs(np.diff(p, 2, axis=0)).mean()
    assert jerk(shaky) > 3 * jerk(m)


def test_frame_rate_and_smoothness_are_drawn_per_sequence_inside_their_ranges():
    m = _m(capture="handheld", fps=[20.0, 60.0], smoothness=[0.2, 0.9])
    a, b = plan_sample(m, 0).sequence, plan_sample(m, 24).sequence
    for s in (a, b):
        assert 20.0 <= s["fps"] <= 60.0 and 0.2 <= s["smoothness"] <= 0.9
        assert math.isclose(s["duration_s"], 24 / s["fps"])
    assert a["fps"] != b["fps"]
    assert plan_sample(m, 5).sequence["fps"] == a["fps"]  # one draw for the whole sequence


def test_a_rig_films_each_instant_from_fixed_cameras():
    V = 4
    m = _m(frames=12, capture="rig", rig_cameras=V, performance=True, arc_deg=[90.0, 90.0])
    specs = [plan_sample(m, i) for i in range(12)]
    assert [s.sequence["camera_index"] for s in specs] == [0, 1, 2, 3] * 3
    assert [s.sequence["instant"] for s in specs] == [0] * 4 + [1] * 4 + [2] * 4
    for k in range(3):
        group = specs[k * V:(k + 1) * V]
        assert all(np.array_equal(g.expression, group[0].expression) for g in group)
        assert len({g.head_euler_deg for g in group}) == 1 and len({g.sequence["time_s"] for g in group}) == 1
        # The cameras do not move between instants.
        for c in range(V):
            assert np.allclose(specs[k * V + c].camera.world_from_camera, specs[c].camera.world_from_camera)
    yaws = [_orbit_yaw(s) for s in specs[:V]]
    assert abs((yaws[-1] - yaws[0]) - 90.0) < 1.0
    with pytest.raises(ManifestError, match="sequence.frames"):
        _m(frames=10, capture="rig", rig_cameras=4)
    with pytest.raises(ManifestError, match="sequence.capture"):
        _m(capture="drone")


def test_performance_drives_the_expression_and_a_slight_head_sway():
    m = _m(frames=48, performance=True, fps=[24.0, 24.0], talk_fraction=1.0)
    specs = [plan_sample(m, i) for i in range(48)]
    ex = np.stack([s.expression for s in specs])
    assert np.all(ex >= 0) and np.all(ex <= 1)
    assert ex[:, IDX["jawOpen"]].std() > 0.02  # the mouth moves (talking all the time)
    yaw = np.array([s.head_euler_deg[0] for s in specs])
    assert 0 < np.ptp(yaw) < 3.0  # roughly still
    assert specs[0].expression_preset == "performance" and specs[0].sequence["performance"]["syllables"] > 0
    again = plan_sample(m, 17)
    assert np.array_equal(again.expression, specs[17].expression)


def test_blinks_and_saccades_have_human_timing():
    p = make_performance(np.random.default_rng(3), 600.0, talk_fraction=0.0)
    rate = len(p.blinks) / 10.0
    assert 10 <= rate <= 25  # blinks a minute
    assert all(0.2 <= d <= 0.4 for _, d, _ in p.blinks)
    start, dur, peak = p.blinks[1]
    closing = [blink_at(p, start + f * dur) for f in np.linspace(0, 1, 31)]
    assert np.argmax(closing) < 15 and max(closing) == pytest.approx(peak, abs=0.02)  # closes faster than it opens
    fix = np.array([f[0] for f in p.fixations])
    durations = np.diff(fix) - np.array([f[3] for f in p.fixations[:-1]])  # minus the saccade into each
    assert 0.25 < np.median(durations) < 0.5 and durations.min() >= 0.1 - 1e-9
    sac = np.array([f[3] for f in p.fixations[1:]])
    assert sac.max() < 0.2  # saccades are fast
    assert not p.syllables  # talk_fraction 0: no speech
    # The gaze turns the eyes: looking left drives eyeLookOut_L and eyeLookIn_R.
    t = next(f[0] + f[3] + 0.01 for f in p.fixations[1:] if f[1] > 8)
    y, _ = gaze_at(p, t)
    w = expression_at(p, t)
    assert y > 8 and w[IDX["eyeLookOut_L"]] > 0.2 and w[IDX["eyeLookIn_R"]] > 0.2 and w[IDX["eyeLookIn_L"]] == 0
