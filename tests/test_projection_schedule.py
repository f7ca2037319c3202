"""The projection's step-size schedule for a fixed budget (issue 20): on the bundled prior, a
20-step solve with the budget schedule (cosine from lr 0.5 to 0.005, Adam β1 0.5) ends
lower than today's constant-rate 20-step solve on held-out draws; it is deterministic; the
default leaves the solve as it was; bad manifest values exit 2 naming the field."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from datagen.errors import ManifestError
from datagen.manifest import parse_manifest
from datagen.neural.basis import SeededBasis
from datagen.neural.encoder import random_keep_masks
from datagen.neural.energies import FallbackDistance
from datagen.neural.project import ProjectionOptions, lr_at, project

TODAY = ProjectionOptions(iterations=20, energy="fallback", anchor=False)
BUDGET = replace(TODAY, lr=0.5, lr_schedule="cosine", lr_final=0.01, adam_beta1=0.5)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _heldout(G, n=3, seed=2020):
    """Targets no basis of the solve contains: images of another basis (seed 4242, 32 codes),
    half their pixels blanked by a random keep mask; the solve uses basis seed 77 (64 codes)."""
    g = torch.Generator().manual_seed(seed)
    src = SeededBasis(G, 32, seed=4242, psi=0.7, segments_per_layer=16, grouping="slot")
    out = []
    for _ in range(n):
        L = (torch.randn(1, 1, src.n_basis, generator=g) + 0.3 * torch.randn(1, src.C, src.n_basis, generator=g)) * 2
        noise = G.synthesis.make_noise(1, generator=g)
        m = random_keep_masks(1, G.img_resolution, g, 0.0)
        with torch.no_grad():
            I = G.synthesis(styles=src.styles_from_logits(L), noise=noise).clamp(-1, 1)
        out.append((I * m, m))
    return out


def _energy(r, target, m) -> float:
    return float(FallbackDistance()(target, r.images, m).sum())


def test_budget_schedule_ends_lower_than_todays_20_step_solve(prior):
    b = SeededBasis(prior, 64, seed=77, psi=0.7, segments_per_layer=64)
    ratios = []
    for i, (target, m) in enumerate(_heldout(prior)):
        e_today = _energy(project(prior, target, m, b, TODAY, noise_seed=i), target, m)
        e_budget = _energy(project(prior, target, m, b, BUDGET, noise_seed=i), target, m)
        ratios.append(e_budget / e_today)
    # on these draws: 0.98, 0.90, 0.44 of today's energy (renders: README "Measured"). lr 1 with
    # eps 1e-5, a little better on renders, was 4.7x worse on the first draw: not chosen.
    assert max(ratios) < 1.0 and sum(ratios) / len(ratios) < 0.85, ratios


def test_budget_schedule_is_deterministic(prior):
    b = SeededBasis(prior, 16, seed=5, psi=0.7, segments_per_layer=8)
    target, m = _heldout(prior, n=1, seed=11)[0]
    o = replace(BUDGET, iterations=6)
    a = project(prior, target, m, b, o, noise_seed=3)
    c = project(prior, target, m, b, o, noise_seed=3)
    assert a.logits.numpy().tobytes() == c.logits.numpy().tobytes()
    assert a.images.numpy().tobytes() == c.images.numpy().tobytes()
    d = project(prior, target, m, b, replace(TODAY, iterations=6), noise_seed=3)
    assert a.images.numpy().tobytes() != d.images.numpy().tobytes()  # the schedule does change the solve


def test_lr_at_stretches_over_the_budget():
    assert [lr_at(TODAY, s, 20) for s in (0, 10, 19)] == [0.1, 0.1, 0.1]
    assert lr_at(BUDGET, 0, 20) == pytest.approx(0.5)
    assert lr_at(BUDGET, 19, 20) == pytest.approx(0.005)
    assert lr_at(BUDGET, 199, 200) == pytest.approx(0.005)
    assert all(lr_at(BUDGET, s, 20) > lr_at(BUDGET, s + 1, 20) for s in range(19))
    warm = replace(BUDGET, lr=1.0, lr_warmup=4)
    assert [round(lr_at(warm, s, 20), 6) for s in range(4)] == [0.2, 0.4, 0.6, 0.8]
    assert lr_at(warm, 4, 20) == pytest.approx(1.0)
    step = replace(BUDGET, lr=1.0, lr_schedule="step", lr_final=0.1)
    assert lr_at(step, 13, 20) == 1.0 and lr_at(step, 14, 20) == pytest.approx(0.1)
    assert math.isclose(lr_at(BUDGET, 0, 1), 0.5)  # a one-step solve runs at lr


def test_manifest_fields_reach_the_options():
    m = parse_manifest({"projection": {"lr": 1.0, "lr_schedule": "cosine", "lr_warmup": 2, "lr_final": 0.05,
                                       "adam_beta1": 0.5, "adam_beta2": 0.99, "adam_eps": 1e-5}})
    o = ProjectionOptions.from_section(m.projection)
    assert (o.lr, o.lr_schedule, o.lr_warmup, o.lr_final, o.adam_beta1, o.adam_beta2, o.adam_eps) == \
        (1.0, "cosine", 2, 0.05, 0.5, 0.99, 1e-5)
    d = ProjectionOptions.from_section(parse_manifest({}).projection)
    assert (d.lr_schedule, d.adam_beta1, d.adam_beta2, d.adam_eps) == ("constant", 0.9, 0.999, 1e-8)  # today's Adam


@pytest.mark.parametrize("field,value", [("lr_schedule", "linear"), ("lr_final", 1.5), ("adam_beta1", 1.0),
                                         ("adam_eps", 0.0), ("lr_warmup", -1)])
def test_bad_values_are_manifest_errors_naming_the_field(field, value):
    with pytest.raises(ManifestError) as e:
        parse_manifest({"projection": {field: value}})
    assert e.value.path == f"projection.{field}"


def test_bad_schedule_exits_2_naming_the_field(tmp_path):
    toml = tmp_path / "m.toml"
    toml.write_text('[job]\nsamples = 1\n[projection]\nenabled = true\nlr_schedule = "linear"\n')
    r = subprocess.run([sys.executable, "-m", "datagen", "run", str(toml), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "projection.lr_schedule" in r.stderr + r.stdout
    assert not (tmp_path / "o" / "dataset.json").exists()
