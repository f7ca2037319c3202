"""Outputs change only on purpose: today's code writes the same bytes as the output baseline.

The baseline is the newest commit whose subject starts with "[output-change]" (a commit that
changes what datagen writes says so, and becomes the reference for the commits after it); before any such
commit it is the last commit before the stage refactor. The baseline's own code is taken from
git history and run on this machine beside today's, so the comparison never depends on the
machine that recorded it. Every file of the dataset is compared (EXR, USD, index, env maps,
identity assets, dataset.json, the contact sheet) except timings.json, which holds wall times.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PRE_REFACTOR = "01c934f14a9748c4840a081821fb42dfe581a678"
MARK = "[output-change]"

# Every part, every pass, subsurface, denoising, dense landmarks, point and area lights, two
# identities over two shards, and the neural stage with two inpainting variants.
MANIFEST = {
    "job": {"seed": 31, "samples": 3, "shard_size": 2, "name": "output-identity"},
    "identity": {"count": 2},
    "camera": {"resolution": [64, 64], "principal_point_jitter_px": 2.0},
    "lights": {"point": {"count": [1, 1]}, "area": {"count": [1, 1]}},
    "appearance": {"texture_resolution": 128},
    "render": {"spp": 4, "denoise": True, "dense_landmarks": "face",
               "parts": ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth",
                         "gums_tongue", "eyelashes"],
               "passes": ["beauty", "alpha", "skin_mask", "segmentation", "depth", "normal", "uv", "albedo",
                          "triangle_id", "barycentric", "position", "canonical_position", "part_masks"]},
    # Quality thresholds open: every sample writes its files (3 iterations fit loosely).
    "projection": {"enabled": True, "keep": "skin", "iterations": 3, "basis_size": 8, "variants": 2, "max_skin_fit": 1.0,
                   "max_seam": 1.0},
}


def _git(*args) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True, text=True).stdout.strip()


def _baseline() -> str:
    try:
        marked = _git("log", "-1", "--format=%H", "--extended-regexp", r"--grep=^\[output-change\]")
        _git("cat-file", "-e", f"{PRE_REFACTOR}^{{commit}}")
    except (OSError, subprocess.CalledProcessError) as exc:
        why = f"needs the repository's git history (a clone, not an export): {exc}"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return marked or PRE_REFACTOR


def _run(code_root: Path, manifest: Path, out: Path, face_model: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(code_root), "DATAGEN_FACE_MODEL": str(face_model)}
    proc = subprocess.run([sys.executable, "-m", "datagen.cli", "run", str(manifest), "--out", str(out),
                           "--no-progress"], cwd=manifest.parent, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "timings.json"}


@pytest.mark.slow
def test_outputs_are_byte_identical_to_the_output_baseline(tmp_path, face_model_path):
    base = _baseline()
    if base == _git("rev-parse", "HEAD") and not _git("status", "--porcelain", "--untracked-files=no"):
        pytest.skip(f"HEAD {base[:12]} is itself the output baseline (it says {MARK}) and the tree is clean")
    old = tmp_path / "baseline-code"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(REPO), "archive", base, "datagen"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    manifest = tmp_path / "job" / "manifest.json"
    manifest.parent.mkdir()
    manifest.write_text(json.dumps(MANIFEST))
    _run(old, manifest, tmp_path / "a", face_model_path)
    _run(REPO, manifest, tmp_path / "b", face_model_path)
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert len(a) > 20 and any(k.endswith(".exr") for k in a) and any(k.endswith(".usdc") for k in a)
    differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    assert not differ, f"files that differ from the output baseline {base[:12]}: {differ}"
