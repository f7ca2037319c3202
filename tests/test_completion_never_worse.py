"""Completion never makes a sample worse: with a prior the render is kept whole (and the stage
costs nothing); the paper's skin-only mode runs end to end with the bundled prior, is exact
where it keeps the render, labels what it paints, and has no seam at the crop's edge."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _paper_manifest(make_manifest, **over):
    """manifests/paper.toml at CI size (64², few samples and iterations)."""
    d = tomllib.loads((REPO / "manifests" / "paper.toml").read_text())
    d["job"].update({"samples": 2, "shard_size": 2})
    d["identity"]["count"] = 1
    d["camera"]["resolution"] = [64, 64]
    d["appearance"]["texture_resolution"] = 128
    d["render"]["spp"] = 4
    d["projection"].update({"iterations": 3, "basis_size": 16, **over})
    return make_manifest(d)


def test_with_the_bundled_prior_the_render_is_kept_and_nothing_is_loaded(make_manifest, tmp_path):
    from datagen.io.exr import read_exr
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    m = make_manifest({"projection": {"enabled": True}})  # bundled prior, keep = auto
    w = Worker(m, tmp_path)
    w.ensure_dataset_files()
    (rec, rs), = w.run_group(w.layout.new_staging(0), [plan_sample(m, 0)])
    assert rec["status"] == "ok"
    assert rec["neural"]["skipped"] and rec["neural"]["keep"] == "rendered"
    assert rec["neural"]["generator_kind"] == "prior"
    assert w.completion._generator is None  # the skip costs nothing: no generator was loaded
    layers, _ = read_exr(w.layout.shards_dir / next(p.name for p in w.layout.shards_dir.iterdir()) /
                         rec["files"]["exr"]["path"])
    assert not [k for k in layers if k.startswith(("projection", "composite", "neural_"))]


def test_paper_mode_runs_with_the_bundled_prior_and_validates(make_manifest, tmp_path):
    from datagen.display import to_display
    from datagen.executors.local import run_job
    from datagen.io.exr import read_exr
    from datagen.registry import INPAINTED_LABEL
    from datagen.validate import validate_dataset

    m = _paper_manifest(make_manifest, max_skin_fit=1.0, max_seam=1.0)
    summary = run_job(m, tmp_path)
    assert summary.samples_ok == 2
    index = json.loads((tmp_path / "shards" / "000000000000" / "index.json").read_text())
    for rec in index["samples"]:
        nr = rec["neural"]
        assert nr["keep"] == "skin" and nr["generator_kind"] == "prior"
        assert nr["group"]["energy"] == "fallback" and nr["group"]["grouping"] == "style_vector"
        assert nr["group"]["segments"] > 0 and nr["vgg16"] is None
        layers, _ = read_exr(tmp_path / "shards" / "000000000000" / rec["files"]["exr"]["path"])
        beauty, comp, alpha = layers["beauty"], layers["composite"], layers["neural_alpha"]
        kept = alpha >= 1.0
        assert kept.any() and (~kept).any()
        # Exact where kept, highlights included: no display clip on the linear composite.
        assert np.array_equal(comp[kept], beauty[kept])
        # Every painted pixel is labelled inpainted, every kept one keeps its part label.
        seg = layers["composite_segmentation"]
        assert np.all(seg[~kept] == INPAINTED_LABEL)
        assert np.array_equal(seg[kept], layers["segmentation"][kept])
        # The sample's own exposure, recorded, reproduces the display the generator saw.
        assert nr["exposure"] > 0 and np.all(np.isfinite(to_display(comp, nr["exposure"])))
    report = validate_dataset(tmp_path)
    assert report.ok, report.summary()
    assert all("seam_ratio" in s.checks for s in report.samples if s.checks)


def test_the_crop_edge_is_feathered_into_the_render():
    """A projection unlike the render inside a crop that ends mid-image: without the feather the
    step across the crop edge is large; with it the composite meets the render smoothly."""
    from datagen.composite import MAX_SEAM_RATIO, composite, seam_ratio

    H = W = 96
    yy, xx = np.mgrid[0:H, 0:W]
    render = np.stack([0.3 + 0.2 * xx / W, 0.4 + 0.1 * yy / H, 0.5 * np.ones((H, W))], -1).astype(np.float32)
    projection = np.clip(render + 0.35, 0, 1).astype(np.float32)  # brighter everywhere it paints
    keep = np.zeros((H, W), bool)
    keep[30:66, 30:66] = True
    valid = (xx > 10) & (xx < 80) & (yy > 8) & (yy < 85)  # the crop ends inside the image
    comp, alpha = composite(render, projection, keep, valid=valid)
    assert seam_ratio(comp, valid) < MAX_SEAM_RATIO
    assert np.all(alpha[~valid] == 1.0) and alpha[valid].min() == 0.0
    hard = np.where(valid[..., None], projection, render)  # what an unfeathered edge shows
    assert seam_ratio(hard, valid) > 5 * MAX_SEAM_RATIO


def test_the_crop_is_antialiased_when_the_render_is_larger_than_the_generator():
    """A 256² stripe pattern at 4 pixels per crop pixel: bilinear taps alone alias it into a
    false coarse pattern; with the low-pass the crop is the pattern's mean grey."""
    from datagen.neural.align import antialias_sigma, warp_to_crop

    x = np.arange(256)
    img = np.broadcast_to(((x // 2) % 2).astype(np.float32)[None, :, None], (256, 256, 3)).copy()
    quad = np.array([[0.0, 0.0], [0.0, 256.0], [256.0, 256.0], [256.0, 0.0]])
    assert antialias_sigma(quad, 64) > 1.5 and antialias_sigma(quad, 512) == 0.0
    crop, valid = warp_to_crop(img, quad, 64)
    inner = crop[8:-8, 8:-8, 0]
    assert abs(inner.mean() - 0.5) < 0.02 and inner.std() < 0.05
