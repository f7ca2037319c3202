"""`validate` checks records for NaN/Inf and identity assets, topology and rig against the
checksums recorded at write time (on copies of the session's real tiny dataset)."""

from __future__ import annotations

import json
import subprocess
import sys

from datagen.io.checksums import RECORD, check_asset_checksums, record_asset_checksums
from datagen.io.shards import DatasetLayout
from datagen.validate import nonfinite_paths, validate_dataset


def _flip(p, offset=None):
    b = bytearray(p.read_bytes())
    k = len(b) // 2 if offset is None else offset
    b[k] ^= 0x01
    p.write_bytes(bytes(b))


def test_nonfinite_paths():
    assert nonfinite_paths({"a": [1.0, float("nan")], "b": {"c": float("inf")}, "d": "NaN"}) == ["a[1]", "b.c"]
    assert nonfinite_paths({"a": [1, 2.5, {"b": -3.0}]}) == []


def test_flipped_byte_in_identity_map_fails_every_sample_of_that_identity(dataset_copy):
    rec = record_asset_checksums(dataset_copy)
    assert "topology.usdc" in rec["files"] and "rig.usdc" in rec["files"]
    assert any(k.endswith("/albedo.exr") for k in rec["files"])
    rep = validate_dataset(dataset_copy, deep=False)
    assert rep.ok, rep.summary()
    layout = DatasetLayout(dataset_copy)
    albedo = layout.identity_dir(0) / "albedo.exr"
    _flip(albedo)
    record_asset_checksums(dataset_copy)  # recording again must not launder the corruption
    rep = validate_dataset(dataset_copy, deep=False)
    assert not rep.ok
    assert any("identities/" in e and "albedo.exr" in e and "sha256" in e for e in rep.errors), rep.errors
    ident0 = [s for s in rep.samples if any("identity assets" in e for e in s.errors)]
    indices = []
    for shard in layout.committed_shards():
        index = json.loads((layout.shard_dir(shard) / "index.json").read_text())
        indices += [r["index"] for r in index["samples"] if r.get("identity_assets", "").endswith("/" + albedo.parent.name)]
    assert indices and sorted(s.index for s in ident0) == sorted(indices)


def test_flipped_byte_in_rig_is_a_dataset_error(dataset_copy):
    record_asset_checksums(dataset_copy)
    _flip(DatasetLayout(dataset_copy).rig, offset=-100)
    errors, _, present = check_asset_checksums(dataset_copy)
    assert present and any(e.startswith("rig.usdc") for e in errors), errors


def test_unrecorded_identity_is_reported(dataset_copy):
    record_asset_checksums(dataset_copy)
    rec = json.loads((dataset_copy / RECORD).read_text())
    victim = next(k for k in rec["files"] if k.startswith("identities/"))
    del rec["files"][victim]
    (dataset_copy / RECORD).write_text(json.dumps(rec))
    errors, _, _ = check_asset_checksums(dataset_copy)
    assert any(victim in e and "not in" in e for e in errors), errors


def test_nan_in_a_record_fails_validate_and_the_cli(dataset_copy):
    layout = DatasetLayout(dataset_copy)
    p = layout.shard_dir(layout.committed_shards()[0]) / "index.json"
    index = json.loads(p.read_text())
    rec = index["samples"][0]
    rec.setdefault("head_pose", {})["yaw_deg"] = float("nan")
    p.write_text(json.dumps(index))  # json writes NaN, as a record holding one would
    rep = validate_dataset(dataset_copy, deep=False)
    bad = [s for s in rep.samples if s.index == rec["index"]][0]
    assert any("non-finite" in e and "head_pose.yaw_deg" in e for e in bad.errors), bad.errors
    r = subprocess.run([sys.executable, "-m", "datagen", "validate", str(dataset_copy), "--quick"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "non-finite" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]


def test_staged_record_with_nan_is_quarantined_before_commit(tiny_root, tmp_path):
    """The driver's pre-commit check (verify_staged_shard) on a real staged shard whose first
    record holds NaN: that sample is quarantined with the field named, its files are gone, and
    the index it leaves holds no NaN; the other samples are untouched."""
    import shutil

    from datagen.io.shards import verify_staged_shard

    layout = DatasetLayout(tiny_root)
    shard = layout.committed_shards()[0]
    staging = tmp_path / ".staging-test"
    shutil.copytree(layout.shard_dir(shard), staging)
    index = json.loads((staging / "index.json").read_text())
    victim = index["samples"][0]
    victim_files = [staging / f["path"] for f in victim["files"].values()]
    victim.setdefault("head_pose", {})["yaw_deg"] = float("nan")
    (staging / "index.json").write_text(json.dumps(index))
    out = verify_staged_shard(staging, [s["index"] for s in index["samples"]])
    v = out["samples"][0]
    assert v["status"] == "quarantined" and "head_pose.yaw_deg" in v["reason"] and v["files"] == {}
    assert not any(p.exists() for p in victim_files)
    text = (staging / "index.json").read_text()
    json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(c)))
    assert all(s["status"] == "ok" for s in out["samples"][1:])


def test_staged_shard_validator_quarantines_what_validate_would_fail(dataset_copy):
    """The validator's own check on a real staged shard before commit: a record whose landmark
    disagrees with the USD camera (what `validate` reports as "landmark 30 ...") is quarantined
    with that reason and loses its files; the untouched samples stay ok."""
    import shutil

    from datagen.validate import StagedShardValidator

    layout = DatasetLayout(dataset_copy)
    v = StagedShardValidator(dataset_copy)
    shard = layout.committed_shards()[0]
    staging = layout.new_staging(shard)  # at shard depth: the USD's relative paths resolve
    staging.rmdir()
    shutil.copytree(layout.shard_dir(shard), staging)
    try:
        index = json.loads((staging / "index.json").read_text())
        assert v.check(staging, index) == {}  # what validate passes, the run passes
        index["samples"][0]["landmarks68"]["xy"][30][0] += 0.05
        (staging / "index.json").write_text(json.dumps(index))
        files = [staging / f["path"] for f in index["samples"][0]["files"].values()]
        found = v.quarantine_failures(staging, index)
        assert list(found) == [index["samples"][0]["index"]]
        out = json.loads((staging / "index.json").read_text())
        assert out["samples"][0]["status"] == "quarantined" and "landmark 30" in out["samples"][0]["reason"]
        assert not any(p.exists() for p in files)
        assert all(s["status"] == "ok" for s in out["samples"][1:])
    finally:
        shutil.rmtree(staging, ignore_errors=True)
