"""landmarks68_300w (datagen.landmarks): jaw points on the rendered silhouette, brows on the brow
region's centre line, eye-lid and inner-lip points on the edge of the eye / mouth opening (pairs
that meet when the eye or mouth is closed), written beside the vertex landmarks; unknown set
names refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest


@pytest.fixture(scope="module")
def yawed(make_manifest):
    """A real render at 128x128 of a head turned 30 degrees (camera straight on)."""
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "seed": 3}, "identity": {"count": 1},
                       "head_pose": {"yaw_deg": [30.0, 30.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
                       "camera": {"resolution": [128, 128], "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0],
                                  "distance_cm": [60.0, 60.0], "fov_deg": [24.0, 24.0]},
                       "render": {"passes": ["depth", "segmentation"], "spp": 1}})
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        spec = plan_sample(m, 0)
        rs = w.render(spec, complete=False)
        yield w, spec, rs


def _depth_ring(renderer, cam, xy: np.ndarray, radius_px: float, n: int = 24) -> np.ndarray:
    """Camera depth (inf = miss) of rays through n points on a circle around each 2D point."""
    import drjit as dr

    mi = renderer.mi
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    px = (xy[:, None, :] + radius_px * np.stack([np.cos(ang), np.sin(ang)], -1)[None]).reshape(-1, 2)
    d_cam = np.stack([(px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy, np.ones(len(px))], -1)
    wfc = np.asarray(cam.world_from_camera, np.float64)
    d = d_cam @ wfc[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = wfc[:3, 3]
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.full(len(d), o[k], np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)
    dr.eval(pi.t)
    t = np.array(pi.t, np.float64)
    z = np.where(np.isfinite(t) & (t < 1e6), t * (d @ wfc[:3, 2]), np.inf)
    return z.reshape(len(xy), n)


def _on_silhouette(renderer, cam, xyz: np.ndarray, radius_px: float) -> np.ndarray:
    """Whether a depth edge passes within radius_px of each point's projection: around it, some
    rays hit the point's own surface (depth within 0.3 cm) and some miss or land > 0.5 cm behind
    (a depth step of 2.5 pixel widths at this scale: an occlusion, not a slope)."""
    xy, z = cam.project(xyz)
    ring = _depth_ring(renderer, cam, np.asarray(xy, np.float64), radius_px)
    near = np.abs(ring - z[:, None]) < 0.3
    behind = ring > z[:, None] + 0.5
    return near.any(axis=1) & behind.any(axis=1)


def test_far_side_jaw_points_lie_on_the_rendered_silhouette(yawed):
    w, spec, rs = yawed
    lm = rs.landmark_sets["landmarks68_300w"]
    jaw = np.arange(17)
    on = lm["on_contour"][jaw] & lm["visible"][jaw]
    far = jaw[9:]  # head turned +30 degrees: the face's left side (points 9-16) turns away
    assert on[far].sum() >= 6, lm["on_contour"]
    ok = _on_silhouette(w.renderer, spec.camera, np.asarray(lm["xyz_world"])[jaw[on]], 0.5)
    assert ok.all(), (jaw[on][~ok], np.asarray(lm["xy"])[jaw[on][~ok]])
    # The vertex landmarks there are not on it: the check can fail.
    vertex_far = _on_silhouette(w.renderer, spec.camera, np.asarray(rs.landmarks_3d)[far[2:]], 0.5)
    assert vertex_far.sum() <= 2, vertex_far
    # Recorded pixels are the projection of the recorded points.
    xy, _ = spec.camera.project(np.asarray(lm["xyz_world"]))
    assert np.abs(xy - lm["xy"]).max() < 1e-6
    # The nose, the eye corners and the outer lip are the vertex points.
    from datagen.landmarks import MARGINS

    same = [k for k in range(27, 68) if k not in MARGINS]
    assert np.array_equal(np.asarray(lm["xyz_world"])[same], np.asarray(rs.landmarks_3d, np.float64)[same])


def test_brow_points_lie_on_the_centre_line_of_the_brow_region(face_model):
    from datagen.appearance import region_weights
    from datagen.landmarks import BROWS, landmarks_300w

    rng = np.random.default_rng(0)
    for _ in range(3):
        a = np.zeros(face_model.n_identity, np.float32)
        a[:40] = rng.standard_normal(40)
        mesh = face_model.identity_mesh(a).astype(np.float64)
        L = mesh[face_model.topology.landmarks68]
        lw = landmarks_300w(mesh, L, face_model.neutral, face_model.topology, np.array([0.0, 0.5, 80.0]))
        brows = lw.xyz_world[list(BROWS)]
        w = region_weights(brows, L)["brows"]
        assert (w > 0.99).all(), w
        # On the tube's centre line (0.15 cm below the vertex brows), to a mesh-sized tolerance.
        centre = L[list(BROWS)] - np.array([0.0, 0.15, 0.0])
        assert np.abs(brows[:, :2] - centre[:, :2]).max() < 0.05
        assert (brows[:, 1] < L[list(BROWS), 1]).all()


def test_unknown_landmark_set_is_refused(make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"render\.landmark_sets\[0\].*landmarks68_300w"):
        make_manifest({"render": {"landmark_sets": ["landmarks98"]}})
    assert make_manifest({"render": {"landmark_sets": []}}).render.landmark_sets == []


def test_the_300w_set_is_in_the_index_and_the_dataset_reader(tiny_dataset):
    from datagen.io.dataset import Dataset

    root, _ = tiny_dataset
    ds = Dataset(root)
    s = ds[0]
    assert s["landmarks68_300w_xy"].shape == (68, 2)
    assert s["landmarks68_300w_visible"].dtype == bool
    from datagen.landmarks import MARGINS

    same = [k for k in range(27, 68) if k not in MARGINS]
    assert np.array_equal(s["landmarks68_300w_xy"][same], s["landmarks68_xy"][same])
    assert not np.array_equal(s["landmarks68_300w_xy"][17:27], s["landmarks68_xy"][17:27])
    # on_margin flags exactly the eye-lid / inner-lip points that left their vertex.
    flag = s["landmarks68_300w_on_margin"]
    assert flag.dtype == bool and flag.shape == (68,)
    assert set(np.nonzero(flag)[0]) <= set(MARGINS)
    moved = np.any(s["landmarks68_300w_xyz"] != s["landmarks68_xyz"], axis=1)
    assert np.array_equal(flag[list(MARGINS)], moved[list(MARGINS)])


QUICKSTART_PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth",
                    "gums_tongue", "eyelashes"]


def _expression(**weights) -> np.ndarray:
    from datagen.core import EXPRESSION_NAMES

    e = np.zeros(len(EXPRESSION_NAMES), np.float32)
    for name, v in weights.items():
        e[EXPRESSION_NAMES.index(name)] = v
    return e


@pytest.fixture(scope="module")
def open_mouth(make_manifest):
    """A real render at 128x128 of a frontal head smiling with the mouth open (no lashes, brows
    or hair in front of the margins)."""
    import tempfile

    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "seed": 5}, "identity": {"count": 1},
                       "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
                       "camera": {"resolution": [128, 128], "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0],
                                  "distance_cm": [45.0, 45.0], "fov_deg": [24.0, 24.0]},
                       "render": {"passes": ["depth", "segmentation"], "spp": 1, "parts": QUICKSTART_PARTS}})
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        spec = dataclasses.replace(plan_sample(m, 0), expression=_expression(
            mouthSmile_L=0.5, mouthSmile_R=0.5, jawOpen=0.45, mouthLowerDown_L=0.3, mouthLowerDown_R=0.3))
        yield w, spec, w.render(spec, complete=False)


def _ring_parts(w, cam, xy: np.ndarray, radius_px: float, n: int = 16) -> np.ndarray:
    """Part id (0: nothing of the face model) Mitsuba's first hit gives on n rays through a
    circle of radius_px around each 2D point: (P, n)."""
    import drjit as dr

    mi = w.renderer.mi
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    px = (xy[:, None, :] + radius_px * np.stack([np.cos(ang), np.sin(ang)], -1)[None]).reshape(-1, 2)
    d = np.stack([(px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy, np.ones(len(px))], -1)
    wfc = np.asarray(cam.world_from_camera, np.float64)
    d = d @ wfc[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.full(len(d), wfc[k, 3], np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    pi = w.renderer.scene.ray_intersect_preliminary(ray)
    si = pi.compute_surface_interaction(ray)
    valid = si.is_valid() & ~si.shape.is_emitter()
    tri = si.shape.eval_attribute_1("face_tri_id", si)
    dr.eval(valid, tri)
    valid = np.array(valid, bool)
    tri = np.rint(np.array(tri)).astype(np.int64)
    part = np.where(valid, w.model.topology.tri_part[np.where(valid, tri, 0)], 0)
    return part.reshape(len(xy), n)


def test_lid_and_inner_lip_points_lie_on_the_edge_of_the_opening(open_mouth):
    """Each moved eye / inner-lip point has the opening (eyeball; teeth, gums, tongue, mouth
    socket) and its rim within half a pixel in a real render: on the segmentation edge."""
    from datagen.facemodel import PART_ID
    from datagen.landmarks import EYE_PAIRS, LIP_PAIRS

    w, spec, rs = open_mouth
    lm = rs.landmark_sets["landmarks68_300w"]
    xy = np.asarray(lm["xy"], np.float64)
    eye = [PART_ID["eye_left"], PART_ID["eye_right"]]
    mouth = [PART_ID[p] for p in ("mouth_socket", "gums_tongue", "teeth")]
    cam = spec.camera
    # The mouth is open at this size: the inner lips lie apart, the segmentation shows the inside.
    assert np.linalg.norm(xy[62] - xy[66]) > 4.0
    for pairs, opening in ((EYE_PAIRS, eye), (LIP_PAIRS, mouth)):
        idx = [k for p in pairs for k in p]
        parts = _ring_parts(w, cam, xy[idx], 0.5)
        inside = np.isin(parts, opening)
        ok = inside.any(axis=1) & (~inside).any(axis=1)
        assert ok.all(), (np.array(idx)[~ok], xy[idx][~ok])
        # 1.5 px away from the opening (up for the upper points, down for the lower) the ring
        # sees only the rim: the check can fail.
        down = xy[33] - xy[27]
        down /= np.linalg.norm(down)
        off = np.array([-1.5 if k == p[0] else 1.5 for p in pairs for k in p])[:, None] * down
        away = np.isin(_ring_parts(w, cam, xy[idx] + off, 0.5), opening).any(axis=1)
        assert not away.any(), np.array(idx)[away]
    xy2, _ = cam.project(np.asarray(lm["xyz_world"]))
    assert np.abs(xy2 - xy).max() < 1e-6
    # Every lid and inner-lip point of this open face moved onto its margin and says so.
    assert np.asarray(lm["on_margin"])[[k for p in EYE_PAIRS + LIP_PAIRS for k in p]].all()


def test_a_closed_mouth_puts_each_inner_lip_pair_on_one_point(face_model, make_manifest):
    """300-W: when the mouth is closed the upper and lower inner-lip points coincide. (A blink
    need not close the lids on every identity: ICT's eyeBlink leaves some a slit of eyeball,
    and then the lid points stay on the slit's two edges.)"""
    from datagen.landmarks import LIP_PAIRS, margin_points
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "seed": 5}, "identity": {"count": 1},
                       "camera": {"resolution": [256, 256]}})
    from datagen.stages.geometry import GeometryStage

    geo = GeometryStage(m, face_model)
    for ex, pairs in ((_expression(mouthPress_L=1.0, mouthPress_R=1.0), LIP_PAIRS),):
        spec = dataclasses.replace(plan_sample(m, 0), expression=ex)
        head = geo.pose(spec, geo.identity(spec))
        out, moved = margin_points(head.points_world, head.landmarks_3d, face_model.neutral, face_model.topology,
                                   spec.camera)
        xy, _ = spec.camera.project(out)
        vxy, _ = spec.camera.project(head.landmarks_3d)
        for up, lo in pairs:
            assert moved[up] and moved[lo]
            assert np.linalg.norm(xy[up] - xy[lo]) < 0.5, (up, lo, xy[up], xy[lo])
        # The vertex pairs do not meet this closely: the check can fail.
        assert max(np.linalg.norm(vxy[u] - vxy[v]) for u, v in pairs) > 1.0
