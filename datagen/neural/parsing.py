"""Face-parsing network Ψ of the segmentation energy (paper §3.2.2), for user-supplied networks.

The network is a **TorchScript** archive (``torch.jit.save`` of a ``torch.jit.script`` or
``torch.jit.trace`` module, exported in eval mode), read with ``torch.jit.load(map_location="cpu")``.
Loading a TorchScript archive runs no arbitrary Python (its code is TorchScript, run by the
TorchScript interpreter, and its unpickler only builds TorchScript objects), unlike a pickle;
plain pickles and state dicts are refused because rebuilding them would need the network's
Python class. Nothing is downloaded. (Recent torch releases mark ``torch.jit`` deprecated in
favour of ``torch.export``; the archives still load, with a DeprecationWarning.)

An optional sidecar JSON — ``<path>.json`` (``parser.pt.json``), else the same stem with
``.json`` (``parser.json``) — says how the network expects its input::

    {"input_size": 512, "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225],
     "input_range": "0_1", "classes": ["background", "skin", ...]}

(e.g. a BiSeNet face parser exported from PyTorch: ImageNet mean/std on [0, 1] RGB at 512²).
All fields are optional; without a sidecar (or a field) the network gets our images unchanged:
range [-1, 1], mean 0, std 1, native size. ``mean``/``std`` refer to ``input_range``, so a
sidecar that gives them must give ``input_range`` too. ``input_size`` null keeps the size.

:class:`FaceParser` wraps the network: forward(images (B, 3, H, W) in [-1, 1]) converts to the
network's convention, resizes (bilinear) to ``input_size``, runs it, keeps the first output of a
tuple/list and returns softmax(logits) over dim 1, (B, classes, h, w). Ours, not the paper's
(which uses the logits before the softmax): probabilities are bounded, so
λ_seg·‖M(Ψ(I) − Ψ(P))‖² has the same scale for any network. Parameters are frozen and the
network stays in eval mode; gradients flow to the input (the projection optimises through it).
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["FaceParser", "load_face_parser", "parser_provenance", "sidecar_path", "read_sidecar", "check_config"]

_RANGES = ("0_1", "-1_1")
_FIELDS = ("input_size", "mean", "std", "input_range", "classes")


def sidecar_path(path) -> Path | None:
    """``<path>.json`` if it exists, else ``<stem>.json`` next to it, else None."""
    p = Path(path)
    for c in (p.with_name(p.name + ".json"), p.with_suffix(".json")):
        if c != p and c.is_file():
            return c
    return None


def _floats3(cfg: dict, key: str, src, positive: bool) -> list[float]:
    v = cfg[key]
    ok = isinstance(v, (list, tuple)) and len(v) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and (x > 0 or not positive)
        for x in v)
    if not ok:
        raise ValueError(f"face-parser sidecar {src}: {key!r} must be 3 finite{' positive' if positive else ''} "
                         f"numbers (one per RGB channel), got {v!r}")
    return [float(x) for x in v]


def read_sidecar(path) -> dict:
    """Read and check a sidecar JSON; returns the full config with defaults filled in."""
    src = Path(path)
    try:
        cfg = json.loads(src.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"face-parser sidecar {src}: not readable JSON ({e})") from e
    return check_config(cfg, src)


def check_config(cfg, src="<config>") -> dict:
    """Validate a sidecar dict (see the module docstring); returns it with defaults filled in."""
    if not isinstance(cfg, dict):
        raise ValueError(f"face-parser sidecar {src}: expected a JSON object, got {type(cfg).__name__}")
    unknown = sorted(set(cfg) - set(_FIELDS))
    if unknown:  # a typo would otherwise silently fall back to the defaults
        raise ValueError(f"face-parser sidecar {src}: unknown field(s) {unknown}; expected {list(_FIELDS)}")
    if ("mean" in cfg or "std" in cfg) and "input_range" not in cfg:
        raise ValueError(f"face-parser sidecar {src}: 'mean'/'std' need 'input_range' ('0_1' or '-1_1') "
                         "to say which range they refer to")
    out = {"input_size": None, "mean": [0.0] * 3, "std": [1.0] * 3, "input_range": "-1_1", "classes": None}
    size = cfg.get("input_size")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise ValueError(f"face-parser sidecar {src}: 'input_size' must be a positive int or null, got {size!r}")
    out["input_size"] = size
    if "mean" in cfg:
        out["mean"] = _floats3(cfg, "mean", src, positive=False)
    if "std" in cfg:
        out["std"] = _floats3(cfg, "std", src, positive=True)
    if "input_range" in cfg:
        if cfg["input_range"] not in _RANGES:
            raise ValueError(f"face-parser sidecar {src}: 'input_range' must be one of {list(_RANGES)}, "
                             f"got {cfg['input_range']!r}")
        out["input_range"] = cfg["input_range"]
    cls = cfg.get("classes")
    if cls is not None:
        if (not isinstance(cls, list) or not cls or not all(isinstance(c, str) and c for c in cls)
                or len(set(cls)) != len(cls)):
            raise ValueError(f"face-parser sidecar {src}: 'classes' must be a non-empty list of distinct "
                             f"names, got {cls!r}")
        out["classes"] = list(cls)
    return out


class FaceParser(nn.Module):
    """Ψ: images (B, 3, H, W) in [-1, 1] -> class probabilities (B, classes, h, w)."""

    def __init__(self, net: nn.Module, config: dict | None = None, source: str = "", sha256: str = "",
                 sidecar: str | None = None):
        super().__init__()
        cfg = check_config(config or {}, sidecar or source or "<config>")
        self.net = net
        self.config = cfg
        self.input_size = cfg["input_size"]
        self.input_range = cfg["input_range"]
        self.classes = cfg["classes"]
        self.register_buffer("mean", torch.tensor(cfg["mean"], dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(cfg["std"], dtype=torch.float32).view(1, 3, 1, 1))
        self.source, self.sha256, self.sidecar = source, sha256, sidecar
        self.requires_grad_(False)
        self.train(False)

    def train(self, mode: bool = True) -> "FaceParser":
        # never trained here: BatchNorm/dropout must stay in inference behaviour
        return super().train(False)

    def preprocess(self, x: torch.Tensor) -> torch.Tensor:
        """Our [-1, 1] images -> the network's input convention and size."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"face parser {self.source}: expected images (B, 3, H, W), got {tuple(x.shape)}")
        x = x.to(self.mean.dtype)
        if self.input_range == "0_1":
            x = (x + 1) * 0.5
        x = (x - self.mean) / self.std
        s = self.input_size
        if s is not None and tuple(x.shape[-2:]) != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=False)
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.net(self.preprocess(x))
        if isinstance(y, (tuple, list)):  # BiSeNet-style (main, aux, aux)
            if not y:
                raise ValueError(f"face parser {self.source}: the network returned an empty {type(y).__name__}")
            y = y[0]
        if not isinstance(y, torch.Tensor) or y.ndim != 4:
            shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise ValueError(f"face parser {self.source}: expected logits (B, classes, h, w) from the network, "
                             f"got {shape}")
        if y.shape[0] != x.shape[0]:
            raise ValueError(f"face parser {self.source}: batch of {x.shape[0]} images gave {y.shape[0]} outputs")
        if self.classes is not None and y.shape[1] != len(self.classes):
            raise ValueError(f"face parser {self.source}: the network gives {y.shape[1]} channels, the sidecar "
                             f"{self.sidecar} names {len(self.classes)} classes")
        return torch.softmax(y.float(), dim=1)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _what_is(p: Path, e: Exception) -> str:
    """A short guess at what the file is, for the error message (torch's own text blames corruption)."""
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
        if any(n.endswith("data.pkl") for n in names) and not any(n.endswith("constants.pkl") for n in names):
            return "it is a torch.save file: a state dict or pickled model"
        return "a zip archive without TorchScript code"
    except (OSError, zipfile.BadZipFile):
        pass
    with open(p, "rb") as f:
        if f.read(1) == b"\x80":
            return "it looks like a plain pickle"
    return f"{type(e).__name__}: {str(e).split('. ')[0]}"


