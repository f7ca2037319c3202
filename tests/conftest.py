"""Shared fixtures: the face model (data the repository never carries), tiny manifests, and one
tiny dataset generated once per session (real Mitsuba renders, real EXR/USD files) that several
test files read. Tests that corrupt it work on `shutil.copytree` copies (see `dataset_copy`)."""

from __future__ import annotations

import copy
import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MODEL_FILENAME = "ict_face_model_light.npz"


def _model_candidates() -> list[Path]:
    # datagen's own search order (DATAGEN_FACE_MODEL, the user cache, ../shared/assets)
    from datagen.facemodel import default_model_candidates

    return default_model_candidates()


@pytest.fixture(scope="session")
def face_model_path() -> Path:
    for p in _model_candidates():
        if p.is_file():
            return p
    why = ("ICT face model not found (looked in: " + ", ".join(map(str, _model_candidates())) + "); "
           "set DATAGEN_FACE_MODEL or run `datagen assets import-ict` (data the repository never carries)")
    if os.environ.get("CI"):  # CI has the model (setup.sh imports it): its absence is a failure
        pytest.fail(why)
    pytest.skip(why)


@pytest.fixture(scope="session")
def face_model(face_model_path):
    from datagen.facemodel import FaceModel

    return FaceModel(face_model_path)


# The smallest manifest that still exercises every stage: 3 samples of 2 identities in 2 shards
# (one shard holds both identities' boundary, one shard has a single sample).
TINY = {
    "job": {"seed": 7, "samples": 3, "shard_size": 2, "name": "tiny"},
    "identity": {"count": 2},
    "camera": {"resolution": [64, 64]},
    "appearance": {"texture_resolution": 128},
    "render": {"spp": 2},
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@pytest.fixture(scope="session")
def tiny_manifest_dict(face_model_path) -> dict:
    return _merge(TINY, {"face_model": {"path": str(face_model_path)}})


@pytest.fixture(scope="session")
def make_manifest(tiny_manifest_dict):
    """make_manifest(**sections) -> Manifest: the tiny manifest with sections overridden (deep merge)."""
    from datagen.manifest import parse_manifest

    def make(over: dict | None = None):
        return parse_manifest(_merge(tiny_manifest_dict, over or {}))

    return make


@pytest.fixture
def cli_refuses(tmp_path, face_model_path):
    """cli_refuses(toml_sections, field) -> stderr: `datagen run` on the face model plus these
    TOML lines exits 2, names the field, prints no traceback and writes no dataset."""
    import subprocess
    import sys

    def check(toml_sections: str, field: str) -> str:
        toml = tmp_path / "refused.toml"
        toml.write_text(f'[face_model]\npath = "{face_model_path}"\n{toml_sections}')
        out = tmp_path / "refused_out"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
        r = subprocess.run([sys.executable, "-m", "datagen", "run", str(toml), "--out", str(out), "--no-progress"],
                           capture_output=True, text=True, env=env)
        assert r.returncode == 2, r.stderr[-2000:]
        assert field in r.stderr, r.stderr[-2000:]
        assert "Traceback" not in r.stderr, r.stderr[-2000:]
        assert not (out / "dataset.json").exists()
        return r.stderr

    return check


@pytest.fixture
def cli_in_process(tmp_path):
    """cli_in_process(manifest_dict) -> (exit status, stderr) of `datagen run` in this process
    (cheaper than a subprocess when many bad values are tried)."""
    import contextlib
    import io
    import json

    from datagen.cli import main

    def run(manifest: dict) -> tuple[int, str]:
        p = tmp_path / "m.json"
        p.write_text(json.dumps(manifest))
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main(["run", str(p), "--out", str(tmp_path / "out"), "--no-progress"])
        return rc, err.getvalue()

    return run


# The hair ground-truth tests' scene (test_hair_alpha, test_hair_orientation): one frontal
# sample of long straight black hair with brows and lashes, the face model's rendered parts.
HAIR_SCENE_PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue",
                    "eyelashes"]


