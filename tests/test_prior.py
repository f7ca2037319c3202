"""The prior trainer (`datagen prior train`) and the bundled prior. Fast: tiny images, 32²."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from datagen.display import write_png
from datagen.neural.checkpoints import open_generator
from datagen.neural.prior import (BUNDLED_PRIOR, PriorConfig, PriorTrainer, build_prior_generator,
                                  codes_to_w, load_training_images, read_png, state_path_for)

R = 32


def _tiny_images(n=6, seed=0):
    """Smooth reddish blobs on varied backgrounds, (H, W, 3) uint8, 40² (resized to 32)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:40, 0:40] / 40.0
    out = []
    for i in range(n):
        bg = rng.uniform(0.1, 0.4, 3)
        cx, cy, r = rng.uniform(0.35, 0.65), rng.uniform(0.35, 0.65), rng.uniform(0.2, 0.3)
        blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * r * r))[..., None]
        img = bg * (1 - blob) + np.array([0.9, 0.45, 0.3]) * blob
        out.append(np.clip(img * 255, 0, 255).astype(np.uint8))
    return out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("portraits")
    imgs = _tiny_images()
    for i, im in enumerate(imgs[:4]):
        write_png(d / f"p{i}.png", im)
    for i, im in enumerate(imgs[4:]):
        np.save(d / f"q{i}.npy", im)
    return d, imgs


def _cfg(**kw):
    base = dict(resolution=R, z_dim=32, channel_max=32, batch=4, lr_g=3e-3, lr_codes=3e-2, save_every=5, seed=3)
    base.update(kw)
    return PriorConfig(**base)


def test_png_reader_roundtrip(folder):
    d, imgs = folder
    back = read_png(d / "p1.png")
    assert back.shape == (40, 40, 3)
    assert np.abs(back * 255 - imgs[1]).max() < 0.5


def test_training_reduces_reconstruction_loss(folder):
    torch.set_num_threads(1)
    d, _ = folder
    x, v, info = load_training_images(d, R)
    assert x.shape == (6, 3, R, R) and info["count"] == 6 and float(x.min()) >= -1 and float(x.max()) <= 1
    tr = PriorTrainer(x, v, _cfg())
    before = tr.reconstruction_loss()
    tr.train(40)
    after = tr.reconstruction_loss()
    assert after < 0.8 * before, (before, after)


def test_resume_continues_step_loss_and_codes(folder, tmp_path):
    torch.set_num_threads(1)
    d, _ = folder
    x, v, _ = load_training_images(d, R)
    out = tmp_path / "g.safetensors"
    sp = state_path_for(out)
    a = PriorTrainer(x, v, _cfg())
    a.train(10, state_path=sp, export_path=out)
    assert sp.exists() and out.exists()
    codes10 = a.codes.detach().clone()
    a.train(5)                       # uninterrupted reference: 15 steps
    b = PriorTrainer(x, v, _cfg())   # a fresh process would start here
    assert not torch.equal(b.codes.detach(), codes10)
    b.load_state(sp)
    assert b.step == 10 and torch.equal(b.codes.detach(), codes10)
    assert [h["step"] for h in b.history] == [10]
    b.train(5)
    assert b.step == 15 and [h["step"] for h in b.history] == [10, 15]
    assert b.history[-1]["loss"] == pytest.approx(a.history[-1]["loss"], rel=1e-4, abs=1e-5)
    assert torch.allclose(b.codes.detach(), a.codes.detach(), atol=1e-5)


def test_fitted_codes_sample_like_the_data(folder):
    """Sampled z's of the fitted generator match the data's colour statistics better than an
    untrained generator's."""
    torch.set_num_threads(1)
    d, _ = folder
    x, v, _ = load_training_images(d, R)
    tr = PriorTrainer(x, v, _cfg())
    tr.train(60)
    G, fit = tr.fitted_generator()
    # The mapping reproduces the code distribution's mean in W.
    z = torch.randn(512, G.z_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        w = G.mapping(z, None)[:, 0]
    wc = codes_to_w(tr.codes.detach())
    assert (w.mean(0) - wc.mean(0)).abs().mean() < 0.25 * wc.std(0).mean()
    untrained = build_prior_generator(R, 32, 32, seed=11).eval()

    def stats(img):  # per-channel mean and std over images and pixels, in [0, 1]
        im = ((img.clamp(-1, 1) + 1) / 2)
        return torch.cat([im.mean(dim=(0, 2, 3)), im.std(dim=(0, 2, 3))])

    data_stats = stats(x)
    zs = torch.randn(32, G.z_dim, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        d_fit = (stats(G(zs, noise_mode="const")) - data_stats).abs().mean()
        d_raw = (stats(untrained(zs, noise_mode="const")) - data_stats).abs().mean()
    assert d_fit < 0.5 * d_raw, (float(d_fit), float(d_raw))


@pytest.mark.skipif(not BUNDLED_PRIOR.exists(), reason="bundled prior not built")
def test_bundled_prior_loads_and_renders():
    assert BUNDLED_PRIOR.stat().st_size < 30 * 2 ** 20
    G = open_generator(BUNDLED_PRIOR)
    layout = G.synthesis.style_layout()
    assert len(layout) == 3 * int(np.log2(G.img_resolution)) - 4  # conv1+torgb at 4, 3 per block after
    assert {s.name for s in layout} >= {"b4.conv1", "b4.torgb", f"b{G.img_resolution}.torgb"}
    assert "MIT" in G.provenance.get("licence", "")
    z = torch.randn(4, G.z_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        img = G(z, truncation_psi=0.7, noise_mode="const")
        ws = G.mapping(z, None)
        img2 = G.synthesis(styles=G.synthesis.w_to_styles(ws), noise_mode="const")
    assert img.shape == (4, 3, G.img_resolution, G.img_resolution) and torch.isfinite(img).all()
    assert torch.isfinite(img2).all()
    # Seeds land on the training data's colours better than an untrained generator of that shape.
    meta = json.loads((BUNDLED_PRIOR.parent / "provenance.json").read_text())
    target = torch.tensor(meta["data_colour_stats"])
    untrained = build_prior_generator(G.img_resolution, G.z_dim, seed=5).eval()

    def stats(img):
        im = ((img.clamp(-1, 1) + 1) / 2)
        return torch.cat([im.mean(dim=(0, 2, 3)), im.std(dim=(0, 2, 3))])

    zs = torch.randn(16, G.z_dim, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        d_fit = (stats(G(zs, noise_mode="const")) - target).abs().mean()
        d_raw = (stats(untrained(zs, noise_mode="const")) - target).abs().mean()
    assert d_fit < d_raw
