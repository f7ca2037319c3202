"""Per-identity proportions (datagen.proportions): a smooth deformation of the neutral shape that
moves the eyeballs rigidly with their sockets, leaves the neck cut where the torso joins it, is
a pure function of the identity's seed, never folds the skin, and refuses spreads past its
plausibility bounds."""

from __future__ import annotations


import numpy as np
import pytest

from datagen.facemodel import PART_ID


@pytest.fixture(scope="module")
def rig(face_model):
    from datagen.proportions import make_rig

    return make_rig(face_model.topology, face_model.neutral)


def _on(make_manifest, n=6, **over):
    return make_manifest({"job": {"samples": n}, "identity": {"count": n, "proportions": {"enabled": True, **over}}})


def _shapes(face_model, rig, m, i):
    from datagen.proportions import deform
    from datagen.sampling import plan_sample

    spec = plan_sample(m, i)
    base = face_model.identity_mesh(spec.identity)
    out, rec = deform(base, rig, spec.proportions)
    return base.astype(np.float64), out.astype(np.float64), rec


def test_eyeballs_move_rigidly_with_their_sockets_and_the_neck_cut_stays(face_model, rig, make_manifest):
    from datagen.body.torso import neck_loop_ids

    topo = face_model.topology
    loop = neck_loop_ids(topo, face_model.neutral)[0]
    socket = np.unique(topo.triangles[topo.tri_part == PART_ID["eye_socket"]])
    m = _on(make_manifest, spread=2.0)
    moved_eyes = 0.0
    for i in range(3):
        base, out, rec = _shapes(face_model, rig, m, i)
        d = out - base
        assert rec["scale"] > 0.0
        assert np.array_equal(out[loop], base[loop])  # the torso's row 0 is this loop
        for eye in rig.eyes:
            t = d[eye].mean(axis=0)
            np.testing.assert_allclose(d[eye], np.broadcast_to(t, d[eye].shape), atol=1e-5)  # one translation
            centre = base[eye].mean(axis=0)
            near = socket[np.linalg.norm(base[socket] - centre, axis=1) < 1.9]
            assert len(near) > 50
            np.testing.assert_allclose(d[near], np.broadcast_to(t, d[near].shape), atol=1e-5)  # the socket with it
            moved_eyes = max(moved_eyes, float(np.linalg.norm(t)))
        # The face itself changed (by millimetres, not microns): the lever does something.
        assert np.linalg.norm(d[: 9409], axis=1).max() > 0.2
    assert moved_eyes > 0.02


def test_every_draw_at_the_widest_bounds_passes_the_plausibility_check(face_model, rig, make_manifest):
    """No triangle of the skin turns over and the field stays a one-to-one map (Jacobian < 0.5)
    at spread 2 and max_sigma 3, the widest the manifest allows; the teeth keep off the lips."""
    from datagen.proportions import MAX_JACOBIAN, MIN_TEETH_CLEARANCE

    topo = face_model.topology
    skin = topo.triangle_mask(("face", "head_neck", "mouth_socket", "eye_socket"))
    tri = topo.triangles[skin]

    def normals(p):
        a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
        return np.cross(b - a, c - a)

    m = _on(make_manifest, n=8, spread=2.0, max_sigma=3.0)
    for i in range(8):
        base, out, rec = _shapes(face_model, rig, m, i)
        assert rec["max_jacobian"] < MAX_JACOBIAN
        assert rec["teeth_clearance_cm"] >= MIN_TEETH_CLEARANCE * rec["teeth_clearance_before_cm"]
        n0, n1 = normals(base), normals(out)
        cos = (n0 * n1).sum(1) / np.maximum(np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1), 1e-20)
        assert cos.min() > 0.5, (i, cos.min())


def test_proportions_are_a_function_of_the_identity_seed(face_model, rig, make_manifest):
    from datagen.sampling import plan_sample

    m = _on(make_manifest, n=4)
    a0 = plan_sample(m, 0).proportions
    assert plan_sample(m, 0).proportions == a0 and _on(make_manifest, n=4).identity.proportions.enabled
    assert plan_sample(m, 1).proportions != a0
    _, out_a, _ = _shapes(face_model, rig, m, 0)
    _, out_b, _ = _shapes(face_model, rig, m, 0)
    assert np.array_equal(out_a, out_b)
    other = make_manifest({"job": {"samples": 4, "seed": 8}, "identity": {"count": 4, "proportions": {"enabled": True}}})
    assert plan_sample(other, 0).proportions != a0
    off = make_manifest({"job": {"samples": 4}, "identity": {"count": 4, "proportions": {"enabled": False}}})
    assert plan_sample(off, 0).proportions is None and "proportions" not in plan_sample(off, 0).record()
    # The shape draw is untouched by the lever: it adds a new stage, it does not reuse one.
    assert np.array_equal(plan_sample(off, 0).identity, plan_sample(m, 0).identity)


def test_the_geometry_stage_builds_every_asset_on_the_proportioned_mesh(face_model, make_manifest):
    from datagen.body.torso import neck_loop_ids
    from datagen.sampling import plan_sample
    from datagen.stages.geometry import GeometryStage

    m = _on(make_manifest, n=2)
    spec = plan_sample(m, 0)
    ident = GeometryStage(m, face_model).identity(spec)
    plain = face_model.identity_mesh(spec.identity)
    assert not np.array_equal(ident.mesh, plain)
    assert ident.proportions["levers"] == spec.proportions["levers"] and ident.proportions["check"]["scale"] > 0
    head = GeometryStage(m, face_model).pose(spec, ident)
    expected = face_model.evaluate(spec.identity, spec.expression, identity_mesh=ident.mesh)
    from datagen.facemodel import pose_points

    np.testing.assert_array_equal(head.points_world, pose_points(expected, spec.head_rotation, spec.head_translation))
    loop = neck_loop_ids(face_model.topology, face_model.neutral)[0]
    assert np.array_equal(ident.mesh[loop], plain[loop])


@pytest.mark.parametrize("field,value", [("spread", 2.5), ("spread", -0.1), ("max_sigma", 3.5),
                                         ("max_sigma", 0.2), ("structure", 1.5), ("age_sag", 2.0)])
def test_implausible_proportion_spreads_exit_2_naming_the_field(cli_in_process, field, value):
    rc, err = cli_in_process({"job": {"samples": 1}, "identity": {"count": 1, "proportions": {field: value}}})
    assert rc == 2
    assert f"identity.proportions.{field}" in err and str(value) in err
