"""Projection energies (paper §3.2.2–3.2.3).

    E_rend = λ_rend Σ_k d(I_k, P_k; M_k) + λ_seg Σ_k ‖M_k(Ψ(I_k) − Ψ(P_k))‖²
             + λ_bg Σ_k d(I_k, P_k; S_k)
    E_cons = λ_mean Σ_k ‖x_k − x̄‖² + λ_temp Σ_k ‖x_k − x_{k−1}‖² + λ_inpt Σ_k d(P̄, P_k; M̃_k)

Images are display-referred RGB in [-1, 1], (B, 3, H, W); masks (B, 1, H, W) in [0, 1].

The masked image distance d(a, b; M) has two implementations with one contract: pixels where
M = 0 have no influence at all (neither on the value nor on the gradient):

* :class:`PerceptualDistance` (Φ = VGG16 conv1_1, conv1_2, conv2_2, conv3_3, see
  ``datagen.neural.vgg``): both images are first multiplied by M (so the receptive fields of
  border features see the same zeros in both), then per layer the features are unit-normalised
  along channels (as LPIPS does), the squared difference is summed over channels, weighted by M
  downsampled to the layer's size (area average) and averaged over the mask's weight; layers are
  summed. It is ‖M(Φ(I) − Φ(P))‖²_F up to the per-layer normalisation by the mask area, which
  makes the λ's independent of the crop size and of how much skin is visible.
* :class:`FallbackDistance`, used when no VGG16 weights are configured: at 3 scales (full, 1/2,
  1/4, mask-normalised average pooling), masked L1 + (1 − masked SSIM). The masked SSIM uses
  normalised convolution: the local means, variances and covariance are Gaussian-weighted
  (σ = 1.5, 11 taps) averages over kept pixels only, and the SSIM map is averaged with the mask
  as weight. Constants C1 = (0.01·2)², C2 = (0.03·2)² for the [-1, 1] range. Zero for identical
  images.

λ_seg needs a face-parsing network Ψ (a callable image -> (B, classes, h, w), e.g. the class
probabilities of ``datagen.neural.parsing.FaceParser``); without one the term is off.

λ_bg: optional soft render targets S_k (§3.2.2 "small areas with render targets for background
pixels", e.g. patches of the environment that lit the skin): pixels outside the kept mask that
the projection should match but the composite does not keep. The paper folds them into the
first rendering term; we give them their own weight λ_bg (0.1 by default, ours, not the
paper's) so they guide rather than dominate: d normalises by mask area, so at λ_bg = 1 a few
corner pixels would weigh as much as all the skin. Frames without soft targets add 0.

λ_temp is only used for ordered sequences. Paper weights are the defaults of :class:`Lambdas`
(except λ_bg, see above).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from ..manifest import ProjectionSection

_SECTION = ProjectionSection()  # where every projection default is written

__all__ = ["Lambdas", "PerceptualDistance", "FallbackDistance", "masked_ssim", "make_distance",
           "rendering_energy", "consistency_energy", "resize_mask"]


@dataclass
class Lambdas:
    """Energy weights; defaults are the manifest's (the paper's §3.3, except ``bg``: ours, see
    module docstring), read from `ProjectionSection` so they live in one place."""
    rend: float = _SECTION.lambda_rend
    seg: float = _SECTION.lambda_seg
    mean: float = _SECTION.lambda_mean
    temp: float = _SECTION.lambda_temp
    inpt: float = _SECTION.lambda_inpt
    bg: float = _SECTION.lambda_bg

    @classmethod
    def from_section(cls, pr) -> "Lambdas":
        """The weights a manifest's [projection] section sets."""
        return cls(rend=pr.lambda_rend, seg=pr.lambda_seg, mean=pr.lambda_mean, temp=pr.lambda_temp,
                   inpt=pr.lambda_inpt, bg=pr.lambda_bg)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_any(cls, x) -> "Lambdas":
        if x is None:
            return cls()
        if isinstance(x, Lambdas):
            return x
        return cls(**dict(x))


def resize_mask(mask: torch.Tensor, size) -> torch.Tensor:
    """(B, 1, H, W) -> (B, 1, h, w) by area averaging (exact for integer factors)."""
    if tuple(mask.shape[-2:]) == tuple(size):
        return mask
    return F.adaptive_avg_pool2d(mask, size)


