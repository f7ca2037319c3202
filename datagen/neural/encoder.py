"""An amortised initialiser for the projection: `datagen prior encoder train`.

The projection (``project.py``) optimises per-segment softmax logits over a seeded convex basis,
starting from zeros (every segment at the basis centroid). An encoder trained for one generator
predicts where it should start instead, so fewer iterations reach the same energy.

What it predicts. The basis is seeded per identity (``projection.identity_consistent``), so the
logits of one basis mean nothing in another. The encoder therefore predicts a W code w; the
generator's affines turn it into an S vector x (a convex mixture of W codes is the same mixture
of their S vectors: the affines are affine), and :func:`fit_logits` turns x into the logits of
whatever basis the projection uses (the closest point of every segment's convex hull, a few
hundred cheap Adam steps on the mixture, no generator pass).

Training data: no real data, nothing downloaded. Every step draws, from a generator seeded by
(seed, step) alone, ``n_basis`` fresh seeded codes (z -> W, truncated with ψ, as the basis is
built) and for every image a random convex combination of them (softmax of Gaussian logits
times a per-image scale uniform in [0, ``logit_scale``]: from the centroid to nearly a single
code), synthesises the images with the generator (random noise maps), draws a random keep mask
(an ellipse around the face with rectangular holes, or the whole crop), and trains a small CNN
on (image × mask, mask) -> the combination's W code, normalised per dimension by the truncated
distribution's mean and spread, with the squared error measured by :func:`visible_metric` (the
generator's Jacobian at w_avg: the linearised image difference). Draws come in pools of
``pool_size`` synthesised at once and trained on for ``pool_steps`` steps. One combination for all segments, not one per segment:
independent segments are a mosaic no image identifies; the projection refines per segment
from there. Because every draw depends only on (seed, step), a resumed run gives the same
weights as an uninterrupted one.

Cache: the encoder is stored by the generator's fingerprint: beside the user's weights
(``WEIGHTS.encoder-<fp12>.safetensors``) or, for the bundled prior, in the cache directory
(``$XDG_CACHE_HOME/datagen/encoders/<fp16>.safetensors``). The resumable state
(``OUT.state.pt``: network, Adam state, step, loss history) is written atomically every
``save_every`` steps and at the end; ``--resume`` continues from it.

Training-time cap: ``--minutes`` (default 30) stops the run and saves; the documented budget for
the bundled prior is ≤ 30 minutes on 2 cores (it converges far sooner, see README "Measured").
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn

from ..errors import DatagenError
from .basis import SeededBasis
from .prior import _atomic_torch_save

__all__ = ["EncoderConfig", "LogitEncoder", "EncoderTrainer", "fit_logits", "encoder_path_for",
           "load_encoder", "load_encoder_for", "save_encoder", "random_keep_masks", "add_encoder_parser"]

FORMAT = "datagen-logit-encoder/1"


class EncoderError(DatagenError):
    """No encoder for a generator, or one made for another generator."""


@dataclass
class EncoderConfig:
    steps: int = 3000
    batch: int = 32
    pool_size: int = 256       # draws synthesised at once ...
    pool_steps: int = 50       # ... and trained on for this many steps (synthesis dominates the cost)
    lr: float = 1e-3
    width: int = 32            # channels of the first conv; doubled per stride-2 stage, capped at 8x
    hidden: int = 512
    logit_scale: float = 3.0   # per-image logit std drawn uniformly in [0, logit_scale]
    n_basis: int = 64          # seeded codes per draw (the manifest's basis_size and psi)
    psi: float = 0.7
    full_mask_p: float = 0.2   # share of draws that keep the whole crop
    seed: int = 0
    save_every: int = 100


class LogitEncoder(nn.Module):
    """(B, 4, R, R) = (image × mask in [-1, 1], mask) -> (B, w_dim) normalised W code."""

    def __init__(self, resolution: int, w_dim: int, width: int = 32, hidden: int = 512):
        super().__init__()
        layers, c_in, r = [], 4, resolution
        c = width
        while r > 4:
            layers += [nn.Conv2d(c_in, c, 3, 2, 1), nn.LeakyReLU(0.2)]
            c_in, c, r = c, min(2 * c, 8 * width), r // 2
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4))
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * 16, hidden), nn.LeakyReLU(0.2),
                                  nn.Linear(hidden, w_dim))
        self.resolution, self.w_dim = resolution, w_dim
        self.register_buffer("w_mean", torch.zeros(w_dim))
        self.register_buffer("w_std", torch.ones(w_dim))
        self.register_buffer("metric", torch.eye(w_dim))  # (w_dim, w_dim), see visible_metric

    def forward(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(torch.cat([image * mask, mask], 1)))

    @torch.no_grad()
    def predict_w(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Masked aligned crops (B, 3, R, R) in [-1, 1] and keep masks (B, 1, R, R) -> W codes (B, w_dim)."""
        return self(image, mask) * self.w_std + self.w_mean

    @torch.no_grad()
    def predict_x(self, G, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """-> flat S vectors (B, D) of generator G: its affines applied to the predicted W code."""
        return torch.cat(G.synthesis.w_to_styles(self.predict_w(image, mask)), 1)


def fit_logits(basis: SeededBasis, x: torch.Tensor, steps: int = 200, lr: float = 0.3) -> torch.Tensor:
    """The (K, C, N) logits of ``basis`` whose mixture is closest to x (K, D) (per-dimension
    squared error divided by the basis' spread in that dimension): the nearest point of each
    segment's convex hull. Deterministic; no generator pass."""
    x = x.detach().to(basis.B.device, torch.float32)
    w = 1.0 / basis.B.std(0).clamp_min(1e-6).square() if basis.n_basis > 1 else torch.ones_like(x[0])
    L = basis.init_logits(x.shape[0]).requires_grad_(True)
    opt = torch.optim.Adam([L], lr=lr)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = ((basis.mix(L) - x).square() * w).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        L.sub_(L.max(dim=-1, keepdim=True).values)
    return L.detach()


def random_keep_masks(n: int, R: int, generator: torch.Generator, full_p: float = 0.2) -> torch.Tensor:
    """(n, 1, R, R) keep masks like an aligned crop's skin: an ellipse around the face centre
    with up to three rectangular holes (eyes, mouth), or the whole crop with probability full_p."""
    u = torch.rand(n, 12, generator=generator)
    yy, xx = torch.meshgrid(torch.arange(R) + 0.5, torch.arange(R) + 0.5, indexing="ij")
    yy, xx = yy / R, xx / R
    out = torch.ones(n, 1, R, R)
    for i in range(n):
        if u[i, 0] < full_p:
            continue
        cx, cy = 0.45 + 0.1 * u[i, 1], 0.5 + 0.15 * u[i, 2]
        rx, ry = 0.15 + 0.2 * u[i, 3], 0.2 + 0.2 * u[i, 4]
        m = (((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2) <= 1
        for h, (dx, dy) in enumerate(((-0.12, -0.08), (0.12, -0.08), (0.0, 0.15))):  # eyes, mouth
            if u[i, 5 + h] < 0.5:
                s = 0.03 + 0.05 * u[i, 8 + h]
                m &= ~(((xx - cx - dx).abs() < s) & ((yy - cy - dy).abs() < s * 0.6))
        out[i, 0] = m.float()
    return out


@torch.no_grad()
def w_space_stats(G, psi: float = 0.7, n: int = 4096, seed: int = 12345) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and spread (w_dim,) of W codes of the truncated distribution: the encoder's units."""
    z = torch.randn([n, G.z_dim], generator=torch.Generator().manual_seed(seed))
    c = torch.zeros([n, G.c_dim]) if G.c_dim else None
    w = G.mapping(z, c, truncation_psi=psi)
    w = w[:, 0] if w.ndim == 3 else w
    return w.mean(0), w.std(0).clamp_min(1e-6)


@torch.no_grad()
def visible_metric(G, w_std: torch.Tensor, eps: float = 0.5, chunk: int = 16) -> torch.Tensor:
    """A (w_dim, w_dim) with ‖A·n‖² ≈ the image change of the normalised code step n (w = w_avg
    + w_std ⊙ n): S·Vᵀ of the generator's Jacobian at w_avg (finite differences, fixed noise),
    scaled so that ‖A‖²_F = w_dim. A code distance in plain W units would be dominated by
    directions the generator ignores (a prior fitted to few identities has many); this one
    weighs every direction by what it changes in the image, i.e. the linearised image loss."""
    w0 = G.mapping.w_avg.detach().float().clone() if hasattr(G.mapping, "w_avg") else torch.zeros(G.w_dim)
    noise = G.synthesis.make_noise(1, generator=torch.Generator().manual_seed(0))
    W = w0[None] + eps * torch.diag(w_std)

    def img(w):
        return G.synthesis(styles=G.synthesis.w_to_styles(w), noise=noise).reshape(w.shape[0], -1)

    base = img(w0[None])
    J = torch.cat([(img(W[i:i + chunk]) - base) / eps for i in range(0, G.w_dim, chunk)]).T  # (pixels, w_dim)
    _, S, Vh = torch.linalg.svd(J.double(), full_matrices=False)
    A = S[:, None] * Vh
    return (A / (A.square().sum() / G.w_dim).sqrt()).float()


class EncoderTrainer:
    """Trains a :class:`LogitEncoder` for generator G on its own synthesised draws."""

    def __init__(self, G, cfg: EncoderConfig | None = None, fingerprint: str = ""):
        self.G, self.cfg = G, cfg or EncoderConfig()
        self.fingerprint = fingerprint
        with torch.random.fork_rng():  # seeded initial weights without touching the caller's RNG
            torch.manual_seed(self.cfg.seed)
            self.net = LogitEncoder(G.img_resolution, G.w_dim, self.cfg.width, self.cfg.hidden)
        mean, std = w_space_stats(G, self.cfg.psi)
        self.net.w_mean.copy_(mean)
        self.net.w_std.copy_(std)
        self.net.metric.copy_(visible_metric(G, std))
        self._pool = (-1, None)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=self.cfg.lr)
        self.step = 0
        self.history: list[dict] = []
        self.wall_s = 0.0

    def pool(self, index: int):
        """Pool ``index`` of ``pool_size`` draws (images, masks, normalised W codes), from (seed, index) only."""
        if self._pool[0] != index:
            self._pool = (index, self.draw(index, self.cfg.pool_size))
        return self._pool[1]

    def batch(self, step: int):
        """The training batch of ``step``: ``batch`` draws of pool step // pool_steps."""
        c = self.cfg
        img, m, wn = self.pool(step // c.pool_steps)
        g = torch.Generator().manual_seed(c.seed * 1_000_003 + 7 * step + 1)
        idx = torch.randint(0, img.shape[0], (c.batch,), generator=g)
        return img[idx], m[idx], wn[idx]

    def draw(self, index: int, n: int):
        """n fresh draws (images, masks, normalised W codes); depends on (seed, index) only."""
        c = self.cfg
        g = torch.Generator().manual_seed(c.seed * 1_000_003 + 7 * index)
        bseed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=g))
        zb = torch.randn([c.n_basis, self.G.z_dim], generator=g)
        cb = torch.zeros([c.n_basis, self.G.c_dim]) if self.G.c_dim else None
        scale = torch.rand(n, 1, generator=g) * c.logit_scale
        alpha = torch.softmax(torch.randn(n, c.n_basis, generator=g) * scale, -1)
        noise = self.G.synthesis.make_noise(n, generator=g)
        masks = random_keep_masks(n, self.G.img_resolution, g, c.full_mask_p)
        with torch.no_grad():
            wb = self.G.mapping(zb, cb, truncation_psi=c.psi)
            wb = wb[:, 0] if wb.ndim == 3 else wb
            w = alpha @ wb  # the affines are affine: this mixture in W is the same mixture in S
            img = torch.cat([self.G.synthesis(styles=self.G.synthesis.w_to_styles(w[i:i + 16]),
                                              noise={k: v[i:i + 16] for k, v in noise.items()})
                             for i in range(0, n, 16)]).clamp(-1, 1)
        return img, masks, (w - self.net.w_mean) / self.net.w_std

    def train(self, steps: int, time_budget_s: float | None = None, state_path=None, export_path=None,
              progress: bool = False, log=None) -> None:
        c, t0 = self.cfg, time.perf_counter()
        t_last = t0
        target = self.step + steps
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=steps, desc="encoder", unit="step")
        self.net.train()
        while self.step < target:
            img, m, wn = self.batch(self.step)
            self.opt.zero_grad(set_to_none=True)
            loss = ((self.net(img, m) - wn) @ self.net.metric.T).square().mean()
            loss.backward()
            self.opt.step()
            self.step += 1
            now = time.perf_counter()
            self.wall_s, t_last = self.wall_s + now - t_last, now
            elapsed = self.wall_s
            self.history.append({"step": self.step, "loss": float(loss.detach()), "wall_s": round(elapsed, 2)})
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{float(loss):.4f}")
            done = self.step >= target or (time_budget_s is not None and time.perf_counter() - t0 >= time_budget_s)
            if state_path and (self.step % c.save_every == 0 or done):
                self.save_state(state_path)
                if export_path:
                    save_encoder(self, export_path)
            if log and self.step % max(1, c.save_every) == 0:
                log(f"step {self.step}: loss {float(loss):.4f} ({elapsed:.0f} s)")
            if done:
                break
        if bar is not None:
            bar.close()
        self.net.eval()

    def save_state(self, path) -> None:
        _atomic_torch_save({"format": FORMAT + "-state", "config": asdict(self.cfg), "net": self.net.state_dict(),
                      "opt": self.opt.state_dict(), "step": self.step, "history": self.history,
                      "wall_s": self.wall_s, "fingerprint": self.fingerprint}, path)

    def load_state(self, path) -> None:
        st = torch.load(path, map_location="cpu", weights_only=True)
        if st.get("format") != FORMAT + "-state":
            raise EncoderError(f"{path}: not an encoder training state")
        if self.fingerprint and st.get("fingerprint") and st["fingerprint"] != self.fingerprint:
            raise EncoderError(f"{path}: state of another generator (fingerprint {st['fingerprint'][:12]})")
        if st["config"] != asdict(self.cfg):
            raise EncoderError(f"{path}: state trained with another configuration: {st['config']}")
        self.net.load_state_dict(st["net"])
        self.opt.load_state_dict(st["opt"])
        self.step, self.history, self.wall_s = int(st["step"]), list(st["history"]), float(st["wall_s"])


