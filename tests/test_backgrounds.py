"""Backgrounds ([background], datagen.backgrounds, render/contributors/background.py): user
backplates seen by the camera rays that miss the subject, their fill light, the procedural set
with real depth, the bad-input rules, and the zero-cost default. Plates are made here, in tmp
dirs; every render is a real Mitsuba render at 48-64 px."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right"]
PASSES = ["beauty", "alpha", "skin_mask", "segmentation", "depth", "normal", "albedo", "triangle_id",
          "barycentric", "uv", "position", "part_masks"]


def write_plate(path: Path, w: int = 96, h: int = 72, top=(0.9, 0.3, 0.2), bottom=(0.1, 0.2, 0.6)) -> np.ndarray:
    """A plate with a vertical colour gradient and a checker (sRGB 8-bit), written by Mitsuba's
    own writer (PNG or JPEG by suffix); returns the sRGB values in [0, 1]."""
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba()
    t = np.linspace(0, 1, h)[:, None, None]
    img = (1 - t) * np.asarray(top) + t * np.asarray(bottom)
    img = np.broadcast_to(img, (h, w, 3)).copy()
    yy, xx = np.mgrid[0:h, 0:w]
    img[((xx // 12 + yy // 12) % 2) == 0] *= 0.7
    u8 = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
    mi.Bitmap(u8, mi.Bitmap.PixelFormat.RGB).write(str(path))
    return u8 / 255.0


@pytest.fixture(scope="module")
def plate_dir():
    d = Path(tempfile.mkdtemp(prefix="datagen-plates-"))
    write_plate(d / "red_top.png")
    write_plate(d / "blue_top.jpg", top=(0.1, 0.2, 0.7), bottom=(0.5, 0.45, 0.4))
    return d


def _bg(kinds, plate_dir=None, **kw):
    return {"background": {"kinds": kinds, **({"backplate_dir": str(plate_dir)} if plate_dir else {}), **kw}}


# ------------------------------------------------------------------------------------ bad input
def test_backplate_folder_rules_name_the_field(make_manifest, tmp_path, plate_dir):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"background\.backplate_dir: got ''.*existing folder"):
        make_manifest(_bg({"backplate": 1.0}))
    with pytest.raises(ManifestError, match=r"background\.backplate_dir: got .*no-such.*existing folder"):
        make_manifest(_bg({"backplate": 1.0}, tmp_path / "no-such"))
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("not a photo")
    with pytest.raises(ManifestError, match=r"background\.backplate_dir: .*at least one \.jpg, \.jpeg or \.png"):
        make_manifest(_bg({"backplate": 1.0}, tmp_path / "empty"))
    (tmp_path / "file.png").write_bytes(b"x")
    with pytest.raises(ManifestError, match=r"background\.backplate_dir"):
        make_manifest(_bg({"backplate": 1.0}, tmp_path / "file.png"))
    # The folder is only checked when backplates can be drawn.
    assert make_manifest(_bg({"environment": 0.5, "set": 0.5}, tmp_path / "no-such")).background.kinds["set"] == 0.5
    assert make_manifest(_bg({"backplate": 1.0}, plate_dir)).background.backplate_dir == str(plate_dir)


def test_background_kinds_are_probabilities_of_known_names(make_manifest, plate_dir):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"background\.kinds\.sky.*one of \['environment', 'backplate', 'set'\]"):
        make_manifest(_bg({"sky": 1.0}))
    with pytest.raises(ManifestError, match=r"background\.kinds\.set: got 1\.5; allowed: a probability in \[0, 1\]"):
        make_manifest(_bg({"set": 1.5, "environment": -0.5}))
    with pytest.raises(ManifestError, match=r"background\.kinds.*sum to 1"):
        make_manifest(_bg({"set": 0.5}))


def test_sequences_whose_camera_moves_refuse_backplates(make_manifest, plate_dir):
    from datagen.errors import ManifestError

    seq = {"job": {"samples": 4, "shard_size": 2}, "sequence": {"frames": 2, "vary": ["expression", "camera"]}}
    with pytest.raises(ManifestError, match=r"background\.kinds.*camera moves.*'environment' or 'set'"):
        make_manifest({**seq, **_bg({"backplate": 0.5, "set": 0.5}, plate_dir)})
    # The set has depth: it is allowed, and so are plates when only the expression moves.
    make_manifest({**seq, **_bg({"set": 1.0})})
    make_manifest({**seq, "sequence": {"frames": 2, "vary": ["expression", "head_pose"]},
                   **_bg({"backplate": 1.0}, plate_dir)})
    # Capture modes move the camera (handheld) or view from several places (rig) without 'camera' in vary.
    for capture in ("handheld", "rig"):
        with pytest.raises(ManifestError, match=rf"background\.kinds.*sequence\.capture = '{capture}'.*no parallax"):
            make_manifest({"job": {"samples": 4, "shard_size": 4}, "identity": {"count": 1},
                           "sequence": {"frames": 4, "rig_cameras": 2, "capture": capture, "vary": ["expression"]},
                           **_bg({"backplate": 1.0}, plate_dir)})


def test_backplates_need_the_deterministic_renderer(make_manifest, plate_dir):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"render\.deterministic"):
        make_manifest({"render": {"deterministic": False}, **_bg({"backplate": 1.0}, plate_dir)})


def test_cli_missing_backplate_folder_exits_2_before_rendering(tmp_path, face_model_path):
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"job": {"samples": 1}, "identity": {"count": 1},
                             "face_model": {"path": str(face_model_path)},
                             "background": {"kinds": {"backplate": 1.0}, "backplate_dir": "plates"}}))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "datagen.cli", "run", str(m), "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    # Relative to the manifest's folder, like every path field.
    assert f"background.backplate_dir: got '{tmp_path / 'plates'}'" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


# ------------------------------------------------------------------------------------ sampling
def test_default_manifest_draws_no_background_and_adds_nothing(make_manifest, face_model):
    from datagen.render.contributors import build_contributors
    from datagen.sampling import STAGE_BACKGROUND, plan_sample
    from datagen.stages import build_registry

    assert STAGE_BACKGROUND == 23
    m = make_manifest()
    spec = plan_sample(m, 0)
    assert spec.background is None and "background" not in spec.record()
    assert not [c for c in build_contributors(m, face_model.topology) if c.name == "background"]
    parts = build_registry(m, face_model.topology).parts
    assert "background" not in parts and "set" not in parts


def test_backplate_choice_is_seeded_and_sequences_share_one(make_manifest, plate_dir):
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 8, "shard_size": 4}, **_bg({"backplate": 1.0}, plate_dir)})
    recs = [plan_sample(m, i).background for i in range(8)]
    assert recs == [plan_sample(m, i).background for i in range(8)]  # a pure function of (m, i)
    assert {Path(r["plate"]).name for r in recs} == {"red_top.png", "blue_top.jpg"}
    assert all(r["fill"] == "sh2" and r["hdr"] is None for r in recs)
    assert all(plan_sample(m, i).lights[0]["source"] == "backplate_sh" for i in range(8))
    seq = make_manifest({"job": {"samples": 8, "shard_size": 4}, "identity": {"count": 2},
                         "sequence": {"frames": 4, "vary": ["expression", "lights"]}, **_bg({"backplate": 1.0}, plate_dir)})
    frames = [plan_sample(seq, i).background for i in range(8)]
    assert frames[0] == frames[1] == frames[2] == frames[3] and frames[4] == frames[7]
    # A camera that moves through a sequence sees one room: the set is fixed in world space.
    moving = make_manifest({"job": {"samples": 8, "shard_size": 4}, "identity": {"count": 2},
                            "sequence": {"frames": 4, "vary": ["camera"]}, **_bg({"set": 1.0})})
    specs = [plan_sample(moving, i) for i in range(4)]
    assert all(s.background == specs[0].background for s in specs)
    eyes = [s.camera.world_from_camera[:3, 3] for s in specs]
    assert np.linalg.norm(eyes[0] - eyes[3]) > 1.0  # the camera did move


def test_set_encloses_every_camera_and_light_the_manifest_allows(make_manifest):
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 12, "shard_size": 4}, "lights": {"point": {"count": [2, 2]}},
                       **_bg({"set": 1.0})})
    for i in range(12):
        spec = plan_sample(m, i)
        room = spec.background["room"]
        lo = np.array([room["x"][0], room["y"][0], room["z"][0]])
        hi = np.array([room["x"][1], room["y"][1], room["z"][1]])
        pts = [spec.camera.world_from_camera[:3, 3]] + [np.asarray(l["position"]) for l in spec.lights
                                                       if l["type"] == "point"]
        pts += [np.asarray(l["to_world"])[:3, 3] for l in spec.lights if l["type"] == "area"]
        for p in pts:
            assert np.all(p > lo + 20) and np.all(p < hi), (i, p, lo, hi)
        assert room["z"][0] < -100  # the back wall is well behind the head
        # The window lies on its wall, inside it, and emits into the room.
        win = spec.background["window"]
        T = np.asarray(win["to_world"])
        c, n = T[:3, 3], T[:3, 2]
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0) and (c + 100 * n - c) @ ((lo + hi) / 2 - c) > 0
        corners = [c + a * T[:3, 0] * win["width"] / 2 + b * T[:3, 1] * win["height"] / 2 for a in (-1, 1) for b in (-1, 1)]
        assert all(np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6) for q in corners)
        assert min(np.min(np.abs(c - lo)), np.min(np.abs(c - hi))) == pytest.approx(0.5)


# ------------------------------------------------------------------------------------ renders
@pytest.fixture(scope="module")
def bg_worker(make_manifest, plate_dir):
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 8, "shard_size": 4}, "camera": {"resolution": [64, 64]},
                       "render": {"spp": 4, "parts": PARTS, "passes": PASSES},
                       **_bg({"backplate": 0.5, "set": 0.5}, plate_dir, set_boxes=[4, 6])})
    w = Worker(m, tempfile.mkdtemp())
    w.ensure_dataset_files()
    return w


def _first(m, kind):
    from datagen.sampling import plan_sample

    return next(plan_sample(m, i) for i in range(m.job.samples) if plan_sample(m, i).background["kind"] == kind)


def test_parts_are_registered_with_their_ids(bg_worker):
    assert bg_worker.registry.part_id("background") == 87 and bg_worker.registry.part_id("set") == 88
    assert bg_worker.registry.owner_of_part("set") == "background"


def test_backplate_is_what_the_camera_samples_that_miss_see(bg_worker):
    from datagen.colour import REC709_LUMA
    from datagen.render.backplate import SUPERSAMPLE, frame_plate

    w = bg_worker
    spec = _first(w.m, "backplate")
    rs = w.render(spec, complete=False)
    assert rs.status == "ok", rs.reason
    p, r = rs.passes, w.renderer
    bgc = next(c for c in w.render_stage.contributors if c.name == "background")
    seg, depth = p["segmentation"], p["depth"]
    plate_px = seg == 87
    # Ground truth: the plate's label exactly where the pixel centre reaches no surface; no depth.
    assert 0.2 < plate_px.mean() < 0.9
    assert np.array_equal(plate_px, (depth == 0) & (p["triangle_id"] < 0))
    assert np.all(p["normal"][plate_px] == 0) and np.all(p["position"][plate_px] == 0)
    assert np.array_equal(p["visible"]["background"] > 0.5, plate_px)
    assert np.all(p["amodal"]["background"] == 1.0)
    # Beauty: the subject's samples plus the plate's radiance the missed samples saw.
    inner = p["alpha"] == 1
    inner[1:-1, 1:-1] &= inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
    assert r.backplate is not None and inner.sum() > 200 and np.all(r.backplate[inner] == 0)
    ref = frame_plate(spec.background["plate"], (64, 64), spec.background["crop"]) * bgc.plate_exposure
    ref = ref.reshape(64, SUPERSAMPLE, 64, SUPERSAMPLE, 3).mean(axis=(1, 3))
    clear = p["alpha"] == 0
    clear[1:-1, 1:-1] &= clear[:-2, 1:-1] & clear[2:, 1:-1] & clear[1:-1, :-2] & clear[1:-1, 2:]
    assert clear.sum() > 200
    np.testing.assert_allclose(p["beauty"][clear], r.backplate[clear], rtol=0, atol=1e-6)
    lum = lambda a: a @ REC709_LUMA  # noqa: E731
    rel = np.abs(lum(p["beauty"][clear]) - lum(ref[clear])) / np.maximum(lum(ref[clear]), 1e-4)
    assert np.median(rel) < 0.05, np.median(rel)
    # Silhouette pixels blend: the plate's share follows the part of the pixel the subject misses.
    edge = (p["alpha"] > 0.2) & (p["alpha"] < 0.8)
    share = lum(r.backplate[edge]) / np.maximum(lum(ref[edge]), 1e-4)
    assert edge.sum() > 20 and abs(np.mean(share) - np.mean(1 - p["alpha"][edge])) < 0.15
    # Exposed like the subject: the plate's radiance scale is the environment's.
    assert bgc.plate_exposure == pytest.approx(spec.lights[0]["radiance_scale"])


def test_spherical_harmonic_fill_follows_the_plate(bg_worker, plate_dir):
    from datagen.render.environment import environment_image
    from datagen.sampling import plan_sample

    m = bg_worker.m
    specs = [plan_sample(m, i) for i in range(m.job.samples)]
    for spec in specs:
        if spec.background["kind"] != "backplate":
            continue
        env = environment_image(spec.lights[0], 64, 32) / spec.lights[0]["radiance_scale"]
        up, down = env[:12].reshape(-1, 3).mean(0), env[-12:].reshape(-1, 3).mean(0)
        ratio = up / down  # the fill keeps the plate's vertical colour gradient
        if spec.background["plate"].endswith("red_top.png"):  # red above, blue below
            assert up[0] > up[2] and ratio[0] > 1 > ratio[2], (up, down)
        else:  # blue above, warm grey below
            assert up[2] > up[0] and ratio[2] > 1 > ratio[0], (up, down)
        assert np.all(env >= 0) and np.isfinite(env).all()
        # Degree 0 carries the plate's mean (linear), at the grey-world level: mean / 0.18.
        from datagen.render.backplate import GREY_WORLD, _env_directions, load_plate

        _, dw = _env_directions(64, 32)
        sphere_mean = (env.reshape(-1, 3) * dw[:, None]).sum(0) / dw.sum()
        plate_mean = load_plate(spec.background["plate"]).reshape(-1, 3).mean(0)
        np.testing.assert_allclose(sphere_mean, plate_mean / GREY_WORLD, rtol=0.25)


def test_paired_hdr_lights_the_plate_and_sets_its_exposure(make_manifest, tmp_path):
    from datagen.colour import REC709_LUMA
    from datagen.io.exr import write_rgb_texture
    from datagen.render.contributors.background import BackgroundContributor
    from datagen.sampling import plan_sample

    write_plate(tmp_path / "room.png")
    write_rgb_texture(tmp_path / "room.exr", np.full((16, 32, 3), 0.5, np.float32))
    m = make_manifest({"camera": {"resolution": [48, 48]}, **_bg({"backplate": 1.0}, tmp_path)})
    spec = plan_sample(m, 0)
    assert spec.background["hdr"] == str(tmp_path / "room.exr") and spec.background["fill"] == "hdr"
    env = spec.lights[0]
    assert env["source"] == "hdr" and env["hdr_path"] == str(tmp_path / "room.exr")
    c = BackgroundContributor(m.background, m.lights.environment.resolution)
    plate = c._plate(spec, spec.background)
    mean = float(np.mean(plate.reshape(-1, 3) @ REC709_LUMA))
    assert mean == pytest.approx(0.5 * env["radiance_scale"], rel=1e-3)


def test_set_has_real_depth_and_exact_ground_truth(bg_worker):
    from datagen.render.contributors.background import set_geometry

    w = bg_worker
    spec = _first(w.m, "set")
    rs = w.render(spec, complete=False)
    p = rs.passes
    s = p["segmentation"] == 88
    assert s.sum() > 0.3 * s.size and np.all(p["segmentation"] != 87)
    assert np.all(p["depth"][s] > 50) and np.all(p["triangle_id"][s] == -1)
    assert np.array_equal(p["visible"]["set"] > 0.5, s) and np.all(p["amodal"]["set"][s] > 0.5)
    # Every set pixel lies on one of the set's faces (or the window) and has that face's normal
    # and colour: the casts hit the geometry the record describes.
    pos, col = set_geometry(spec.background, w.m.background.set_boxes[1])
    quads, cols = pos.reshape(-1, 4, 3).astype(np.float64), col.reshape(-1, 4, 3)[:, 0]
    x, n, a = p["position"][s].astype(np.float64), p["normal"][s], p["albedo"][s]
    on_face = np.zeros(len(x), bool)
    win = spec.background["window"]
    for q, c in zip(quads, cols):
        lo, hi = q.min(0) - 1e-2, q.max(0) + 1e-2
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        flat = np.argmin(hi - lo)
        good = inside & (np.abs(np.abs(n[:, flat]) - 1) < 1e-4)
        on_face |= good & np.all(np.abs(a - c) < 1e-3, axis=1)
    loc = (x - np.asarray(win["to_world"])[:3, 3]) @ np.asarray(win["to_world"])[:3, :3]  # rigid frame
    in_window = (np.abs(loc[:, 0]) <= win["width"] / 2 + 1e-2) & (np.abs(loc[:, 1]) <= win["height"] / 2 + 1e-2) \
        & (np.abs(loc[:, 2]) < 1e-2)
    assert np.all(on_face | in_window), np.sum(~(on_face | in_window))
    # Depth is the camera-space Z of the position.
    cfw = spec.camera.camera_from_world
    np.testing.assert_allclose(x @ cfw[2, :3] + cfw[2, 3], p["depth"][s], rtol=1e-5, atol=1e-3)
    # The next sample without the set parks it: nothing of it is left in view.
    other = _first(w.m, "backplate")
    rs2 = w.render(other, complete=False)
    assert not np.any(rs2.passes["segmentation"] == 88)


def test_a_plate_that_fails_to_decode_quarantines_its_sample_and_the_job_validates(make_manifest, tmp_path):
    from datagen.executors.local import run_job
    from datagen.io.exr import read_exr
    from datagen.validate import validate_dataset

    plates = tmp_path / "plates"
    plates.mkdir()
    write_plate(plates / "good.png")
    (plates / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not a JPEG")
    m = make_manifest({"job": {"samples": 6, "shard_size": 3}, "identity": {"count": 2},
                       "camera": {"resolution": [48, 48]}, "render": {"spp": 2, "parts": PARTS, "passes": PASSES},
                       **_bg({"backplate": 0.7, "set": 0.3}, plates, set_boxes=[2, 3])})
    root = tmp_path / "ds"
    summary = run_job(m, root)
    assert summary.shards_committed == 2
    recs = [s for f in sorted(root.glob("shards/*/index.json")) for s in json.loads(f.read_text())["samples"]]
    kinds = [(r["params"]["background"]["kind"], Path(r["params"]["background"].get("plate", "")).name) for r in recs]
    broken = [r for r, k in zip(recs, kinds) if k[1] == "broken.jpg"]
    fine = [r for r, k in zip(recs, kinds) if k[1] != "broken.jpg"]
    assert broken and fine, kinds
    for r in broken:
        assert r["status"] == "quarantined" and "broken.jpg" in r["reason"] and "cannot decode" in r["reason"]
        assert not r["files"]
    assert all(r["status"] == "ok" for r in fine)
    assert summary.samples_quarantined == len(broken)
    header = json.loads((root / "dataset.json").read_text())
    assert header["legend"]["parts"]["background"] == 87 and header["legend"]["parts"]["set"] == 88
    assert "backgrounds" in header["legend"]
    for r, (kind, _) in zip(recs, kinds):
        if r["status"] != "ok":
            continue
        exr = next(root.glob(f"shards/*/{r['files']['exr']['path']}"))
        layers, _ = read_exr(exr)
        want = 87 if kind == "backplate" else 88
        assert np.any(layers["segmentation"] == want), kind
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    # The set is in the USD (/World/Set): its pixels are re-cast from the stage, none skipped.
    by_index = {s.index: s for s in rep.samples}
    assert any(r["status"] == "ok" and kind == "set" for r, (kind, _) in zip(recs, kinds)), kinds
    for r, (kind, _) in zip(recs, kinds):
        if r["status"] == "ok" and kind == "set":
            c = by_index[r["index"]].checks
            assert c["segmentation_rederived_skipped_pixels"] == 0, c
            assert c["segmentation_rederived_mismatch_fraction"] <= 0.002, c


def test_backgrounds_manifest_runs_at_ci_size_with_generated_plates(make_manifest, tmp_path):
    """manifests/backgrounds.toml at CI size (48², 3 samples, no hair), its backplate option
    switched on with plates `datagen backgrounds plates` renders (procedural rooms)."""
    import tomllib

    from datagen.executors.local import run_job
    from datagen.render.plates import render_plates
    from datagen.validate import validate_dataset

    plates = render_plates(tmp_path / "plates", count=2, width=64, height=48, spp=4)
    assert [p.name for p in plates] == ["plate_000.png", "plate_001.png"]
    d = tomllib.loads((REPO / "manifests" / "backgrounds.toml").read_text())
    assert d["background"]["kinds"] == {"environment": 0.25, "set": 0.75}
    d["job"].update({"samples": 3, "shard_size": 3})
    d["camera"]["resolution"] = [48, 48]
    d["appearance"]["texture_resolution"] = 128
    d["render"]["spp"] = 2
    d["hair"]["enabled"] = False
    d["background"].update(kinds={"environment": 0.2, "backplate": 0.4, "set": 0.4}, backplate_dir=str(tmp_path / "plates"))
    m = make_manifest(d)
    summary = run_job(m, tmp_path / "ds")
    assert summary.samples_quarantined == 0
    assert validate_dataset(tmp_path / "ds").ok


def test_environment_background_is_exposed_like_the_subject(make_manifest, tmp_path):
    """Today's default: the pixels behind the subject are the lighting environment's own
    radiance along the camera ray (same units as the light on the skin, so one exposure shows
    both), labelled 0 with no depth."""
    from datagen.pipeline import Worker
    from datagen.render.passes import pixel_rays
    from datagen.render.backplate import SUPERSAMPLE, lookup
    from datagen.sampling import plan_sample

    m = make_manifest({"camera": {"resolution": [48, 48]}, "render": {"spp": 4, "parts": PARTS, "passes": PASSES},
                       "lights": {"environment": {"sources": ["studio"]}}})
    w = Worker(m, tmp_path)
    spec = plan_sample(m, 0)
    rs = w.render(spec, complete=False)
    p = rs.passes
    clear = p["alpha"] == 0
    clear[1:-1, 1:-1] &= clear[:-2, 1:-1] & clear[2:, 1:-1] & clear[1:-1, :-2] & clear[1:-1, 2:]
    assert clear.sum() > 100 and np.all(p["segmentation"][clear] == 0) and np.all(p["depth"][clear] == 0)
    env, rot = rs.env_image, np.radians(spec.lights[0]["rotation_deg"])
    _, d = pixel_rays(spec.camera, 48, 48)
    R = np.array([[np.cos(rot), 0, np.sin(rot)], [0, 1, 0], [-np.sin(rot), 0, np.cos(rot)]])
    loc = d @ R  # world -> the map's frame
    u = (np.arctan2(loc[:, 0], -loc[:, 2]) % (2 * np.pi)) / (2 * np.pi)
    v = np.arccos(np.clip(loc[:, 1], -1, 1)) / np.pi
    h, wd = env.shape[:2]
    want = lookup(np.pad(env, ((0, 0), (0, 1), (0, 0)), mode="wrap"), u * wd / SUPERSAMPLE, v * h / SUPERSAMPLE)
    got = p["beauty"].reshape(-1, 3)
    rel = np.abs(got - want).sum(1) / want.sum(1)
    assert np.median(rel[clear.ravel()]) < 0.05, np.median(rel[clear.ravel()])


def test_hair_strands_blend_with_the_plate_per_camera_sample(make_manifest, plate_dir, tmp_path):
    """Thin strands cover parts of pixels: there the missed samples see the plate and the rest
    the hair, so the plate's share is between 0 and 1, not a hard matte."""
    from datagen.colour import REC709_LUMA
    from datagen.pipeline import Worker
    from datagen.render.backplate import SUPERSAMPLE, frame_plate
    from datagen.sampling import plan_sample

    hair = {"enabled": True, "strands": [1500, 2500], "guides": 64, "points_per_strand": 10, "radius_cm": [0.02, 0.03],
            "styles": ["long"], "pattern_probabilities": {"none": 1.0}}
    m = make_manifest({"camera": {"resolution": [64, 64]}, "render": {"spp": 16, "parts": PARTS, "passes": PASSES},
                       "hair": hair, **_bg({"backplate": 1.0}, plate_dir)})
    w = Worker(m, tmp_path)
    spec = plan_sample(m, 0)
    rs = w.render(spec, complete=False)
    p, r = rs.passes, w.renderer
    bgc = next(c for c in w.render_stage.contributors if c.name == "background")
    ref = frame_plate(spec.background["plate"], (64, 64), spec.background["crop"]) * bgc.plate_exposure
    ref = ref.reshape(64, SUPERSAMPLE, 64, SUPERSAMPLE, 3).mean(axis=(1, 3)) @ REC709_LUMA
    share = (r.backplate @ REC709_LUMA) / np.maximum(ref, 1e-6)
    strands = (p["segmentation"] == 64) & (p["alpha"] < 1)
    assert strands.sum() > 10
    partial = strands & (share > 0.02) & (share < 0.98)
    assert partial.sum() > 0.3 * strands.sum(), (partial.sum(), strands.sum())
    # and the pixel's beauty is the hair's samples plus that share of the plate
    assert np.all(p["beauty"][partial] >= r.backplate[partial] - 1e-6)
