"""Every numeric manifest field has physical bounds, and a seeded generator of malformed
manifests (>= 200) never gets past validation as anything but a field-path error."""

from __future__ import annotations

import dataclasses
import json
import random

import pytest

from datagen.errors import DatagenError, ManifestError
from datagen.manifest import APPEARANCE_BOUNDS, Manifest, loads_manifest_text, parse_manifest

# Field kinds whose bounds are intrinsic to the kind (checked in manifest._check_kind).
# Kinds bounded by what they are: name lists from a vocabulary, probability tables in [0, 1].
INTRINSIC = {"resolution", "vertex_ranges", "shape_ranges", "float_ranges", "splits", "passes", "parts",
             "env_sources", "presets", "sequence_vary", "hair_styles", "hair_textures", "hair_patterns", "hair_colours",
             "facial_styles", "iris_families", "lipstick_shades", "blush_shades", "eyeliner_shades",
             "landmark_sets"}
INTRINSIC |= {"fabrics", "necklines", "rim_shapes"}  # name list and name = probability table (checked in test_body)
INTRINSIC |= {"background_kinds"}  # a probability table (own line: merges)
INTRINSIC |= {"mask_kinds"}  # a name list (checked in test_face_mask; own line: merges)
INTRINSIC |= {"earring_kinds"}  # a name list (checked in test_earrings; own line: merges)
INTRINSIC |= {"headwear_kinds"}  # a name list (checked in test_headwear; own line: merges)
INTRINSIC |= {"garment_kinds"}  # a probability table (checked in test_garment_kinds; own line: merges)
INTRINSIC |= {"eyeshadow_shades", "foundation_shades"}  # name lists (checked in test_makeup; own line: merges)
BASE = {"job": {"samples": 2, "shard_size": 1}, "identity": {"count": 1}, "camera": {"resolution": [64, 64]},
        "render": {"spp": 2, "sampler": "independent"}, "appearance": {"texture_resolution": 128}}


def walk(cls=Manifest, prefix=""):
    """(path, field, default) of every leaf field of the manifest schema."""
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(default):
            yield from walk(type(default), path + ".")
        else:
            yield path, f, default


def _set(d: dict, path: str, value) -> dict:
    out = json.loads(json.dumps(d))
    node = out
    *secs, key = path.split(".")
    for s in secs:
        if not isinstance(node.get(s), dict):
            node[s] = {}
        node = node[s]
    node[key] = value
    return out


NUMERIC = [(p, f, d) for p, f, d in walk()
           if (isinstance(d, (int, float)) and not isinstance(d, bool)) or f.metadata.get("kind") in
           ("range", "range_or_empty", "int_range")]


def test_every_numeric_field_has_bounds():
    assert len(NUMERIC) >= 55  # the walk reaches every section (58 numeric fields today)
    for path, f, default in walk():
        kind = f.metadata.get("kind")
        if kind in INTRINSIC:
            continue
        if isinstance(default, bool) or isinstance(default, str):
            continue
        assert kind in (None, "range", "range_or_empty", "int_range"), (path, kind)
        meta = f.metadata
        bounded = ("choices" in meta) or (meta.get("min") is not None and meta.get("max") is not None)
        assert bounded, f"{path}: no [min, max] bounds"
    from datagen.appearance import PARAM_NAMES

    assert set(APPEARANCE_BOUNDS) == set(PARAM_NAMES)


@pytest.mark.parametrize("path,f,default", NUMERIC, ids=[p for p, _, _ in NUMERIC])
def test_each_bound_is_enforced_with_the_field_path(path, f, default):
    meta = f.metadata
    if "choices" in meta:
        bad = max(meta["choices"]) + 1
    else:
        hi = meta["max"]
        bad = hi + 1 if isinstance(hi, int) and not isinstance(default, float) else hi * 2 + 1.0
    kind = meta.get("kind")
    value = [bad, bad] if kind in ("range", "range_or_empty", "int_range") else bad
    if kind == "int_range" or (isinstance(default, int) and not kind):
        value = [int(bad), int(bad)] if kind else int(bad)
    with pytest.raises(ManifestError) as ei:
        parse_manifest(_set(BASE, path, value))
    assert ei.value.path.startswith(path), (ei.value.path, path)
    assert "allowed:" in str(ei.value)


