"""The neural stage inside the pipeline, with the small generator the tests ship (random
weights: this checks the plumbing, the composite rule and rejection, not image quality)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


TINY_G = Path(__file__).parent / "data" / "sg2_tiny_weights.safetensors"


def _manifest(make_manifest, **proj):
    return make_manifest({"job": {"samples": 2, "shard_size": 2}, "identity": {"count": 1},
                          "camera": {"resolution": [64, 64]},
                          "projection": {"enabled": True, "generator": str(TINY_G), "iterations": 3,
                                         "basis_size": 8, "max_skin_fit": 1.0, "max_seam": 1.0, **proj}})


def test_projection_layers_and_composite_keep_the_render_inside_the_skin(make_manifest, tmp_path):
    from datagen.io.exr import read_exr
    from datagen.executors.local import run_job
    from datagen.validate import validate_dataset

    m = _manifest(make_manifest)
    summary = run_job(m, tmp_path)
    assert summary.samples_ok == 2
    assert summary.worker_counters["basis_builds"] == 1  # one identity: one basis
    index = json.loads((tmp_path / "shards" / "000000000000" / "index.json").read_text())
    rec = index["samples"][0]
    assert rec["neural"]["group"]["iterations_run"]["windows"] == [3] and rec["neural"]["generator"]["fingerprint"]
    layers, _ = read_exr(tmp_path / "shards" / "000000000000" / rec["files"]["exr"]["path"])
    for name in ("projection", "composite", "neural_alpha", "neural_valid"):
        assert name in layers and np.all(np.isfinite(layers[name]))
    a, beauty, comp = layers["neural_alpha"], layers["beauty"], layers["composite"]
    exposure = rec["neural"]["exposure"]
    keep = (a > 0.999) & np.all(beauty * exposure < 0.99, axis=-1)  # not clipped by the display transform
    assert keep.sum() > 20
    assert np.allclose(comp[keep], beauty[keep], rtol=2e-3, atol=1e-5)
    # Inside the generator's crop the render is kept only on (eroded) skin, except where the
    # crop's edge fades back into the render; outside the crop the render is all there is.
    from scipy.ndimage import distance_transform_edt

    from datagen.composite import feather_width

    valid = layers["neural_valid"] > 0.5
    assert valid.sum() > 100 and (~valid).sum() > 0
    inner = distance_transform_edt(valid) > feather_width(valid.shape[1]) + 1
    assert np.all(a[(layers["skin_mask"] < 0.5) & inner] <= 1e-6)
    assert np.all(a[valid & ~inner & (layers["skin_mask"] < 0.5)] < 1.0 + 1e-6)
    assert np.all(a[~valid] == 1.0)
    assert validate_dataset(tmp_path).ok


def test_a_sample_over_the_fit_threshold_is_rejected_and_kept_in_the_index(make_manifest, tmp_path):
    from datagen.executors.local import run_job

    m = _manifest(make_manifest, max_skin_fit=0.0)
    summary = run_job(m, tmp_path)
    index = json.loads((tmp_path / "shards" / "000000000000" / "index.json").read_text())
    assert [s["index"] for s in index["samples"]] == [0, 1]
    for s in index["samples"]:
        assert s["status"] == "rejected" and "skin-fit" in s["reason"] and s["files"] == {}
    assert summary.samples_quarantined == 2


def test_projection_needs_an_existing_generator(make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match="projection.generator"):
        make_manifest({"projection": {"enabled": True, "generator": "/nonexistent.pkl"}})
