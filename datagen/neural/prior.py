"""`datagen prior train`: a compact StyleGAN2 prior trained on this machine, as a decoder.

Two CPU cores cannot train an adversarial StyleGAN2 from scratch (millions of images shown).
This trainer keeps the architecture (our :class:`~datagen.neural.networks.Generator`: mapping,
modulated/demodulated synthesis, noise inputs, toRGB skips, hence the S-space the projection
works in) and trains it the fast way (docs/ARCHITECTURE.md, last section):

1. **Decoder with learned per-image codes.** Every training image i (and its mirror image, a
   separate code) owns a learnable vector v_i; its code in W is w_i = lrelu_gain(v_i)
   (√2 · leaky_relu(v_i, 0.2), the activation of the mapping network's last layer), broadcast to
   all synthesis layers (W, not W+, so the code distribution stays simple). Codes start small
   (``code_init``) and are jittered with Gaussian noise (``code_noise``) in every step, so the
   decoder is trained on a neighbourhood of each code, not on isolated points: codes sampled
   from the fitted distribution between the training codes then decode to plausible heads. Generator synthesis
   weights and codes are optimised jointly with Adam on a reconstruction loss: the project's
   multi-scale masked L1 + (1 − SSIM) distance (``energies.FallbackDistance``, 3 scales),
   restricted to the pixels the FFHQ crop covers, plus a small L2 pull of the codes
   (``code_reg``) that keeps them a compact cloud. No adversarial term.

2. **Distribution fit: an exact Gaussian fit, written into the mapping network.** The mapping
   has 2 layers, fc0: z_dim → 2·z_dim and fc1: 2·z_dim → w_dim, both leaky-ReLU as in
   StyleGAN2. fc0 is set to [I; −I] (so the difference of its two output halves is
   1.2·√2·ẑ, ẑ = the 2nd-moment-normalised z, exactly linear), fc1 to (μ + L·ẑ) with μ, L the
   mean and Cholesky factor of the shrunk empirical covariance of the v_i (shrinkage
   ``cov_shrink`` × mean variance on the diagonal). So z ~ N(0, I) maps to v ~ N(μ, Σ), and
   w = √2·lrelu(v) has the training codes' distribution up to its Gaussian moments; w_avg is
   set to the mean of the training codes' w, so truncation (ψ) pulls towards the data mean.
   Seeds (the projection's basis) therefore land where the decoder was trained.

Data (``--data DIR``): a datagen dataset (``Dataset(root)``: beauty display-encoded by
:mod:`datagen.display`, exposure metered on the skin mask, warped to the FFHQ crop from the
exact 68 landmarks; the 'test' split is skipped unless asked for), or a folder of aligned
portraits as PNG (8/16-bit grey, grey+alpha, RGB, RGBA, palette; decoded here with zlib, no
imaging library) or .npy arrays (H, W, 3) uint8 or float in [0, 1]. JPEG is not supported
(it would need a dependency): convert to PNG first.

Resume: a state file (``CKPT.state.pt`` beside the exported generator) holds the generator,
codes, both optimiser states, the step, the loss history and every RNG state; it is written
atomically (temporary file, fsync, rename) every ``save_every`` steps and at the end.
``--resume`` continues from it with the same data; the generator is exported (distribution fit
+ safetensors through :func:`~datagen.neural.checkpoints.save_generator`) at every save.
"""

from __future__ import annotations

import json
import math
import os
import random
import struct
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import DatagenError
from .networks import Generator

__all__ = ["PriorConfig", "PriorTrainer", "load_training_images", "read_png", "build_prior_generator",
           "fit_mapping_gaussian", "codes_to_w", "add_prior_parser", "BUNDLED_PRIOR", "PRIOR_LICENCE"]

from ..assets import BUNDLED_PRIOR  # noqa: E402  (one definition of the path)
PRIOR_LICENCE = ("MIT (datagen's own weights; trained only on datagen's renders of the ICT face "
                 "model: no hair, no real backgrounds, no photographs)")
LRELU_GAIN = math.sqrt(2.0)


class PriorError(DatagenError):
    """Bad training data or a state file that does not fit."""


# ---------------------------------------------------------------------------------------------
# Images: PNG without an imaging library, .npy, datagen datasets
# ---------------------------------------------------------------------------------------------

