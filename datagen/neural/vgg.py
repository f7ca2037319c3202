"""VGG16 feature extractor Φ of the project's own (paper §3.2.2), for user-supplied weights.

Only the convolutional trunk up to conv3_3 is built; its parameters use the torchvision layout
(``features.{0,2,5,7,10,12,14}.{weight,bias}``) so a torchvision VGG16 state dict (e.g. the
ImageNet ``vgg16-397923af.pth``) loads as is; extra keys (deeper layers, classifier) are ignored
and a ``module.`` prefix is stripped. Files: ``.pth``/``.pt`` read with
``torch.load(weights_only=True)`` (no code runs), or ``.safetensors``.

Φ(x) returns the post-ReLU activations of conv1_1, conv1_2, conv2_2, conv3_3 (the layers the
paper names) for an image in [-1, 1] (display-referred RGB), after ImageNet normalisation.

The path comes from the caller or, failing that, the environment variable
``DATAGEN_VGG16_WEIGHTS``. Nothing is downloaded. Without weights, the energies use the
documented fallback (``datagen.neural.energies.FallbackDistance``).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["VGG16Features", "load_vgg16", "vgg_weights_path", "FEATURE_LAYERS", "TORCHVISION_INDICES"]

ENV_VAR = "DATAGEN_VGG16_WEIGHTS"
# torchvision ``features`` indices of the convolutions we build: (name, index, in, out)
_CONVS = [("conv1_1", 0, 3, 64), ("conv1_2", 2, 64, 64), ("conv2_1", 5, 64, 128), ("conv2_2", 7, 128, 128),
          ("conv3_1", 10, 128, 256), ("conv3_2", 12, 256, 256), ("conv3_3", 14, 256, 256)]
TORCHVISION_INDICES = [i for _, i, _, _ in _CONVS]
FEATURE_LAYERS = ("conv1_1", "conv1_2", "conv2_2", "conv3_3")
FEATURE_CHANNELS = (64, 64, 128, 256)
FEATURE_STRIDES = (1, 1, 2, 4)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class VGG16Features(nn.Module):
    """VGG16 trunk to conv3_3. forward(x (N,3,H,W) in [-1,1]) -> [conv1_1 (N,64,H,W),
    conv1_2 (N,64,H,W), conv2_2 (N,128,H/2,W/2), conv3_3 (N,256,H/4,W/4)] (post-ReLU)."""

    def __init__(self):
        super().__init__()
        self.features = nn.Module()
        for _, idx, cin, cout in _CONVS:
            self.features.add_module(str(idx), nn.Conv2d(cin, cout, 3, padding=1))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.source = ""

    def conv(self, idx: int) -> nn.Conv2d:
        return getattr(self.features, str(idx))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"expected (N, 3, H, W), got {tuple(x.shape)}")
        x = ((x + 1) * 0.5 - self.mean) / self.std
        out = []
        x = F.relu(self.conv(0)(x)); out.append(x)          # conv1_1
        x = F.relu(self.conv(2)(x)); out.append(x)          # conv1_2
        x = F.max_pool2d(x, 2)
        x = F.relu(self.conv(5)(x))                          # conv2_1
        x = F.relu(self.conv(7)(x)); out.append(x)          # conv2_2
        x = F.max_pool2d(x, 2)
        x = F.relu(self.conv(10)(x))                         # conv3_1
        x = F.relu(self.conv(12)(x))                         # conv3_2
        x = F.relu(self.conv(14)(x)); out.append(x)         # conv3_3
        return out

    def load_torchvision_state(self, state: dict, source: str = "") -> "VGG16Features":
        """Load a torchvision-layout VGG16 state dict (strict on the layers we use)."""
        state = {(k[7:] if k.startswith("module.") else k): v for k, v in state.items()}
        own = {f"features.{i}.{p}": t for i in TORCHVISION_INDICES for p, t in
               (("weight", self.conv(i).weight), ("bias", self.conv(i).bias))}
        missing = [k for k in own if k not in state]
        if missing:
            raise ValueError(f"VGG16 state dict {source}: missing {missing} (not a torchvision VGG16 layout?)")
        with torch.no_grad():
            for k, p in own.items():
                t = state[k]
                if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(p.shape):
                    raise ValueError(f"VGG16 state dict {source}: {k} has shape "
                                     f"{tuple(getattr(t, 'shape', ()))}, expected {tuple(p.shape)}")
                p.copy_(t.to(p.dtype))
        self.source = source
        self.eval().requires_grad_(False)
        return self


def vgg_weights_path(path=None) -> Path | None:
    """The configured weights path: ``path`` if given, else $DATAGEN_VGG16_WEIGHTS, else None."""
    p = path if path is not None else os.environ.get(ENV_VAR) or None
    return Path(p) if p else None


def load_vgg16(path=None, device=None) -> VGG16Features | None:
    """Build Φ from user-supplied weights; None when no path is configured.

    A configured path that does not exist or does not fit raises (no silent fallback).
    """
    p = vgg_weights_path(path)
    if p is None:
        return None
    if not p.is_file():
        raise FileNotFoundError(f"VGG16 weights {p} not found (set {ENV_VAR} or pass a path)")
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file
        state = load_file(str(p))
    else:
        state = torch.load(str(p), map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{p}: expected a state dict, got {type(state).__name__}")
    net = VGG16Features().load_torchvision_state(state, source=str(p))
    return net.to(device) if device is not None else net
