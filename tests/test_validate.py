"""`datagen validate` against corrupted copies of the session dataset: each corruption is caught,
reported on the sample it touched (and only that sample), and the untouched copy passes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.io.exr import read_exr, write_exr
from datagen.io.shards import DatasetLayout, sha256_file
from datagen.validate import validate_dataset

REPO = Path(__file__).resolve().parent.parent


def _index_path(root: Path, shard: int) -> Path:
    return DatasetLayout(root).shard_dir(shard) / "index.json"


def _load_index(root: Path, shard: int) -> dict:
    return json.loads(_index_path(root, shard).read_text())


def _save_index(root: Path, shard: int, index: dict) -> None:
    _index_path(root, shard).write_text(json.dumps(index, indent=1, sort_keys=True))


def _file(root: Path, shard: int, pos: int, key: str) -> Path:
    rec = _load_index(root, shard)["samples"][pos]
    return DatasetLayout(root).shard_dir(shard) / rec["files"][key]["path"]


def _rewrite_exr(root: Path, shard: int, pos: int, edit) -> None:
    """Edit the sample's EXR layers and re-write it, updating sha256/bytes in the index, so
    that only the content checks (not the checksums) can catch the change."""
    index = _load_index(root, shard)
    rec = index["samples"][pos]
    path = DatasetLayout(root).shard_dir(shard) / rec["files"]["exr"]["path"]
    layers, meta = read_exr(path)
    edit(layers)
    write_exr(path, layers, {k: v for k, v in meta.items() if k != "layers"})
    rec["files"]["exr"].update(sha256=sha256_file(path), bytes=path.stat().st_size)
    _save_index(root, shard, index)


# Each corruption: (shard, position in the shard, sample index, edit(root), text in the error)
def truncate_exr(root):
    p = _file(root, 0, 1, "exr")
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def flip_usd_byte(root):
    p = _file(root, 1, 0, "usd")
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


def delete_env(root):
    _file(root, 0, 0, "env").unlink()


def nan_in_beauty(root):
    def edit(layers):
        h, w = layers["beauty"].shape[:2]
        layers["beauty"][h // 2, w // 2, 1] = np.nan

    _rewrite_exr(root, 0, 1, edit)


def move_landmark(root):
    index = _load_index(root, 1)
    index["samples"][0]["landmarks68"]["xy"][30][0] += 0.05
    _save_index(root, 1, index)


def duplicate_index(root):
    index = _load_index(root, 0)
    index["samples"].append(json.loads(json.dumps(index["samples"][0])))
    _save_index(root, 0, index)


def alter_skin_mask(root):
    def edit(layers):
        m = layers["skin_mask"]
        rng = np.random.default_rng(0)
        flat = rng.choice(m.size, size=int(round(0.05 * m.size)), replace=False)
        m.reshape(-1)[flat] = 1.0 - m.reshape(-1)[flat]

    _rewrite_exr(root, 1, 0, edit)


CORRUPTIONS = [
    (truncate_exr, 1, "bytes, index says"),
    (flip_usd_byte, 2, "sha256 mismatch"),
    (delete_env, 0, "missing"),
    (nan_in_beauty, 1, "EXR layer beauty: 1 NaN/Inf values"),
    (move_landmark, 2, "landmark 30"),
    (duplicate_index, 0, "duplicate sample index"),
    (alter_skin_mask, 2, "skin mask differs"),
]


@pytest.mark.parametrize("corrupt, sample, message", CORRUPTIONS, ids=[c[0].__name__ for c in CORRUPTIONS])
def test_corruption_is_caught_on_its_sample(dataset_copy, corrupt, sample, message):
    corrupt(dataset_copy)
    rep = validate_dataset(dataset_copy)
    assert not rep.ok
    assert rep.errors == []  # a per-sample problem, not a dataset-level one
    bad = [s for s in rep.samples if not s.ok]
    assert {s.index for s in bad} == {sample}, rep.summary()
    errors = [e for s in bad for e in s.errors]
    assert any(message in e for e in errors), errors
    assert f"sample {sample} (shard " in rep.summary()


def test_nan_caught_by_the_nan_check_alone(dataset_copy):
    nan_in_beauty(dataset_copy)
    rep = validate_dataset(dataset_copy, deep=False)
    (bad,) = [s for s in rep.samples if not s.ok]
    assert bad.errors == ["EXR layer beauty: 1 NaN/Inf values"]


def test_untouched_copy_passes(dataset_copy):
    rep = validate_dataset(dataset_copy)
    assert rep.ok, rep.summary()
    assert len(rep.samples) == 3


def test_missing_shard_is_a_dataset_error(dataset_copy):
    import shutil

    shutil.rmtree(DatasetLayout(dataset_copy).shard_dir(1))
    rep = validate_dataset(dataset_copy, deep=False)
    assert not rep.ok
    assert any("missing [1]" in e for e in rep.errors), rep.errors


def test_cli_exits_1_with_per_sample_report(dataset_copy):
    truncate_exr(dataset_copy)
    flip_usd_byte(dataset_copy)
    cmd = [sys.executable, "-m", "datagen.cli", "validate", str(dataset_copy)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAILED" in r.stdout
    assert "sample 1 (shard 0):" in r.stdout and "sample 2 (shard 1):" in r.stdout
    assert "sample 0 (shard" not in r.stdout
    r = subprocess.run(cmd + ["--json", "--quick"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 1
    rep = json.loads(r.stdout)
    assert rep["ok"] is False
    assert {s["index"]: s["ok"] for s in rep["samples"]} == {0: True, 1: False, 2: False}


def test_missing_legend_label_is_caught(make_manifest, tmp_path):
    """The legend promises a visible/amodal channel per rendered part; drop one from a file."""
    import json as _json

    from datagen.executors.local import run_job
    from datagen.io.exr import read_exr, write_exr

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "render": {"passes": ["segmentation", "triangle_id", "part_masks", "skin_mask"]}})
    run_job(m, tmp_path)
    assert validate_dataset(tmp_path).ok
    sdir = tmp_path / "shards" / "000000000000"
    index = _json.loads((sdir / "index.json").read_text())
    rec = index["samples"][0]
    exr = sdir / rec["files"]["exr"]["path"]
    layers, _ = read_exr(exr)
    del layers["amodal"]["face"]
    write_exr(exr, layers)
    from datagen.io.shards import sha256_file

    rec["files"]["exr"].update(sha256=sha256_file(exr), bytes=exr.stat().st_size)
    (sdir / "index.json").write_text(_json.dumps(index))
    rep = validate_dataset(tmp_path)
    assert not rep.ok
    assert any("legend label amodal.face missing" in e for e in rep.samples[0].errors), rep.summary()