def save_encoder(trainer: EncoderTrainer, path) -> None:
    """The encoder's weights (safetensors) with its generator fingerprint and config as metadata."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    net = trainer.net
    meta = {"format": FORMAT, "fingerprint": trainer.fingerprint, "resolution": str(net.resolution),
            "w_dim": str(net.w_dim), "config": json.dumps(asdict(trainer.cfg), sort_keys=True),
            "step": str(trainer.step),
            "loss_last": repr(trainer.history[-1]["loss"]) if trainer.history else "nan"}
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(tmp), metadata=meta)
    os.replace(tmp, path)


def load_encoder(path, fingerprint: str | None = None) -> LogitEncoder:
    """Load an encoder; refuse one made for another generator (``fingerprint`` given)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise EncoderError(f"no encoder at {path}")
    with safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != FORMAT:
        raise EncoderError(f"{path}: not a datagen logit encoder")
    if fingerprint and meta.get("fingerprint") != fingerprint:
        raise EncoderError(f"{path}: made for generator {meta.get('fingerprint', '?')[:12]}, "
                           f"not {fingerprint[:12]}: train one with `datagen prior encoder train`")
    cfg = json.loads(meta["config"])
    net = LogitEncoder(int(meta["resolution"]), int(meta["w_dim"]), cfg["width"], cfg["hidden"])
    net.load_state_dict(load_file(str(path)))
    net.eval()
    net.info = {"path": str(path), "fingerprint": meta.get("fingerprint", ""), "step": int(meta.get("step", 0)),
                "loss_last": float(meta.get("loss_last", "nan"))}
    return net


