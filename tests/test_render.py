"""The Mitsuba renderer and its exact ground-truth passes, on real renders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.facemodel import PART_ID, pose_points
from datagen.sampling import plan_sample


@pytest.fixture(scope="module")
def scene(face_model, make_manifest):
    """A worker with sample 0 of a small manifest loaded into its renderer."""
    import tempfile

    from datagen.pipeline import Worker

    m = make_manifest({"camera": {"resolution": [96, 80], "principal_point_jitter_px": 6.0},
                       "render": {"parts": ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left",
                                            "eye_right", "teeth", "gums_tongue", "eyelashes"]}})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    spec = plan_sample(m, 0)
    w.render(spec)  # loads identity, geometry, camera, lights
    return w, spec


def _load(w, spec):
    """Put sample `spec` into the worker's scene through the stages' own calls."""
    from datagen.render.passes import cast_ground_truth

    ident = w.geometry.identity(spec)
    head = w.geometry.pose(spec, ident)
    w.render_stage.load(spec, ident, head)
    return head.points_world, cast_ground_truth(w.renderer, w.model.topology, w.render_stage.keep_triangles)


def test_render_silhouette_matches_pixel_centre_rays_with_offset_principal_point(scene):
    """Headlight on, environment off: lit pixels are exactly the GT hits (up to edge pixels),
    for principal points moved in both directions: sensor and GT camera models agree."""
    w, spec = scene
    r = w.renderer
    _load(w, spec)
    from scipy.ndimage import binary_dilation, binary_erosion

    from datagen.render.passes import cast_ground_truth

    cam0 = spec.camera
    for dx, dy in [(0.0, 0.0), (9.0, -5.0), (-7.0, 6.0)]:
        cam = dataclasses.replace(cam0, cx=cam0.cx + dx, cy=cam0.cy + dy)
        r.set_camera(cam)
        env = {**spec.lights[0], "radiance_scale": 0.0}
        r.set_lights([env, {"type": "point", "position": cam.world_from_camera[:3, 3].tolist(),
                            "intensity_rgb": [2e5] * 3}])
        img = r.render_beauty(4, 1)
        gt = cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles)
        lit = img.sum(axis=-1) > 0
        hit = gt["hit"]
        assert hit.mean() > 0.2
        # Deep inside the skin every pixel is lit by the headlight (the eyes are behind a
        # dielectric shell that next-event estimation cannot see through); well outside the
        # head nothing is.
        skin = np.isin(gt["segmentation"], [PART_ID["face"], PART_ID["head_neck"]])
        inner = binary_erosion(skin, iterations=2)
        assert lit[inner].mean() > 0.995
        assert not np.any(lit[~binary_dilation(hit, iterations=2)])
    r.set_camera(cam0)
    r.set_lights(spec.lights)


def test_surface_rebuilt_from_triangle_and_barycentrics_projects_onto_pixel_centres(scene):
    w, spec = scene
    pts, gt = _load(w, spec)
    tri, b = gt["triangle_id"], gt["barycentric"]
    rows, cols = np.nonzero(tri >= 0)
    t = tri[rows, cols]
    bb = b[rows, cols].astype(np.float64)
    v = pts[w.model.topology.triangles[t]].astype(np.float64)
    p = (1 - bb[:, :1] - bb[:, 1:]) * v[:, 0] + bb[:, :1] * v[:, 1] + bb[:, 1:] * v[:, 2]
    xy, z = spec.camera.project(p)
    err = np.hypot(xy[:, 0] - (cols + 0.5), xy[:, 1] - (rows + 0.5))
    assert err.max() < 0.01
    assert np.abs(z - gt["depth"][rows, cols]).max() < 1e-3
    # position pass = the same point
    assert np.abs(gt["position"][rows, cols] - p).max() < 1e-3


def test_albedo_pass_equals_the_identity_map_at_the_recorded_uv(scene):
    """Texture orientation: Mitsuba's lookup of the skin atlas agrees with indexing the atlas
    at the UV pass (s = u/2, row 0 = v 1), so maps, UVs and renders are one convention."""
    w, spec = scene
    _, gt = _load(w, spec)
    albedo = w.geometry.identity(spec).maps.albedo
    R = albedo.shape[0]
    skin = np.isin(gt["segmentation"], [PART_ID["face"], PART_ID["head_neck"]])
    uv = gt["uv"][skin]
    col = np.clip(uv[:, 0] * R - 0.5, 0, 2 * R - 1)
    row = np.clip((1 - uv[:, 1]) * R - 0.5, 0, R - 1)
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    c1, r1 = np.minimum(c0 + 1, 2 * R - 1), np.minimum(r0 + 1, R - 1)
    fc, fr = (col - c0)[:, None], (row - r0)[:, None]
    ours = (albedo[r0, c0] * (1 - fc) * (1 - fr) + albedo[r0, c1] * fc * (1 - fr)
            + albedo[r1, c0] * (1 - fc) * fr + albedo[r1, c1] * fc * fr)
    got = gt["albedo"][skin]
    assert np.median(np.abs(ours - got)) < 2e-3
    # A flipped v would leave the two nearly uncorrelated.
    flipped = albedo[np.clip(R - 1 - r0, 0, R - 1), c0]
    assert np.median(np.abs(flipped - got)) > 5 * np.median(np.abs(ours - got))


def test_render_is_bit_identical_across_thread_counts_and_reruns(scene):
    import drjit as dr

    w, spec = scene
    _load(w, spec)
    r = w.renderer
    threads = dr.thread_count()
    try:
        a = r.render_beauty(8, 77)
        dr.set_thread_count(1)
        b = r.render_beauty(8, 77)
    finally:
        dr.set_thread_count(threads)
    c = r.render_beauty(8, 77)
    assert np.array_equal(a, b) and np.array_equal(a, c)
    assert not np.array_equal(a, r.render_beauty(8, 78))


def test_in_place_update_matches_a_freshly_built_scene(scene, face_model):
    """The skip rule 'reuse one Mitsuba scene across samples' does not change the output."""
    from datagen.render.contributors import build_contributors
    from datagen.render.scene import SceneRenderer

    w, spec = scene
    spec1 = plan_sample(w.m, 1)
    _load(w, spec)  # sample 0 first, then update in place to sample 1
    builds = w.renderer.stats.scene_builds
    _, gt1 = _load(w, spec1)
    warm = w.renderer.render_beauty(4, 5)
    assert w.renderer.stats.scene_builds == builds  # no rebuild
    m = w.m
    fresh = SceneRenderer(face_model.topology, build_contributors(m, face_model.topology),
                          width=m.camera.resolution[0], height=m.camera.resolution[1],
                          max_depth=m.render.max_depth, sampler=m.render.sampler)
    ident = w.geometry.identity(spec1)
    fresh.set_identity(ident)
    fresh.set_geometry(pose_points(face_model.evaluate(spec1.identity, spec1.expression, identity_mesh=ident.mesh),
                                   spec1.head_rotation, spec1.head_translation), spec1)
    fresh.set_camera(spec1.camera)
    fresh.set_lights(spec1.lights)
    assert np.array_equal(warm, fresh.render_beauty(4, 5))


def test_identity_textures_upload_once_per_identity(scene):
    w, spec = scene
    _load(w, spec)
    n = w.renderer.stats.texture_uploads
    _load(w, spec)
    assert w.renderer.stats.texture_uploads == n


def test_amodal_masks_contain_visible_and_see_through_closed_eyelids(face_model, make_manifest, tmp_path):
    from datagen.pipeline import Worker

    m = make_manifest({"expression": {"presets": ["blink"], "preset_probability": 1.0, "preset_strength": [1.0, 1.0]},
                       "camera": {"resolution": [96, 96], "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0]},
                       "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0]},
                       "render": {"parts": ["face", "head_neck", "eye_socket", "eye_left", "eye_right"],
                                  "passes": ["segmentation", "part_masks", "triangle_id"]}})
    w = Worker(m, tmp_path)
    w.ensure_dataset_files()
    rs = w.render(plan_sample(m, 0))
    vis, amo = rs.passes["visible"], rs.passes["amodal"]
    for part in m.render.parts:
        assert np.all(amo[part] >= vis[part])
    assert w.renderer.stats.beauty_renders == 0  # beauty was not requested
    # Lids shut: most of each eyeball is hidden, yet the amodal mask still covers it.
    for eye in ("eye_left", "eye_right"):
        assert amo[eye].sum() > vis[eye].sum() + 40


def test_subsurface_blur_is_normalised_and_red_travels_furthest():
    from datagen.render.subsurface import diffuse_irradiance_blur

    mask = np.zeros((64, 64), np.float32)
    mask[8:56, 8:56] = 1
    flat = np.ones((64, 64, 3), np.float32)
    out = diffuse_irradiance_blur(flat, mask, px_per_mm=2.0)
    assert np.allclose(out[mask > 0], 1.0, atol=1e-5)  # no darkening at the mask edge
    assert np.all(out[mask == 0] == 0)
    spot = np.zeros_like(flat)
    spot[32, 32] = 1.0
    out = diffuse_irradiance_blur(spot, mask, px_per_mm=2.0)
    spread = [(out[..., c] > 1e-4).sum() for c in range(3)]
    assert spread[0] > spread[1] >= spread[2]


def test_switched_off_parts_are_not_in_the_scene(face_model, make_manifest, tmp_path):
    """Skip rule: parts the manifest leaves out are absent from the Mitsuba scene (not merely
    hidden), and the real-time shells are never in it."""
    from datagen.pipeline import Worker

    m = make_manifest({"render": {"parts": ["face", "head_neck"], "passes": ["segmentation", "triangle_id"]}})
    w = Worker(m, tmp_path)
    w.ensure_dataset_files()
    rs = w.render(plan_sample(m, 0))
    shapes = {s.id() for s in w.renderer.scene.shapes()}
    assert {g.part for g in w.renderer.groups} == {"face", "head_neck"}
    assert not any(name.startswith(("teeth", "eye_", "lacrimal", "eyelashes")) for name in shapes)
    seg = rs.passes["segmentation"]
    assert set(np.unique(seg)) <= {0, PART_ID["face"], PART_ID["head_neck"]}
    n_tris = sum(len(g.tri_ids) for g in w.renderer.groups)
    assert n_tris == int(np.isin(face_model.topology.tri_part, [PART_ID["face"], PART_ID["head_neck"]]).sum())


def test_a_light_panel_in_front_of_the_face_is_an_occluder_not_a_part(scene):
    """Ground truth casts only count head meshes: a panel between camera and head hides the head
    (no triangle ids, empty skin mask) while the amodal masks still see the head behind it."""
    from datagen.render.passes import cast_ground_truth, peel_parts

    w, spec = scene
    _load(w, spec)
    r = w.renderer
    cam = spec.camera
    eye, fwd = cam.world_from_camera[:3, 3], cam.world_from_camera[:3, 2]
    panel = cam.world_from_camera.copy()
    panel[:3, 3] = eye + 20.0 * fwd  # 20 cm in front of the lens, facing away from it
    r.set_lights([spec.lights[0], {"type": "area", "to_world": panel.tolist(), "width": 200.0, "height": 200.0,
                                   "radiance_rgb": [1.0, 1.0, 1.0]}])
    gt = cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles)
    assert not gt["hit"].any() and gt["skin_mask"].sum() == 0 and np.all(gt["triangle_id"] == -1)
    amodal = peel_parts(r, w.model.topology)
    assert amodal[PART_ID["face"]].sum() > 100
    r.set_lights(spec.lights)