def _masked_mean(d: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Σ m·d / Σ m per sample, over (C, H, W); d (B, c, h, w), m (B, 1, h, w) -> (B,)."""
    num = (d * m).sum(dim=(1, 2, 3))
    den = m.sum(dim=(1, 2, 3)) * d.shape[1]
    return num / den.clamp_min(1e-8)


class PerceptualDistance:
    """Masked VGG16 feature distance (see module docstring). Callable (a, b, mask) -> (B,)."""

    kind = "vgg"

    def __init__(self, phi, layer_weights=None):
        self.phi = phi
        self.layer_weights = layer_weights

    def features(self, x: torch.Tensor, mask: torch.Tensor) -> list[torch.Tensor]:
        return self.phi(x * mask)

    def __call__(self, a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor, fa=None) -> torch.Tensor:
        fa = fa if fa is not None else self.features(a, mask)
        fb = self.features(b, mask)
        total = 0
        for i, (x, y) in enumerate(zip(fa, fb)):
            xn = x * torch.rsqrt(x.square().sum(1, keepdim=True) + 1e-10)
            yn = y * torch.rsqrt(y.square().sum(1, keepdim=True) + 1e-10)
            d = (xn - yn).square().sum(1, keepdim=True)
            m = resize_mask(mask, d.shape[-2:])
            w = 1.0 if self.layer_weights is None else self.layer_weights[i]
            total = total + w * (d * m).sum(dim=(1, 2, 3)) / m.sum(dim=(1, 2, 3)).clamp_min(1e-8)
        return total


def _gauss_kernel(sigma: float = 1.5, taps: int = 11, device=None) -> torch.Tensor:
    r = taps // 2
    t = torch.arange(-r, r + 1, dtype=torch.float32, device=device)
    g = torch.exp(-0.5 * (t / sigma) ** 2)
    return g / g.sum()


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian, zero padding, per channel. (B, C, H, W) -> same."""
    c = x.shape[1]
    r = g.numel() // 2
    x = F.conv2d(F.pad(x, (r, r, 0, 0)), g.view(1, 1, 1, -1).repeat(c, 1, 1, 1), groups=c)
    x = F.conv2d(F.pad(x, (0, 0, r, r)), g.view(1, 1, -1, 1).repeat(c, 1, 1, 1), groups=c)
    return x


def masked_ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor, sigma: float = 1.5,
                taps: int = 11, data_range: float = 2.0) -> torch.Tensor:
    """Mask-weighted mean SSIM per sample, (B,). Local statistics use kept pixels only
    (normalised convolution); 1 for identical images."""
    g = _gauss_kernel(sigma, taps, a.device)
    c1 = (0.01 * data_range) ** 2
    c2 = (0.03 * data_range) ** 2
    wsum = _blur(mask, g)
    valid = (wsum > 1e-6).to(a.dtype)
    inv = valid / wsum.clamp_min(1e-6)

    def local(x):
        return _blur(mask * x, g) * inv

    mu_a, mu_b = local(a), local(b)
    saa = local(a * a) - mu_a * mu_a
    sbb = local(b * b) - mu_b * mu_b
    sab = local(a * b) - mu_a * mu_b
    num = (2 * (mu_a * mu_b) + c1) * (2 * sab + c2)
    den = (mu_a * mu_a + mu_b * mu_b + c1) * (saa + sbb + c2)
    s = num / den
    return _masked_mean(s, mask * valid)


class FallbackDistance:
    """Multi-scale masked L1 + (1 − masked SSIM) (see module docstring). (a, b, mask) -> (B,)."""

    kind = "fallback"

    def __init__(self, scales: int = 3, w_l1: float = 1.0, w_ssim: float = 1.0):
        self.scales = scales
        self.w_l1 = w_l1
        self.w_ssim = w_ssim

    def __call__(self, a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor, fa=None) -> torch.Tensor:
        total = 0
        used = 0
        m = mask
        for s in range(self.scales):
            if s > 0:
                if min(a.shape[-2:]) < 8:
                    break
                ms = F.avg_pool2d(m, 2)
                a = F.avg_pool2d(a * m, 2) / ms.clamp_min(1e-8) * (ms > 0)
                b = F.avg_pool2d(b * m, 2) / ms.clamp_min(1e-8) * (ms > 0)
                m = ms
            l1 = _masked_mean((a - b).abs(), m)
            ssim = masked_ssim(a, b, m)
            total = total + self.w_l1 * l1 + self.w_ssim * (1 - ssim)
            used += 1
        return (total / used).clamp_min(0)


