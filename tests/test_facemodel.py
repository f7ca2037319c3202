"""The ICT face model: triangulation keeps every polygon and the UV seams, parts cover the
documented polygon ranges, evaluation is the linear model, posing is R p + t, and a missing
model explains how to get one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from datagen.errors import AssetError
from datagen.facemodel import PART_ID, PART_POLYGONS, FaceModel, pose_points, triangulate
from datagen.sampling import euler_yxz_deg


@pytest.fixture(scope="module")
def raw(face_model_path):
    with np.load(face_model_path) as d:
        return {k: d[k] for k in ("face_vertex_counts", "face_vertex_indices", "face_uv_indices", "neutral", "uvs")}


def test_triangulate_small_mesh_by_hand():
    # a quad, a triangle and a pentagon; UV indices differ from positions (a seam)
    counts = np.array([4, 3, 5])
    pos = np.array([0, 1, 2, 3, 2, 1, 4, 5, 6, 7, 8, 9])
    uv = np.array([10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21])
    tris, tuvs, src = triangulate(counts, pos, uv)
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [2, 1, 4], [5, 6, 7], [5, 7, 8], [5, 8, 9]]
    assert tuvs.tolist() == [[10, 11, 12], [10, 12, 13], [14, 15, 16], [17, 18, 19], [17, 19, 20], [17, 20, 21]]
    assert src.tolist() == [0, 0, 1, 2, 2, 2]


def test_triangulation_keeps_every_polygon(face_model, raw):
    topo = face_model.topology
    counts = raw["face_vertex_counts"].astype(np.int64)
    assert len(topo.triangles) == int(np.sum(counts - 2))
    per_poly = np.bincount(topo.tri_polygon, minlength=len(counts))
    assert np.array_equal(per_poly, counts - 2)  # 2 triangles per quad, 1 per triangle
    assert np.all(np.diff(topo.tri_polygon) >= 0)  # global triangle order follows polygon order
    # every triangle's corners are corners of its own polygon, and together they use them all
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    first = raw["face_vertex_indices"][offsets[topo.tri_polygon]]
    assert np.array_equal(topo.triangles[:, 0], first)  # fan from the first corner
    quads = np.nonzero(counts == 4)[0]
    q_tris = topo.triangles[np.isin(topo.tri_polygon, quads)].reshape(-1, 2, 3)
    q_corners = raw["face_vertex_indices"][offsets[quads][:, None] + np.arange(4)]
    assert np.array_equal(q_tris[:, 0], q_corners[:, [0, 1, 2]])
    assert np.array_equal(q_tris[:, 1], q_corners[:, [0, 2, 3]])
    trip = np.nonzero(counts == 3)[0]
    t_corners = raw["face_vertex_indices"][offsets[trip][:, None] + np.arange(3)]
    assert np.array_equal(topo.triangles[np.isin(topo.tri_polygon, trip)], t_corners)
    assert topo.triangles.dtype == np.int32 and topo.triangles.max() < topo.n_vertices


def test_triangulation_keeps_uv_seams(face_model, raw):
    topo = face_model.topology
    assert len(topo.uvs) == len(raw["uvs"]) != topo.n_vertices
    assert topo.tri_uvs.shape == topo.triangles.shape
    assert not np.array_equal(topo.tri_uvs, topo.triangles)
    assert topo.tri_uvs.max() < len(topo.uvs)
    # seams: some positions carry more than one UV (one per side of the seam)
    pairs = np.unique(np.stack([topo.triangles.ravel(), topo.tri_uvs.ravel()], axis=1), axis=0)
    assert len(pairs) > len(np.unique(topo.triangles))
    # the corners' UV indices are the polygons' own, corner for corner
    counts = raw["face_vertex_counts"].astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    assert np.array_equal(topo.tri_uvs[:, 0], raw["face_uv_indices"][offsets[topo.tri_polygon]])


def test_parts_cover_all_triangles_and_match_documented_ranges(face_model, raw):
    topo = face_model.topology
    n_poly = len(raw["face_vertex_counts"])
    ranges = sorted(PART_POLYGONS.values())
    assert ranges[0][0] == 0 and ranges[-1][1] == n_poly - 1
    assert all(b[0] == a[1] + 1 for a, b in zip(ranges, ranges[1:]))  # contiguous, no gaps
    assert np.all(topo.tri_part > 0)
    for name, (lo, hi) in PART_POLYGONS.items():
        sel = (topo.tri_polygon >= lo) & (topo.tri_polygon <= hi)
        assert sel.any(), name
        assert np.all(topo.tri_part[sel] == PART_ID[name]), name
        assert np.array_equal(topo.triangle_mask([name]), sel)


def test_landmarks(face_model):
    lm = face_model.topology.landmarks68
    assert lm.shape == (68,) and len(set(lm.tolist())) == 68
    assert lm.min() >= 0 and lm.max() < face_model.topology.n_vertices


def test_neutral_evaluation(face_model):
    p = face_model.evaluate(np.zeros(100), np.zeros(57))
    assert p.dtype == np.float32
    assert np.array_equal(p, face_model.neutral)
    assert face_model.n_identity == 100 and face_model.n_expression == 57


def test_identity_and_expression_are_linear(face_model):
    rng = np.random.default_rng(0)
    n0 = face_model.neutral.astype(np.float64)
    a, b = rng.standard_normal(100), rng.standard_normal(100)
    e, f = rng.uniform(0, 0.5, 57), rng.uniform(0, 0.5, 57)
    z_id, z_ex = np.zeros(100), np.zeros(57)
    ev = lambda i, x: face_model.evaluate(i, x).astype(np.float64) - n0  # noqa: E731
    np.testing.assert_allclose(ev(a + b, z_ex), ev(a, z_ex) + ev(b, z_ex), atol=1e-4)
    np.testing.assert_allclose(ev(2.5 * a, z_ex), 2.5 * ev(a, z_ex), atol=1e-4)
    np.testing.assert_allclose(ev(z_id, e + f), ev(z_id, e) + ev(z_id, f), atol=1e-4)
    np.testing.assert_allclose(ev(a, e), ev(a, z_ex) + ev(z_id, e), atol=1e-4)
    # a unit weight adds exactly the basis shape; a prefix of the identity weights is allowed
    one = np.zeros(57)
    one[26] = 1.0
    np.testing.assert_allclose(ev(z_id, one), face_model.expression_basis[26], atol=1e-5)
    np.testing.assert_allclose(ev(np.array([0.0, 1.0]), z_ex), face_model.identity_basis[1], atol=1e-5)
    assert np.abs(ev(a, z_ex)).max() > 0.1  # the modes move the head (cm)
    mesh = face_model.identity_mesh(a)
    np.testing.assert_array_equal(face_model.evaluate(a, e, identity_mesh=mesh), face_model.evaluate(a, e))


def test_pose_points_applies_rotation_then_translation(face_model):
    R = euler_yxz_deg(30.0, -12.0, 7.0)
    t = np.array([1.0, -2.0, 3.5])
    p = face_model.neutral[:500]
    got = pose_points(p, R, t)
    want = np.array([R @ x + t for x in p.astype(np.float64)])
    np.testing.assert_allclose(got, want, atol=1e-4)
    assert got.dtype == np.float32
    # rigid: pairwise distances kept
    d0 = np.linalg.norm(p[1:] - p[:-1], axis=1)
    d1 = np.linalg.norm(got[1:] - got[:-1], axis=1)
    np.testing.assert_allclose(d0, d1, atol=1e-4)
    np.testing.assert_allclose(pose_points(p, np.eye(3), np.zeros(3)), p)


def test_missing_model_path_explains_import(tmp_path):
    missing = tmp_path / "nope" / "ict_face_model_light.npz"
    with pytest.raises(AssetError) as ei:
        FaceModel(missing)
    msg = str(ei.value)
    assert "datagen assets import-ict" in msg and str(missing) in msg


def test_malformed_model_file_is_an_asset_error(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, neutral=np.zeros((3, 3), np.float32))
    with pytest.raises(AssetError, match="not a valid ICT model file"):
        FaceModel(bad)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(identity=hnp.arrays(np.float64, 100, elements=st.floats(-5.0, 5.0)),
       expression=hnp.arrays(np.float64, 57, elements=st.floats(0.0, 1.0)))
def test_random_weights_give_finite_points(face_model, identity, expression):
    p = face_model.evaluate(identity, expression)
    assert p.shape == face_model.neutral.shape
    assert np.all(np.isfinite(p))
    assert np.abs(p).max() < 1e3  # cm: still a head-sized object


def test_evaluation_does_not_depend_on_the_blas_thread_count(face_model_path):
    """Ray actors run with OMP_NUM_THREADS set to their CPU share: the mesh must not change."""
    import os
    import subprocess
    import sys

    code = ("import hashlib, numpy as np; from datagen.facemodel import FaceModel, pose_points; "
            f"m = FaceModel({str(face_model_path)!r}); "
            "a = np.random.default_rng(0).standard_normal(100).astype(np.float32); "
            "e = np.random.default_rng(1).uniform(size=57).astype(np.float32); "
            "p = pose_points(m.evaluate(a, e), np.eye(3)[[1, 2, 0]], np.ones(3)); "
            "print(hashlib.sha256(p.tobytes()).hexdigest())")
    out = []
    for threads in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        out.append(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  check=True).stdout.strip())
    assert out[0] == out[1] and len(out[0]) == 64