def hair_scene(strands: int, resolution: int, passes, camera: dict | None = None, **render) -> dict:
    """Manifest sections (for make_manifest) of that scene: `strands` scalp strands, a square
    `resolution`, 22 deg fov at 75 cm (the hair beside the face in frame), the denoiser off
    unless `render` says otherwise; `camera` entries override the camera's."""
    return {"job": {"samples": 1}, "identity": {"count": 1},
            "hair": {"enabled": True, "strands": [strands, strands], "guides": 32, "points_per_strand": 8,
                     "styles": ["long"], "textures": ["straight"], "colour_probabilities": {"black": 1.0},
                     "brows": {"enabled": True}, "lashes": {"enabled": True}},
            "camera": {"resolution": [resolution, resolution], "fov_deg": [22.0, 22.0], "distance_cm": [75.0, 75.0],
                       "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], **(camera or {})},
            "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0],
                          "translation_cm": [0.0, 0.0]},
            "render": {"parts": HAIR_SCENE_PARTS, "passes": list(passes), "denoise": False, **render}}


def first_sample_exr(root: Path):
    """(shard dir, its index, EXR path, layers, header) of the first sample of a dataset."""
    import json

    from datagen.io.exr import read_exr

    sdir = Path(root) / "shards" / "000000000000"
    index = json.loads((sdir / "index.json").read_text())
    path = sdir / index["samples"][0]["files"]["exr"]["path"]
    layers, header = read_exr(path)
    return sdir, index, path, layers, header


def rewrite_first_sample_exr(root: Path, layers: dict) -> None:
    """Write `layers` as the first sample's EXR (its header kept) and record the new file's
    hash and size in the shard index, so only the layers' content is wrong to the validator."""
    import json

    from datagen.io.exr import write_exr
    from datagen.io.shards import sha256_file

    sdir, index, path, _, header = first_sample_exr(root)
    write_exr(path, layers, header)
    f = index["samples"][0]["files"]["exr"]
    f["sha256"], f["bytes"] = sha256_file(path), path.stat().st_size
    (sdir / "index.json").write_text(json.dumps(index))


@pytest.fixture(scope="session")
def tiny_manifest(make_manifest):
    return make_manifest()


@pytest.fixture(scope="session")
def tiny_dataset(tiny_manifest, tmp_path_factory):
    """(root, JobSummary) of the tiny manifest run once with workers=1. Treat as read-only."""
    from datagen.executors.local import run_job

    root = tmp_path_factory.mktemp("tiny") / "dataset"
    summary = run_job(tiny_manifest, root, workers=1)
    return root, summary


@pytest.fixture(scope="session")
def tiny_root(tiny_dataset) -> Path:
    return tiny_dataset[0]


@pytest.fixture
def dataset_copy(tiny_root, tmp_path) -> Path:
    """A private copy of the session dataset, free to corrupt."""
    dst = tmp_path / "copy"
    shutil.copytree(tiny_root, dst)
    return dst


@pytest.fixture(scope="session")
def expected_layers():
    """expected_layers(passes) -> the EXR layer names a pass list produces (the part_masks
    pass is stored as per-part layers, see datagen.io.exr.PART_LAYERS)."""
    from datagen.io import exr

    def layers(passes) -> set[str]:
        out = {p for p in passes if p != "part_masks"}
        if "part_masks" in passes:
            out |= set(getattr(exr, "PART_LAYERS", {}))
        return out

    return layers


@pytest.fixture(scope="module")
def prior():
    """The bundled 64x64 prior (datagen.neural.prior.BUNDLED_PRIOR), in eval mode."""
    from datagen.neural.checkpoints import open_generator
    from datagen.neural.prior import BUNDLED_PRIOR

    g = open_generator(BUNDLED_PRIOR)
    g.eval()
    return g


@pytest.fixture(scope="module")
def torch_one_thread():
    """Tiny convolutions run fastest single-threaded (and do not fight parallel test runs)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
