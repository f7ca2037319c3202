"""Numerical stability under extreme parameters, and quarantine of samples that go bad anyway.

Bounded: a handful of hypothesis examples at 32x32, 1-2 spp."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datagen.sampling import plan_sample

EXTREME = settings(max_examples=6, deadline=None, derandomize=True,
                   suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])



@EXTREME
@given(spread=st.sampled_from([0.0, 3.0]),  # 3.0: the plausibility bound (identity.spread)
       expr=st.sampled_from(["zeros", "ones"]),
       cam=st.sampled_from([("grazing", 80.0, 60.0), ("near", 0.0, 18.0), ("far", 10.0, 400.0)]),
       light_exp=st.integers(min_value=-5, max_value=5))
def test_extreme_draws_write_no_nan_or_inf(make_manifest, tmp_path_factory, spread, expr, cam, light_exp):
    from datagen.pipeline import Worker

    _, pitch, dist = cam
    scale = 10.0 ** light_exp
    over = {
        "job": {"samples": 1, "shard_size": 1},
        "identity": {"count": 1, "spread": spread, "leading_spread": spread, "max_sigma": 4.0},
        "expression": {"presets": [], "preset_probability": 0.0,
                       "sparsity": 1.0 if expr == "zeros" else 0.0, "max_weight": 1.0},
        "camera": {"resolution": [32, 32], "pitch_deg": [pitch, pitch], "distance_cm": [dist, dist]},
        "lights": {"environment": {"intensity": [scale, scale]}, "point": {"count": [1, 1], "intensity": [1e3 * scale] * 2},
                   "area": {"count": [1, 1], "radiance": [scale, scale]}},
        "appearance": {"texture_resolution": 128},
        "render": {"spp": 1, "denoise": True},
    }
    if expr == "ones":  # every core blendshape at weight 1 at once
        from datagen.sampling import CORE_EXPRESSIONS

        over["expression"]["ranges"] = {n: [1.0, 1.0] for n in CORE_EXPRESSIONS}
    m = make_manifest(over)
    spec = plan_sample(m, 0)
    if expr == "ones":
        assert np.all(spec.expression[:53] == 1.0)
    else:
        assert np.all(spec.expression == 0.0)
    root = tmp_path_factory.mktemp("stress")
    w = Worker(m, root)
    w.ensure_dataset_files()
    rs = w.render(spec)
    assert rs.status == "ok", rs.reason
    from datagen.records import nonfinite_layers

    assert nonfinite_layers(rs.passes) == []
    assert np.all(np.isfinite(rs.landmarks_2d[rs.landmarks_visible]))


def test_a_sample_that_goes_bad_is_quarantined_not_written_and_not_redrawn(make_manifest, tmp_path):
    """A light of infinite intensity (float32 radiance overflows): the sample keeps its index with a status
    and a reason, no image file is written, validation accepts it, and the rest of the shard is
    untouched. (The manifest caps intensities; the spec is edited below the manifest to get there.)"""
    from datagen.io.shards import DatasetLayout
    from datagen.pipeline import Worker
    from datagen.validate import validate_dataset

    m = make_manifest({"job": {"samples": 2, "shard_size": 2}, "identity": {"count": 1},
                       "camera": {"resolution": [32, 32]}, "render": {"spp": 1},
                       "lights": {"point": {"count": [1, 1]}}})
    w = Worker(m, tmp_path)
    w.ensure_dataset_files()
    staging = DatasetLayout(tmp_path).new_staging(0)
    records = []
    for i in range(2):
        spec = plan_sample(m, i)
        if i == 1:
            lights = [dict(l) for l in spec.lights]
            for l in lights:
                if l["type"] == "point":
                    l["intensity_rgb"] = [float("inf")] * 3
            spec = type(spec)(**{**spec.__dict__, "lights": lights})
        rs = w.render(spec)
        records.append(w.writer.write_sample(staging, rs, w.geometry.identity(spec)))
    assert records[0]["status"] == "ok"
    assert records[1]["status"] == "quarantined" and "non-finite" in records[1]["reason"]
    assert records[1]["index"] == 1 and records[1]["files"] == {}
    assert not list(staging.glob("000000000001*"))
    from datagen.io.shards import commit_dir, verify_staged_shard, write_json_atomic

    write_json_atomic(staging / "index.json", {"shard": 0, "schema_version": 1, "samples": records})
    verify_staged_shard(staging, [0, 1])  # the driver's pre-commit check: nulls the record's inf params
    commit_dir(staging, DatasetLayout(tmp_path).shard_dir(0))
    from datagen.executors.local import prepare_root
    from datagen.stages import dataset_header

    prepare_root(m, tmp_path, dataset_header(m, w.model))
    rep = validate_dataset(tmp_path)
    assert rep.ok, rep.summary()
    assert rep.samples[1].checks["quarantined"].startswith("non-finite")
    index = json.loads((DatasetLayout(tmp_path).shard_dir(0) / "index.json").read_text())
    assert [s["index"] for s in index["samples"]] == [0, 1]
    assert "Infinity" not in (DatasetLayout(tmp_path).shard_dir(0) / "index.json").read_text()


@pytest.mark.parametrize("dtype", ["bfloat16", "float16"])
def test_reduced_precision_generator_stays_finite_on_extreme_styles(dtype):
    """The bundled prior with its weights in reduced precision (on the CPU the synthesis layers
    then compute in float32 from the rounded weights, as the official code does off-GPU) on
    styles far outside the seeded basis (a hard simplex corner, and 10x outside the hull)
    writes no NaN or Inf."""
    import torch

    from datagen.neural.basis import SeededBasis
    from datagen.neural.checkpoints import open_generator
    from datagen.assets import BUNDLED_PRIOR

    G = open_generator(BUNDLED_PRIOR).eval()
    basis = SeededBasis(G, 16, seed=3, psi=0.7)
    logits = torch.zeros(2, basis.C, 16)
    logits[0, :, 0] = 1e4  # a hard corner of the simplex
    styles = basis.styles_from_logits(logits)
    styles = [torch.cat([s[:1], 10.0 * s[1:]]) for s in styles]  # and a style 10x outside the hull
    dt = getattr(torch, dtype)
    Gr = G.to(dt)
    with torch.no_grad():
        img = Gr.synthesis(styles=[s.to(dt) for s in styles], noise_mode="const")
    assert all(p.dtype == dt for p in Gr.parameters())
    assert torch.isfinite(img.float()).all()
    ref = G.float().synthesis(styles=styles, noise_mode="const")
    # bf16/fp16 keep the image close to the fp32 one on the in-hull style
    assert (img[0].float() - ref[0]).abs().mean() < 0.05
