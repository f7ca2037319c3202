"""The amodal peel (render/passes.peel_parts) under hair: the meshes' layers are peeled in the
scene without curves (render/mesh_scene.py), the curves' in the full scene on the rays that can
meet them (passes.strand_reach). Checked against a plain march of the full scene through every
surface, with no layer cap that a ray in this scene reaches, on real renders of the face model
under long black hair at two head poses."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import hair_scene

# The full march restarts past every strand too: a scalp within its restart step behind a strand
# lying on it is stepped over (5 px of head_neck at a 1e-3 cm step, the peel's, 1 px at 2e-5 cm),
# which the mesh scene's march, restarting after meshes only, does not do.
REFERENCE_EPS_CM = 2e-5
GRAZING_PX = 2  # of 64 x 64


def _full_scene_march(renderer, topo, max_layers: int = 400, eps_cm: float = 1e-3) -> tuple[dict, int]:
    """({part id: (H, W) bool}, layers used): every pixel-centre ray marched through every surface
    of the full scene (strands included), restarting eps_cm past each hit, one launch per layer."""
    import drjit as dr

    from datagen.render.passes import pixel_rays

    mi = renderer.mi
    o, d = pixel_rays(renderer.camera, renderer.width, renderer.height)
    o = np.array(o, np.float64)
    alive = np.ones(len(d), bool)
    labels = renderer.ground_truth_labels()
    found: dict = {}
    dj = mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)])
    for layer in range(max_layers):
        if not alive.any():
            return {p: m.reshape(renderer.height, renderer.width) for p, m in found.items()}, layer
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k].astype(np.float32)) for k in range(3)]), dj)
        ray.maxt = mi.Float(np.where(alive, np.inf, 0.0).astype(np.float32))
        si = renderer.scene.ray_intersect(ray)
        tri = si.shape.eval_attribute_1("face_tri_id", si)
        on = [si.shape == mi.ShapePtr(s) for s, _, _ in labels]
        light = si.shape.is_emitter()
        dr.eval(si.t, tri, light, *on)
        t = np.array(si.t, np.float64)
        hit = alive & np.isfinite(t)
        rest = hit & ~np.array(light, dtype=bool)
        for (_, pid, _), m in zip(labels, on):
            m = np.array(m, dtype=bool) & hit
            found.setdefault(int(pid), np.zeros(len(d), bool))[m] = True
            rest &= ~m
        parts = topo.tri_part[np.rint(np.array(tri)).astype(np.int64)]
        for pid in np.unique(parts[rest]):
            found.setdefault(int(pid), np.zeros(len(d), bool))[rest & (parts == pid)] = True
        alive &= hit
        o += d * np.where(hit, t + eps_cm, 0.0)[:, None]
    raise AssertionError(f"rays still alive after {max_layers} layers")


@pytest.fixture(scope="module")
def long_hair_worker(make_manifest, tmp_path_factory):
    from datagen.pipeline import Worker

    m = make_manifest({**hair_scene(6000, 64, ["segmentation", "part_masks"]),
                       "job": {"samples": 2}, "head_pose": {"yaw_deg": [-35.0, 35.0], "pitch_deg": [0.0, 0.0],
                                                            "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}})
    return Worker(m, tmp_path_factory.mktemp("peel"))


@pytest.mark.parametrize("index", [0, 1])
def test_amodal_masks_equal_a_full_march_through_every_strand(long_hair_worker, index):
    """Every part's amodal mask equals the plain full-scene march's, at two head poses (the mesh
    scene follows the pose), and the march needs more than the peel's 24 layers somewhere: the
    old full-scene peel stopped there, the new one still reaches the head behind the hair."""
    from datagen.render.passes import peel_parts
    from datagen.sampling import plan_sample

    w = long_hair_worker
    spec = plan_sample(w.m, index)
    rs = w.render(spec, complete=False)
    r, topo = w.renderer, w.model.topology
    got = peel_parts(r, topo)
    want, layers = _full_scene_march(r, topo, eps_cm=REFERENCE_EPS_CM)
    assert layers > 24, f"the scene's deepest ray crosses only {layers} surfaces: not a test of the layer cap"
    assert sorted(got) == sorted(want)
    for pid in want:
        missed = int((want[pid] & ~got[pid]).sum())
        extra = int((got[pid] & ~want[pid]).sum())
        assert missed == 0, f"part {pid}: the peel misses {missed} px the full march finds"
        assert extra <= GRAZING_PX, f"part {pid}: the peel finds {extra} px the full march does not"
    # visible ⊆ amodal for the hair, as validate checks it on the files
    hair = rs.passes["visible"]["hair"] > 0.5
    assert hair.any() and not np.any(hair & ~(rs.passes["amodal"]["hair"] > 0.5))


def test_strand_reach_covers_every_strand_pixel(long_hair_worker):
    """strand_reach (the pixels a curve's boxes can put a pixel-centre ray on) holds every pixel
    whose centre sees that curve, and leaves pixels out (it is a bound, not the frame)."""
    from datagen.render.passes import strand_reach
    from datagen.sampling import plan_sample

    w = long_hair_worker
    rs = w.render(plan_sample(w.m, 0), complete=False)
    r = w.renderer
    seg = rs.passes["segmentation"].reshape(-1)
    for shape, pid, _ in r.ground_truth_labels():
        if "control_points" not in r.mi.traverse(shape).keys():
            continue
        reach = strand_reach(r, shape)
        assert not np.any((seg == pid) & ~reach), f"part {pid}: strand pixels outside its reach"
        if pid == 64:
            assert (seg == pid).any() and not reach.all()


def test_the_mesh_scene_holds_no_curves_and_no_light_panels(long_hair_worker):
    w = long_hair_worker
    meshes = w.renderer.mesh_only_scene()
    ids = {s.id() for s in meshes.scene.shapes()}
    full = {s.id(): s for s in w.renderer.scene.shapes()}
    assert {"hair", "brows", "lashes"} <= set(full) and not {"hair", "brows", "lashes"} & ids
    assert not any(full[i].is_emitter() for i in ids if i not in {s.id() for s, _ in meshes.labels})
    assert "face__M_Face" in ids


def test_the_mesh_scene_follows_each_identitys_meshes(make_manifest, tmp_path):
    """One worker, two identities whose glasses and garments have different faces (contributors
    rewrite a mesh's faces per identity): the second identity's amodal masks still hold every
    pixel its visible ones do and equal the full march. A copy that kept the first identity's
    faces quarantined every glasses sample of a one-worker quickstart (visible ⊄ amodal)."""
    from datagen.pipeline import Worker
    from datagen.render.passes import peel_parts
    from datagen.sampling import plan_sample

    # Job seed 1: identity 0 draws no glasses (parked, placeholder faces), identity 1 draws a pair.
    m = make_manifest({**hair_scene(1500, 64, ["segmentation", "part_masks"]),
                       "job": {"samples": 4, "seed": 1}, "identity": {"count": 2},
                       "body": {"enabled": True}, "clothing": {"enabled": True},
                       "accessories": {"enabled": True, "glasses_probability": 0.5}})
    w = Worker(m, tmp_path)
    by_identity = {}
    for i in range(4):
        spec = plan_sample(m, i)
        by_identity.setdefault(spec.identity_index, spec)
    specs = [by_identity[0], by_identity[1]]  # the glasses-less identity first: the mesh scene is built then
    for spec, glasses in zip(specs, (False, True)):
        rs = w.render(spec, complete=False)
        for part, vis in rs.passes["visible"].items():
            lost = int(np.sum((vis > 0.5) & ~(rs.passes["amodal"][part] > 0.5)))
            assert lost == 0, f"identity {spec.identity_index}: visible.{part} outside amodal.{part} on {lost} px"
        assert (rs.passes["visible"]["glasses_frame"] > 0.5).any() == glasses
        r, topo = w.renderer, w.model.topology
        got = peel_parts(r, topo)
        want, _ = _full_scene_march(r, topo, eps_cm=REFERENCE_EPS_CM)
        for pid in want:
            assert int((want[pid] & ~got.get(pid, np.zeros_like(want[pid]))).sum()) == 0, f"part {pid}"
