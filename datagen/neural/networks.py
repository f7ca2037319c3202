"""StyleGAN2 generator (config of StyleGAN2-ADA, PyTorch) with S-space as a first-class input.

The computation follows NVlabs/stylegan2-ada-pytorch (``training/networks.py`` and the
reference paths of its ``upfirdn2d`` / ``conv2d_resample`` / ``bias_act`` ops) operation by
operation, and parameters and buffers carry the same names and shapes, so an official
``G_ema`` state dict loads 1:1 with ``load_state_dict(strict=True)``.

Notation used in the shape comments: N batch, C channels, H/W spatial size, Z/W latent
widths, L number of w inputs (``num_ws``), S_l width of style vector l.

S-space: every affine (the style FC of each :class:`SynthesisLayer` and :class:`ToRGBLayer`)
maps one w vector to one style vector. ``SynthesisNetwork.style_layout()`` lists them in
execution order and ``SynthesisNetwork.forward(styles=...)`` renders from them directly.
For toRGB layers the style is the raw affine output; the layer's constant ``weight_gain``
is applied inside the layer (as the official code does right after the affine).
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "ACTIVATIONS", "StyleSlot", "NoiseSlot", "normalize_2nd_moment", "bias_act", "setup_filter",
    "upfirdn2d", "upsample2d", "conv2d_resample", "modulated_conv2d", "FullyConnectedLayer",
    "MappingNetwork", "SynthesisLayer", "ToRGBLayer", "SynthesisBlock", "SynthesisNetwork",
    "Generator",
]

# ---------------------------------------------------------------------------------------------
# Elementwise ops
# ---------------------------------------------------------------------------------------------

# name -> (function(x, alpha), default alpha, default gain). Gains preserve the second moment
# of a unit-Gaussian input (sqrt(2) for the rectifiers), as in the official bias_act table.
ACTIVATIONS = {
    "linear": (lambda x, alpha: x, 0.0, 1.0),
    "relu": (lambda x, alpha: F.relu(x), 0.0, math.sqrt(2.0)),
    "lrelu": (lambda x, alpha: F.leaky_relu(x, alpha), 0.2, math.sqrt(2.0)),
}


def _activation(name: str):
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"activation {name!r} not supported; allowed: {sorted(ACTIVATIONS)}") from None


def normalize_2nd_moment(x: torch.Tensor, dim: int = 1, eps: float = 1e-8) -> torch.Tensor:
    """Scale ``x`` so that the mean of its squares along ``dim`` is 1. (N, D) -> (N, D)."""
    return x * (x.square().mean(dim=dim, keepdim=True) + eps).rsqrt()


def bias_act(x: torch.Tensor, b: torch.Tensor | None = None, dim: int = 1, act: str = "linear",
             alpha: float | None = None, gain: float | None = None,
             clamp: float | None = None) -> torch.Tensor:
    """Add bias ``b`` along ``dim``, apply ``act``, multiply by ``gain``, clamp to +-``clamp``.

    x: any shape; b: (x.shape[dim],) or None. ``gain`` None = the activation's default gain.
    Same order of operations as the official reference implementation.
    """
    fn, def_alpha, def_gain = _activation(act)
    alpha = float(alpha if alpha is not None else def_alpha)
    gain = float(gain if gain is not None else def_gain)
    if clamp is not None and clamp < 0:
        raise ValueError("clamp must be >= 0 or None")
    if b is not None:
        if b.ndim != 1 or b.shape[0] != x.shape[dim]:
            raise ValueError(f"bias of shape {tuple(b.shape)} does not match dim {dim} of {tuple(x.shape)}")
        x = x + b.reshape([-1 if i == dim else 1 for i in range(x.ndim)])
    x = fn(x, alpha)
    if gain != 1:
        x = x * gain
    if clamp is not None:
        x = x.clamp(-float(clamp), float(clamp))
    return x


# ---------------------------------------------------------------------------------------------
# FIR resampling (upfirdn2d) and convolution with upsampling
# ---------------------------------------------------------------------------------------------

def setup_filter(f: Sequence[float] | torch.Tensor | None, normalize: bool = True) -> torch.Tensor:
    """Prepare a FIR filter. A 1-D list of fewer than 8 taps becomes its 2-D outer product.

    [1,3,3,1] -> (4, 4) float32 tensor summing to 1 (the official ``setup_filter`` default).
    Lists of 8 or more taps stay 1-D (separable), as officially.
    """
    if f is None:
        f = 1
    f = torch.as_tensor(f, dtype=torch.float32)
    if f.ndim == 0:
        f = f[None]
    if f.ndim not in (1, 2) or f.numel() == 0:
        raise ValueError("filter must be 1-D or 2-D and non-empty")
    separable = f.ndim == 1 and f.numel() >= 8
    if f.ndim == 1 and not separable:
        f = torch.outer(f, f)
    if normalize:
        f = f / f.sum()
    return f


def _pad4(padding) -> tuple[int, int, int, int]:
    """int | (px, py) | (px0, px1, py0, py1) -> (px0, px1, py0, py1)."""
    if isinstance(padding, int):
        return padding, padding, padding, padding
    padding = [int(p) for p in padding]
    if len(padding) == 2:
        return padding[0], padding[0], padding[1], padding[1]
    if len(padding) == 4:
        return tuple(padding)  # type: ignore[return-value]
    raise ValueError(f"bad padding {padding!r}")


def upfirdn2d(x: torch.Tensor, f: torch.Tensor | None, up: int = 1, down: int = 1, padding=0,
              flip_filter: bool = False, gain: float = 1) -> torch.Tensor:
    """Upsample by zero insertion, pad (negative = crop), FIR-filter, downsample by striding.

    x: (N, C, H, W); f: (fh, fw) or (taps,) float32 or None (identity).
    Returns (N, C, (H*up + py0 + py1 - fh + 1) // down, (W*up + px0 + px1 - fw + 1) // down).
    Same sequence of torch ops as the official reference (``_upfirdn2d_ref``).
    """
    if f is None:
        f = torch.ones([1, 1], dtype=torch.float32, device=x.device)
    n, c, h, w = x.shape
    px0, px1, py0, py1 = _pad4(padding)
    # Zero insertion: each pixel followed by up-1 zeros along both axes.
    x = x.reshape([n, c, h, 1, w, 1])
    x = F.pad(x, [0, up - 1, 0, 0, 0, up - 1])
    x = x.reshape([n, c, h * up, w * up])
    # Pad, then crop for negative padding.
    x = F.pad(x, [max(px0, 0), max(px1, 0), max(py0, 0), max(py1, 0)])
    x = x[:, :, max(-py0, 0): x.shape[2] - max(-py1, 0), max(-px0, 0): x.shape[3] - max(-px1, 0)]
    # Filter as a depthwise convolution (conv2d is correlation, hence the flip).
    f = f * (gain ** (f.ndim / 2))
    f = f.to(x.dtype)
    if not flip_filter:
        f = f.flip(list(range(f.ndim)))
    f = f[None, None].repeat([c, 1] + [1] * f.ndim)
    if f.ndim == 4:
        x = F.conv2d(x, f, groups=c)
    else:
        x = F.conv2d(x, f.unsqueeze(2), groups=c)
        x = F.conv2d(x, f.unsqueeze(3), groups=c)
    return x[:, :, ::down, ::down]


def _filter_size(f: torch.Tensor | None) -> tuple[int, int]:
    """(fw, fh) of a filter; a 1-D filter is square."""
    if f is None:
        return 1, 1
    return int(f.shape[-1]), int(f.shape[0])


def upsample2d(x: torch.Tensor, f: torch.Tensor, up: int = 2) -> torch.Tensor:
    """FIR upsampling with DC gain preserved. (N, C, H, W) -> (N, C, H*up, W*up)."""
    fw, fh = _filter_size(f)
    p = [(fw + up - 1) // 2, (fw - up) // 2, (fh + up - 1) // 2, (fh - up) // 2]
    return upfirdn2d(x, f, up=up, padding=p, gain=up * up)


def _conv2d(x: torch.Tensor, w: torch.Tensor, stride: int = 1, padding=0, groups: int = 1,
            transpose: bool = False, flip_weight: bool = True) -> torch.Tensor:
    """conv2d / conv_transpose2d; flip_weight=False turns torch's correlation into convolution.

    (The official wrapper has a channels-last 1x1 fast path; it computes the same values and is
    never taken for the contiguous float32 tensors used here.)
    """
    if not flip_weight:
        w = w.flip([2, 3])
    if transpose:
        return F.conv_transpose2d(x, w, stride=stride, padding=padding, groups=groups)
    return F.conv2d(x, w, stride=stride, padding=padding, groups=groups)


def conv2d_resample(x: torch.Tensor, w: torch.Tensor, f: torch.Tensor | None = None, up: int = 1,
                    padding: int = 0, groups: int = 1, flip_weight: bool = True) -> torch.Tensor:
    """2-D convolution with optional FIR upsampling, padding applied once up front.

    x: (N, groups*I, H, W); w: (groups*O, I, kh, kw) -> (N, groups*O, H', W') with
    H' = H*up + 2*padding - kh + 1, i.e. (N, groups*O, H*up, W*up) for the generator's layers
    (3x3 with padding 1, 1x1 with padding 0).
    up > 1 uses a strided transposed convolution followed by the FIR filter with gain up^2, as
    the official implementation does. (Downsampling is not needed by the generator.)
    """
    out_channels, in_per_group, kh, kw = (int(s) for s in w.shape)
    fw, fh = _filter_size(f)
    px0, px1, py0, py1 = _pad4(padding)
    if up > 1:
        px0 += (fw + up - 1) // 2
        px1 += (fw - up) // 2
        py0 += (fh + up - 1) // 2
        py1 += (fh - up) // 2
        if kw == 1 and kh == 1:
            x = _conv2d(x, w, groups=groups, flip_weight=flip_weight)
            return upfirdn2d(x, f, up=up, padding=[px0, px1, py0, py1], gain=up ** 2)
        # Transposed conv wants (in, out/groups, kh, kw) weights per group.
        if groups == 1:
            w = w.transpose(0, 1)
        else:
            w = w.reshape(groups, out_channels // groups, in_per_group, kh, kw)
            w = w.transpose(1, 2)
            w = w.reshape(groups * in_per_group, out_channels // groups, kh, kw)
        px0 -= kw - 1
        px1 -= kw - up
        py0 -= kh - 1
        py1 -= kh - up
        pxt = max(min(-px0, -px1), 0)
        pyt = max(min(-py0, -py1), 0)
        x = _conv2d(x, w, stride=up, padding=[pyt, pxt], groups=groups, transpose=True,
                    flip_weight=not flip_weight)
        return upfirdn2d(x, f, padding=[px0 + pxt, px1 + pxt, py0 + pyt, py1 + pyt], gain=up ** 2)
    if px0 == px1 and py0 == py1 and px0 >= 0 and py0 >= 0:
        return _conv2d(x, w, padding=[py0, px0], groups=groups, flip_weight=flip_weight)
    x = upfirdn2d(x, None, padding=[px0, px1, py0, py1])
    return _conv2d(x, w, groups=groups, flip_weight=flip_weight)


def modulated_conv2d(x: torch.Tensor, weight: torch.Tensor, styles: torch.Tensor,
                     noise: torch.Tensor | None = None, up: int = 1, padding: int = 0,
                     resample_filter: torch.Tensor | None = None, demodulate: bool = True,
                     flip_weight: bool = True, fused_modconv: bool = True) -> torch.Tensor:
    """StyleGAN2 modulated convolution.

    x: (N, I, H, W); weight: (O, I, k, k); styles: (N, I); noise: broadcastable to the output.
    Returns (N, O, H*up, W*up) (with ``padding = k // 2``).
    Modulation scales the input channels of the weight by ``styles``; demodulation rescales each
    output channel to unit expected magnitude (eps 1e-8). fused_modconv=True runs one grouped
    convolution with per-sample weights; False scales the activations before and after a shared
    convolution (same math, the official training path).
    """
    batch_size = x.shape[0]
    out_channels, in_channels, kh, kw = weight.shape
    if styles.shape != (batch_size, in_channels):
        raise ValueError(f"styles of shape {tuple(styles.shape)}, expected {(batch_size, in_channels)}")
    if x.shape[1] != in_channels:
        raise ValueError(f"input has {x.shape[1]} channels, weight expects {in_channels}")

    # Pre-normalise to avoid FP16 overflow (demodulation makes this a no-op mathematically).
    if x.dtype == torch.float16 and demodulate:
        weight = weight * (1 / math.sqrt(in_channels * kh * kw)
                           / weight.norm(float("inf"), dim=[1, 2, 3], keepdim=True))
        styles = styles / styles.norm(float("inf"), dim=1, keepdim=True)

    w = None
    dcoefs = None
    if demodulate or fused_modconv:
        w = weight.unsqueeze(0) * styles.reshape(batch_size, 1, -1, 1, 1)  # (N, O, I, k, k)
    if demodulate:
        dcoefs = (w.square().sum(dim=[2, 3, 4]) + 1e-8).rsqrt()  # (N, O)
    if demodulate and fused_modconv:
        w = w * dcoefs.reshape(batch_size, -1, 1, 1, 1)

    if not fused_modconv:
        x = x * styles.to(x.dtype).reshape(batch_size, -1, 1, 1)
        x = conv2d_resample(x, weight.to(x.dtype), f=resample_filter, up=up, padding=padding,
                            flip_weight=flip_weight)
        if demodulate and noise is not None:
            x = torch.addcmul(noise.to(x.dtype), x, dcoefs.to(x.dtype).reshape(batch_size, -1, 1, 1))
        elif demodulate:
            x = x * dcoefs.to(x.dtype).reshape(batch_size, -1, 1, 1)
        elif noise is not None:
            x = x.add_(noise.to(x.dtype))
        return x

    # Fused: fold the batch into groups of one grouped convolution.
    x = x.reshape(1, -1, *x.shape[2:])  # (1, N*I, H, W)
    w = w.reshape(-1, in_channels, kh, kw)  # (N*O, I, k, k)
    x = conv2d_resample(x, w.to(x.dtype), f=resample_filter, up=up, padding=padding,
                        groups=batch_size, flip_weight=flip_weight)
    x = x.reshape(batch_size, -1, *x.shape[2:])
    if noise is not None:
        x = x.add_(noise)
    return x


# ---------------------------------------------------------------------------------------------
# Layers
# ---------------------------------------------------------------------------------------------

class FullyConnectedLayer(nn.Module):
    """Dense layer with equalised learning rate.

    Parameters are stored divided by ``lr_multiplier`` and scaled at run time by
    ``weight_gain = lr_multiplier / sqrt(in_features)`` and ``bias_gain = lr_multiplier``.
    (N, in_features) -> (N, out_features). Parameters: weight (out, in), bias (out,).
    """

    def __init__(self, in_features: int, out_features: int, bias: bool = True,
                 activation: str = "linear", lr_multiplier: float = 1, bias_init: float = 0):
        super().__init__()
        _activation(activation)
        self.in_features = in_features
        self.out_features = out_features
        self.activation = activation
        self.weight = nn.Parameter(torch.randn([out_features, in_features]) / lr_multiplier)
        self.bias = nn.Parameter(torch.full([out_features], float(bias_init))) if bias else None
        self.weight_gain = float(lr_multiplier / math.sqrt(in_features))
        self.bias_gain = float(lr_multiplier)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = self.weight.to(x.dtype) * self.weight_gain
        b = self.bias
        if b is not None:
            b = b.to(x.dtype)
            if self.bias_gain != 1:
                b = b * self.bias_gain
        if self.activation == "linear" and b is not None:
            return torch.addmm(b.unsqueeze(0), x, w.t())
        return bias_act(x.matmul(w.t()), b, act=self.activation)

    def extra_repr(self) -> str:
        return f"in={self.in_features}, out={self.out_features}, act={self.activation}"


class MappingNetwork(nn.Module):
    """z (N, Z) [+ c (N, C)] -> w broadcast to (N, num_ws, W), or (N, W) if num_ws is None.

    z is normalised to unit second moment, passed through ``num_layers`` lr-multiplied FC
    layers (fc0..fc{n-1}). In training mode the running mean ``w_avg`` (W,) is updated with
    decay ``w_avg_beta``; truncation moves w towards it: w' = w_avg + psi (w - w_avg), for the
    first ``truncation_cutoff`` ws only when a cutoff is given.
    """

    def __init__(self, z_dim: int, c_dim: int, w_dim: int, num_ws: int | None, num_layers: int = 8,
                 embed_features: int | None = None, layer_features: int | None = None,
                 activation: str = "lrelu", lr_multiplier: float = 0.01,
                 w_avg_beta: float | None = 0.995):
        super().__init__()
        self.z_dim = z_dim
        self.c_dim = c_dim
        self.w_dim = w_dim
        self.num_ws = num_ws
        self.num_layers = num_layers
        self.w_avg_beta = w_avg_beta
        if embed_features is None:
            embed_features = w_dim
        if c_dim == 0:
            embed_features = 0
        if layer_features is None:
            layer_features = w_dim
        features = [z_dim + embed_features] + [layer_features] * (num_layers - 1) + [w_dim]
        if c_dim > 0:
            self.embed = FullyConnectedLayer(c_dim, embed_features)
        for idx in range(num_layers):
            setattr(self, f"fc{idx}", FullyConnectedLayer(
                features[idx], features[idx + 1], activation=activation, lr_multiplier=lr_multiplier))
        if num_ws is not None and w_avg_beta is not None:
            self.register_buffer("w_avg", torch.zeros([w_dim]))

    def forward(self, z: torch.Tensor | None, c: torch.Tensor | None = None, truncation_psi: float = 1,
                truncation_cutoff: int | None = None, skip_w_avg_update: bool = False) -> torch.Tensor:
        x = None
        if self.z_dim > 0:
            if z is None or z.ndim != 2 or z.shape[1] != self.z_dim:
                raise ValueError(f"z must have shape (N, {self.z_dim})")
            x = normalize_2nd_moment(z.to(torch.float32))
        if self.c_dim > 0:
            if c is None or c.ndim != 2 or c.shape[1] != self.c_dim:
                raise ValueError(f"c must have shape (N, {self.c_dim})")
            y = normalize_2nd_moment(self.embed(c.to(torch.float32)))
            x = torch.cat([x, y], dim=1) if x is not None else y
        for idx in range(self.num_layers):
            x = getattr(self, f"fc{idx}")(x)
        if self.w_avg_beta is not None and self.training and not skip_w_avg_update and hasattr(self, "w_avg"):
            with torch.no_grad():
                self.w_avg.copy_(x.detach().mean(dim=0).lerp(self.w_avg, self.w_avg_beta))
        if self.num_ws is not None:
            x = x.unsqueeze(1).repeat([1, self.num_ws, 1])
        if truncation_psi != 1:
            if not hasattr(self, "w_avg"):
                raise ValueError("truncation needs w_avg (w_avg_beta is None)")
            if self.num_ws is None or truncation_cutoff is None:
                x = self.w_avg.lerp(x, truncation_psi)
            else:
                x = x.clone()
                x[:, :truncation_cutoff] = self.w_avg.lerp(x[:, :truncation_cutoff], truncation_psi)
        return x


class SynthesisLayer(nn.Module):
    """Modulated 3x3 conv (optionally 2x FIR-upsampling) + noise + bias + activation.

    x (N, in_channels, R/up, R/up), style (N, in_channels) -> (N, out_channels, R, R), R =
    ``resolution``. The style comes from ``self.affine`` (w (N, W) -> (N, in_channels), bias
    initialised to 1). Noise: a (R, R) map (buffer ``noise_const`` for 'const', fresh
    N(0,1) (N, 1, R, R) for 'random', or one given by the caller) times the learned scalar
    ``noise_strength``. Output: lrelu(x + bias) * sqrt(2) * gain, clamped to
    +-conv_clamp * gain when ``conv_clamp`` is set.
    """

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, resolution: int,
                 kernel_size: int = 3, up: int = 1, use_noise: bool = True, activation: str = "lrelu",
                 resample_filter=(1, 3, 3, 1), conv_clamp: float | None = None,
                 channels_last: bool = False):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.resolution = resolution
        self.up = up
        self.use_noise = use_noise
        self.activation = activation
        self.conv_clamp = conv_clamp
        self.register_buffer("resample_filter", setup_filter(list(resample_filter)))
        self.padding = kernel_size // 2
        self.act_gain = _activation(activation)[2]
        self.affine = FullyConnectedLayer(w_dim, in_channels, bias_init=1)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        if use_noise:
            self.register_buffer("noise_const", torch.randn([resolution, resolution]))
            self.noise_strength = nn.Parameter(torch.zeros([]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))

    @property
    def style_width(self) -> int:
        return self.in_channels

    def forward(self, x: torch.Tensor, style: torch.Tensor, noise_mode: str = "random",
                noise: torch.Tensor | None = None, fused_modconv: bool = True,
                gain: float = 1) -> torch.Tensor:
        """``noise``: optional unit-variance map (R, R), (1|N, 1, R, R); overrides noise_mode."""
        if noise_mode not in ("random", "const", "none"):
            raise ValueError(f"noise_mode must be 'random', 'const' or 'none', got {noise_mode!r}")
        in_res = self.resolution // self.up
        if x.ndim != 4 or x.shape[1] != self.in_channels or x.shape[2] != in_res or x.shape[3] != in_res:
            raise ValueError(f"expected input (N, {self.in_channels}, {in_res}, {in_res}), got {tuple(x.shape)}")
        n = None
        if self.use_noise:
            if noise is not None:
                n = noise.to(device=x.device, dtype=torch.float32) * self.noise_strength
            elif noise_mode == "random":
                n = torch.randn([x.shape[0], 1, self.resolution, self.resolution], device=x.device) * self.noise_strength
            elif noise_mode == "const":
                n = self.noise_const * self.noise_strength
        flip_weight = self.up == 1
        x = modulated_conv2d(x, self.weight, style, noise=n, up=self.up, padding=self.padding,
                             resample_filter=self.resample_filter, flip_weight=flip_weight,
                             fused_modconv=fused_modconv)
        act_gain = self.act_gain * gain
        act_clamp = self.conv_clamp * gain if self.conv_clamp is not None else None
        return bias_act(x, self.bias.to(x.dtype), act=self.activation, gain=act_gain, clamp=act_clamp)


class ToRGBLayer(nn.Module):
    """Modulated 1x1 conv without demodulation, + bias, clamped to +-conv_clamp if set.

    x (N, in_channels, R, R), style (N, in_channels) -> (N, out_channels, R, R). The style is the
    raw output of ``self.affine``; it is multiplied by ``weight_gain = 1/sqrt(in_channels*k*k)``
    here.
    """

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, kernel_size: int = 1,
                 conv_clamp: float | None = None, channels_last: bool = False):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.conv_clamp = conv_clamp
        self.affine = FullyConnectedLayer(w_dim, in_channels, bias_init=1)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))
        self.weight_gain = float(1 / math.sqrt(in_channels * kernel_size ** 2))

    @property
    def style_width(self) -> int:
        return self.in_channels

    def forward(self, x: torch.Tensor, style: torch.Tensor, fused_modconv: bool = True) -> torch.Tensor:
        styles = style * self.weight_gain
        x = modulated_conv2d(x, self.weight, styles, demodulate=False, fused_modconv=fused_modconv)
        return bias_act(x, self.bias.to(x.dtype), clamp=self.conv_clamp)


class StyleSlot(NamedTuple):
    """One S-space input: full layer name (e.g. 'b8.conv0'), index of the w feeding it, width."""
    name: str
    w_index: int
    width: int


class NoiseSlot(NamedTuple):
    """One noise input: full layer name and the side of its square (R, R) map."""
    name: str
    resolution: int


class SynthesisBlock(nn.Module):
    """One resolution R of the 'skip' architecture.

    (x (N, in_channels, R/2, R/2) or None for the first block, img (N, 3, R/2, R/2) or None)
    -> (x (N, out_channels, R, R), img (N, img_channels, R, R)).
    First block: learned constant ``const`` (out_channels, 4, 4) and conv1. Others: conv0 (2x
    FIR upsampling, filter [1,3,3,1]) and conv1. The running image is FIR-upsampled 2x and the
    block's toRGB output added to it.
    """

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, resolution: int,
                 img_channels: int, is_last: bool, architecture: str = "skip",
                 resample_filter=(1, 3, 3, 1), conv_clamp: float | None = None,
                 use_fp16: bool = False, fp16_channels_last: bool = False, **layer_kwargs):
        super().__init__()
        if architecture != "skip":
            raise ValueError(f"architecture {architecture!r} not supported; only 'skip' (the official generator default)")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.w_dim = w_dim
        self.resolution = resolution
        self.img_channels = img_channels
        self.is_last = is_last
        self.architecture = architecture
        self.use_fp16 = use_fp16
        self.register_buffer("resample_filter", setup_filter(list(resample_filter)))
        self.num_conv = 0
        self.num_torgb = 0
        if in_channels == 0:
            self.const = nn.Parameter(torch.randn([out_channels, resolution, resolution]))
        else:
            self.conv0 = SynthesisLayer(in_channels, out_channels, w_dim=w_dim, resolution=resolution, up=2,
                                        resample_filter=resample_filter, conv_clamp=conv_clamp, **layer_kwargs)
            self.num_conv += 1
        self.conv1 = SynthesisLayer(out_channels, out_channels, w_dim=w_dim, resolution=resolution,
                                    conv_clamp=conv_clamp, **layer_kwargs)
        self.num_conv += 1
        self.torgb = ToRGBLayer(out_channels, img_channels, w_dim=w_dim, conv_clamp=conv_clamp)
        self.num_torgb += 1

    def layer_names(self) -> list[str]:
        """Local names of the styled layers in execution order: ['conv0',] 'conv1', 'torgb'."""
        return (["conv0"] if self.in_channels != 0 else []) + ["conv1", "torgb"]

    def forward(self, x: torch.Tensor | None, img: torch.Tensor | None, styles: Sequence[torch.Tensor],
                noise_mode: str = "random", noise: dict | None = None, force_fp32: bool = True,
                fused_modconv: bool | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """styles: one (N, S_l) tensor per entry of ``layer_names()``; noise: local name -> map."""
        names = self.layer_names()
        if len(styles) != len(names):
            raise ValueError(f"block b{self.resolution} takes {len(names)} styles, got {len(styles)}")
        noise = noise or {}
        batch = styles[0].shape[0]
        dtype = torch.float16 if self.use_fp16 and not force_fp32 else torch.float32
        if fused_modconv is None:
            fused_modconv = (not self.training) and (dtype == torch.float32 or int(batch) == 1)
        s = dict(zip(names, styles))
        if self.in_channels == 0:
            x = self.const.to(dtype=dtype).unsqueeze(0).repeat([batch, 1, 1, 1])
        else:
            x = x.to(dtype=dtype)
        if self.in_channels != 0:
            x = self.conv0(x, s["conv0"], noise_mode=noise_mode, noise=noise.get("conv0"), fused_modconv=fused_modconv)
        x = self.conv1(x, s["conv1"], noise_mode=noise_mode, noise=noise.get("conv1"), fused_modconv=fused_modconv)
        if img is not None:
            img = upsample2d(img, self.resample_filter)
        y = self.torgb(x, s["torgb"], fused_modconv=fused_modconv).to(dtype=torch.float32)
        img = img.add_(y) if img is not None else y
        return x, img


class SynthesisNetwork(nn.Module):
    """Blocks b4, b8, ..., b{img_resolution}; channels(R) = min(channel_base // R, channel_max).

    ws (N, num_ws, W) -> styles (one (N, S_l) per ``style_layout()`` entry) -> img
    (N, img_channels, img_resolution, img_resolution), nominally in [-1, 1].
    num_ws = 2 * log2(img_resolution) - 2 (18 at 1024, 14 at 256); block R reads ws
    [i, i + num_conv + 1) where i counts the convs before it, so each toRGB shares its w with
    the next block's conv0.
    """

    def __init__(self, w_dim: int, img_resolution: int, img_channels: int, channel_base: int = 32768,
                 channel_max: int = 512, num_fp16_res: int = 0, **block_kwargs):
        super().__init__()
        if img_resolution < 4 or img_resolution & (img_resolution - 1):
            raise ValueError(f"img_resolution must be a power of two >= 4, got {img_resolution}")
        self.w_dim = w_dim
        self.img_resolution = img_resolution
        self.img_resolution_log2 = int(math.log2(img_resolution))
        self.img_channels = img_channels
        self.block_resolutions = [2 ** i for i in range(2, self.img_resolution_log2 + 1)]
        channels = {res: min(channel_base // res, channel_max) for res in self.block_resolutions}
        fp16_resolution = max(2 ** (self.img_resolution_log2 + 1 - num_fp16_res), 8)
        self.num_ws = 0
        for res in self.block_resolutions:
            block = SynthesisBlock(channels[res // 2] if res > 4 else 0, channels[res], w_dim=w_dim,
                                   resolution=res, img_channels=img_channels,
                                   is_last=res == img_resolution, use_fp16=res >= fp16_resolution,
                                   **block_kwargs)
            self.num_ws += block.num_conv
            if res == img_resolution:
                self.num_ws += block.num_torgb
            setattr(self, f"b{res}", block)

    def blocks(self) -> list[SynthesisBlock]:
        return [getattr(self, f"b{res}") for res in self.block_resolutions]

    def style_layout(self) -> list[StyleSlot]:
        """Ordered S-space layout: [StyleSlot(name, w_index, width), ...] in execution order.

        E.g. [('b4.conv1', 0, C4), ('b4.torgb', 1, C4), ('b8.conv0', 1, C4), ('b8.conv1', 2, C8),
        ('b8.torgb', 3, C8), ...]; 26 entries for a 1024 generator (18 distinct w indices).
        """
        layout = []
        w_idx = 0
        for block in self.blocks():
            for i, local in enumerate(block.layer_names()):
                layer = getattr(block, local)
                layout.append(StyleSlot(f"b{block.resolution}.{local}", w_idx + i, layer.style_width))
            w_idx += block.num_conv
        return layout

    def noise_layout(self) -> list[NoiseSlot]:
        """Layers with noise inputs, in execution order: [NoiseSlot(name, R), ...]."""
        out = []
        for block in self.blocks():
            for local in ("conv0", "conv1"):
                layer = getattr(block, local, None)
                if layer is not None and layer.use_noise:
                    out.append(NoiseSlot(f"b{block.resolution}.{local}", layer.resolution))
        return out

    def make_noise(self, batch: int = 1, generator: torch.Generator | None = None,
                   device=None) -> dict[str, torch.Tensor]:
        """Fresh unit-Gaussian noise maps {name: (batch, 1, R, R)} for ``forward(noise=...)``."""
        device = device if device is not None else self.b4.const.device
        return {s.name: torch.randn([batch, 1, s.resolution, s.resolution], generator=generator,
                                    device=device) for s in self.noise_layout()}

    def style_module(self, name: str) -> FullyConnectedLayer:
        """The affine producing style ``name`` (e.g. 'b8.conv0')."""
        block, local = name.split(".")
        return getattr(getattr(self, block), local).affine

    def w_to_styles(self, ws: torch.Tensor) -> list[torch.Tensor]:
        """ws (N, num_ws, W) or (N, W) (broadcast) -> [(N, S_l) for l in style_layout()]."""
        ws = ws.to(torch.float32)
        if ws.ndim == 2:
            ws = ws.unsqueeze(1).expand(-1, self.num_ws, -1)
        if ws.ndim != 3 or ws.shape[1] != self.num_ws or ws.shape[2] != self.w_dim:
            raise ValueError(f"ws must have shape (N, {self.num_ws}, {self.w_dim}), got {tuple(ws.shape)}")
        return [self.style_module(s.name)(ws[:, s.w_index]) for s in self.style_layout()]

    def forward(self, ws: torch.Tensor | None = None, styles: Sequence[torch.Tensor] | dict | None = None,
                noise_mode: str = "random", noise: dict[str, torch.Tensor] | None = None,
                force_fp32: bool | None = None, fused_modconv: bool | None = None) -> torch.Tensor:
        """Render from ws (N, num_ws, W) or from S-space ``styles`` (list in layout order, or a
        dict keyed by layer name). ``noise`` maps layer names to unit-variance maps that replace
        the noise_mode source for those layers. ``force_fp32`` None = FP32 unless on CUDA.
        Returns img (N, img_channels, R, R) float32."""
        if (ws is None) == (styles is None):
            raise ValueError("give exactly one of ws or styles")
        layout = self.style_layout()
        if styles is None:
            styles = self.w_to_styles(ws)
        elif isinstance(styles, dict):
            missing = [s.name for s in layout if s.name not in styles]
            if missing:
                raise ValueError(f"styles missing for {missing}")
            styles = [styles[s.name] for s in layout]
        styles = list(styles)
        if len(styles) != len(layout):
            raise ValueError(f"expected {len(layout)} style tensors, got {len(styles)}")
        for s, t in zip(layout, styles):
            if t.ndim != 2 or t.shape[1] != s.width:
                raise ValueError(f"style {s.name} must have shape (N, {s.width}), got {tuple(t.shape)}")
        noise = noise or {}
        unknown = set(noise) - {n.name for n in self.noise_layout()}
        if unknown:
            raise ValueError(f"noise given for unknown layers {sorted(unknown)}")
        if force_fp32 is None:
            force_fp32 = styles[0].device.type != "cuda"
        x = img = None
        k = 0
        for block in self.blocks():
            names = block.layer_names()
            prefix = f"b{block.resolution}."
            block_noise = {n[len(prefix):]: v for n, v in noise.items() if n.startswith(prefix)}
            x, img = block(x, img, styles[k:k + len(names)], noise_mode=noise_mode, noise=block_noise,
                           force_fp32=force_fp32, fused_modconv=fused_modconv)
            k += len(names)
        return img


class Generator(nn.Module):
    """Mapping + synthesis. z (N, Z) [, c (N, C)] -> img (N, img_channels, R, R).

    ``init_kwargs`` holds the architecture in the official layout (z_dim, c_dim, w_dim,
    img_resolution, img_channels, mapping_kwargs, synthesis_kwargs).
    """

    def __init__(self, z_dim: int, c_dim: int, w_dim: int, img_resolution: int, img_channels: int,
                 mapping_kwargs: dict | None = None, synthesis_kwargs: dict | None = None):
        super().__init__()
        mapping_kwargs = dict(mapping_kwargs or {})
        synthesis_kwargs = dict(synthesis_kwargs or {})
        self._init_kwargs = copy.deepcopy(dict(
            z_dim=z_dim, c_dim=c_dim, w_dim=w_dim, img_resolution=img_resolution,
            img_channels=img_channels, mapping_kwargs=mapping_kwargs, synthesis_kwargs=synthesis_kwargs))
        self.z_dim = z_dim
        self.c_dim = c_dim
        self.w_dim = w_dim
        self.img_resolution = img_resolution
        self.img_channels = img_channels
        self.synthesis = SynthesisNetwork(w_dim=w_dim, img_resolution=img_resolution,
                                          img_channels=img_channels, **synthesis_kwargs)
        self.num_ws = self.synthesis.num_ws
        self.mapping = MappingNetwork(z_dim=z_dim, c_dim=c_dim, w_dim=w_dim, num_ws=self.num_ws,
                                      **mapping_kwargs)
        self.provenance: dict = {}

    @property
    def init_kwargs(self) -> dict:
        return copy.deepcopy(self._init_kwargs)

    def forward(self, z: torch.Tensor, c: torch.Tensor | None = None, truncation_psi: float = 1,
                truncation_cutoff: int | None = None, **synthesis_kwargs) -> torch.Tensor:
        ws = self.mapping(z, c, truncation_psi=truncation_psi, truncation_cutoff=truncation_cutoff)
        return self.synthesis(ws, **synthesis_kwargs)