def make_distance(energy: str = "auto", vgg=None):
    """'vgg' -> PerceptualDistance (needs ``vgg``: a VGG16Features or a weights path, else
    $DATAGEN_VGG16_WEIGHTS), 'fallback' -> FallbackDistance, 'auto' -> vgg when weights are
    configured, else the fallback."""
    from .vgg import VGG16Features, load_vgg16

    if energy not in ("auto", "vgg", "fallback"):
        raise ValueError(f"energy must be 'auto', 'vgg' or 'fallback', got {energy!r}")
    if energy == "fallback":
        return FallbackDistance()
    phi = vgg if isinstance(vgg, VGG16Features) else load_vgg16(vgg)
    if phi is None:
        if energy == "vgg":
            raise ValueError("energy='vgg' needs VGG16 weights: pass vgg=<path or VGG16Features> "
                             "or set DATAGEN_VGG16_WEIGHTS")
        return FallbackDistance()
    return PerceptualDistance(phi)


def rendering_energy(dist, P: torch.Tensor, I: torch.Tensor, M: torch.Tensor, lam: Lambdas,
                     seg_net=None, seg_target=None, soft: torch.Tensor | None = None,
                     target_features=None) -> dict:
    """E_rend terms summed over the batch: {'rend', 'seg', 'bg'} (seg is 0 without Ψ, bg is 0
    without soft targets ``soft`` (B, 1, H, W)). ``seg_target``: precomputed Ψ(I), detached;
    ``target_features``: precomputed ``dist.features(I, M)`` (perceptual distance only)."""
    fa = {"fa": target_features} if target_features is not None else {}  # Φ(M·I), precomputed
    out = {"rend": lam.rend * dist(I, P, M, **fa).sum() if lam.rend else P.new_zeros(())}
    if soft is not None and lam.bg:
        # an empty mask is not "distance 0" for every d (1 − SSIM of nothing is 1): drop those frames
        has = (soft.sum(dim=(1, 2, 3)) > 0).to(P.dtype)
        out["bg"] = lam.bg * (dist(I, P, soft) * has).sum()
    else:
        out["bg"] = P.new_zeros(())
    if seg_net is not None and lam.seg:
        t = seg_target if seg_target is not None else seg_net(I).detach()
        p = seg_net(P)
        m = resize_mask(M, p.shape[-2:])
        out["seg"] = lam.seg * (_masked_mean((p - t).square(), m) * p.shape[1]).sum()
    else:
        out["seg"] = P.new_zeros(())
    return out


def consistency_energy(x: torch.Tensor, lam: Lambdas, x_bar: torch.Tensor | None = None,
                       x_prev: torch.Tensor | None = None, ordered: bool = False,
                       dist=None, P: torch.Tensor | None = None, P_bar: torch.Tensor | None = None,
                       M_tilde: torch.Tensor | None = None) -> dict:
    """E_cons terms for a window of frames.

    x: (B, D) flat S vectors of the window's frames, in sequence order; x_bar: (D,) or None;
    x_prev: (D,) the frame just before the window (fixed), or None; the temporal term then
    covers (x_prev, x_0), (x_0, x_1), ... (ordered sequences only). P: (B, 3, H, W) renders,
    P_bar: (1|B, 3, H, W) the anchor render, M_tilde: (B, 1, H, W) complement of the kept mask.
    """
    z = x.new_zeros(())
    out = {"mean": z, "temp": z, "inpt": z}
    if lam.mean and x_bar is not None:
        out["mean"] = lam.mean * (x - x_bar).square().sum()
    if lam.temp and ordered:
        seq = x if x_prev is None else torch.cat([x_prev[None], x], 0)
        if seq.shape[0] > 1:
            out["temp"] = lam.temp * (seq[1:] - seq[:-1]).square().sum()
    if lam.inpt and P_bar is not None and dist is not None and M_tilde is not None:
        out["inpt"] = lam.inpt * dist(P_bar.expand_as(P), P, M_tilde).sum()
    return out
