"""Multi-frame projection into S-space with a seeded convex basis (paper §3.2–3.3).

What one *iteration* counts: **one Adam step on one window**, i.e. one forward and backward pass
of the generator for ``window`` (default 2) consecutive frames. The K frames are split into
consecutive, non-overlapping windows [0, 1], [2, 3], ...; windows are solved one after another,
each for ``iterations`` steps (fewer with early stopping), with a fresh Adam state. So a
K-frame sequence costs about ``ceil(K / window) * iterations`` generator passes of ``window``
images, i.e. ``iterations`` frame-passes per frame; the paper's 200 iterations at batch 2 are
``iterations=200, window=2``.

Anchor solve (§3.2.3): when ``anchor`` is on, λ_inpt > 0 and there is neither camera motion nor
a background target, the same windowed solve is first run with C = 1 (one segment over the
whole S vector; N weights per frame) for ``anchor_iterations`` steps per window (default
``max(1, iterations // 4)``), with E_rend + λ_mean + λ_temp. x̄ = the mean of its K solutions,
P̄ = G(x̄) with the sequence's noise. The full solve is then initialised from the anchor
solutions (lifted to C segments: identical x) and uses x̄ in λ_mean and P̄ in λ_inpt. Without
the anchor (λ_inpt = 0, camera motion, background targets, or ``anchor=False``;
``ProjectionResult.anchor_reason`` says which) x̄ in λ_mean is the running mean of all K
current x_k, and λ_inpt is off.

Background targets (§3.2.2): ``soft_targets`` (K, 1, H, W) in [0, 1] marks pixels outside the
kept mask (e.g. patches of the environment that lit the skin) that the projection should match,
with weight λ_bg, but the composite does not keep; they stay part of the inpainting area M̃.
With per-frame targets the frames' backgrounds may legitimately differ, so, as the paper says,
λ_inpt is then off and the anchor solve is not run (``anchor_reason`` "skipped: frames carry
background targets"). Soft targets that are empty after masking (kept or invalid pixels only)
count as none.

Ψ: ``seg_net`` is a callable image -> (B, classes, h, w) or the path of a TorchScript face
parser (loaded by ``datagen.neural.parsing.load_face_parser``); Ψ(I_k) is computed once per window.

Warm start: the first window starts from ``init_logits`` (or the anchor solutions, or zeros =
the basis centroid); every later window starts from the final weights of the previous window's
last frame (per-frame anchor solutions are not used for later windows, so consecutive frames
start from the same point).

Noise: one noise-map set per sequence, drawn from ``noise_seed`` and shared by all frames;
under ``camera_motion`` noise is off (``noise_mode='none'``).

Skip: when the keep mask leaves less than ``min_inpaint_fraction`` of the valid crop to inpaint
in every frame, nothing is optimised: the result carries the targets unchanged and
``skipped=True``.

Initialiser (issue 20): ``initialiser='encoder'`` with ``encoder`` (a
``datagen.neural.encoder.LogitEncoder`` of this generator) predicts a W code from the masked
targets, maps it through the affines to x and fits the basis' logits to it
(``encoder.fit_logits``, scaled by ``encoder_soften``); the anchor solve starts from the same
prediction (C = 1 fit). ``init_logits`` given wins. ``bf16``: autocast of the generator's passes.

Step-size schedule (issue 20): ``lr_schedule`` "cosine" or "step" stretches the step size over
each solve's own budget (:func:`lr_at`; the anchor solve's too), with Adam's ``adam_beta1``,
``adam_beta2`` and ``adam_eps``; "constant" with the defaults is today's solve, unchanged.
The perceptual distance's target features Φ(M·I) are computed once per window.

Early stopping (option): with ``early_stop_tol`` set, a window stops when the best energy
improved by less than ``early_stop_tol`` (relative) over the last ``early_stop_patience`` steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..manifest import ProjectionSection
from .basis import SeededBasis
from .energies import Lambdas, consistency_energy, make_distance, rendering_energy

__all__ = ["ProjectionOptions", "ProjectionResult", "project", "complete_sequence", "background_soft_targets"]

_SECTION = ProjectionSection()  # the manifest's defaults: written once, there


@dataclass(frozen=True)
class ProjectionOptions:
    """How a projection solves: one record instead of a keyword per setting.

    `from_section` builds it from a manifest's [projection] section (the pipeline's path);
    fields the manifest does not expose keep the defaults written here. Per-call data (targets,
    masks, validity, soft targets, seeds, whether frames are ordered or the camera moves) are
    `project`'s own arguments. See the module docstring for what each setting does."""

    iterations: int = _SECTION.iterations  # Adam steps per window
    lr: float = _SECTION.lr
    lambdas: Lambdas = field(default_factory=Lambdas)  # a Lambdas or a dict of its fields
    energy: str = "auto"  # 'auto' | 'vgg' | 'fallback' (energies.make_distance)
    vgg: object = None  # VGG16 weights path or VGG16Features for energy 'vgg'
    window: int = 2  # frames per generator pass
    anchor: bool = True  # run the C = 1 anchor solve when the energies allow it
    anchor_iterations: int | None = None  # default max(1, iterations // 4)
    warm_start: bool = True  # a window starts from the previous window's last frame
    early_stop_tol: float | None = None
    early_stop_patience: int = 20
    min_inpaint_fraction: float = 1e-3  # below this in every frame: skip (nothing to inpaint)
    fused_modconv: bool = False
    # Where the full solve starts (issue 20): "basis_mean" = zero logits (the centroid, or the
    # anchor's solutions), "encoder" = the prediction of ``encoder`` (a LogitEncoder for this
    # generator, datagen.neural.encoder) fitted to this basis.
    initialiser: str = _SECTION.initialiser
    encoder: object = None
    bf16: bool = _SECTION.bf16  # bf16 autocast of the generator's forward/backward (CPU or GPU)
    # The encoder's fitted logits are scaled by this: the nearest hull point has peaked softmax
    # weights, whose small gradients slowed Adam (bench project --levers, 2 held-out renders:
    # E(20) = 2.52x E_base(200) unscaled, 2.05x at 0.25, 2.07x from the basis mean)
    encoder_soften: float = 0.25
    reuse_target_features: bool = True  # Φ(M·I) once per window (same values; False: per step, as before)
    # Step-size schedule over each solve's own step budget (see lr_at): "constant" (today's),
    # "cosine" (linear warm-up over lr_warmup steps, then cosine from lr to lr * lr_final at the
    # last step), "step" (lr, then lr * lr_final for the last third). Adam's betas.
    lr_schedule: str = _SECTION.lr_schedule
    lr_warmup: int = _SECTION.lr_warmup
    lr_final: float = _SECTION.lr_final
    adam_beta1: float = _SECTION.adam_beta1
    adam_beta2: float = _SECTION.adam_beta2
    adam_eps: float = _SECTION.adam_eps

    def __post_init__(self):
        object.__setattr__(self, "lambdas", Lambdas.from_any(self.lambdas))

    @classmethod
    def from_section(cls, pr, **overrides) -> "ProjectionOptions":
        base = dict(iterations=pr.iterations, lr=pr.lr, lambdas=Lambdas.from_section(pr),
                    energy="vgg" if pr.vgg16 else "fallback", vgg=pr.vgg16 or None,
                    initialiser=pr.initialiser, bf16=pr.bf16,
                    early_stop_tol=pr.early_stop_tol or None, early_stop_patience=pr.early_stop_patience,
                    lr_schedule=pr.lr_schedule, lr_warmup=pr.lr_warmup, lr_final=pr.lr_final,
                    adam_beta1=pr.adam_beta1, adam_beta2=pr.adam_beta2, adam_eps=pr.adam_eps)
        return cls(**{**base, **overrides})


