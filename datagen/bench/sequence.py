"""`datagen bench sequence`: temporal consistency (joint vs independent) and seed diversity.

Where the truth is known: sequences of identities the bundled prior never saw (a job seed other
than its training data's) are rendered with EVERY ICT part on, as in
``manifests/prior_training.toml`` (the full render is the truth), along an expression trajectory
with camera, head and light fixed (the paper's Fig. 14 setting: a static view, so pixels line
up over time). The completion stage sees only the kept skin (``skin_mask``; the render is
zeroed elsewhere, so no hole pixel can leak into its energies); the rest is the hole it paints.
Every projection row runs the pipeline's own `CompletionStage` (crop, targets, options, basis,
noise and composite as a job runs them) built from a manifest that differs only in the
setting measured:

* joint: all K frames in one solve (``sequence.joint = true``: windows of 2, λ_mean and λ_temp,
  the C = 1 anchor, λ_inpt and shared noise);
* independent: each frame solved alone (``sequence.joint = false``);
* OpenCV Telea per frame (classical baseline).

Figures, in the image (display-referred values in [0, 1]; the hole = pixels the generator's crop
covers that the composite does not keep): hole PSNR / SSIM against the truth (per frame,
averaged), kept-region MAE, and two temporal measures over consecutive frames: *flicker* =
mean |ΔP − ΔT| (change the method adds beyond the truth's own change, ΔX = X_k − X_{k−1}) and
*change* = mean |ΔP|. Diversity: the first frame with ``projection.variants = S`` (S basis
seeds); mean pairwise |P_a − P_b| over the hole (and each seed's hole PSNR). Optional rows: the
joint solve with λ_mean and λ_temp scaled (``--lambda-scales 10,100``), and the paper's N and C
ablations (Figs. 16–17; ``--basis-sizes 4,16 --segments 1,8``). It prints tables and writes
JSON; it asserts nothing.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .project import metrics, telea

PRIOR_TRAINING = Path(__file__).resolve().parents[2] / "manifests" / "prior_training.toml"


def add_parser(sub) -> None:
    p = sub.add_parser("sequence", help="temporal consistency joint vs independent, and seed diversity")
    p.add_argument("--manifest", default=str(PRIOR_TRAINING), help="render settings (all parts on)")
    p.add_argument("--generator", default=None, help="generator (default: the bundled prior)")
    p.add_argument("--seed", type=int, default=424242, help="job seed: identities the prior never saw")
    p.add_argument("--sequences", type=int, default=2)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--iterations", type=int, default=60)
    p.add_argument("--seeds", type=int, default=4, help="basis seeds for the diversity table")
    p.add_argument("--basis", type=int, default=64)
    p.add_argument("--lambda-scales", default="1", help="joint solves with λ_mean and λ_temp times these")
    p.add_argument("--basis-sizes", default="", help="N ablation of the joint solve, e.g. 4,16")
    p.add_argument("--segments", default="", help="segments-per-layer ablation of the joint solve, e.g. 1,8")
    p.add_argument("--json", default="bench_sequence.json")
    p.set_defaults(func=run)


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def render_sequences(m, n_seq: int, frames: int) -> list[list]:
    """Full-part renders (RenderedSample, no completion) of `n_seq` expression sequences."""
    from ..pipeline import Worker
    from ..sampling import plan_sample

    tmp = Path(tempfile.mkdtemp(prefix="datagen-bench-seq-"))
    try:
        w = Worker(m, tmp)
        w.ensure_dataset_files()  # the identity stages reference topology.usdc
        return [[w.render(plan_sample(m, s * frames + k), complete=False) for k in range(frames)]
                for s in range(n_seq)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _manifest(path: str, seed: int, n_seq: int, frames: int, generator: str | None, iterations: int):
    from ..manifest import load_manifest

    m = load_manifest(path)
    return dataclasses.replace(
        m, job=dataclasses.replace(m.job, seed=seed, samples=n_seq * frames, shard_size=frames),
        identity=dataclasses.replace(m.identity, count=n_seq, splits={}),
        sequence=dataclasses.replace(m.sequence, frames=frames, vary=["expression"], keyframes=3, joint=True),
        projection=dataclasses.replace(m.projection, enabled=True, keep="skin", generator=generator or "",
                                       iterations=iterations, identity_consistent=False, max_skin_fit=1.0, max_seam=1.0, variants=1))


def _complete(m, frames: list, **projection) -> tuple[list, float]:
    """Run the pipeline's completion stage on copies of `frames` (render zeroed outside the kept
    mask) with the projection settings changed as given; returns (samples, seconds)."""
    from ..records import RenderedSample
    from ..stages.completion import CompletionStage

    joint = projection.pop("joint", True)
    m = dataclasses.replace(m, projection=dataclasses.replace(m.projection, **projection),
                            sequence=dataclasses.replace(m.sequence, joint=joint))
    stage = CompletionStage(m)
    samples = []
    for f in frames:
        keep = f.passes["skin_mask"] > 0.5
        passes = {"beauty": f.passes["beauty"] * keep[..., None], "skin_mask": f.passes["skin_mask"]}
        samples.append(RenderedSample(spec=f.spec, passes=passes, points_world=f.points_world,
                                      landmarks_2d=f.landmarks_2d, landmarks_3d=f.landmarks_3d,
                                      landmarks_visible=f.landmarks_visible, env_image=f.env_image, timings={}))
    t = time.perf_counter()
    for group in stage.groups([s.spec for s in samples]):
        idx = {s.index for s in group}
        stage.process([s for s in samples if s.spec.index in idx])
    return samples, time.perf_counter() - t


def _display(linear, exposure):
    import torch

    from ..display import to_display

    return torch.from_numpy(to_display(linear, exposure)).permute(2, 0, 1)[None].float()


def run(args) -> int:
    import torch

    from ..neural.checkpoints import generator_fingerprint, open_generator
    from ..neural.prior import BUNDLED_PRIOR

    torch.set_num_threads(1)  # as the pipeline runs it
    gpath = Path(args.generator) if args.generator else BUNDLED_PRIOR
    G = open_generator(gpath)
    R = G.img_resolution
    m = _manifest(args.manifest, args.seed, args.sequences, args.frames, args.generator, args.iterations)
    t0 = time.perf_counter()
    seqs = render_sequences(m, args.sequences, args.frames)
    t_render = time.perf_counter() - t0
    print(f"# bench sequence: {gpath.name} ({R}², fingerprint {generator_fingerprint(G)[:12]}), "
          f"{args.sequences} sequences x {args.frames} frames (expression trajectory, static view), "
          f"job seed {args.seed}; {args.iterations} iterations, N={args.basis}, the pipeline's CompletionStage, "
          f"1 torch thread; renders took {t_render:.1f} s")

    lam = (m.projection.lambda_mean, m.projection.lambda_temp)
    lam_scales = [float(x) for x in args.lambda_scales.split(",") if x]
    configs = [("joint", {"joint": True}), ("independent", {"joint": False}), ("telea", None)]
    configs += [(f"joint λ_mean,temp x{x:g}", {"joint": True, "lambda_mean": lam[0] * x, "lambda_temp": lam[1] * x})
                for x in lam_scales if x != 1.0]
    configs += [(f"joint N={n}", {"joint": True, "basis_size": n}) for n in _ints(args.basis_sizes) if n != args.basis]
    configs += [(f"joint {c}/layer", {"joint": True, "segments_per_layer": c}) for c in _ints(args.segments) if c != 64]
    rows = {c[0]: [] for c in configs}
    temporal = {c[0]: {"flicker": [], "change": []} for c in configs}
    times = {c[0]: 0.0 for c in configs}
    diversity, truth_change = [], []
    _complete(m, seqs[0][:1], iterations=2, basis_size=args.basis)  # warm-up: first-call costs out of the timings
    for si, frames in enumerate(seqs):
        joint_valid = None  # the joint row (configs[0], always first) sets the crop Telea is scored on
        for name, over in configs:
            if over is None:  # Telea on the display image, kept pixels only, per frame
                from ..display import meter_exposure

                exp = meter_exposure(frames[0].passes["beauty"], frames[0].passes["skin_mask"])
                keep = [f.passes["skin_mask"] > 0.5 for f in frames]
                valid = joint_valid  # the same hole as the projection rows (the generator's crop)
                t = time.perf_counter()
                P = [torch.from_numpy(telea(_display(f.passes["beauty"], exp)[0].permute(1, 2, 0).numpy(), k, v)[0])
                     .permute(2, 0, 1)[None] for f, k, v in zip(frames, keep, valid)]
                times[name] += time.perf_counter() - t
                T = [_display(f.passes["beauty"], exp) for f in frames]
            else:
                done, dt = _complete(m, frames, **{"basis_size": args.basis, **over})
                times[name] += dt
                P = [_display(s.passes["projection"], s.neural["exposure"]) for s in done]
                T = [_display(f.passes["beauty"], s.neural["exposure"]) for f, s in zip(frames, done)]
                valid = [s.passes["neural_valid"] > 0.5 for s in done]
                keep = [f.passes["skin_mask"] > 0.5 for f in frames]
            for k in range(len(frames)):
                kp = torch.from_numpy(keep[k] & valid[k])[None, None]
                hole = torch.from_numpy(~keep[k] & valid[k])[None, None]
                rows[name].append(metrics(P[k], T[k], kp, hole))
            both = [torch.from_numpy(~keep[k] & valid[k] & ~keep[k - 1] & valid[k - 1]) for k in range(1, len(frames))]
            dP = [(P[k] - P[k - 1]).abs().mean(1)[0] for k in range(1, len(frames))]
            dT = [(T[k] - T[k - 1]) for k in range(1, len(frames))]
            dPT = [((P[k] - P[k - 1]) - dT[k - 1]).abs().mean(1)[0] for k in range(1, len(frames))]
            temporal[name]["flicker"].append(float(torch.cat([d[b] for d, b in zip(dPT, both)]).mean()))
            temporal[name]["change"].append(float(torch.cat([d[b] for d, b in zip(dP, both)]).mean()))
            if name == "joint":
                joint_valid = valid
                truth_change.append(float(torch.cat([d.abs().mean(1)[0][b] for d, b in zip(dT, both)]).mean()))

        # Diversity: frame 0 with S inpainting variants (S basis seeds), as projection.variants runs it.
        done, _ = _complete(m, frames[:1], basis_size=args.basis, variants=args.seeds)
        s0 = done[0]
        valid = s0.passes["neural_valid"] > 0.5
        keep = frames[0].passes["skin_mask"] > 0.5
        hole = torch.from_numpy(~keep & valid)[None, None]
        T0 = _display(frames[0].passes["beauty"], s0.neural["exposure"])
        outs = []
        for v in range(args.seeds):
            P = _display(s0.passes["projection" if v == 0 else f"projection_v{v}"], s0.neural["exposure"])
            outs.append((P, metrics(P, T0, torch.from_numpy(keep & valid)[None, None], hole)))
        pair = [float((a[0] - b[0]).abs().mean(1, keepdim=True)[hole].mean())
                for a, b in itertools.combinations(outs, 2)]
        diversity.append({"pairwise_hole_mad": float(np.mean(pair)),
                          "hole_psnr_per_seed": [o[1]["hole_psnr"] for o in outs],
                          "kept_mae_per_seed": [o[1]["kept_mae"] for o in outs]})
        print(f"  sequence {si}: done", flush=True)

    n_frames = args.sequences * args.frames
    result = {"generator": str(gpath), "fingerprint": generator_fingerprint(G), "resolution": R,
              "machine": f"{platform.machine()} {os.cpu_count()} cores", "sequences": args.sequences,
              "frames": args.frames, "iterations": args.iterations, "job_seed": args.seed,
              "hole_fraction": float(np.mean([np.mean([f.passes["skin_mask"] <= 0.5 for f in s]) for s in seqs])),
              "methods": {}, "diversity": diversity, "truth_change": float(np.mean(truth_change))}
    print(f"\n{'':>24}  {'kept MAE':>8}  {'hole PSNR':>9}  {'hole SSIM':>9}  {'flicker':>8}  {'change':>8}  {'s/frame':>8}")
    for name in rows:
        agg = {k: float(np.nanmean([r[k] for r in rows[name]])) for k in rows[name][0]}
        agg.update({k: float(np.mean(v)) for k, v in temporal[name].items()})
        agg["per_frame_s"] = times[name] / n_frames
        result["methods"][name] = agg
        print(f"{name:>24}  {agg['kept_mae']:8.4f}  {agg['hole_psnr']:9.2f}  {agg['hole_ssim']:9.4f}  "
              f"{agg['flicker']:8.4f}  {agg['change']:8.4f}  {agg['per_frame_s']:8.3f}")
    print(f"{'truth':>24}  {'':8}  {'':9}  {'':9}  {0.0:8.4f}  {np.mean(truth_change):8.4f}")
    print(f"\ndiversity over {args.seeds} basis seeds (frame 0): pairwise hole MAD "
          f"{np.mean([d['pairwise_hole_mad'] for d in diversity]):.4f}; hole PSNR per seed "
          f"{np.mean([np.mean(d['hole_psnr_per_seed']) for d in diversity]):.2f} dB "
          f"(min {min(min(d['hole_psnr_per_seed']) for d in diversity):.2f}, "
          f"max {max(max(d['hole_psnr_per_seed']) for d in diversity):.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0
