"""Manifest schema: every bad value is a ManifestError naming the full field path, the value and
what is allowed; the CLI turns it into exit code 2 without writing anything; TOML and JSON are
one schema; defaults resolve to a fixed point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from datagen.errors import ManifestError
from datagen.manifest import Manifest, load_manifest, parse_manifest

REPO = Path(__file__).resolve().parent.parent

# (manifest dict, field path, repr of the value in the message, text of what is allowed)
BAD = [
    # unknown keys at several depths
    ({"jobb": {}}, "jobb", "{}", "no such field"),
    ({"job": {"sample": 3}}, "job.sample", "3", "known fields: ['name', 'output', 'samples', 'seed', 'shard_size']"),
    ({"lights": {"point": {"colour": 1}}}, "lights.point.colour", "1", "no such field"),
    ({"lights": {"environment": {"hdr": "x"}}}, "lights.environment.hdr", "'x'", "'hdr_dir'"),
    # wrong types
    ({"job": {"samples": "8"}}, "job.samples", "'8'", "an integer"),
    ({"job": {"samples": True}}, "job.samples", "True", "an integer"),
    ({"job": {"seed": 1.5}}, "job.seed", "1.5", "an integer"),
    ({"render": {"subsurface": "yes"}}, "render.subsurface", "'yes'", "true or false"),
    ({"render": {"subsurface_scale": "big"}}, "render.subsurface_scale", "'big'", "a finite number"),
    ({"render": {"subsurface_scale": float("nan")}}, "render.subsurface_scale", "nan", "a finite number"),
    ({"camera": {"resolution": [64.0, 64]}}, "camera.resolution", "[64.0, 64]", "two integers"),
    ({"camera": {"fov_deg": 20}}, "camera.fov_deg", "20", "[lo, hi]"),
    ({"camera": {"fov_deg": [10, "20"]}}, "camera.fov_deg", "[10, '20']", "[lo, hi]"),
    ({"lights": {"point": {"count": [0.5, 1]}}}, "lights.point.count", "[0.5, 1]", "two integers"),
    ({"job": "fast"}, "job", "'fast'", "a table"),
    ({"expression": {"ranges": [1, 2]}}, "expression.ranges", "[1, 2]", "a table of name = [lo, hi]"),
    # out of range
    ({"job": {"seed": -1}}, "job.seed", "-1", "[0, 9223372036854775807]"),
    ({"job": {"shard_size": 0}}, "job.shard_size", "0", "[1, 100000]"),
    ({"render": {"spp": 100000}}, "render.spp", "100000", "[1, 65536]"),
    ({"expression": {"sparsity": 1.5}}, "expression.sparsity", "1.5", "[0.0, 1.0]"),
    ({"camera": {"resolution": [8, 64]}}, "camera.resolution", "[8, 64]", "[16, 8192]"),
    ({"camera": {"fov_deg": [0.5, 20.0]}}, "camera.fov_deg[0]", "0.5", "[1.0, 150.0]"),
    ({"lights": {"area": {"count": [0, 9]}}}, "lights.area.count[1]", "9", "[0, 8]"),
    ({"expression": {"ranges": {"jawOpen": [0.0, 1.5]}}}, "expression.ranges.jawOpen[1]", "1.5", "[0.0, 1.0]"),
    ({"render": {"keep_region": [[0, 99999]]}}, "render.keep_region[0][1]", "99999", "[0, 26718]"),
    ({"appearance": {"texture_resolution": 100}}, "appearance.texture_resolution", "100", "[128, 256, 512, 1024, 2048]"),
    ({"render": {"sampler": "sobol"}}, "render.sampler", "'sobol'", "'multijitter'"),
    # lo > hi
    ({"head_pose": {"yaw_deg": [10.0, -10.0]}}, "head_pose.yaw_deg", "[10.0, -10.0]", "lo <= hi"),
    ({"lights": {"point": {"count": [2, 1]}}}, "lights.point.count", "[2, 1]", "lo <= hi"),
    ({"expression": {"ranges": {"jawOpen": [0.6, 0.2]}}}, "expression.ranges.jawOpen", "[0.6, 0.2]", "lo <= hi"),
    ({"appearance": {"ranges": {"melanin": [0.5, 0.1]}}}, "appearance.ranges.melanin", "[0.5, 0.1]", "lo <= hi"),
    # unknown names
    ({"render": {"passes": ["beauty", "normals"]}}, "render.passes[1]", "'normals'", "'normal'"),
    ({"render": {"passes": ["depth", "depth"]}}, "render.passes", "['depth', 'depth']", "without repeats"),
    ({"render": {"parts": ["face", "eye_blend"]}}, "render.parts[1]", "'eye_blend'", "'head_neck'"),
    ({"render": {"parts": ["head_neck"]}}, "render.parts", "['head_neck']", "includes 'face'"),
    ({"expression": {"presets": ["smile", "grin"]}}, "expression.presets[1]", "'grin'", "'jaw_open'"),
    ({"expression": {"ranges": {"jawOpenWide": [0.0, 0.5]}}}, "expression.ranges.jawOpenWide", "'jawOpenWide'", "'jawOpen'"),
    ({"appearance": {"ranges": {"freckles_xx": [0.0, 0.5]}}}, "appearance.ranges.freckles_xx", "'freckles_xx'", "'melanin'"),
    ({"lights": {"environment": {"sources": ["sky", "moon"]}}}, "lights.environment.sources[1]", "'moon'", "'studio'"),
    ({"lights": {"environment": {"sources": []}}}, "lights.environment.sources", "[]", "at least one"),
    # cross-field checks
    ({"lights": {"environment": {"sources": ["hdr"]}}}, "lights.environment.hdr_dir", "''", "when 'hdr' is in sources"),
    ({"lights": {"environment": {"sources": ["hdr"], "hdr_dir": "/nonexistent/maps"}}},
     "lights.environment.hdr_dir", "'/nonexistent/maps'", "at least one .exr or .hdr"),
    ({"job": {"samples": 3}, "identity": {"count": 4}}, "identity.count", "4", "at most job.samples (3)"),
    ({"render": {"passes": ["depth"], "denoise": True}}, "render.denoise", "True", "'beauty' is in render.passes"),
]


@pytest.mark.parametrize("data, path, value, allowed", BAD, ids=[b[1] + "-" + str(i) for i, b in enumerate(BAD)])
def test_bad_manifest_names_path_value_and_allowed(data, path, value, allowed):
    with pytest.raises(ManifestError) as ei:
        parse_manifest(data)
    e = ei.value
    assert e.path == path
    msg = str(e)
    assert msg.startswith(f"{path}: got {value}; allowed: "), msg
    assert allowed in msg, msg


def test_valid_edge_values_accepted():
    m = parse_manifest({"job": {"samples": 2, "seed": 2**63 - 1}, "identity": {"count": 2},
                        "head_pose": {"yaw_deg": [5, 5]}, "expression": {"sparsity": 0, "ranges": {"jawOpen": [0, 1]}},
                        "camera": {"resolution": [16, 8192], "focal_length_mm": [50, 85]},
                        "render": {"passes": ["depth"]}})
    assert m.head_pose.yaw_deg == [5.0, 5.0] and isinstance(m.head_pose.yaw_deg[0], float)
    assert m.expression.sparsity == 0.0 and isinstance(m.expression.sparsity, float)
    assert m.identity.count == m.job.samples == 2


TOML = """
[job]
seed = 11
samples = 6
shard_size = 3
name = "same"