@dataclass
class ProjectionResult:
    images: torch.Tensor                 # (K, 3, H, W) projections P_k (targets if skipped)
    styles: list | None                  # [(K, width)] per style slot; None if skipped
    logits: torch.Tensor | None          # (K, C, N); None if skipped
    losses: list = field(default_factory=list)   # per step: {phase, window, step, total, rend, ...}
    iterations_run: dict = field(default_factory=dict)  # {'anchor': [..], 'windows': [..], 'total': n}
    anchor_used: bool = False
    anchor_reason: str = ""
    skipped: bool = False
    skip_reason: str = ""
    timings: dict = field(default_factory=dict)
    x_bar: torch.Tensor | None = None    # (D,) the anchor mean (or the final running mean)
    anchor_image: torch.Tensor | None = None  # (1, 3, H, W) P̄
    energy: str = ""
    noise_mode: str = ""
    info: dict = field(default_factory=dict)


LR_SCHEDULES = ("constant", "cosine", "step")


def lr_at(o: ProjectionOptions, step: int, steps: int) -> float:
    """The step size of update ``step`` (0-based) of a solve of ``steps`` updates. The schedule
    is stretched over the solve's own budget, so the last update of a 20-step solve runs at
    lr * lr_final as the last of a 200-step one does: a k-step solve is not the first k steps
    of a longer one."""
    if o.lr_schedule == "constant" or steps <= 1:
        return o.lr
    if o.lr_schedule == "step":
        return o.lr * (o.lr_final if step >= steps - max(1, steps // 3) else 1.0)
    warm = min(int(o.lr_warmup), steps - 1)
    if step < warm:
        return o.lr * (step + 1) / (warm + 1)
    t = (step - warm) / max(steps - 1 - warm, 1)  # 0 at the first post-warm-up update, 1 at the last
    return o.lr * (o.lr_final + (1 - o.lr_final) * 0.5 * (1 + math.cos(math.pi * t)))


def _recenter_(p: torch.Tensor) -> None:
    """Shift logits so each segment's max is 0 (softmax-invariant) and bound the rest; keeps the
    parameters finite under any learning rate without changing the weights."""
    with torch.no_grad():
        torch.nan_to_num_(p, nan=0.0, posinf=1e4, neginf=-1e4)
        p.sub_(p.max(dim=-1, keepdim=True).values)
        p.clamp_(min=-1e4)


def project(G, targets: torch.Tensor, masks: torch.Tensor, basis: SeededBasis,
            options: ProjectionOptions | None = None, *, ordered: bool = False, camera_motion: bool = False,
            noise_seed: int = 0, seg_net=None, valid: torch.Tensor | None = None,
            init_logits: torch.Tensor | None = None, soft_targets: torch.Tensor | None = None,
            callback=None) -> ProjectionResult:
    """Project K display-referred targets into the generator's S-space.

    G: Generator; targets (K, 3, H, W) in [-1, 1], H = W = G.img_resolution; masks (K, 1, H, W)
    the kept (rendered, trusted) pixels M_k in [0, 1]; valid (K, 1, H, W) optional, 0 where the
    crop has no source pixels (those are neither targets nor inpainting area).
    basis: SeededBasis of this G. options: ProjectionOptions (iterations, lr, lambdas, energy,
    window, anchor, ...; default ProjectionOptions()). ordered: frames are a sequence (λ_temp);
    camera_motion: the view changes between frames (noise and the anchor off).
    seg_net: optional face-parsing network Ψ, a callable or a TorchScript path. soft_targets
    (K, 1, H, W): optional background render targets (λ_bg). See the module docstring for
    iterations, anchor, windows, warm start, noise, skipping, early stopping, Ψ and soft targets.
    """
    t_start = time.perf_counter()
    o = options if options is not None else ProjectionOptions()
    iterations, lr, window, anchor, anchor_iterations = o.iterations, o.lr, o.window, o.anchor, o.anchor_iterations
    energy, vgg, warm_start, fused_modconv = o.energy, o.vgg, o.warm_start, o.fused_modconv
    early_stop_tol, early_stop_patience, min_inpaint_fraction = o.early_stop_tol, o.early_stop_patience, o.min_inpaint_fraction
    lam = o.lambdas
    dev = basis.B.device
    targets = targets.to(dev, torch.float32)
    masks = masks.to(dev, torch.float32)
    if targets.ndim != 4 or targets.shape[1] != 3:
        raise ValueError(f"targets must be (K, 3, H, W), got {tuple(targets.shape)}")
    K, _, H, W = targets.shape
    R = G.img_resolution
    if (H, W) != (R, R):
        raise ValueError(f"targets are {H}x{W}, the generator renders {R}x{R}: align/crop first")
    if masks.shape != (K, 1, H, W):
        raise ValueError(f"masks must be (K, 1, H, W) = {(K, 1, H, W)}, got {tuple(masks.shape)}")
    valid = torch.ones_like(masks) if valid is None else valid.to(dev, torch.float32)
    if window < 1 or iterations < 0:
        raise ValueError("window must be >= 1 and iterations >= 0")
    keep = masks * valid
    inpaint = (1 - masks) * valid
    soft = None
    if soft_targets is not None:
        soft = soft_targets.to(dev, torch.float32)
        if soft.shape != (K, 1, H, W):
            raise ValueError(f"soft_targets must be (K, 1, H, W) = {(K, 1, H, W)}, got {tuple(soft.shape)}")
        if not bool(torch.isfinite(soft).all()) or float(soft.min()) < 0 or float(soft.max()) > 1:
            raise ValueError("soft_targets must be weights in [0, 1]")
        soft = soft * inpaint  # only where nothing is kept and the crop has pixels
        if not bool((soft > 0).any()):
            soft = None
    seg_info = None
    if isinstance(seg_net, (str, Path)):
        from .parsing import load_face_parser, parser_provenance

        seg_net = load_face_parser(seg_net, device=dev)
        seg_info = parser_provenance(seg_net)
    elif seg_net is not None:
        seg_info = {"callable": type(seg_net).__name__}

    frac = inpaint.mean(dim=(1, 2, 3))
    if bool((frac < min_inpaint_fraction).all()):
        return ProjectionResult(images=targets.clone(), styles=None, logits=None, skipped=True,
                                skip_reason=f"nothing to inpaint in the crop (max fraction {float(frac.max()):.2e} "
                                            f"< {min_inpaint_fraction:g})",
                                timings={"total_s": time.perf_counter() - t_start})

    dist = make_distance(energy, vgg)
    if camera_motion:
        noise, noise_mode = None, "none"
    else:
        gen = torch.Generator().manual_seed(int(noise_seed))
        noise = {k: v.to(dev) for k, v in G.synthesis.make_noise(1, generator=gen, device="cpu").items()}
        noise_mode = "const"

    autocast_dev = "cuda" if dev.type == "cuda" else "cpu"

    def render(b: SeededBasis, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = b.mix(logits)
        with torch.autocast(autocast_dev, dtype=torch.bfloat16, enabled=bool(o.bf16)):
            img = G.synthesis(styles=b.split(x), noise_mode=noise_mode, noise=noise, fused_modconv=fused_modconv)
        return img.float(), x

    windows = [list(range(i, min(i + window, K))) for i in range(0, K, window)]
    losses: list[dict] = []
    iters = {"anchor": [], "windows": []}
    timings: dict = {}

    def solve(b: SeededBasis, L: torch.Tensor, steps: int, phase: str, x_bar_fixed, P_bar, lam_p: Lambdas):
        """Optimise global logits L (K, Cb, N) window by window, in place."""
        for wi, idx in enumerate(windows):
            if wi > 0 and warm_start:
                L[idx] = L[windows[wi - 1][-1]].clone()
            p = L[idx].clone().requires_grad_(True)
            opt = torch.optim.Adam([p], lr=lr_at(o, 0, steps), betas=(o.adam_beta1, o.adam_beta2),
                                   eps=o.adam_eps)
            I, M, Mt = targets[idx], keep[idx], inpaint[idx]
            S = soft[idx] if soft is not None else None
            fa = None
            if o.reuse_target_features and hasattr(dist, "features") and lam_p.rend:
                with torch.no_grad():  # Φ(M·I) is fixed: once per window, not per step
                    fa = [f.detach() for f in dist.features(I, M)]
            seg_t = None
            if seg_net is not None and lam_p.seg:
                with torch.no_grad():  # Ψ(I) is fixed: once per window, not per step
                    seg_t = seg_net(I).detach()
            x_prev = b.mix(L[idx[0] - 1: idx[0]])[0].detach() if (ordered and idx[0] > 0) else None
            others = None
            if x_bar_fixed is None and lam_p.mean and K > len(idx):
                with torch.no_grad():
                    others = b.mix(L)
            best_hist: list[float] = []
            n = 0
            for step in range(steps):
                for g in opt.param_groups:
                    g["lr"] = lr_at(o, step, steps)
                opt.zero_grad(set_to_none=True)
                P, x = render(b, p)
                if x_bar_fixed is not None:
                    xb = x_bar_fixed
                elif others is not None:
                    allx = others.clone()
                    allx[idx] = x
                    xb = allx.mean(0)
                else:
                    xb = x.mean(0)
                parts = rendering_energy(dist, P, I, M, lam_p, seg_net=seg_net, seg_target=seg_t, soft=S,
                                         target_features=fa)
                parts.update(consistency_energy(x, lam_p, x_bar=xb, x_prev=x_prev, ordered=ordered, dist=dist,
                                                P=P, P_bar=P_bar, M_tilde=Mt))
                total = sum(parts.values())
                total.backward()
                opt.step()
                _recenter_(p)
                n += 1
                rec = {"phase": phase, "window": wi, "step": step, "total": float(total.detach())}
                rec.update({k: float(v.detach()) for k, v in parts.items()})
                losses.append(rec)
                if callback is not None:
                    callback(rec)
                best_hist.append(min(rec["total"], best_hist[-1]) if best_hist else rec["total"])
                if early_stop_tol is not None and len(best_hist) > early_stop_patience:
                    old = best_hist[-1 - early_stop_patience]
                    if (old - best_hist[-1]) <= early_stop_tol * max(abs(old), 1e-12):
                        break
            with torch.no_grad():
                L[idx] = p.detach()
            iters[phase].append(n)

    # --- anchor solve (C = 1) --------------------------------------------------------------
    anchor_reason = ""
    if not anchor:
        anchor_reason = "anchor disabled"
    elif camera_motion:
        anchor_reason = "skipped: camera motion (λ_inpt off)"
    elif not lam.inpt:
        anchor_reason = "skipped: λ_inpt = 0"
    elif soft is not None:
        anchor_reason = "skipped: frames carry background targets"
    use_anchor = not anchor_reason
    if o.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {o.lr_schedule!r}")
    if o.initialiser not in ("basis_mean", "encoder"):
        raise ValueError(f"initialiser must be 'basis_mean' or 'encoder', got {o.initialiser!r}")
    x_enc = None
    if init_logits is None and o.initialiser == "encoder":
        if o.encoder is None:
            raise ValueError("initialiser='encoder' needs options.encoder (datagen.neural.encoder.load_encoder)")
        from .encoder import fit_logits

        t0 = time.perf_counter()
        x_enc = o.encoder.to(dev).predict_x(G, targets, keep)
        init_logits = fit_logits(basis, x_enc) * o.encoder_soften
        timings["init_s"] = time.perf_counter() - t0
    if init_logits is not None:
        L = init_logits.to(dev, torch.float32).clone()
        if L.shape != (K, basis.C, basis.n_basis):
            raise ValueError(f"init_logits must be {(K, basis.C, basis.n_basis)}, got {tuple(L.shape)}")
    else:
        L = basis.init_logits(K)
    x_bar = P_bar = None
    if use_anchor:
        t0 = time.perf_counter()
        coarse = basis.coarse()
        if x_enc is not None:
            from .encoder import fit_logits

            Lc = fit_logits(coarse, x_enc) * o.encoder_soften
        else:
            Lc = coarse.init_logits(K)
        a_steps = max(1, iterations // 4) if anchor_iterations is None else int(anchor_iterations)
        lam_a = replace(lam, inpt=0.0)
        solve(coarse, Lc, a_steps, "anchor", None, None, lam_a)
        with torch.no_grad():
            x_bar = coarse.mix(Lc).mean(0)
            P_bar = G.synthesis(styles=basis.split(x_bar[None]), noise_mode=noise_mode, noise=noise,
                                fused_modconv=fused_modconv).detach()
        if init_logits is None:
            L = coarse.lift(Lc, basis)
        timings["anchor_s"] = time.perf_counter() - t0
        anchor_reason = f"used: C = 1, {a_steps} steps per window"
    # --- full solve ------------------------------------------------------------------------
    t0 = time.perf_counter()
    lam_f = lam if use_anchor else replace(lam, inpt=0.0)
    iters["windows"] = []
    solve(basis, L, iterations, "windows", x_bar, P_bar, lam_f)
    timings["solve_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    with torch.no_grad():
        imgs = []
        for idx in windows:
            imgs.append(render(basis, L[idx])[0])
        images = torch.cat(imgs, 0)
        styles = basis.styles_from_logits(L)
        if x_bar is None:
            x_bar = basis.mix(L).mean(0)
    timings["final_render_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    timings["per_frame_s"] = timings["total_s"] / K
    steps_total = sum(iters["anchor"]) + sum(iters["windows"])
    timings["per_step_s"] = (timings.get("anchor_s", 0) + timings["solve_s"]) / max(steps_total, 1)
    iters["total"] = steps_total
    return ProjectionResult(images=images, styles=styles, logits=L.detach(), losses=losses,
                            iterations_run=iters, anchor_used=use_anchor, anchor_reason=anchor_reason,
                            timings=timings, x_bar=x_bar.detach(), anchor_image=P_bar,
                            energy=getattr(dist, "kind", type(dist).__name__), noise_mode=noise_mode,
                            info={"K": K, "windows": windows, "lambdas": lam.as_dict(), "lr": lr,
                                  "iterations": iterations, "basis": basis.describe(),
                                  "initialiser": "init_logits" if (init_logits is not None and x_enc is None)
                                  else o.initialiser, "encoder": getattr(o.encoder, "info", None) if x_enc is not None
                                  else None, "bf16": bool(o.bf16),
                                  "noise_seed": None if camera_motion else int(noise_seed),
                                  "ordered": ordered, "camera_motion": camera_motion,
                                  "inpaint_fraction": [float(f) for f in frac],
                                  "soft_target_fraction": ([0.0] * K if soft is None else
                                                           [float(f) for f in soft.mean(dim=(1, 2, 3))]),
                                  "seg_net": seg_info})


# ---------------------------------------------------------------------------------------------
# One sample / sequence end to end: linear render -> display -> crop -> project -> back -> composite
# ---------------------------------------------------------------------------------------------

def background_soft_targets(background_crop: np.ndarray, valid_crop: np.ndarray, patch: float) -> np.ndarray:
    """(R, R) soft-target mask in crop space: the two top-corner squares of side
    round(patch·R), where the warped background mask is > 0.5 and the crop has pixels."""
    R = valid_crop.shape[0]
    s = round(patch * R)
    corners = np.zeros((R, R), bool)
    if s > 0:
        corners[:s, :s] = True
        corners[:s, R - s:] = True
    return corners & (np.asarray(background_crop) > 0.5) & np.asarray(valid_crop, bool)


def complete_sequence(G, basis: SeededBasis, beauty_linear: list, skin_masks: list, landmarks68: list,
                      options: ProjectionOptions | None = None, *, exposure: float | None = None,
                      thresholds=None, background_targets: bool = False, background_patch: float = 0.125,
                      background_masks: list | None = None, **project_args) -> dict:
    """Neural completion of K renders of one identity (K = 1 for a single sample).

    beauty_linear: K linear Rec.709 (H, W, 3) renders; skin_masks: K (H, W) kept masks (the
    manifest's kept parts, default skin); landmarks68: K (68, 2) exact 2D landmarks (pixel
    centres at +0.5). exposure: one exposure for the whole sequence (default: metered on the
    first frame's skin by ``datagen.display.meter_exposure``), so all frames see the same
    display transform; or one exposure per frame (frames that are separate samples). ``options`` and ``project_args`` (ordered, camera_motion, noise_seed,
    seg_net) go to :func:`project`.

    Background targets (§3.2.2, off by default): with ``background_targets``, small patches of
    the environment map the render shows behind the head become soft targets (``project``'s
    ``soft_targets``, weight λ_bg), so the inpainted background agrees with the light on the
    skin. ``background_masks``: K (H, W) bool, True where the render shows the environment (no
    part hit); an entry may be None (unknown: no targets in that frame). Used per frame: the two
    top-corner squares of the aligned crop, side round(background_patch · R) — in an FFHQ crop
    they are the farthest from the face and usually environment (the bottom corners are usually
    shoulders, the sides hair or ears) — intersected with the warped background mask (> 0.5),
    the crop-valid mask and the complement of the kept mask. A frame whose corners show no
    environment contributes none; when no frame has any, the projection runs exactly as without
    (λ_inpt and the anchor stay on).

    Returns {'projection': [K (H, W, 3) display], 'composite': [K (H, W, 3) display],
    'alpha': [K (H, W)], 'neural_valid': [K (H, W) bool], 'quality': [K dicts of
    datagen.composite.assess], 'exposure', 'quads': (K, 4, 2), 'background_fraction': [K floats,
    soft-target share of the crop, 0 when off], 'result': ProjectionResult}.
    Outside the crop (neural_valid False) the composite keeps the render (alpha 1).
    """
    from ..composite import MAX_SEAM_RATIO, assess, composite, seam_ratio
    from ..display import meter_exposure, to_display
    from .align import ffhq_crop_quad, warp_from_crop, warp_to_crop

    K = len(beauty_linear)
    R = G.img_resolution
    if background_targets:
        if background_masks is None or len(background_masks) != K:
            raise ValueError("background_targets=True needs background_masks: one (H, W) bool mask per frame "
                             "(True where the render shows the environment)")
        if not 0 < background_patch <= 0.5:
            raise ValueError(f"background_patch must be in (0, 0.5] (a fraction of the crop side), "
                             f"got {background_patch!r}")
    if exposure is None:
        exposure = meter_exposure(beauty_linear[0], skin_masks[0])
    exposures = [float(e) for e in exposure] if np.ndim(exposure) else [float(exposure)] * K
    if len(exposures) != K:
        raise ValueError(f"exposure: one value or one per frame ({K}), got {len(exposures)}")
    disp = [to_display(b, e) for b, e in zip(beauty_linear, exposures)]
    quads, crops, cmasks, cvalid, csoft = [], [], [], [], []
    for k in range(K):
        q = ffhq_crop_quad(landmarks68[k])
        c, v = warp_to_crop(disp[k], q, R)
        m, _ = warp_to_crop(np.asarray(skin_masks[k], np.float32), q, R)
        quads.append(q)
        crops.append(c)
        cmasks.append((m > 0.5) & v)
        cvalid.append(v)
        if background_targets and background_masks[k] is not None:
            bg, _ = warp_to_crop(np.asarray(background_masks[k], np.float32), q, R)
            csoft.append(background_soft_targets(bg, v, background_patch) & ~cmasks[-1])
        else:
            csoft.append(np.zeros((R, R), bool))
    t = torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2) * 2 - 1
    m = torch.from_numpy(np.stack(cmasks)).float()[:, None]
    v = torch.from_numpy(np.stack(cvalid)).float()[:, None]
    bg_frac = [float(s.mean()) for s in csoft]
    soft = torch.from_numpy(np.stack(csoft)).float()[:, None] if any(bg_frac) else None
    res = project(G, t, m, basis, options, valid=v, soft_targets=soft, **project_args)
    proj_c = ((res.images.clamp(-1, 1) + 1) * 0.5).permute(0, 2, 3, 1).cpu().numpy()
    out = {"projection": [], "composite": [], "alpha": [], "neural_valid": [], "quality": [],
           "exposure": exposures if np.ndim(exposure) else float(exposure), "quads": np.stack(quads),
           "background_fraction": bg_frac,
           "result": res}
    for k in range(K):
        H, W = disp[k].shape[:2]
        if res.skipped:
            P, nv = disp[k], np.zeros((H, W), bool)
        else:
            P, nv = warp_from_crop(proj_c[k], quads[k], (H, W))
            P = np.where(nv[..., None], P, disp[k])
        comp, alpha = composite(disp[k], P, skin_masks[k], valid=nv)
        out["projection"].append(P.astype(np.float32))
        out["composite"].append(comp)
        out["alpha"].append(alpha)
        out["neural_valid"].append(nv)
        q = assess(disp[k], P, skin_masks[k], alpha, thresholds)
        q["seam_ratio"] = seam_ratio(comp, nv, disp[k])
        if q["seam_ratio"] > MAX_SEAM_RATIO:
            q["ok"] = False
            q["reason"] = "; ".join(filter(None, [q["reason"], f"seam ratio {q['seam_ratio']:.2f} > {MAX_SEAM_RATIO}"]))
        out["quality"].append(q)
    return out


def _benchmark(argv=None) -> None:
    """Per-frame projection time vs iterations vs error on a generator (known-answer targets).

    python -m datagen.neural.project [--weights W] [--iters 0,25,50,100,200] [--frames 2]
    """
    import argparse
    import json

    from .checkpoints import open_generator

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="tests/data/sg2_tiny_weights.safetensors")
    ap.add_argument("--iters", default="0,25,50,100,200")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--basis", type=int, default=64)
    ap.add_argument("--spl", type=int, default=64)
    ap.add_argument("--energy", default="fallback")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--anchor", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    G = open_generator(a.weights)
    b = SeededBasis(G, a.basis, seed=1, psi=0.7, segments_per_layer=a.spl)
    K, R = a.frames, G.img_resolution
    true = 2.0 * torch.randn(K, b.C, b.n_basis, generator=torch.Generator().manual_seed(3))
    noise = G.synthesis.make_noise(1, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        T = G.synthesis(styles=b.styles_from_logits(true), noise_mode="const", noise=noise)
    M = torch.ones(K, 1, R, R)
    M[:, :, 3 * R // 8: 5 * R // 8, 3 * R // 8: 5 * R // 8] = 0
    hole = (1 - M).bool().expand_as(T)
    project(G, T, M, b, ProjectionOptions(iterations=2, energy=a.energy, anchor=False))  # warm-up
    print(f"# {a.weights} {R}x{R}, N={b.n_basis}, C={b.C}, K={K}, window 2, energy {a.energy}, "
          f"threads {a.threads}, anchor {a.anchor}")
    print("iterations  per_frame_s  per_step_s  L1_all  L1_hole  range")
    for it in [int(x) for x in a.iters.split(",")]:
        r = project(G, T, M, b, ProjectionOptions(iterations=it, energy=a.energy, anchor=a.anchor), noise_seed=0)
        e = float((r.images - T).abs().mean())
        eh = float((r.images - T).abs()[hole].mean())
        print(f"{it:10d}  {r.timings['per_frame_s']:11.3f}  {r.timings['per_step_s']:10.4f}  {e:6.4f}  {eh:7.4f}"
              f"  {float(T.abs().max()):.1f}")
    print(json.dumps({"basis": b.describe()}))


if __name__ == "__main__":
    _benchmark()