def load_encoder_for(pr, fingerprint: str = "") -> LogitEncoder:
    """The encoder a [projection] section names (``encoder``, or the one cached for its
    generator); a missing or mismatched file is a ManifestError naming the field."""
    from ..assets import BUNDLED_PRIOR
    from ..errors import ManifestError
    from .checkpoints import generator_fingerprint

    gpath = pr.generator or BUNDLED_PRIOR
    fp = fingerprint or generator_fingerprint(gpath)
    path = Path(pr.encoder) if pr.encoder else encoder_path_for(gpath, fp)
    field = "projection.encoder" if pr.encoder else "projection.initialiser"
    value = pr.encoder if pr.encoder else pr.initialiser
    if not path.is_file():
        raise ManifestError(field, value, f"an encoder for generator {fp[:12]} (none at {path}: train it with "
                                          f"`datagen prior encoder train --generator {gpath}`), or "
                                          f"projection.initialiser = \"basis_mean\"")
    try:
        return load_encoder(path, fp)
    except Exception as exc:  # noqa: BLE001 - any loader failure is the file's fault
        raise ManifestError(field, value, f"an encoder that loads and matches the generator ({exc})") from None


def encoder_path_for(generator_path, fingerprint: str) -> Path:
    """Where the encoder of a generator lives: beside the user's weights, or in the cache
    directory for the bundled prior (the package directory need not be writable)."""
    from ..assets import BUNDLED_PRIOR

    gp = Path(generator_path) if generator_path else Path(BUNDLED_PRIOR)
    if gp.resolve() == Path(BUNDLED_PRIOR).resolve():
        cache = Path(os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache"))
        return cache / "datagen" / "encoders" / f"{fingerprint[:16]}.safetensors"
    return gp.with_name(f"{gp.name}.encoder-{fingerprint[:12]}.safetensors")


# ---------------------------------------------------------------------------------------------
# Command line: datagen prior encoder train
# ---------------------------------------------------------------------------------------------

def add_encoder_parser(prior_sub) -> None:
    e = prior_sub.add_parser("encoder", help="the projection's amortised initialiser")
    esub = e.add_subparsers(dest="encoder_command", required=True)
    t = esub.add_parser("train", help="train a logit encoder on the generator's own draws (no data, resumable)")
    t.add_argument("--generator", default=None, help="generator weights (default: the bundled prior)")
    t.add_argument("--out", default=None, help="encoder to write (default: cached by the generator's fingerprint)")
    t.add_argument("--steps", type=int, default=EncoderConfig.steps, help="steps to run in this call")
    t.add_argument("--minutes", type=float, default=30.0, help="training-time cap of this call (default 30)")
    t.add_argument("--batch", type=int, default=EncoderConfig.batch)
    t.add_argument("--pool-size", type=int, default=EncoderConfig.pool_size)
    t.add_argument("--save-every", type=int, default=EncoderConfig.save_every)
    t.add_argument("--resume", action="store_true", help="continue from OUT.state.pt")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=None)
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_cmd_train)