def _unfilter(raw: bytes, width: int, height: int, bpp: int) -> np.ndarray:
    stride = width * bpp
    out = np.zeros((height, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    pos = 0
    for y in range(height):
        ftype = raw[pos]
        line = np.frombuffer(raw, np.uint8, stride, pos + 1).astype(np.int32)
        pos += 1 + stride
        if ftype == 0:
            cur = line
        elif ftype == 1:
            cur = line.copy()
            for x in range(bpp, stride):
                cur[x] = (cur[x] + cur[x - bpp]) & 255
        elif ftype == 2:
            cur = (line + prev) & 255
        elif ftype == 3:
            cur = line.copy()
            for x in range(stride):
                left = cur[x - bpp] if x >= bpp else 0
                cur[x] = (cur[x] + ((left + prev[x]) >> 1)) & 255
        elif ftype == 4:
            cur = line.copy()
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cur[x] = (cur[x] + pred) & 255
        else:
            raise PriorError(f"PNG: bad filter type {ftype}")
        out[y] = cur
        prev = cur
    return out


def read_png(path) -> np.ndarray:
    """PNG -> (H, W, 3) float32 in [0, 1] (alpha dropped). Non-interlaced, bit depth 8 or 16
    (palette: 8)."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise PriorError(f"{path}: not a PNG file")
    pos, idat, plte, hdr = 8, [], None, None
    while pos + 8 <= len(data):
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if tag == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"PLTE":
            plte = np.frombuffer(body, np.uint8).reshape(-1, 3)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
    if hdr is None:
        raise PriorError(f"{path}: PNG without IHDR")
    w, h, depth, ctype, _, _, interlace = hdr
    if interlace:
        raise PriorError(f"{path}: interlaced PNG is not supported")
    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(ctype)
    if channels is None or depth not in (8, 16) or (ctype == 3 and depth != 8):
        raise PriorError(f"{path}: PNG colour type {ctype} / depth {depth} not supported")
    bpp = channels * depth // 8
    px = _unfilter(zlib.decompress(b"".join(idat)), w, h, bpp)
    if depth == 16:
        arr = px.reshape(h, w * channels, 2).astype(np.uint16)
        arr = ((arr[..., 0] << 8) | arr[..., 1]).reshape(h, w, channels).astype(np.float32) / 65535.0
    else:
        arr = px.reshape(h, w, channels)
        if ctype == 3:
            arr = plte[arr[..., 0]]
            channels = 3
        arr = arr.astype(np.float32) / 255.0
    if arr.shape[2] in (1, 2):
        arr = np.repeat(arr[..., :1], 3, axis=2)
    return np.ascontiguousarray(arr[..., :3])


def _read_image(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".png":
        return read_png(path)
    a = np.load(path, allow_pickle=False)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise PriorError(f"{path}: expected (H, W, 3) array, got {a.shape}")
    a = a[..., :3]
    a = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32)
    return np.clip(a, 0.0, 1.0)


def _resize(img: np.ndarray, R: int) -> np.ndarray:
    t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
    if t.shape[-1] != R or t.shape[-2] != R:
        t = F.interpolate(t, size=(R, R), mode="bilinear", align_corners=False, antialias=True)
    return t[0].permute(1, 2, 0).numpy()


def load_training_images(data, resolution: int, splits=None, limit: int | None = None):
    """-> (images (N, 3, R, R) float32 in [-1, 1], valid (N, 1, R, R) float32, info dict).

    ``data``: a datagen dataset root (has dataset.json) or a folder of aligned .png/.npy images
    (any size, resized to R). ``splits``: dataset splits to use (default: all but 'test')."""
    root = Path(data)
    imgs, valids, names = [], [], []
    if (root / "dataset.json").exists():
        from ..display import meter_exposure, to_display
        from ..io.dataset import Dataset
        from .align import ffhq_crop_quad, warp_to_crop

        ds = Dataset(root, layers=["beauty", "skin_mask"])
        used_splits = set()
        rejected: list[int] = []
        for pos in range(len(ds)):
            s = ds[pos]
            split = s["params"].get("split", "all")
            if (splits is not None and split not in splits) or (splits is None and split == "test"):
                continue
            beauty = np.asarray(s["beauty"])
            if not np.isfinite(beauty).all() or float(beauty.max()) <= 0 or float(np.mean(s["skin_mask"] > 0.5)) > 0.9:
                rejected.append(int(s["index"]))  # empty or degenerate render: nothing to learn from
                continue
            used_splits.add(split)
            exp = meter_exposure(s["beauty"], s["skin_mask"])
            disp = to_display(s["beauty"], exp)
            crop, v = warp_to_crop(disp, ffhq_crop_quad(s["landmarks68_xy"]), resolution)
            imgs.append(crop)
            valids.append(v.astype(np.float32))
            names.append(f"sample {s['index']} ({split})")
            if limit and len(imgs) >= limit:
                break
        kind = f"datagen dataset, splits {sorted(used_splits)}"
        if rejected:
            kind += f", {len(rejected)} degenerate render(s) skipped: samples {rejected}"
    elif root.is_dir():
        files = sorted(p for p in root.iterdir() if p.suffix.lower() in (".png", ".npy"))
        skipped = sorted(p.name for p in root.iterdir() if p.suffix.lower() in (".jpg", ".jpeg"))
        if skipped and not files:
            raise PriorError(f"{root}: only JPEG files; JPEG is not supported (convert to PNG)")
        for p in files[:limit] if limit else files:
            imgs.append(_resize(_read_image(p), resolution))
            valids.append(np.ones((resolution, resolution), np.float32))
            names.append(p.name)
        kind = "image folder (.png/.npy)"
    else:
        raise PriorError(f"--data {root}: not a datagen dataset or a folder of images")
    if not imgs:
        raise PriorError(f"--data {root}: no training images found")
    x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).contiguous() * 2 - 1
    v = torch.from_numpy(np.stack(valids))[:, None].contiguous()
    return x, v, {"kind": kind, "count": len(imgs), "root": str(root), "names": names[:8]}


# ---------------------------------------------------------------------------------------------
# Architecture and the Gaussian fit in the mapping network
# ---------------------------------------------------------------------------------------------

def build_prior_generator(resolution: int = 64, z_dim: int = 128, channel_max: int = 128,
                          channel_base: int | None = None, seed: int = 0) -> Generator:
    """The compact prior: z = w = ``z_dim``, a 2-layer mapping (fc0 z→2z, fc1 2z→w),
    synthesis channels min(channel_base / R, channel_max)."""
    if resolution not in (32, 64, 128, 256):
        raise PriorError("resolution must be 32, 64, 128 or 256")
    if channel_base is None:
        channel_base = 32 * resolution  # 32 channels at R, 64 at R/2, 128 (channel_max) below
    torch.manual_seed(seed)
    return Generator(z_dim=z_dim, c_dim=0, w_dim=z_dim, img_resolution=resolution, img_channels=3,
                     mapping_kwargs={"num_layers": 2, "layer_features": 2 * z_dim},
                     synthesis_kwargs={"channel_base": channel_base, "channel_max": channel_max})


def codes_to_w(v: torch.Tensor) -> torch.Tensor:
    """Per-image code v (N, W) -> w (N, W): the mapping's last activation, √2·lrelu(v, 0.2)."""
    return F.leaky_relu(v, 0.2) * LRELU_GAIN


@torch.no_grad()
def fit_mapping_gaussian(G: Generator, codes_v: torch.Tensor, shrink: float = 0.05) -> dict:
    """Write z ~ N(0, I) -> v ~ N(mean, cov) (+ the lrelu) into G.mapping; set w_avg.

    Returns a summary {dim, mean_norm, trace_cov, shrink}."""
    m = G.mapping
    d = G.z_dim
    if m.num_layers != 2 or m.fc0.out_features != 2 * d or G.w_dim != d:
        raise PriorError("fit_mapping_gaussian needs the prior architecture (2-layer mapping, z = w, fc0 z→2z)")
    v = codes_v.detach().double()
    mu = v.mean(0)
    X = v - mu
    cov = X.T @ X / max(v.shape[0] - 1, 1)
    cov = cov + shrink * float(cov.diagonal().mean()) * torch.eye(d, dtype=cov.dtype) + 1e-8 * torch.eye(d, dtype=cov.dtype)
    L = torch.linalg.cholesky(cov)
    eye = torch.eye(d, dtype=torch.float64)
    W0 = torch.cat([eye, -eye], 0)  # (2d, d)
    m.fc0.weight.copy_((W0 / m.fc0.weight_gain).float())
    m.fc0.bias.zero_()
    W1 = torch.cat([L, -L], 1) / (1.2 * LRELU_GAIN)  # (d, 2d)
    m.fc1.weight.copy_((W1 / m.fc1.weight_gain).float())
    m.fc1.bias.copy_((mu / m.fc1.bias_gain).float())
    if hasattr(m, "w_avg"):
        m.w_avg.copy_(codes_to_w(codes_v.detach()).mean(0))
    return {"dim": d, "mean_norm": float(mu.norm()), "trace_cov": float(cov.trace()), "shrink": shrink}


# ---------------------------------------------------------------------------------------------
# Trainer
# ---------------------------------------------------------------------------------------------

@dataclass
class PriorConfig:
    resolution: int = 64
    z_dim: int = 128
    channel_max: int = 128
    channel_base: int | None = None
    batch: int = 16
    lr_g: float = 2e-3
    lr_codes: float = 2e-2
    code_reg: float = 1e-2
    code_init: float = 0.1     # std of the initial codes (compact start, as in auto-decoders)
    code_noise: float = 0.2    # std of Gaussian noise added to the codes in training (smooth decoder)
    flip: bool = True
    cov_shrink: float = 0.05
    seed: int = 0
    save_every: int = 100
    threads: int | None = None
    extra: dict = field(default_factory=dict)


def _curve_summary(hist: list) -> list:
    """About 12 points of the loss curve: [{step, loss, wall_s}]."""
    if len(hist) <= 12:
        return list(hist)
    picks = sorted({int(round(i * (len(hist) - 1) / 11)) for i in range(12)})
    return [hist[i] for i in picks]


def _atomic_torch_save(obj, path: Path) -> None:
    """torch.save to a per-process temporary beside `path`, fsync, then rename (prior and encoder
    checkpoints: a kill mid-write never leaves a torn file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class PriorTrainer:
    """Holds generator, codes, optimisers, step and loss history; ``train(steps)`` continues."""

    def __init__(self, images: torch.Tensor, valid: torch.Tensor, config: PriorConfig | None = None,
                 data_info: dict | None = None):
        self.cfg = cfg = config or PriorConfig()
        if cfg.flip:
            images = torch.cat([images, images.flip(-1)], 0)
            valid = torch.cat([valid, valid.flip(-1)], 0)
        self.images, self.valid = images.contiguous(), valid.contiguous()
        self.data_info = dict(data_info or {})
        self.G = build_prior_generator(cfg.resolution, cfg.z_dim, cfg.channel_max, cfg.channel_base, cfg.seed)
        if images.shape[-1] != cfg.resolution:
            raise PriorError(f"images are {images.shape[-1]}², config resolution {cfg.resolution}")
        gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.codes = torch.nn.Parameter(cfg.code_init * torch.randn(len(self.images), cfg.z_dim, generator=gen))
        self.opt_g = torch.optim.Adam(self.G.synthesis.parameters(), lr=cfg.lr_g, betas=(0.9, 0.99))
        self.opt_c = torch.optim.Adam([self.codes], lr=cfg.lr_codes, betas=(0.9, 0.99))
        self.step = 0
        self.history: list[dict] = []  # {step, loss, wall_s} every few steps
        self.wall_s = 0.0
        self.rng = torch.Generator().manual_seed(cfg.seed + 2)
        from .energies import FallbackDistance

        self.dist = FallbackDistance(scales=3)
        self.provenance_path = None  # also write the export's metadata here as JSON

    # -- one step ---------------------------------------------------------------------------
    def _loss(self, idx: torch.Tensor, noise_mode: str = "random", code_noise: float = 0.0) -> torch.Tensor:
        v = self.codes[idx]
        if code_noise:
            v = v + code_noise * torch.randn(v.shape, generator=self.rng)
        w = codes_to_w(v)
        img = self.G.synthesis(ws=w.unsqueeze(1).expand(-1, self.G.num_ws, -1), noise_mode=noise_mode,
                               fused_modconv=True)
        rec = self.dist(img, self.images[idx], self.valid[idx]).mean()
        return rec, rec + self.cfg.code_reg * self.codes[idx].square().mean()

    def train(self, steps: int, time_budget_s: float | None = None, log=None, state_path=None,
              export_path=None) -> None:
        t0 = time.perf_counter()
        n = len(self.images)
        B = min(self.cfg.batch, n)
        target = self.step + steps
        running = []
        self.G.train()
        while self.step < target:
            if time_budget_s is not None and time.perf_counter() - t0 > time_budget_s:
                break
            idx = torch.randperm(n, generator=self.rng)[:B]
            rec, loss = self._loss(idx, code_noise=self.cfg.code_noise)
            self.opt_g.zero_grad(set_to_none=True)
            self.opt_c.zero_grad(set_to_none=True)
            loss.backward()
            self.opt_g.step()
            self.opt_c.step()
            self.step += 1
            running.append(float(rec.detach()))
            if self.step % 10 == 0 or self.step == target:
                self.history.append({"step": self.step, "loss": float(np.mean(running)),
                                     "wall_s": round(self.wall_s + time.perf_counter() - t0, 2)})
                running = []
                if log:
                    log(f"step {self.step:6d}  rec {self.history[-1]['loss']:.4f}  "
                        f"{self.history[-1]['wall_s']:.0f} s")
            if state_path and self.step % self.cfg.save_every == 0:
                self._checkpoint(t0, state_path, export_path)
        if running:
            self.history.append({"step": self.step, "loss": float(np.mean(running)),
                                 "wall_s": round(self.wall_s + time.perf_counter() - t0, 2)})
        self.wall_s += time.perf_counter() - t0
        if state_path:
            self.save_state(state_path)
            if export_path:
                self.export(export_path)

    def _checkpoint(self, t0, state_path, export_path) -> None:
        wall = self.wall_s
        self.wall_s = wall + time.perf_counter() - t0
        self.save_state(state_path)
        if export_path:
            self.export(export_path)
        self.wall_s = wall

    @torch.no_grad()
    def reconstruction_loss(self, max_images: int = 64) -> float:
        """Mean reconstruction distance (const noise off) over the first ``max_images`` codes."""
        idx = torch.arange(min(max_images, len(self.images)))
        return float(self._loss(idx, noise_mode="none")[0])

    # -- state ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"format": "datagen.prior-train/1", "config": asdict(self.cfg), "step": self.step,
                "wall_s": self.wall_s, "history": self.history, "data_info": self.data_info,
                "n_images": len(self.images), "generator": self.G.state_dict(),
                "codes": self.codes.detach().clone(), "opt_g": self.opt_g.state_dict(),
                "opt_c": self.opt_c.state_dict(), "rng": self.rng.get_state(),
                "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(),
                "python_rng": random.getstate()}

    def save_state(self, path) -> None:
        _atomic_torch_save(self.state_dict(), Path(path))

    def load_state(self, path) -> None:
        st = torch.load(Path(path), map_location="cpu", weights_only=False)
        if st.get("format") != "datagen.prior-train/1":
            raise PriorError(f"{path}: not a prior training state")
        if st["n_images"] != len(self.images):
            raise PriorError(f"{path}: state has {st['n_images']} codes, the data gives {len(self.images)} "
                             "(resume with the same --data)")
        self.G.load_state_dict(st["generator"])
        with torch.no_grad():
            self.codes.copy_(st["codes"])
        self.opt_g.load_state_dict(st["opt_g"])
        self.opt_c.load_state_dict(st["opt_c"])
        self.step, self.wall_s, self.history = st["step"], st["wall_s"], list(st["history"])
        self.rng.set_state(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        np.random.set_state(st["numpy_rng"])
        random.setstate(st["python_rng"])

    # -- export -----------------------------------------------------------------------------
    def fitted_generator(self) -> tuple[Generator, dict]:
        G = build_prior_generator(self.cfg.resolution, self.cfg.z_dim, self.cfg.channel_max, self.cfg.channel_base)
        G.load_state_dict(self.G.state_dict())
        fit = fit_mapping_gaussian(G, self.codes, self.cfg.cov_shrink)
        G.eval()
        return G, fit

    def export(self, path, extra_meta: dict | None = None) -> dict:
        from .checkpoints import save_generator

        G, fit = self.fitted_generator()
        hist = self.history
        meta = {"licence": PRIOR_LICENCE, "source": "datagen prior train",
                "trainer": "decoder with learned per-image codes + exact Gaussian fit in the mapping",
                "steps": self.step, "wall_s": round(self.wall_s, 1), "images": len(self.images),
                "config": asdict(self.cfg), "distribution_fit": fit, "data": self.data_info,
                "loss_first": hist[0]["loss"] if hist else None, "loss_last": hist[-1]["loss"] if hist else None}
        with torch.no_grad():
            im = (self.images.clamp(-1, 1) + 1) / 2
            meta["data_colour_stats"] = [float(t) for t in torch.cat([im.mean(dim=(0, 2, 3)), im.std(dim=(0, 2, 3))])]
        meta["loss_curve"] = _curve_summary(hist)
        meta.update(extra_meta or {})
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        save_generator(G, tmp, dict(meta))
        os.replace(tmp, path)
        if self.provenance_path:
            from .checkpoints import file_sha256

            prov = dict(meta, file=path.name, file_sha256=file_sha256(path), bytes=path.stat().st_size)
            tmpj = Path(str(self.provenance_path) + ".tmp")
            tmpj.write_text(json.dumps(prov, indent=1, sort_keys=True))
            os.replace(tmpj, self.provenance_path)
        return meta


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------

def add_prior_parser(sub) -> None:
    p = sub.add_parser("prior", help="train the bundled-style generator prior")
    psub = p.add_subparsers(dest="prior_command", required=True)
    t = psub.add_parser("train", help="train a compact StyleGAN2 prior as a decoder (resumable)")
    t.add_argument("--data", required=True, help="datagen dataset root or folder of aligned .png/.npy portraits")
    t.add_argument("--out", required=True, help="generator safetensors to write (state: OUT.state.pt)")
    t.add_argument("--resolution", type=int, default=64, choices=(32, 64, 128))
    t.add_argument("--steps", type=int, default=2000, help="optimisation steps to run (this call)")
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--minutes", type=float, default=None, help="stop after this much wall time")
    t.add_argument("--save-every", type=int, default=100)
    t.add_argument("--resume", action="store_true", help="continue from OUT.state.pt")
    t.add_argument("--splits", default=None, help="comma-separated dataset splits (default: all but test)")
    t.add_argument("--limit", type=int, default=None, help="use at most this many images")
    t.add_argument("--threads", type=int, default=None)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--provenance", default=None, help="also write the export's provenance JSON here")
    t.add_argument("--manifest", default=None, help="the manifest that made --data (recorded in the provenance)")
    t.set_defaults(func=_cmd_train)
    from .encoder import add_encoder_parser

    add_encoder_parser(psub)  # datagen prior encoder train


def state_path_for(out) -> Path:
    return Path(str(out) + ".state.pt")


def _cmd_train(args) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    splits = set(args.splits.split(",")) if args.splits else None
    t0 = time.perf_counter()
    x, v, info = load_training_images(args.data, args.resolution, splits=splits, limit=args.limit)
    print(f"data: {info['count']} images ({info['kind']}) at {args.resolution}², loaded in "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    cfg = PriorConfig(resolution=args.resolution, batch=args.batch, save_every=args.save_every, seed=args.seed)
    if args.manifest:
        info["manifest"] = str(args.manifest)
        info["manifest_text"] = Path(args.manifest).read_text()
    tr = PriorTrainer(x, v, cfg, data_info=info)
    tr.provenance_path = args.provenance
    sp = state_path_for(args.out)
    if args.resume:
        if not sp.exists():
            raise PriorError(f"--resume: no state file {sp}")
        tr.load_state(sp)
        print(f"resumed at step {tr.step} (loss {tr.history[-1]['loss'] if tr.history else float('nan'):.4f})")
    budget = args.minutes * 60 if args.minutes else None
    tr.train(args.steps, time_budget_s=budget, log=lambda s: print(s, flush=True), state_path=sp,
             export_path=args.out)
    print(json.dumps({"out": str(args.out), "state": str(sp), "step": tr.step, "wall_s": round(tr.wall_s, 1),
                      "loss_last": tr.history[-1]["loss"] if tr.history else None}))
    return 0