def load_face_parser(path, device=None) -> FaceParser:
    """Load a TorchScript face-parsing network and its optional sidecar JSON (module docstring)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"face-parsing network {p} not found (expected a TorchScript file "
                                "saved with torch.jit.save)")
    try:
        net = torch.jit.load(str(p), map_location="cpu")
    except Exception as e:  # RuntimeError from the archive reader for anything that is not TorchScript
        raise ValueError(f"face-parsing network {p} is not a TorchScript archive ({_what_is(p, e)}); "
                         "a state dict needs the network's Python class and a pickled model would run arbitrary "
                         "code: export it with torch.jit.script or torch.jit.trace and save with torch.jit.save") from e
    side = sidecar_path(p)
    cfg = read_sidecar(side) if side is not None else {}
    parser = FaceParser(net, cfg, source=str(p), sha256=_sha256(p), sidecar=str(side) if side else None)
    return parser.to(device) if device is not None else parser


def parser_provenance(parser: FaceParser) -> dict:
    """{'file', 'sha256', 'classes', 'sidecar', 'config'} of a loaded parser, for records."""
    if not isinstance(parser, FaceParser):
        raise TypeError(f"expected a FaceParser, got {type(parser).__name__}")
    return {"file": parser.source, "sha256": parser.sha256, "classes": parser.classes,
            "sidecar": parser.sidecar, "config": dict(parser.config)}
