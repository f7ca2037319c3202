"""Seeded-basis S-space projection (paper §3.2–3.3), its energies, VGG16 loading and alignment.

All on the tiny random-weight 64² generator in tests/data, with few iterations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datagen.neural import align  # noqa: E402
from datagen.neural.basis import SeededBasis, split_sizes, stable_softmax  # noqa: E402
from datagen.neural.checkpoints import load_generator  # noqa: E402
from datagen.neural.energies import (FallbackDistance, Lambdas, PerceptualDistance,  # noqa: E402
                                     consistency_energy, make_distance, masked_ssim)
from datagen.neural.project import ProjectionOptions, project  # noqa: E402
from datagen.neural.vgg import TORCHVISION_INDICES, VGG16Features, load_vgg16  # noqa: E402

WEIGHTS = Path(__file__).parent / "data" / "sg2_tiny_weights.safetensors"


@pytest.fixture(scope="module", autouse=True)
def one_thread(torch_one_thread):
    yield


@pytest.fixture(scope="module")
def G():
    return load_generator(WEIGHTS)


@pytest.fixture(scope="module")
def basis(G):
    return SeededBasis(G, n_basis=8, seed=1, psi=0.7, segments_per_layer=4)


def _hole_mask(K=2, R=64, lo=24, hi=40):
    m = torch.ones(K, 1, R, R)
    m[:, :, lo:hi, lo:hi] = 0
    return m


# ---------------------------------------------------------------------------------------------
# Basis
# ---------------------------------------------------------------------------------------------

def test_split_sizes_near_equal():
    for w, p in [(64, 64), (512, 64), (100, 64), (32, 64), (7, 3)]:
        s = split_sizes(w, p)
        assert sum(s) == w and len(s) == min(p, w) and max(s) - min(s) <= 1


def test_basis_segments_follow_w_index_layers(G):
    b = SeededBasis(G, n_basis=4, seed=0, psi=0.7, segments_per_layer=64)
    layout = G.synthesis.style_layout()
    widths = {}
    for s in layout:
        widths[s.w_index] = widths.get(s.w_index, 0) + s.width
    assert b.num_layers == G.num_ws == len(widths)
    assert b.C == sum(min(64, w) for w in widths.values())
    # contiguous, covering, each inside one layer
    pos = 0
    for seg in b.segments:
        assert seg.start == pos and seg.stop > seg.start
        pos = seg.stop
    assert pos == b.D == sum(s.width for s in layout)
    assert b.coarse().C == 1 and b.coarse().B is b.B
    assert b.with_segments(64, "slot").C == sum(min(64, s.width) for s in layout)
    d = b.describe()
    assert d["psi"] == 0.7 and d["C"] == b.C and d["n_basis"] == 4


def test_basis_is_seeded_and_truncated(G):
    a = SeededBasis(G, 4, seed=5, psi=0.5)
    b = SeededBasis(G, 4, seed=5, psi=0.5)
    c = SeededBasis(G, 4, seed=6, psi=0.5)
    assert torch.equal(a.B, b.B) and not torch.equal(a.B, c.B)
    # Truncation acts in W and styles are affine in w, so the rows move on straight lines
    # towards the mean: psi = 0 gives one row (the mean's styles) N times, and the rows at psi
    # are B(0) + psi (B(1) - B(0)) for the same seed.
    b0, b1 = SeededBasis(G, 4, seed=5, psi=0.0).B, SeededBasis(G, 4, seed=5, psi=1.0).B
    assert torch.allclose(b0, b0[:1].expand_as(b0), atol=1e-6)
    assert not torch.allclose(b1, b1[:1].expand_as(b1), atol=1e-3)
    assert torch.allclose(a.B, b0 + 0.5 * (b1 - b0), atol=1e-5)


def test_one_hot_logits_give_basis_vectors(basis):
    logits = torch.full((1, basis.C, basis.n_basis), -1e4)
    logits[..., 3] = 1e4
    x = basis.mix(logits)
    assert torch.allclose(x[0], basis.B[3], atol=1e-6)
    styles = basis.styles_from_logits(logits)
    assert [tuple(s.shape) for s in styles] == [(1, s.width) for s in basis.layout]


@pytest.mark.parametrize("scale", [1.0, 1e2, 1e4])
def test_weights_on_simplex_under_huge_logits(basis, scale):
    g = torch.Generator().manual_seed(0)
    logits = scale * torch.randn(3, basis.C, basis.n_basis, generator=g)
    logits[0, 0] = torch.tensor([1e4, -1e4] * (basis.n_basis // 2))
    logits[1, 1] = float("inf")
    logits[1, 2, 0] = float("nan")
    logits[2, 3] = -float("inf")
    a = basis.weights(logits)
    assert torch.isfinite(a).all()
    assert (a >= 0).all()
    assert torch.allclose(a.sum(-1), torch.ones(3, basis.C), atol=1e-6)
    assert torch.isfinite(basis.mix(logits)).all()


def test_stable_softmax_gradient_finite():
    x = torch.tensor([[1e4, -1e4, 0.0, 3.0]], requires_grad=True)
    stable_softmax(x).square().sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("lr", [1e3, 1e8])
def test_extreme_learning_rates_stay_on_simplex(G, basis, lr):
    g = torch.Generator().manual_seed(2)
    T = torch.rand(2, 3, 64, 64, generator=g) * 2 - 1
    r = project(G, T, _hole_mask(), basis, ProjectionOptions(iterations=3, lr=lr, energy="fallback", anchor=False))
    assert torch.isfinite(r.logits).all() and torch.isfinite(r.images).all()
    a = basis.weights(r.logits)
    assert (a >= 0).all() and torch.allclose(a.sum(-1), torch.ones_like(a.sum(-1)), atol=1e-6)
    assert all(np.isfinite(rec["total"]) for rec in r.losses)


# ---------------------------------------------------------------------------------------------
# Known answer: a target inside the convex hull is recovered
# ---------------------------------------------------------------------------------------------

def test_recovers_target_inside_convex_hull(G, basis):
    """Target = G(x*) with x* from random logits (inside the hull) and the sequence's noise.
    From the centroid start (mean L1 ≈ 0.48 on images of range ±6), 40 iterations of the
    L1+SSIM fallback bring the mean L1 over the whole image, hole included, below 0.15 and below
    a third of the start; on this machine 50 iterations give ≈ 0.06, 100 give ≈ 0.024."""
    g = torch.Generator().manual_seed(3)
    true = 2.0 * torch.randn(2, basis.C, basis.n_basis, generator=g)
    noise = G.synthesis.make_noise(1, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        T = G.synthesis(styles=basis.styles_from_logits(true), noise_mode="const", noise=noise)
        start = G.synthesis(styles=basis.styles_from_logits(basis.init_logits(2)), noise_mode="const",
                            noise=noise)
    M = _hole_mask()
    r = project(G, T, M, basis, ProjectionOptions(iterations=40, lr=0.1, energy="fallback", anchor=False), noise_seed=0)
    e0 = float((start - T).abs().mean())
    e = float((r.images - T).abs().mean())
    hole = (1 - M).bool().expand_as(T)
    e_hole0 = float((start - T).abs()[hole].mean())
    e_hole = float((r.images - T).abs()[hole].mean())
    assert e < 0.15 and e < e0 / 3, (e0, e)
    assert e_hole < e_hole0 / 2, (e_hole0, e_hole)
    assert r.iterations_run["windows"] == [40] and r.iterations_run["total"] == 40
    assert r.energy == "fallback" and r.noise_mode == "const" and not r.anchor_used
    losses = [rec["total"] for rec in r.losses]
    assert losses[-1] < losses[0]


# ---------------------------------------------------------------------------------------------
# Anchor, windows, noise, skipping, early stopping
# ---------------------------------------------------------------------------------------------

def test_anchor_solve_and_windows(G, basis):
    g = torch.Generator().manual_seed(4)
    T = torch.rand(3, 3, 64, 64, generator=g) * 2 - 1
    M = _hole_mask(3)
    r = project(G, T, M, basis, ProjectionOptions(iterations=2, anchor_iterations=2, energy="fallback"), ordered=True)
    assert r.anchor_used and "C = 1" in r.anchor_reason
    assert r.iterations_run["anchor"] == [2, 2] and r.iterations_run["windows"] == [2, 2]
    assert r.info["windows"] == [[0, 1], [2]]
    assert r.anchor_image.shape == (1, 3, 64, 64) and r.x_bar.shape == (basis.D,)
    assert any(rec["inpt"] > 0 for rec in r.losses if rec["phase"] == "windows")
    assert any(rec["temp"] > 0 for rec in r.losses if rec["phase"] == "windows")
    assert r.images.shape == (3, 3, 64, 64) and r.logits.shape == (3, basis.C, basis.n_basis)
    assert [tuple(s.shape) for s in r.styles] == [(3, s.width) for s in basis.layout]
    assert set(r.timings) >= {"anchor_s", "solve_s", "per_frame_s", "total_s"}


def test_anchor_skipped_under_camera_motion_and_without_inpt(G, basis):
    T = torch.zeros(2, 3, 64, 64)
    M = _hole_mask()
    r = project(G, T, M, basis, ProjectionOptions(iterations=1, energy="fallback"), camera_motion=True)
    assert not r.anchor_used and "camera motion" in r.anchor_reason and r.noise_mode == "none"
    assert r.iterations_run["anchor"] == []
    r = project(G, T, M, basis, ProjectionOptions(iterations=1, energy="fallback", lambdas={"inpt": 0.0}))
    assert not r.anchor_used and "λ_inpt = 0" in r.anchor_reason and r.noise_mode == "const"


def _corner_targets(K=2, R=64, s=8):
    S = torch.zeros(K, 1, R, R)
    S[:, :, :s, :s] = 1
    S[:, :, :s, R - s:] = 1
    return S


def test_background_soft_targets_guide_the_background(G, basis):
    """Known answer: target G(x*); kept = a central face box; soft targets = the two top corners.
    After 20 iterations the corner error is clearly lower with them (≈ 0.135 vs 0.185 here, and
    ≈ 0.72–0.80 of it for other target seeds); the anchor is skipped with the paper's reason and
    λ_inpt is 0 at every step."""
    g = torch.Generator().manual_seed(3)
    true = 2.0 * torch.randn(2, basis.C, basis.n_basis, generator=g)
    noise = G.synthesis.make_noise(1, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        T = G.synthesis(styles=basis.styles_from_logits(true), noise_mode="const", noise=noise)
    M = torch.zeros(2, 1, 64, 64)
    M[:, :, 20:52, 16:48] = 1
    S = _corner_targets()
    region = S.bool().expand_as(T)
    r0 = project(G, T, M, basis, ProjectionOptions(iterations=20, energy="fallback", anchor=False), noise_seed=0)
    r1 = project(G, T, M, basis, ProjectionOptions(iterations=20, energy="fallback"), noise_seed=0, soft_targets=S)
    e0 = float((r0.images - T).abs()[region].mean())
    e1 = float((r1.images - T).abs()[region].mean())
    assert e1 < 0.85 * e0, (e0, e1)
    assert not r1.anchor_used and r1.anchor_reason == "skipped: frames carry background targets"
    assert r1.iterations_run["anchor"] == [] and r1.anchor_image is None
    assert all(rec["inpt"] == 0 and rec["bg"] > 0 for rec in r1.losses)
    assert all(rec["bg"] == 0 for rec in r0.losses)
    assert r1.info["soft_target_fraction"] == [pytest.approx(128 / 64 ** 2)] * 2
    assert r1.info["lambdas"]["bg"] == 0.1


def test_soft_targets_on_kept_or_invalid_pixels_count_as_none(G, basis):
    T = torch.zeros(2, 3, 64, 64)
    M = _hole_mask()
    S = torch.zeros(2, 1, 64, 64)
    S[:, :, :4] = 1  # all kept pixels
    r = project(G, T, M, basis, ProjectionOptions(iterations=1, anchor_iterations=1, energy="fallback"), soft_targets=S)
    assert r.anchor_used and all(rec["bg"] == 0 for rec in r.losses)
    with pytest.raises(ValueError, match="soft_targets"):
        project(G, T, M, basis, ProjectionOptions(iterations=1, energy="fallback"), soft_targets=S[:1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        project(G, T, M, basis, ProjectionOptions(iterations=1, energy="fallback"), soft_targets=2 * S)


def test_noise_is_shared_by_the_frames(G, basis):
    """Identical targets and logits in both frames give identical projections (one noise set)."""
    T = torch.zeros(2, 3, 64, 64)
    r = project(G, T, _hole_mask(), basis, ProjectionOptions(iterations=0, energy="fallback", anchor=False))
    assert torch.equal(r.images[0], r.images[1])


def test_skip_when_nothing_to_inpaint(G, basis):
    T = torch.rand(2, 3, 64, 64)
    r = project(G, T, torch.ones(2, 1, 64, 64), basis, ProjectionOptions(iterations=5, energy="fallback"))
    assert r.skipped and "nothing to inpaint" in r.skip_reason and torch.equal(r.images, T)
    # holes entirely outside the valid crop do not count either
    M = _hole_mask()
    valid = M.clone()
    r = project(G, T, M, basis, ProjectionOptions(iterations=5, energy="fallback"), valid=valid)
    assert r.skipped


def test_early_stopping_on_plateau(G, basis):
    T = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(1)) * 2 - 1
    r = project(G, T, _hole_mask(), basis, ProjectionOptions(iterations=50, lr=0.1, energy="fallback", anchor=False,
                                                             early_stop_tol=1.0, early_stop_patience=3))
    assert r.iterations_run["windows"] == [4]


# ---------------------------------------------------------------------------------------------
# Energies and VGG16
# ---------------------------------------------------------------------------------------------

def _random_torchvision_vgg16_state(seed=0) -> dict:
    g = torch.Generator().manual_seed(seed)
    cfg = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
    state, cin, i = {}, 3, 0
    for v in cfg:
        if v == "M":
            i += 1
            continue
        state[f"features.{i}.weight"] = torch.randn(v, cin, 3, 3, generator=g) * (2.0 / (9 * cin)) ** 0.5
        state[f"features.{i}.bias"] = torch.randn(v, generator=g) * 0.01
        cin, i = v, i + 2
    state["classifier.0.weight"] = torch.zeros(8, 8)  # ignored (real size irrelevant here)
    return state


@pytest.fixture(scope="module")
def vgg_state():
    return _random_torchvision_vgg16_state()


def test_vgg_loads_torchvision_layout(tmp_path, vgg_state, monkeypatch):
    from safetensors.torch import save_file

    assert [k for k in vgg_state if k.startswith("features.")][::2][:7] == \
        [f"features.{i}.weight" for i in TORCHVISION_INDICES]
    pth = tmp_path / "vgg16.pth"
    torch.save(vgg_state, pth)
    st = tmp_path / "vgg16.safetensors"
    save_file({k: v.contiguous() for k, v in vgg_state.items()}, str(st))
    a, b = load_vgg16(pth), load_vgg16(st)
    assert torch.equal(a.conv(14).weight, vgg_state["features.14.weight"])
    x = torch.rand(2, 3, 64, 64) * 2 - 1
    fa, fb = a(x), b(x)
    assert [tuple(f.shape) for f in fa] == [(2, 64, 64, 64), (2, 64, 64, 64), (2, 128, 32, 32), (2, 256, 16, 16)]
    assert all(torch.equal(u, v) for u, v in zip(fa, fb))
    # No path and no environment setting: no network (the fallback energy runs); the
    # environment variable, when set, names the weights instead.
    monkeypatch.delenv("DATAGEN_VGG16_WEIGHTS", raising=False)
    assert load_vgg16(None) is None
    monkeypatch.setenv("DATAGEN_VGG16_WEIGHTS", str(st))
    env = load_vgg16(None)
    assert env is not None and torch.equal(env.conv(14).weight, vgg_state["features.14.weight"])
    with pytest.raises(ValueError, match="missing"):
        VGG16Features().load_torchvision_state({"features.0.weight": vgg_state["features.0.weight"]})
    with pytest.raises(FileNotFoundError):
        load_vgg16(tmp_path / "nope.pth")


def test_make_distance_choices(tmp_path, vgg_state, monkeypatch):
    monkeypatch.delenv("DATAGEN_VGG16_WEIGHTS", raising=False)
    assert isinstance(make_distance("auto"), FallbackDistance)
    with pytest.raises(ValueError, match="VGG16 weights"):
        make_distance("vgg")
    p = tmp_path / "w.pth"
    torch.save(vgg_state, p)
    monkeypatch.setenv("DATAGEN_VGG16_WEIGHTS", str(p))
    assert isinstance(make_distance("auto"), PerceptualDistance)


@pytest.mark.parametrize("kind", ["vgg", "fallback"])
def test_masked_distance_ignores_pixels_outside_mask(vgg_state, kind):
    d = FallbackDistance() if kind == "fallback" else PerceptualDistance(
        VGG16Features().load_torchvision_state(vgg_state))
    g = torch.Generator().manual_seed(0)
    I = torch.rand(2, 3, 64, 64, generator=g) * 2 - 1
    P = torch.rand(2, 3, 64, 64, generator=g) * 2 - 1
    M = _hole_mask()
    M[1, :, :, :10] = 0.3  # soft weights are fine; only M == 0 is "outside"
    e1 = d(I, P, M)
    P2 = torch.where(M > 0, P, torch.full_like(P, 5.0))
    I2 = torch.where(M > 0, I, -torch.rand(I.shape, generator=g))
    e2 = d(I2, P2, M)
    assert torch.allclose(e1, e2, rtol=1e-6, atol=1e-7)
    Pg = P.clone().requires_grad_(True)
    d(I, Pg, M).sum().backward()
    assert float(Pg.grad[(M == 0).expand_as(Pg)].abs().max()) == 0.0
    assert float(Pg.grad.abs().max()) > 0


def test_fallback_zero_for_identical_images():
    g = torch.Generator().manual_seed(1)
    I = torch.rand(2, 3, 64, 64, generator=g) * 2 - 1
    M = _hole_mask()
    assert float(FallbackDistance()(I, I.clone(), M).abs().max()) < 1e-6
    assert torch.allclose(masked_ssim(I, I.clone(), M), torch.ones(2), atol=1e-6)
    assert float(FallbackDistance()(I, I + 0.1, M).min()) > 0.01


def test_consistency_terms():
    lam = Lambdas()
    assert (lam.rend, lam.seg, lam.mean, lam.temp, lam.inpt) == (1, 0.01, 1e-4, 1e-4, 0.1)
    assert lam.bg == 0.1  # ours, not the paper's
    x = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
    unordered = consistency_energy(x, lam, x_bar=x.mean(0), ordered=False)
    assert float(unordered["temp"]) == 0.0
    assert float(unordered["mean"]) == pytest.approx(1e-4 * 2 * (0.25 + 1.0))
    ordered = consistency_energy(x, lam, x_bar=x.mean(0), x_prev=torch.tensor([1.0, 0.0]), ordered=True)
    assert float(ordered["temp"]) == pytest.approx(1e-4 * (1.0 + 5.0))


# ---------------------------------------------------------------------------------------------
# Alignment
# ---------------------------------------------------------------------------------------------

def _synthetic_landmarks(angle_deg=25.0, scale=30.0, centre=(150.0, 140.0)) -> np.ndarray:
    """Canonical upright face (eyes at y=0, mouth below), rotated, scaled and moved."""
    lm = np.zeros((68, 2))
    ring = np.array([[np.cos(t), 0.4 * np.sin(t)] for t in np.linspace(0, 2 * np.pi, 6, endpoint=False)]) * 0.3
    lm[36:42] = ring + [-1.0, 0.0]
    lm[42:48] = ring + [1.0, 0.0]
    lm[48:60] = np.array([[np.cos(t) * 0.8, 1.6 + 0.3 * np.sin(t)] for t in np.linspace(np.pi, 3 * np.pi, 12, endpoint=False)])
    lm[48] = [-0.8, 1.6]
    lm[54] = [0.8, 1.6]
    lm[:36] = np.stack([np.linspace(-1.5, 1.5, 36), np.full(36, -0.8)], 1)
    lm[60:] = lm[48:56] * 0.9
    a = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return lm @ rot.T * scale + np.asarray(centre)


def test_alignment_levels_the_eyes_of_a_rotated_face():
    lm = _synthetic_landmarks(25.0)
    quad = align.ffhq_crop_quad(lm)
    size = 64
    c = align.map_points(lm, quad, size)
    eye_l, eye_r = c[36:42].mean(0), c[42:48].mean(0)
    assert abs(eye_l[1] - eye_r[1]) < 1e-9 and eye_l[0] < eye_r[0]
    mouth = (c[48] + c[54]) / 2
    assert mouth[1] > eye_l[1] and abs(mouth[0] - size / 2) < 1e-9
    # FFHQ geometry: half side = max(2|e2e|, 1.8|e2m|) (here 2|e2e|), so |e2e| = size / 4 in the
    # crop; the crop centre is eye_avg + 0.1 e2m
    eye_avg = (eye_l + eye_r) / 2
    e2m = mouth - eye_avg
    assert np.hypot(*(eye_r - eye_l)) == pytest.approx(size / 4, rel=1e-9)
    assert eye_avg + 0.1 * e2m == pytest.approx([size / 2, size / 2], abs=1e-9)
    # inverse maps back
    assert np.allclose(align.map_points(c, quad, size, inverse=True), lm, atol=1e-9)


def test_warp_round_trip_and_validity():
    H, W = 240, 300
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64) + 0.5
    img = np.stack([np.sin(xx / 17.0), np.cos(yy / 13.0), np.sin((xx + yy) / 23.0)], -1).astype(np.float32)
    lm = _synthetic_landmarks(20.0, scale=30.0, centre=(150.0, 110.0))
    quad = align.ffhq_crop_quad(lm)
    crop, valid_c = align.warp_to_crop(img, quad, 128)
    assert crop.shape == (128, 128, 3) and valid_c.dtype == bool
    assert valid_c.any() and not valid_c.all()  # the crop reaches past the image top
    assert (crop[~valid_c] == 0).all()
    back, valid_b = align.warp_from_crop(crop, quad, (H, W))
    assert back.shape == (H, W, 3) and valid_b.any() and not valid_b.all()
    # where the crop covers the image and every crop tap it uses was valid
    vc_back, _ = align.warp_from_crop(valid_c.astype(np.float32), quad, (H, W))
    inside = valid_b & (vc_back > 0.999)
    assert inside.sum() > 5000
    err = np.abs(back - img)[inside].max()
    assert err < 0.03, err
    # a rotated single-channel image works too
    g, v = align.warp_to_crop(img[..., 0], quad, 32)
    assert g.shape == (32, 32) and v.shape == (32, 32)


def test_complete_sequence_end_to_end(G, basis):
    """Linear render + skin mask + landmarks -> display, crop, project, back, composite."""
    from datagen.display import meter_exposure, to_display
    from datagen.neural.project import complete_sequence

    H = W = 160
    lm = _synthetic_landmarks(10.0, scale=22.0, centre=(80.0, 70.0))
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    skin = ((xx - 80) ** 2 / 40 ** 2 + (yy - 85) ** 2 / 55 ** 2) <= 1
    beauty = np.zeros((H, W, 3), np.float32)
    beauty[skin] = [0.4, 0.25, 0.2]
    beauty *= (1 + 0.2 * np.sin(xx / 9.0))[..., None].astype(np.float32)
    out = complete_sequence(G, basis, [beauty], [skin], [lm], ProjectionOptions(iterations=2, anchor=False, energy="fallback"))
    disp = to_display(beauty, meter_exposure(beauty, skin))
    assert out["exposure"] == pytest.approx(meter_exposure(beauty, skin))
    P, C, a, nv = out["projection"][0], out["composite"][0], out["alpha"][0], out["neural_valid"][0]
    assert P.shape == C.shape == (H, W, 3) and a.shape == nv.shape == (H, W)
    assert nv.any() and not nv.all()
    assert np.array_equal(C[a == 1], disp[a == 1])
    assert np.array_equal(C[a == 0], P[a == 0])
    # Off the skin the generator paints, except along the crop's edge, which fades into the render.
    from scipy.ndimage import distance_transform_edt

    from datagen.composite import feather_width

    inner = distance_transform_edt(nv) > feather_width(W) + 1
    assert (a[~nv] == 1).all() and (a[nv & ~skin & inner] == 0).all()
    assert out["quality"][0]["seam_ratio"] <= 2.0
    assert set(out["quality"][0]) >= {"skin_fit_error", "seam_error", "ok", "reason"}
    assert out["quads"].shape == (1, 4, 2) and not out["result"].skipped


def _background_scene(H=200, centre=(100.0, 100.0)):
    """A skin ellipse on an environment that varies across the image (what the render shows where
    no part is hit); the crop's top corners land on environment, slightly past the image top."""
    lm = _synthetic_landmarks(10.0, scale=22.0, centre=centre)
    yy, xx = np.mgrid[0:H, 0:H] + 0.5
    skin = ((xx - centre[0]) ** 2 / 40 ** 2 + (yy - centre[1] - 15) ** 2 / 55 ** 2) <= 1
    beauty = np.zeros((H, H, 3), np.float32)
    beauty[..., 2] = 0.3 * (1 + np.sin(xx / 15.0))
    beauty[..., 1] = 0.1
    beauty[skin] = [0.4, 0.25, 0.2]
    return beauty, skin, lm


