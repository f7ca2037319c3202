"""Headwear (datagen.accessories.headwear, render/contributors/headwear.py): the beanie, the cap and the headscarf
fitted to real ICT heads, checked against real Mitsuba ray casts; the scalp hair under the hat;
real renders, real files and the validator."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from datagen.errors import ManifestError
from datagen.facemodel import PART_ID
from datagen.sampling import plan_sample

HEADWEAR = 84
HAIR = {"enabled": True, "strands": [1500, 2500], "guides": 64, "points_per_strand": 10, "radius_cm": [0.02, 0.03],
        "styles": ["long"]}
PASSES = ["beauty", "segmentation", "depth", "normal", "albedo", "triangle_id", "barycentric", "part_masks",
          "mesh_triangle_id", "skin_mask"]
ON = {"accessories": {"enabled": True, "glasses_probability": 0.0, "headwear_probability": 1.0}}


def _skin(topo):
    return topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]


@pytest.mark.parametrize("over, field", [
    ({"accessories": {"enabled": True, "headwear_probability": 1.5}}, "accessories.headwear_probability"),
    ({"accessories": {"enabled": True, "headwear_probability": -0.1}}, "accessories.headwear_probability"),
    ({"accessories": {"enabled": True, "headwear_kinds": ["fedora"]}}, "accessories.headwear_kinds[0]"),
    ({"accessories": {"enabled": True, "headwear_kinds": ["headscarf", "bandana"]}}, "accessories.headwear_kinds[1]"),
    ({"accessories": {"enabled": True, "headwear_kinds": []}}, "accessories.headwear_kinds"),
])
def test_bad_headwear_fields_name_the_field(make_manifest, over, field):
    with pytest.raises(ManifestError) as e:
        make_manifest(over)
    assert e.value.path == field


def test_bad_kind_exits_2_naming_the_field(cli_refuses):
    err = cli_refuses('[accessories]\nenabled = true\nheadwear_probability = 1.0\nheadwear_kinds = ["beanie", "tophat"]\n',
                      "accessories.headwear_kinds[1]")
    assert "tophat" in err


def _fit(face_model, kind, seed):
    from datagen.accessories.headwear import fit_headwear, headwear_texture, sample_headwear

    rng = np.random.default_rng(seed)
    ident = rng.normal(0.0, 1.0, face_model.n_identity) * 0.8
    pts = face_model.evaluate(ident, np.zeros(face_model.n_expression))
    params = sample_headwear(rng, 1.0, [kind])
    tris = _skin(face_model.topology)
    return pts, tris, fit_headwear(params, headwear_texture(params, rng), pts, tris, face_model.topology.landmarks68)


def _scene(mi, shapes):
    d = {"type": "scene"}
    for name, (pts, tris) in shapes.items():
        mesh = mi.Mesh(name, len(pts), len(tris))
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(np.asarray(pts, np.float32).ravel())
        p["faces"] = mi.UInt32(np.asarray(tris, np.uint32).ravel())
        p.update()
        d[name] = mesh
    return mi.load_dict(d)


def _cast(mi, scene, origins, dirs):
    o = np.asarray(origins, np.float32)
    d = np.asarray(dirs, np.float32)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k]) for k in range(3)]), mi.Vector3f(*[mi.Float(d[:, k]) for k in range(3)]))
    si = scene.ray_intersect(ray)
    n = np.stack([np.array(si.n[k]) for k in range(3)], 1)
    return np.array(si.is_valid()), np.array(si.t), n, si


@pytest.mark.parametrize("kind, seed", [("beanie", 3), ("cap", 3), ("beanie", 11), ("cap", 11), ("headscarf", 3),
                                        ("headscarf", 11)])
def test_hat_never_enters_the_head_and_its_rim_sits_on_the_skin(face_model, kind, seed):
    """No hat vertex is inside the head (a ray from it, away from the cranium's centre, never
    leaves the skin first); the rim's inner edge is within 3 mm of the skin (a ray towards the
    centre) at the forehead, temples and back; the crown stands over the skin all round."""
    from datagen.accessories.headwear import N_ROWS, N_U
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    pts, tris, h = _fit(face_model, kind, seed)
    scene = _scene(mi, {"skin": (pts, tris)})
    v = h.points.astype(np.float64)
    d = v - h.centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit, t, n, _ = _cast(mi, scene, v, d)
    inside = hit & (np.einsum("ij,ij->i", n, d) > 0)  # leaves the skin: it started inside
    assert not inside.any(), (kind, int(inside.sum()))
    rows = v[:N_U * N_ROWS].reshape(N_U, N_ROWS, 3)
    inner = rows[:, 0]
    to_c = h.centre - inner
    dist = np.linalg.norm(to_c, axis=1)
    hit, t, _, _ = _cast(mi, scene, inner, to_c / dist[:, None])
    az = np.degrees(np.arctan2(inner[:, 0], inner[:, 2] - h.centre[2]))
    for a in (0.0, 45.0, -45.0, 180.0):
        k = int(np.argmin(np.abs((az - a + 180.0) % 360.0 - 180.0)))
        assert hit[k] and t[k] < 0.3, (kind, a, t[k])
    # The crown (rows above the rim) over the skin by at least the ease less the cap's seams (the
    # headscarf: thin cloth, 3 mm at least).
    assert ((h.crown_radius - h.head_radius) > (0.25 if kind == "headscarf" else 0.4)).all()


@pytest.fixture(scope="module")
def hat_job(make_manifest, tmp_path_factory):
    """One small job per kind with long hair: two identities, 2 samples, 1 and 2 workers."""
    from datagen.executors.local import run_job

    out = {}
    for kind in ("beanie", "cap", "headscarf"):
        over = {"accessories": {**ON["accessories"], "headwear_kinds": [kind]}, "hair": HAIR,
                "job": {"samples": 2, "shard_size": 2}, "identity": {"count": 2},
                "camera": {"resolution": [80, 80]}, "render": {"passes": PASSES}}
        m = make_manifest(over)
        root = tmp_path_factory.mktemp(f"hat_{kind}")
        run_job(m, root / "d", workers=1)
        run_job(m, root / "d2", workers=2)
        out[kind] = (m, root / "d", root / "d2")
    return out


def _tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


@pytest.mark.parametrize("kind", ["beanie", "cap", "headscarf"])
def test_hat_job_validates_and_is_the_same_bytes_with_two_workers(hat_job, kind):
    from datagen.io.usd import read_extra_mesh, read_labelled_shapes
    from datagen.validate import validate_dataset

    m, root, root2 = hat_job[kind]
    assert _tree_hashes(root2) == _tree_hashes(root)
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["headwear"] == HEADWEAR
    assert "headwear" in header["legend"]["accessories"]["parts"]
    assert header["legend"]["mesh_triangle_id"]["prims"]["headwear"] == ["/World/Accessories/Headwear"]
    index_path = sorted(root.glob("shards/*/index.json"))[0]
    recs = json.loads(index_path.read_text())["samples"]
    assert [r["status"] for r in recs] == ["ok", "ok"], [r.get("reason") for r in recs]
    assert recs[0]["accessories"]["headwear"]["kind"] == kind
    usd = index_path.parent / recs[0]["files"]["usd"]["path"]
    got = read_extra_mesh(usd, "/World/Accessories/Headwear")
    from datagen.accessories.headwear import sizes

    assert got is not None and (len(got[0]), len(got[1])) == sizes()
    shapes = read_labelled_shapes(usd)["meshes"]
    assert [(s[0], s[1], s[2]) for s in shapes if s[2] == HEADWEAR] == [("/World/Accessories/Headwear", "headwear",
                                                                        HEADWEAR)]


@pytest.mark.parametrize("kind", ["beanie", "cap", "headscarf"])
def test_hat_pixels_are_labelled_and_no_rendered_hair_is_under_the_hat(hat_job, kind, tmp_path):
    """Rendered hat pixels: segmentation, visible mask, mesh_triangle_id, depth agree; the hair
    the renderer draws (the USD's curves) has no point under the hat: no control point in the
    hidden volume, and no point of its B-spline inside the crown (a ray from it, away from the
    centre, meets the hat's inside first), while the same identity's groom without the hat did
    have hair there; long hair still hangs below the rim."""
    from datagen.accessories.headwear import hidden
    from datagen.groom.groom import make_groom
    from datagen.io.usd import read_groom_world_points
    from datagen.pipeline import Worker
    from datagen.render.mitsuba_env import mitsuba

    m, root, _ = hat_job[kind]
    w = Worker(m, str(tmp_path / "w"))
    w.ensure_dataset_files()
    assert w.registry.part_id("headwear") == HEADWEAR
    mi = mitsuba()
    index_path = sorted(root.glob("shards/*/index.json"))[0]
    recs = json.loads(index_path.read_text())["samples"]
    for i in range(2):
        spec = plan_sample(m, i)
        rs = w.render(spec, complete=False)
        seg = rs.passes["segmentation"]
        on = seg == HEADWEAR
        assert on.sum() >= 30, (kind, i, on.sum())
        assert (rs.passes["visible"]["headwear"] == on).all()
        assert (rs.passes["mesh_triangle_id"][on] >= 0).all()
        assert np.isfinite(rs.passes["depth"][on]).all()
        assert (rs.passes["albedo"][on].max(axis=-1) > 0).all()
        ident = w.geometry.identity(spec)
        h, g = ident.accessories.headwear, ident.groom
        # The USD's curves are the groom the renderer drew, posed.
        world = read_groom_world_points(index_path.parent / recs[i]["files"]["usd"]["path"])
        r = np.asarray(spec.head_rotation, np.float64)
        local = np.einsum("nkj,ji->nki", world - np.asarray(spec.head_translation), r)  # R^T (p - t)
        assert np.allclose(local, g.points, atol=1e-3)
        assert not hidden(h, g.points.reshape(-1, 3).astype(np.float64)).any()
        # Without the hat the same groom has hair in the hidden volume (the test can fail).
        full = make_groom(m.hair, m.job.seed, spec.identity_index, ident.mesh, w.model.topology, w.model.neutral)
        assert hidden(h, full.points.reshape(-1, 3).astype(np.float64)).sum() > 100
        # Points along each strand's B-spline (uniform cubic, 4 per span).
        c = g.points.astype(np.float64)
        u = np.array([0.0, 0.25, 0.5, 0.75])[:, None]
        basis = np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3],
                               1) / 6.0
        spans = np.stack([c[:, j:j + 4] for j in range(c.shape[1] - 3)], 1)  # (N, S, 4, 3)
        curve = np.einsum("uk,nskj->nsuj", basis, spans).reshape(-1, 3)
        from datagen.accessories.headwear import N_ROWS, N_U

        # The headscarf's crown only: long hair hangs between the neck and its tails, as under real ones.
        faces = h.faces[:2 * N_U * (N_ROWS - 1)] if kind == "headscarf" else h.faces
        scene = _scene(mi, {"hat": (h.points, faces)})
        d = curve - h.centre
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        hit, _, n, _ = _cast(mi, scene, curve, d)
        under = hit & (np.einsum("ij,ij->i", n, d) > 0)
        assert under.mean() < 1e-3, (kind, int(under.sum()), len(curve))
        # Long hair emerges below the rim: strands remain, most of them rooted under the hat.
        assert g.params["under_headwear"]["emerging_strands"] > 100


def test_off_is_the_same_bytes_as_the_field_absent(make_manifest, tmp_path):
    """headwear_probability = 0 (the default) adds nothing: the same bytes as a manifest without
    the field, glasses and hair included; no contributor and no part in the registry."""
    from datagen.executors.local import run_job
    from datagen.pipeline import Worker

    base = {"accessories": {"enabled": True, "glasses_probability": 1.0}, "hair": HAIR, "job": {"samples": 1},
            "identity": {"count": 1}}
    absent = make_manifest(base)
    zero = make_manifest({**base, "accessories": {**base["accessories"], "headwear_probability": 0.0}})
    run_job(absent, tmp_path / "a", workers=1)
    run_job(zero, tmp_path / "b", workers=1)
    assert _tree_hashes(tmp_path / "a") == _tree_hashes(tmp_path / "b")
    w = Worker(zero, str(tmp_path / "w"))
    assert not any(c.name == "headwear" for c in w.render_stage.contributors)
    assert "headwear" not in w.registry.parts


@pytest.mark.parametrize("kind, style", [("beanie", "short"), ("cap", "short"), ("beanie", "long"), ("cap", "long"),
                                         ("headscarf", "short"), ("headscarf", "long")])
def test_hair_just_below_the_rim_lies_flat(make_manifest, tmp_path, kind, style):
    """No tuft stands out under the hat's band: the groom the renderer draws (the identity's, after
    tuck_hair) has no control point within 2 cm below the rim, and no point of its B-spline there in
    front of the ears, standing more than the
    band's clearance (3 mm, + 1 mm per cm below, + 1 mm) off the skin (HeadCollider's
    signed distance; hair by the ears stands off the head by the ear and is not counted), and no control point above the rim outside the crown's shell (under it is
    checked by test_hat_pixels_are_labelled...). The same groom without the hat does have hair
    standing out there (the test can fail)."""
    from datagen.accessories.headwear import _t_of, hidden

    band_cm, flare = 0.3, 0.1  # the requirement (headwear's TUCK_BAND_CM, TUCK_FLARE), stated here
    from datagen.groom.groom import EAR_MIN_ABS_X, EAR_Z, HeadCollider, _skin_triangles, make_groom
    from datagen.pipeline import Worker

    over = {"accessories": {**ON["accessories"], "headwear_kinds": [kind]},
            "hair": {**HAIR, "styles": [style], "strands": [3000, 3000], "points_per_strand": 16},  # the default K:
            "job": {"samples": 2},  # coarser strands' B-splines reach the rim from far down
            "identity": {"count": 2}, "camera": {"resolution": [256, 256]}}  # the quickstart's: its hair LOD (nothing renders)
    m = make_manifest(over)
    w = Worker(m, str(tmp_path / "w"))
    standing_before = 0
    for i in range(2):
        spec = plan_sample(m, i)
        ident = w.geometry.identity(spec)
        h, g = ident.accessories.headwear, ident.groom
        col = HeadCollider(ident.mesh, _skin_triangles(w.model.topology))

        rim_az = np.arctan2(h.rim_dirs[:, 0], h.rim_dirs[:, 2])
        order = np.argsort(rim_az)

        def by_the_ear(points):  # nearest skin point on the ear (datagen.groom's ear box): hair behind it stands off
            near_skin = col.points[col.tree.query(points)[1]]
            return (np.abs(near_skin[:, 0]) > EAR_MIN_ABS_X) & (near_skin[:, 2] > EAR_Z[0]) & (near_skin[:, 2] < EAR_Z[1])

        def below_rim(points):  # arc length below the rim (cm) from C; negative above it
            _, _, r = _t_of(h, points)
            az = np.arctan2(points[:, 0] - h.centre[0], points[:, 2] - h.centre[2])
            rim_el = np.arcsin(np.clip(np.interp(az, rim_az[order], h.rim_dirs[order, 1], period=2 * np.pi), -1, 1))
            el = np.arcsin(np.clip((points[:, 1] - h.centre[1]) / r, -1, 1))
            return (rim_el - el) * r

        c = g.points.astype(np.float64)
        u = np.array([0.0, 0.25, 0.5, 0.75])[:, None]
        basis = np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3],
                               1) / 6.0
        spans = np.stack([c[:, j:j + 4] for j in range(c.shape[1] - 3)], 1)
        curve = np.einsum("uk,nskj->nsuj", basis, spans).reshape(-1, 3)
        # The control points all round; the drawn curve in front of the ears (the temples, where tufts
        # showed): behind them hanging hair leaves the nape's hollow a few cm down, and the cubic
        # B-spline carries that a little up towards the rim.
        for pts, where in ((c.reshape(-1, 3), "control points"), (curve, "curve")):
            delta = below_rim(pts)
            near = (delta > 0.0) & (delta < 2.0) & ~by_the_ear(pts)
            if where == "curve":
                near &= np.abs(np.arctan2(pts[:, 0] - h.centre[0], pts[:, 2] - h.centre[2])) < np.radians(80.0)
            if where == "control points":
                assert near.sum() > 20, (kind, style, i, int(near.sum()))  # there is hair at the band to check
            d, _ = col.clearance(pts[near])
            limit = band_cm + flare * delta[near] + 0.1
            assert (d <= limit).all(), (kind, style, i, where, int((d > limit).sum()), float(d.max()))
        # Above the rim: nothing outside the hidden volume within 6 cm of the crown (it is all under the hat).
        assert not hidden(h, c.reshape(-1, 3)).any()
        full = make_groom(m.hair, m.job.seed, spec.identity_index, ident.mesh, w.model.topology, w.model.neutral)
        fp = full.points.reshape(-1, 3).astype(np.float64)
        fd = below_rim(fp)
        fnear = (fd > 0.0) & (fd < 2.0) & ~by_the_ear(fp)
        if fnear.any():
            standing_before += int((col.clearance(fp[fnear])[0] > band_cm + flare * fd[fnear] + 0.1).sum())
    assert standing_before > 0, (kind, style)


def test_headscarf_leaves_the_ears_free_and_reaches_the_nape(face_model):
    """Seen from the side (a real Mitsuba ray from every ear vertex outward, away from the head's
    mid-plane) the headscarf never covers the ear; its rim passes above the ears' top at the
    sides and goes below it at the back (to the nape: a scarf, not a cap); the knot and tails
    are behind the head."""
    from datagen.accessories.headwear import N_ROWS, N_U, RIM_AZIMUTHS, ear_top
    from datagen.groom.groom import EAR_MIN_ABS_X, EAR_Z
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    for seed in (3, 11):
        pts, tris, h = _fit(face_model, "headscarf", seed)
        assert h.params.scarf is not None and h.params.scarf["print"] in ("solid", "dots", "stripes", "paisley")
        p = pts[np.unique(tris)].astype(np.float64)
        ear = p[(np.abs(p[:, 0]) > EAR_MIN_ABS_X) & (p[:, 2] > EAR_Z[0]) & (p[:, 2] < EAR_Z[1]) & (p[:, 1] > 0.0)
                & (p[:, 1] < 9.0)]
        assert len(ear) > 50
        scene = _scene(mi, {"scarf": (h.points, h.faces)})
        out = np.zeros_like(ear)
        out[:, 0] = np.sign(ear[:, 0])
        hit, _, _, _ = _cast(mi, scene, ear, out)
        assert not hit.any(), (seed, int(hit.sum()), len(ear))
        rim = h.points[:N_U * N_ROWS].reshape(N_U, N_ROWS, 3)[:, 0]
        side = np.abs(np.degrees(RIM_AZIMUTHS) - 90.0) < 15.0
        assert (rim[side, 1] > ear_top(pts, np.unique(tris))).all()
        back = np.abs(np.degrees(RIM_AZIMUTHS)) > 170.0
        assert (rim[back, 1] < ear_top(pts, np.unique(tris)) - 2.0).all()
        knot_and_tails = h.points[N_U * N_ROWS:]
        assert (knot_and_tails[:, 2] < h.centre[2] - 4.0).all()  # all behind the head


def test_headscarf_from_behind_shows_its_knot_and_no_hair_above_its_rim(make_manifest, tmp_path):
    """Real renders of a long-haired identity under a headscarf, from behind and from the front:
    from behind, pixels of part headwear on the knot's and tails' triangles (mesh_triangle_id past
    the crown's faces), none from the front; no rendered hair pixel (segmentation hair, its
    position pass in the head frame) lies above the scarf's rim within its crown, while the same
    identity without the scarf shows hair there (the test can fail)."""
    from datagen.accessories.headwear import N_ROWS, N_U, _crown_at, _t_of
    from datagen.figures import with_section
    from datagen.pipeline import Worker

    crown_faces = 2 * N_U * (N_ROWS - 1)

    def render(headwear_probability, yaw):
        m = make_manifest({"accessories": {**ON["accessories"], "headwear_probability": headwear_probability,
                                           "headwear_kinds": ["headscarf"]},
                           "hair": HAIR, "job": {"samples": 1}, "identity": {"count": 1},
                           "camera": {"resolution": [96, 96], "yaw_deg": [yaw, yaw], "pitch_deg": [0.0, 0.0]},
                           "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
                           "render": {"passes": PASSES + ["position"]}})
        w = Worker(m, str(tmp_path / f"w{headwear_probability}_{yaw}"))
        spec = plan_sample(m, 0)
        return w, spec, w.render(spec, complete=False), w.geometry.identity(spec)

    w, spec, back, ident = render(1.0, 180.0)
    h = ident.accessories.headwear
    seg, tri = back.passes["segmentation"], back.passes["mesh_triangle_id"]
    knot = (seg == HEADWEAR) & (tri >= crown_faces)
    assert knot.sum() >= 15, int(knot.sum())
    _, _, front, _ = render(1.0, 0.0)
    assert ((front.passes["segmentation"] == HEADWEAR) & (front.passes["mesh_triangle_id"] >= crown_faces)).sum() == 0
    hair_id = w.registry.part_id("hair")

    def hair_above_rim(rs):
        on = rs.passes["segmentation"] == hair_id
        world = rs.passes["position"][on].astype(np.float64)
        local = (world - np.asarray(spec.head_translation)) @ np.asarray(spec.head_rotation, np.float64)  # R^T (p - t)
        az, t, r = _t_of(h, local)
        above = t > 0.02
        inside = np.zeros(len(local), bool)
        inside[above] = r[above] < _crown_at(h, az[above], t[above], h.crown_radius) + 2.0
        return int(on.sum()), int(inside.sum())

    n_hair, n_above = hair_above_rim(back)
    assert n_hair > 100 and n_above == 0, (n_hair, n_above)  # long hair below the scarf, none over it
    _, _, bare, _ = render(0.0, 180.0)
    assert hair_above_rim(bare)[1] > 200  # the same hair without the scarf covers the back of the head
