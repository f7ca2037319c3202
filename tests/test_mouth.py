"""Mouth: teeth, gums and tongue get their own per-identity colours (datagen/mouth.py), seen in
the albedo ground truth of a real render with the jaw open."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest


@pytest.fixture(scope="module")
def geo(face_model):
    from datagen.mouth import mouth_geometry

    return mouth_geometry(face_model.topology, face_model.neutral)


def test_teeth_are_32_pieces_with_heights_from_the_biting_edge(face_model, geo):
    t = np.nonzero(geo.tooth >= 0)[0]
    assert len(np.unique(geo.tooth[t])) == 32
    y = face_model.neutral[:, 1]
    for k in np.unique(geo.tooth[t]):
        v = t[geo.tooth[t] == k]
        h = geo.height[v]
        assert h.min() == 0.0 and h.max() == 1.0
        edge, root = y[v[h < 0.05]].mean(), y[v[h > 0.95]].mean()
        # the biting edge faces the other jaw: upper teeth point down, lower teeth up
        assert (edge < root) if y[v].mean() > -3.15 else (edge > root)


def test_gums_hug_the_teeth_and_the_tongue_does_not(face_model, geo):
    g = np.isfinite(geo.gum)
    assert (geo.gum[g] > 0.99).mean() > 0.1 and (geo.gum[g] < 0.01).mean() > 0.3


def test_enamel_edge_is_greyer_and_bluer_than_the_neck_and_shades_differ(geo):
    from datagen.mouth import make_mouth_look

    a = make_mouth_look(np.random.default_rng(1), 0.05, geo)
    b = make_mouth_look(np.random.default_rng(2), 0.05, geo)
    dark = make_mouth_look(np.random.default_rng(1), 0.45, geo)
    t = np.nonzero(geo.tooth >= 0)[0]
    edge, neck = t[geo.height[t] < 0.05], t[geo.height[t] > 0.95]
    ratio = lambda v: a.vertex_rgb[v, 2] / a.vertex_rgb[v, 0]  # noqa: E731 (teeth vertices only: others are 0)
    assert ratio(edge).mean() > ratio(neck).mean() + 0.05
    assert np.abs(np.asarray(a.teeth_rgb) - np.asarray(b.teeth_rgb)).max() > 1e-3
    assert sum(dark.gums_rgb) < sum(a.gums_rgb)  # gingival pigmentation follows the skin


def test_albedo_shows_each_identitys_teeth_and_gums(face_model, make_manifest, tmp_path):
    from datagen.core import EXPRESSION_NAMES
    from datagen.facemodel import PART_ID
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 2}, "identity": {"count": 2},
                       "camera": {"resolution": [128, 128], "fov_deg": [8.0, 8.0], "distance_cm": [70.0, 70.0],
                                  "yaw_deg": [0.0, 0.0], "pitch_deg": [-5.0, -5.0]},
                       "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
                       "render": {"passes": ["albedo", "segmentation"], "denoise": False,
                                  "parts": ["face", "head_neck", "mouth_socket", "teeth", "gums_tongue"]}})
    w = Worker(m, tmp_path / "ds")
    ex = np.zeros(len(EXPRESSION_NAMES), np.float32)
    ex[EXPRESSION_NAMES.index("jawOpen")] = 0.8
    means = []
    for i in (0, 1):
        s = dataclasses.replace(plan_sample(m, i), expression=ex)
        rs = w.render(s, complete=False)
        seg, alb = rs.passes["segmentation"], rs.passes["albedo"]
        look = w.geometry.identity(s).mouth
        teeth, gums = seg == PART_ID["teeth"], seg == PART_ID["gums_tongue"]
        assert teeth.sum() > 20 and gums.sum() > 20
        lo, hi = np.minimum(look.gums_rgb, look.tongue_rgb), np.maximum(look.gums_rgb, look.tongue_rgb)
        assert np.all((alb[gums] >= lo - 1e-3) & (alb[gums] <= hi + 1e-3))  # a gum-tongue blend
        means.append(alb[teeth].mean(axis=0))
    assert np.abs(means[0] - means[1]).max() > 0.005  # each identity its own shade