@pytest.mark.parametrize("name", sorted(APPEARANCE_BOUNDS))
def test_appearance_ranges_are_bounded(name):
    lo, hi = APPEARANCE_BOUNDS[name]
    parse_manifest(_set(BASE, "appearance.ranges", {name: [lo, hi]}))
    with pytest.raises(ManifestError, match=rf"appearance\.ranges\.{name}\[1\]"):
        parse_manifest(_set(BASE, "appearance.ranges", {name: [lo, hi + 1.0]}))


# --------------------------------------------------------------------------- seeded generator

HOSTILE = [None, True, -1, 0, 10**30, -10**30, 1e308, -1e308, 1e-320, float("nan"), float("inf"), "",
           "x" * 5000, "\ud800", "../../etc/passwd", "/etc/passwd", "\x00", [], [1], [1, 2, 3], [2, 1],
           ["a", "b"], [None, None], [[1, 2]], {}, {"a": 1}, {"\ud800": 1}, [float("nan"), 1.0],
           [-1e30, 1e30], "🙂" * 10, 2**63, 2**64, -(2**63) - 1]
PATHS = [p for p, _, _ in walk()] + ["job.zz", "zz", "lights.zz.count", "render.passes", "camera"]


def malformed_documents(n: int, seed: int = 14):
    """n (label, text, fmt) documents: field mutations and raw-text mutations of a valid one."""
    rng = random.Random(seed)
    base_text = json.dumps(BASE)
    for k in range(n):
        r = rng.random()
        if r < 0.7:
            doc = BASE
            for _ in range(rng.randint(1, 3)):
                doc = _set(doc, rng.choice(PATHS), rng.choice(HOSTILE))
            text = json.dumps(doc, allow_nan=True)
            yield f"field-{k}", text, "json"
        elif r < 0.8:
            depth = rng.choice([40, 500, 2000, 20000])
            yield f"nest-{k}", '{"job": ' + "[" * depth + "]" * depth + "}", "json"
        elif r < 0.9:
            cut = rng.randint(0, len(base_text))
            junk = rng.choice(["", "}", "\\ud800\"", "1" * 5000, "\x00", "NaN", "[[[["])
            yield f"text-{k}", base_text[:cut] + junk + base_text[cut:], "json"
        else:
            key = rng.choice(["seed", "samples", "name"])
            val = rng.choice(["9" * 4400, "inf", "nan", '"\\ud800"', "[" * 3000, "1979-05-27", "0x7f"])
            yield f"toml-{k}", f"[job]\n{key} = {val}\n", "toml"


DOCS = list(malformed_documents(240))


def test_generator_reaches_every_failure_class():
    assert len(DOCS) >= 200
    assert {label.split("-")[0] for label, _, _ in DOCS} == {"field", "nest", "text", "toml"}


def test_malformed_manifests_are_field_path_errors_in_process():
    """Each document is either accepted (a harmless mutation) or refused with a ManifestError /
    DatagenError naming where: never another exception type."""
    refused = 0
    for label, text, fmt in DOCS:
        try:
            parse_manifest(loads_manifest_text(text, fmt))
        except ManifestError as exc:
            refused += 1
            assert exc.path and "allowed:" in str(exc), (label, str(exc))
            str(exc).encode("utf-8")  # the message itself is printable
        except DatagenError:
            refused += 1
    assert refused >= 0.8 * len(DOCS), refused


def test_malformed_manifests_over_http_never_5xx(tmp_path):
    from test_service import Server

    srv = Server(tmp_path / "data", "--max-running", "0", "--max-queued", "1000").start()
    try:
        counts = {}
        for label, text, fmt in DOCS:
            ctype = "application/json" if fmt == "json" else "application/toml"
            st, _, body = srv.submit(text.encode("utf-8", "surrogatepass"), ctype=ctype)
            counts[st] = counts.get(st, 0) + 1
            assert st < 500, (label, st, body)
            assert st in (202, 400, 409), (label, st, body)
            if st == 400:
                assert body["error"]["field"], (label, body)
            if st == 202:
                srv.request("POST", f"/v1/jobs/{body['id']}/cancel")
        assert counts.get(400, 0) >= 0.8 * len(DOCS), counts
        assert srv.request("GET", "/healthz", token=None)[0] == 200
    finally:
        assert srv.stop() == 0
    assert "Traceback" not in srv.read_log()