def test_complete_sequence_background_targets(G, basis):
    """Top-corner patches ∩ environment ∩ crop-valid become soft targets; an all-False background
    mask gives none and the run is the one without background targets."""
    from datagen.neural.project import complete_sequence

    beauty, skin, lm = _background_scene()
    kw = {"options": ProjectionOptions(iterations=2, anchor_iterations=1, energy="fallback")}
    on = complete_sequence(G, basis, [beauty], [skin], [lm], background_targets=True,
                           background_masks=[~skin], **kw)
    frac = on["background_fraction"][0]
    assert 0 < frac <= 2 * round(0.125 * 64) ** 2 / 64 ** 2
    assert on["result"].anchor_reason == "skipped: frames carry background targets"
    assert all(rec["bg"] > 0 and rec["inpt"] == 0 for rec in on["result"].losses)
    assert on["result"].info["soft_target_fraction"] == [pytest.approx(frac)]

    empty = complete_sequence(G, basis, [beauty], [skin], [lm], background_targets=True,
                              background_masks=[np.zeros_like(skin)], **kw)
    off = complete_sequence(G, basis, [beauty], [skin], [lm], **kw)
    assert empty["background_fraction"] == [0.0] and off["background_fraction"] == [0.0]
    assert empty["result"].anchor_used and empty["result"].anchor_reason == off["result"].anchor_reason
    assert all(rec["bg"] == 0 for rec in empty["result"].losses)
    assert np.array_equal(empty["projection"][0], off["projection"][0])
    unknown = complete_sequence(G, basis, [beauty], [skin], [lm], background_targets=True,
                                background_masks=[None], **kw)  # a frame without a segmentation
    assert unknown["background_fraction"] == [0.0]
    assert np.array_equal(unknown["projection"][0], off["projection"][0])
    with pytest.raises(ValueError, match="background_masks"):
        complete_sequence(G, basis, [beauty], [skin], [lm], background_targets=True, **kw)


def test_background_soft_targets_mask():
    from datagen.neural.project import background_soft_targets

    R = 64
    bg = np.ones((R, R), np.float32)
    valid = np.ones((R, R), bool)
    s = background_soft_targets(bg, valid, 0.125)
    assert s.sum() == 2 * 8 * 8 and s[:8, :8].all() and s[:8, -8:].all() and not s[8:].any()
    valid[:2] = False
    bg[:, :4] = 0.4  # not environment (<= 0.5)
    s = background_soft_targets(bg, valid, 0.125)
    assert s.sum() == 2 * 6 * 8 - 6 * 4 and not s[:2].any() and not s[:, :4].any()
