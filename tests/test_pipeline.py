"""End to end with real renders: the session's tiny dataset (tests/conftest.py) validates, its
files match the index, ground truth agrees with the render, re-runs and resumes are no-ops or
reproduce the same bytes, and the worker count never changes a byte.

The render path is bit-exact here (render.deterministic = true, the default: box filter, 1 spp
per pass summed in numpy), checked by comparing whole datasets made by separate processes, so
every comparison below is byte-for-byte, beauty included."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.io.exr import read_exr
from datagen.io.shards import DatasetLayout, sha256_file

REPO = Path(__file__).resolve().parent.parent


def _tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under root, by relative path (timings.json varies run to run by design)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


def _records(root: Path):
    lay = DatasetLayout(root)
    for shard in lay.committed_shards():
        index = json.loads((lay.shard_dir(shard) / "index.json").read_text())
        for rec in index["samples"]:
            yield shard, lay.shard_dir(shard), rec


def test_tiny_run_summary(tiny_dataset, tiny_manifest):
    root, summary = tiny_dataset
    assert summary.shards_total == tiny_manifest.n_shards == 2
    assert summary.shards_committed == 2 and summary.shards_skipped == 0
    assert summary.samples_ok == 3 and summary.samples_quarantined == 0
    assert [rec["index"] for _, _, rec in _records(root)] == [0, 1, 2]
    assert not [p for p in (root / "shards").iterdir() if p.name.startswith(".staging")]


def test_tiny_dataset_validates(tiny_root):
    from datagen.validate import validate_dataset

    rep = validate_dataset(tiny_root)
    assert rep.ok, rep.summary()
    assert [s.index for s in rep.samples] == [0, 1, 2]
    for s in rep.samples:  # the deep checks really ran (not skipped for want of layers)
        for key in ("rig_max_err_cm", "landmark_max_err_px", "pixel_reprojection_max_px",
                    "depth_max_err_cm", "skin_mask_mismatch_fraction"):
            assert key in s.checks, (s.index, s.checks)


def test_cli_validate_exits_zero(tiny_root):
    r = subprocess.run([sys.executable, "-m", "datagen.cli", "validate", str(tiny_root)],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "OK" in r.stdout and "3 samples checked" in r.stdout


def test_files_match_index(tiny_root, tiny_manifest, expected_layers):
    for _, sdir, rec in _records(tiny_root):
        assert rec["status"] == "ok"
        assert {"exr", "usd", "env"} <= set(rec["files"])
        for f in rec["files"].values():
            p = sdir / f["path"]
            assert p.is_file()
            assert p.stat().st_size == f["bytes"]
            assert sha256_file(p) == f["sha256"]
        layers, meta = read_exr(sdir / rec["files"]["exr"]["path"])
        assert set(layers) == expected_layers(tiny_manifest.render.passes)
        assert meta["sample_index"] == rec["index"]


def test_ground_truth_agrees_with_render_coverage(tiny_root):
    for _, sdir, rec in _records(tiny_root):
        L, _ = read_exr(sdir / rec["files"]["exr"]["path"])
        hit = L["triangle_id"] >= 0
        assert 0.05 < hit.mean() < 0.95, "the head should fill part of the frame"
        skin = L["skin_mask"] > 0.5
        assert set(np.unique(L["skin_mask"])) <= {0.0, 1.0}
        assert skin.any() and not (skin & ~hit).any(), "skin mask outside the silhouette"
        assert np.array_equal(L["segmentation"] > 0, hit)
        assert np.all(L["depth"][hit] > 0) and np.all(L["depth"][~hit] == 0)
        # alpha is coverage over a 4x4 sub-pixel grid: pixels whose 3x3 neighbourhood is all
        # hit (all miss) at the centres are fully covered (uncovered) away from thin features.
        pad = np.pad(hit, 1, constant_values=False)
        win = np.stack([pad[r:r + hit.shape[0], c:c + hit.shape[1]] for r in range(3) for c in range(3)])
        inside, outside = win.all(axis=0), ~win.any(axis=0)
        a = L["alpha"]
        assert inside.sum() > 50 and outside.sum() > 50
        assert np.mean(a[inside] == 1.0) > 0.98
        assert np.mean(a[outside] == 0.0) > 0.98
        assert np.all((a >= 0) & (a <= 1))


def test_black_background_beauty_matches_silhouette(make_manifest, tmp_path):
    """No environment light: the beauty is black exactly where nothing covers the pixel and lit
    on the head, so the exact pixel-centre silhouette and the render agree."""
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "lights": {"environment": {"intensity": [0.0, 0.0]},
                                  "point": {"count": [0, 0]}, "area": {"count": [1, 1]}},
                       "render": {"passes": ["beauty", "alpha", "triangle_id"]}})
    w = Worker(m, tmp_path / "ds")
    rs = w.render(plan_sample(m, 0))
    beauty, alpha, tri = rs.passes["beauty"], rs.passes["alpha"], rs.passes["triangle_id"]
    hit = tri >= 0
    lit = beauty.max(axis=-1) > 0
    assert np.all(beauty >= 0)
    # The alpha layer is a 4x4 grid of sub-pixel rays; the beauty's jittered samples can graze a
    # sliver of silhouette between them. A 16x16 grid leaves nothing for 16 samples to find.
    from datagen.render.passes import coverage_alpha

    fine = coverage_alpha(w.renderer, n=16)
    assert np.all((fine > 0) >= (alpha > 0)), "the fine grid covers what the layer's grid covers"
    assert not lit[fine == 0].any(), "radiance where no geometry covers the pixel"
    # Most of the head is lit; the rest is in shadow (under the chin, sockets, the far side).
    assert lit[hit].mean() > 0.6, "the head is lit by the area light"
    assert w.renderer.stats.beauty_renders == 1


def test_rerun_complete_dataset_is_a_no_op(dataset_copy, tiny_manifest):
    from datagen.executors.local import run_job

    before = _tree_hashes(dataset_copy)
    s = run_job(tiny_manifest, dataset_copy, workers=1)
    assert s.shards_committed == 0 and s.shards_skipped == s.shards_total == 2
    assert s.samples_ok == 0
    assert _tree_hashes(dataset_copy) == before


def test_resume_rebuilds_missing_shard_bit_exact(dataset_copy, tiny_manifest, tiny_root):
    from datagen.executors.local import run_job

    lay = DatasetLayout(dataset_copy)
    shutil.rmtree(lay.shard_dir(0))
    stale = lay.shards_dir / ".staging-000000000000-99999-deadbeef"
    stale.mkdir()
    (stale / "000000000000.exr").write_bytes(b"half-written")
    s = run_job(tiny_manifest, dataset_copy, workers=1)
    assert s.shards_committed == 1 and s.shards_skipped == 1 and s.samples_ok == 2
    assert not stale.exists()
    assert lay.committed_shards() == [0, 1]
    # Deterministic render: the rebuilt shard (beauty included) is byte-identical.
    assert _tree_hashes(dataset_copy) == _tree_hashes(tiny_root)


def test_worker_count_does_not_change_a_byte(tiny_manifest, tiny_root, tmp_path):
    from datagen.executors.local import run_job

    root2 = tmp_path / "w2"
    s = run_job(tiny_manifest, root2, workers=2)
    assert s.shards_committed == 2 and s.samples_ok == 3
    for shard in (0, 1):
        rel = f"shards/{shard:012d}/index.json"
        assert (root2 / rel).read_bytes() == (tiny_root / rel).read_bytes()
    assert _tree_hashes(root2) == _tree_hashes(tiny_root)


def test_gt_only_passes_never_render_beauty(make_manifest, tmp_path):
    from datagen.pipeline import Worker

    m = make_manifest({"job": {"samples": 2, "shard_size": 2}, "identity": {"count": 1},
                       "render": {"passes": ["depth", "triangle_id"]}})
    w = Worker(m, tmp_path / "ds")
    staging = w.run_shard(0)
    index = json.loads((staging / "index.json").read_text())
    assert [r["index"] for r in index["samples"]] == [0, 1]
    for rec in index["samples"]:
        layers, meta = read_exr(staging / rec["files"]["exr"]["path"])
        assert set(layers) == {"depth", "triangle_id"}
        assert set(meta["layers"]) == {"depth", "triangle_id"}
        assert (layers["triangle_id"] >= 0).any()
    st = w.renderer.stats
    assert st.beauty_renders == 0 and st.irradiance_renders == 0
    assert st.gt_casts == 2
    # The identity's maps were committed before the (uncommitted) shard that refers to them.
    ident = tmp_path / "ds" / index["samples"][0]["identity_assets"]
    assert (ident / "identity.json").is_file()
    assert w.counters["identity_builds"] == 1


def test_identity_assets_built_once_per_identity(tiny_dataset, tiny_manifest):
    root, summary = tiny_dataset
    assert summary.worker_counters["identity_builds"] == tiny_manifest.identity.count == 2
    assert summary.worker_counters["samples"] == 3
    for _, sdir, rec in _records(root):
        ident = root / rec["identity_assets"]
        info = json.loads((ident / "identity.json").read_text())
        assert info["identity_index"] == rec["params"]["identity_index"]
        for name in info["textures"].values():
            tex = ident / name
            assert tex.is_file()
            # written (and committed) before the shard that refers to it
            assert tex.stat().st_mtime <= (sdir / "index.json").stat().st_mtime
    assert not [p for p in (root / "identities").iterdir() if p.name.startswith(".")]


def test_auto_workers_is_bounded_by_cores_shards_and_memory(tiny_manifest):
    from datagen.checks import estimate_resources
    from datagen.executors.local import WORKER_OVERHEAD_BYTES, auto_workers

    per_worker = estimate_resources(tiny_manifest)["memory_bytes"] + WORKER_OVERHEAD_BYTES
    plenty = 64 * per_worker
    assert auto_workers(tiny_manifest, 2, cpus=16, available_bytes=plenty) == 2  # one per shard
    assert auto_workers(tiny_manifest, 40, cpus=16, available_bytes=plenty) == 16  # one per core
    assert auto_workers(tiny_manifest, 40, cpus=16, available_bytes=3 * per_worker + 1) == 3  # memory
    assert auto_workers(tiny_manifest, 40, cpus=16, available_bytes=per_worker // 2) == 1  # never 0
    assert auto_workers(tiny_manifest, 0, cpus=16, available_bytes=plenty) == 1  # nothing left to run


def test_cli_runs_with_automatic_workers_and_the_same_bytes(tiny_manifest_dict, tiny_root, tmp_path, capsys):
    """`datagen run` without --workers starts one worker per core up to the job's two shards and
    writes what the single in-process worker wrote."""
    from datagen.cli import main
    from datagen.executors.local import auto_workers
    from datagen.manifest import parse_manifest

    p = tmp_path / "tiny.json"
    p.write_text(json.dumps(tiny_manifest_dict))
    assert main(["run", str(p), "--out", str(tmp_path / "auto"), "--no-progress"]) == 0
    n = auto_workers(parse_manifest(tiny_manifest_dict), 2)
    assert f"{n} worker{'s' if n != 1 else ''}" in capsys.readouterr().out
    assert _tree_hashes(tmp_path / "auto") == _tree_hashes(tiny_root)


@pytest.mark.parametrize("value", ["-1", "two"])
def test_cli_refuses_a_bad_worker_count(value, capsys):
    from datagen.cli import build_parser

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["run", "m.toml", "--workers", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--workers" in err and value in err and ">= 0" in err
