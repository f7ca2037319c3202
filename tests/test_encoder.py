"""The projection's amortised initialiser (datagen.neural.encoder): trained tiny (a few hundred
images, under a minute) on the bundled prior's own draws; checked against the basis-mean start
on held-out draws. (The random-weight test generator maps codes to images too chaotically for
any small encoder to learn in seconds; the file-handling tests use it.)"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from datagen.cli import main
from datagen.errors import ManifestError
from datagen.manifest import ProjectionSection
from datagen.neural.basis import SeededBasis
from datagen.neural.checkpoints import generator_fingerprint, open_generator
from datagen.neural.encoder import (EncoderConfig, EncoderTrainer, encoder_path_for, fit_logits, load_encoder,
                                    load_encoder_for, random_keep_masks, save_encoder)
from datagen.neural.energies import FallbackDistance
from datagen.neural.project import ProjectionOptions, project

WEIGHTS = Path(__file__).parent / "data" / "sg2_tiny_weights.safetensors"
CFG = EncoderConfig(batch=32, pool_size=128, pool_steps=100, n_basis=16, width=16, hidden=128, lr=2e-3,
                    save_every=5, seed=7)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def G():
    g = open_generator(WEIGHTS)
    g.eval()
    return g


@pytest.fixture(scope="module")
def trained(prior):
    tr = EncoderTrainer(prior, CFG, generator_fingerprint(prior))
    tr.train(STEPS)
    return tr


STEPS = 400
SMALL = replace(CFG, batch=8, pool_size=16, pool_steps=2)  # file handling: tiny pools, a new pool every 2 steps


def _heldout(G, n=6, seed=999):
    """Draws no training step saw: another basis (seed, size, segments) and another RNG."""
    g = torch.Generator().manual_seed(seed)
    b = SeededBasis(G, 32, seed=4242, psi=0.7, segments_per_layer=16, grouping="slot")
    out = []
    for _ in range(n):
        L = (torch.randn(1, 1, b.n_basis, generator=g) + 0.3 * torch.randn(1, b.C, b.n_basis, generator=g)) * 2.0
        noise = G.synthesis.make_noise(1, generator=g)
        m = random_keep_masks(1, G.img_resolution, g, 0.0)
        with torch.no_grad():
            I = G.synthesis(styles=b.styles_from_logits(L), noise=noise).clamp(-1, 1)
        out.append((I, m, noise))
    return b, out


def test_encoder_start_beats_basis_mean_on_heldout_draws(prior, trained):
    G = prior
    d = FallbackDistance()
    b, draws = _heldout(G)
    e_mean, e_enc = [], []
    for I, m, noise in draws:
        L = fit_logits(b, trained.net.predict_x(G, I, m))
        with torch.no_grad():
            P0 = G.synthesis(styles=b.styles_from_logits(b.init_logits(1)), noise=noise)
            P1 = G.synthesis(styles=b.styles_from_logits(L), noise=noise)
        e_mean.append(float(d(I, P0, m)))
        e_enc.append(float(d(I, P1, m)))
    assert trained.history[-1]["loss"] < trained.history[0]["loss"]
    assert sum(e_enc) < 0.95 * sum(e_mean), (e_enc, e_mean)


def test_resume_gives_the_weights_of_an_uninterrupted_run(G, tmp_path):
    fp = generator_fingerprint(G)
    a = EncoderTrainer(G, SMALL, fp)
    a.train(6)
    b = EncoderTrainer(G, SMALL, fp)
    sp = tmp_path / "enc.state.pt"
    b.train(3, state_path=sp)
    c = EncoderTrainer(G, SMALL, fp)
    c.load_state(sp)
    assert c.step == 3
    c.train(3)
    for (k, va), vc in zip(a.net.state_dict().items(), c.net.state_dict().values()):
        assert torch.equal(va, vc), k
    # and it differs from a run that stopped at 3 (the resume really trained)
    assert not torch.equal(b.net.head[-1].weight, c.net.head[-1].weight)


def test_training_is_deterministic_and_saved_encoder_round_trips(G, tmp_path):
    fp = generator_fingerprint(G)
    a, b = EncoderTrainer(G, SMALL, fp), EncoderTrainer(G, SMALL, fp)
    a.train(3)
    b.train(3)
    for va, vb in zip(a.net.state_dict().values(), b.net.state_dict().values()):
        assert torch.equal(va, vb)
    other = EncoderTrainer(G, replace(SMALL, seed=8), fp)
    other.train(3)
    assert not torch.equal(a.net.head[-1].weight, other.net.head[-1].weight)
    p = tmp_path / "enc.safetensors"
    save_encoder(a, p)
    back = load_encoder(p, fp)
    _, draws = _heldout(G, n=1)
    I, m, _ = draws[0]
    assert torch.equal(back.predict_w(I, m), a.net.predict_w(I, m))
    with pytest.raises(Exception, match="made for generator"):
        load_encoder(p, "0" * 64)


def test_projection_starts_from_the_encoder_and_records_it(prior, trained):
    G = prior
    b, draws = _heldout(G, n=1, seed=5)
    I, m, _ = draws[0]
    target = I * m
    base = ProjectionOptions(iterations=3, energy="fallback", anchor=False)
    r0 = project(G, target, m, b, base, noise_seed=1)
    r1 = project(G, target, m, b, replace(base, initialiser="encoder", encoder=trained.net), noise_seed=1)
    assert r0.info["initialiser"] == "basis_mean" and r1.info["initialiser"] == "encoder"
    assert r1.losses[0]["rend"] < r0.losses[0]["rend"]  # the first step already sees a closer image
    assert "init_s" in r1.timings
    with pytest.raises(ValueError, match="options.encoder"):
        project(G, target, m, b, replace(base, initialiser="encoder"))


def test_missing_encoder_is_a_manifest_error_naming_the_field(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    pr = ProjectionSection(enabled=True, generator=str(WEIGHTS), initialiser="encoder")
    fp = generator_fingerprint(WEIGHTS)
    with pytest.raises(ManifestError) as e:
        load_encoder_for(pr)
    assert e.value.path == "projection.initialiser" and "datagen prior encoder train" in str(e.value)
    pr2 = replace(pr, encoder=str(tmp_path / "nope.safetensors"))
    with pytest.raises(ManifestError) as e:
        load_encoder_for(pr2)
    assert e.value.path == "projection.encoder"
    assert encoder_path_for(WEIGHTS, fp).name == f"{WEIGHTS.name}.encoder-{fp[:12]}.safetensors"


def test_cli_trains_resumes_and_caches_by_fingerprint(tmp_path, capsys):
    out = tmp_path / "enc.safetensors"
    args = ["prior", "encoder", "train", "--generator", str(WEIGHTS), "--out", str(out), "--steps", "2",
            "--batch", "2", "--no-progress", "--pool-size", "4", "--threads", "1"]
    assert main(args) == 0
    assert out.is_file() and Path(str(out) + ".state.pt").is_file()
    assert main(args + ["--resume"]) == 0
    assert load_encoder(out, generator_fingerprint(WEIGHTS)).info["step"] == 4
    assert main(["prior", "encoder", "train", "--generator", str(tmp_path / "none.pt"), "--no-progress"]) == 2
    capsys.readouterr()


def test_target_features_once_per_window_give_the_same_solve(G):
    """The VGG energy's Φ(M·I) computed once per window equals recomputing it every step
    (random VGG weights: the values, not the perception, are what is checked)."""
    from datagen.neural.vgg import VGG16Features

    torch.manual_seed(0)
    phi = VGG16Features().eval()
    b = SeededBasis(G, 8, seed=3, psi=0.7, segments_per_layer=4, grouping="slot")
    _, draws = _heldout(G, n=1, seed=11)
    I, m, _ = draws[0]
    o = ProjectionOptions(iterations=3, energy="vgg", vgg=phi, anchor=False)
    a = project(G, I * m, m, b, o, noise_seed=2)
    c = project(G, I * m, m, b, replace(o, reuse_target_features=False), noise_seed=2)
    assert [r["total"] for r in a.losses] == [r["total"] for r in c.losses]
    assert torch.equal(a.images, c.images)