[face_model]
path = "models/m.npz"

[identity]
count = 3
spread = 0.5

[expression]
presets = ["smile", "blink"]
ranges = { jawOpen = [0.1, 0.4], eyeBlink_L = [0.0, 1.0] }

[camera]
resolution = [96, 64]
fov_deg = [20, 20]

[lights.environment]
sources = ["studio"]
intensity = [0.0, 0.0]

[lights.point]
count = [1, 2]

[appearance]
texture_resolution = 128
ranges = { melanin = [0.1, 0.2] }

[render]
spp = 4
passes = ["beauty", "depth", "triangle_id"]
keep_region = [[0, 100], [200, 300]]
subsurface = false
"""

JSON = {
    "job": {"seed": 11, "samples": 6, "shard_size": 3, "name": "same"},
    "face_model": {"path": "models/m.npz"},
    "identity": {"count": 3, "spread": 0.5},
    "expression": {"presets": ["smile", "blink"], "ranges": {"jawOpen": [0.1, 0.4], "eyeBlink_L": [0.0, 1.0]}},
    "camera": {"resolution": [96, 64], "fov_deg": [20.0, 20.0]},
    "lights": {"environment": {"sources": ["studio"], "intensity": [0, 0]}, "point": {"count": [1, 2]}},
    "appearance": {"texture_resolution": 128, "ranges": {"melanin": [0.1, 0.2]}},
    "render": {"spp": 4, "passes": ["beauty", "depth", "triangle_id"], "keep_region": [[0, 100], [200, 300]],
               "subsurface": False},
}


def test_toml_and_json_give_equal_manifests(tmp_path):
    (tmp_path / "m.toml").write_text(TOML)
    (tmp_path / "m.json").write_text(json.dumps(JSON))
    a, b = load_manifest(tmp_path / "m.toml"), load_manifest(tmp_path / "m.json")
    assert isinstance(a, Manifest) and a == b
    assert a.to_dict() == b.to_dict()
    assert a.face_model.path == str(tmp_path / "models" / "m.npz")  # relative to the manifest file
    assert a.camera.resolution == [96, 64] and a.lights.point.count == [1, 2]
    assert a.render.keep_region == [[0, 100], [200, 300]]
    assert a.expression.ranges == {"jawOpen": [0.1, 0.4], "eyeBlink_L": [0.0, 1.0]}
    # stated values differ from the defaults, so this is no accident of defaults
    assert a != parse_manifest({})


def test_same_error_from_toml_and_json(tmp_path):
    (tmp_path / "bad.toml").write_text("[render]\nspp = 0\n")
    (tmp_path / "bad.json").write_text('{"render": {"spp": 0}}')
    msgs = []
    for name in ("bad.toml", "bad.json"):
        with pytest.raises(ManifestError) as ei:
            load_manifest(tmp_path / name)
        msgs.append(str(ei.value))
    assert msgs[0] == msgs[1] == "render.spp: got 0; allowed: a number in [1, 65536]"


def test_syntax_errors_are_manifest_errors(tmp_path):
    (tmp_path / "x.toml").write_text("[job\nseed = 1")
    with pytest.raises(ManifestError, match="valid TOML"):
        load_manifest(tmp_path / "x.toml")
    (tmp_path / "x.json").write_text("[1, 2]")
    with pytest.raises(ManifestError, match="a table/object at the top level"):
        load_manifest(tmp_path / "x.json")
    with pytest.raises(ManifestError, match="a readable manifest file"):
        load_manifest(tmp_path / "absent.toml")


@pytest.mark.parametrize("data", [{}, JSON, {"render": {"passes": ["depth"]}, "camera": {"focal_length_mm": [35, 50]}}])
def test_to_dict_round_trip_is_a_fixed_point(data):
    m = parse_manifest(data)
    d = m.to_dict()
    m2 = parse_manifest(d)
    assert m2 == m and m2.to_dict() == d
    assert json.loads(json.dumps(d)) == d  # JSON-ready, as dataset.json stores it


def test_defaults_resolve():
    d = parse_manifest({}).to_dict()
    assert set(d) == {"job", "face_model", "identity", "expression", "head_pose", "camera", "lights",
                      "appearance", "render", "projection", "sequence", "hair", "sensor", "calibration",
                      "body", "clothing", "accessories", "eyes", "makeup", "background"}
    assert d["projection"]["enabled"] is False
    assert d["render"]["deterministic"] is True
    assert d["job"]["samples"] == 8 and d["lights"]["environment"]["sources"] == ["sky", "studio"]


def test_quickstart_parses():
    m = load_manifest(REPO / "manifests" / "quickstart.toml")
    assert m.job.name == "quickstart" and m.job.samples == 8 and m.n_shards == 2
    assert m.identity.count == 2 and m.samples_per_identity == 4
    assert "eyelashes" in m.render.parts
    assert parse_manifest(m.to_dict()) == m


def _cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "datagen.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_cli_bad_manifest_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "BAD.toml"
    bad.write_text("[job]\nsamples = 4\n\n[lights.environment]\nintensty = [0.0, 1.0]\n")
    out = tmp_path / "out"
    r = _cli("run", str(bad), "--out", str(out), "--no-progress")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "lights.environment.intensty: got [0.0, 1.0]; allowed: no such field" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()
    out.mkdir()
    r = _cli("run", str(bad), "--out", str(out), "--no-progress")
    assert r.returncode == 2 and list(out.iterdir()) == []


def test_cli_missing_face_model_exits_2_and_writes_nothing(tmp_path):
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"job": {"samples": 1}, "identity": {"count": 1},
                             "face_model": {"path": "no/such/model.npz"}}))
    out = tmp_path / "out"
    out.mkdir()
    r = _cli("run", str(m), "--out", str(out), "--no-progress")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "datagen assets import-ict" in r.stderr
    assert list(out.iterdir()) == []