def _cmd_train(args) -> int:
    from ..assets import BUNDLED_PRIOR
    from .checkpoints import generator_fingerprint, open_generator

    if args.threads:
        torch.set_num_threads(args.threads)
    gpath = Path(args.generator) if args.generator else Path(BUNDLED_PRIOR)
    if not gpath.is_file():
        raise EncoderError(f"--generator {gpath}: no such file")
    if args.minutes is not None and not (0 < args.minutes <= 24 * 60):
        raise EncoderError(f"--minutes {args.minutes}: must be in (0, 1440]")
    G = open_generator(gpath)
    G.eval()
    fp = generator_fingerprint(G)
    out = Path(args.out) if args.out else encoder_path_for(gpath, fp)
    sp = Path(str(out) + ".state.pt")
    tr = EncoderTrainer(G, EncoderConfig(batch=args.batch, pool_size=args.pool_size, save_every=args.save_every,
                                      seed=args.seed), fp)
    if args.resume:
        if not sp.exists():
            raise EncoderError(f"--resume: no state file {sp}")
        tr.load_state(sp)
        print(f"resumed at step {tr.step}", flush=True)
    tr.train(args.steps, time_budget_s=args.minutes * 60 if args.minutes else None, state_path=sp,
             export_path=out, progress=not args.no_progress)
    print(json.dumps({"out": str(out), "state": str(sp), "fingerprint": fp, "step": tr.step,
                      "wall_s": round(tr.wall_s, 1), "loss_last": tr.history[-1]["loss"] if tr.history else None}))
    return 0
