"""`datagen bench sequence`: temporal consistency (joint vs independent) and seed diversity.

Where the truth is known: sequences of identities the bundled prior never saw (a job seed other
than its training data's) are rendered with EVERY ICT part on, as in
``manifests/prior_training.toml`` (the full render is the truth), along an expression trajectory
with camera, head and light fixed (the paper's Fig. 14 setting: a static view, so the FFHQ crop
of frame 0 is used for every frame and the pixels line up over time). The projection sees only
the kept skin (``skin_mask``); the rest is the hole it inpaints. Three ways to fill it:

* joint: all K frames in one solve (windows of 2, λ_mean and λ_temp, the C = 1 anchor, λ_inpt
  and shared noise), as ``sequence.joint = true`` runs it;
* independent: each frame solved alone with the same basis and noise (``sequence.joint = false``);
* OpenCV Telea per frame (classical baseline).

Figures, in the generator's crop, display-referred values in [0, 1], hole pixels inside the crop:
hole PSNR / SSIM against the truth (per frame, averaged), kept-region MAE, and two temporal
measures over consecutive frames: *flicker* = mean |ΔP − ΔT| (change the method adds beyond the
truth's own change, ΔX = X_k − X_{k−1}) and *change* = mean |ΔP|. Diversity: the same first frame
projected with S basis seeds; mean pairwise |P_a − P_b| over the hole (and each seed's hole PSNR).
Optional rows: the joint solve with λ_mean and λ_temp scaled (``--lambda-scales 10,100``), and
the paper's N and C ablations (Figs. 16–17) measured on the same sequences, so each setting's
inpainted-region consistency (flicker) stands beside its fit (``--basis-sizes 4,16
--segments 1,8``). It prints tables and writes JSON; it asserts nothing.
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


def render_sequences(manifest_path: str, seed: int, n_seq: int, frames: int) -> list[list[dict]]:
    """Full-part renders of `n_seq` expression sequences (static view): per frame the display-
    encoded beauty, kept mask and landmarks, with one exposure per sequence."""
    from ..display import meter_exposure, to_display
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample

    m = load_manifest(manifest_path)
    m = dataclasses.replace(
        m, job=dataclasses.replace(m.job, seed=seed, samples=n_seq * frames, shard_size=frames),
        identity=dataclasses.replace(m.identity, count=n_seq, splits={}),
        sequence=dataclasses.replace(m.sequence, frames=frames, vary=["expression"], keyframes=3),
        projection=dataclasses.replace(m.projection, enabled=False))
    tmp = Path(tempfile.mkdtemp(prefix="datagen-bench-seq-"))
    try:
        w = Worker(m, tmp)
        w.ensure_dataset_files()  # the identity stages reference topology.usdc
        out = []
        for s in range(n_seq):
            rs = [w.render(plan_sample(m, s * frames + k)) for k in range(frames)]
            exp = meter_exposure(rs[0].passes["beauty"], rs[0].passes["skin_mask"])
            out.append([{"index": r.spec.index, "identity": r.spec.identity_index,
                         "display": to_display(r.passes["beauty"], exp), "keep": r.passes["skin_mask"] > 0.5,
                         "landmarks": r.landmarks_2d} for r in rs])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def run(args) -> int:
    import torch

    from ..neural.align import ffhq_crop_quad, warp_to_crop
    from ..neural.basis import SeededBasis
    from ..neural.checkpoints import generator_fingerprint, open_generator
    from ..neural.energies import Lambdas
    from ..neural.prior import BUNDLED_PRIOR
    from ..neural.project import ProjectionOptions, project

    torch.set_num_threads(1)  # as the pipeline runs it
    gpath = Path(args.generator) if args.generator else BUNDLED_PRIOR
    G = open_generator(gpath)
    G.eval()
    R = G.img_resolution
    t0 = time.perf_counter()
    seqs = render_sequences(args.manifest, args.seed, args.sequences, args.frames)
    t_render = time.perf_counter() - t0
    print(f"# bench sequence: {gpath.name} ({R}², fingerprint {generator_fingerprint(G)[:12]}), "
          f"{args.sequences} sequences x {args.frames} frames (expression trajectory, static view), "
          f"job seed {args.seed}; {args.iterations} iterations, N={args.basis}, fallback energy, "
          f"1 torch thread; renders took {t_render:.1f} s")

    lam_scales = [float(x) for x in args.lambda_scales.split(",") if x]
    configs = [("joint", "joint", args.basis, 64, 1.0), ("independent", "independent", args.basis, 64, 1.0),
               ("telea", "telea", 0, 0, 0.0)]
    configs += [(f"joint λ_mean,temp x{x:g}", "joint", args.basis, 64, x) for x in lam_scales if x != 1.0]
    configs += [(f"joint N={n}", "joint", n, 64, 1.0) for n in _ints(args.basis_sizes) if n != args.basis]
    configs += [(f"joint {c}/layer", "joint", args.basis, c, 1.0) for c in _ints(args.segments) if c != 64]
    rows = {c[0]: [] for c in configs}
    temporal = {c[0]: {"flicker": [], "change": []} for c in configs}
    times = {c[0]: 0.0 for c in configs}
    diversity, truth_change = [], []
    for si, frames in enumerate(seqs):
        quad = ffhq_crop_quad(frames[0]["landmarks"])  # static view: one crop for the sequence
        T, Kp, V = [], [], []
        for f in frames:
            c, v = warp_to_crop(f["display"], quad, R)
            k, _ = warp_to_crop(f["keep"].astype(np.float32), quad, R)
            T.append(c), Kp.append((k > 0.5) & v), V.append(v)
        truth = torch.from_numpy(np.stack(T)).permute(0, 3, 1, 2).float()
        keep = torch.from_numpy(np.stack(Kp))[:, None]
        valid = torch.from_numpy(np.stack(V))[:, None]
        hole = (~keep) & valid
        target = (truth * keep) * 2 - 1  # the projection never sees the hole's truth
        both = hole[1:] & hole[:-1]
        dT = truth[1:] - truth[:-1]
        truth_change.append(float(dT.abs()[both.expand_as(dT)].mean()))

        def solve(kind, n, spl, scale, iterations=args.iterations):
            basis = SeededBasis(G, n, seed=1000 + si, psi=0.7, segments_per_layer=spl)
            lam = Lambdas(mean=Lambdas().mean * scale, temp=Lambdas().temp * scale)
            opt = ProjectionOptions(iterations=iterations, energy="fallback", lambdas=lam)
            if kind == "joint":
                r = project(G, target, keep.float(), basis, opt, ordered=True, valid=valid.float(), noise_seed=si)
                return ((r.images.clamp(-1, 1) + 1) / 2).detach()
            return torch.cat([((project(G, target[k:k + 1], keep[k:k + 1].float(), basis, opt, valid=valid[k:k + 1].float(),
                                        noise_seed=si).images.clamp(-1, 1) + 1) / 2).detach() for k in range(len(frames))])

        if si == 0:
            solve("joint", args.basis, 64, 1.0, iterations=2)  # warm-up: first-call costs out of the timings
        for name, kind, n, spl, scale in configs:
            t = time.perf_counter()
            if kind == "telea":
                P = torch.stack([torch.from_numpy(telea(T[k], Kp[k], V[k])[0]).permute(2, 0, 1)
                                 for k in range(len(frames))])
            else:
                P = solve(kind, n, spl, scale)
            times[name] += time.perf_counter() - t
            for k in range(len(frames)):
                rows[name].append(metrics(P[k:k + 1], truth[k:k + 1], keep[k:k + 1] & valid[k:k + 1], hole[k:k + 1]))
            dP = P[1:] - P[:-1]
            m3 = both.expand_as(dP)
            temporal[name]["flicker"].append(float((dP - dT).abs()[m3].mean()))
            temporal[name]["change"].append(float(dP.abs()[m3].mean()))

        # Diversity: frame 0 under S basis seeds (what projection.variants produces).
        outs = []
        for v in range(args.seeds):
            b = SeededBasis(G, args.basis, seed=5000 + 97 * si + v, psi=0.7, segments_per_layer=64)
            x = project(G, target[:1], keep[:1].float(), b, ProjectionOptions(iterations=args.iterations, energy="fallback"),
                        valid=valid[:1].float(), noise_seed=si)
            P = ((x.images.clamp(-1, 1) + 1) / 2).detach()
            outs.append((P, metrics(P, truth[:1], keep[:1] & valid[:1], hole[:1])))
        pair = [float((a[0] - b[0]).abs().mean(1, keepdim=True)[hole[:1]].mean())
                for a, b in itertools.combinations(outs, 2)]
        diversity.append({"pairwise_hole_mad": float(np.mean(pair)),
                          "hole_psnr_per_seed": [o[1]["hole_psnr"] for o in outs],
                          "kept_mae_per_seed": [o[1]["kept_mae"] for o in outs]})
        print(f"  sequence {si}: done", flush=True)

    n_frames = args.sequences * args.frames
    result = {"generator": str(gpath), "fingerprint": generator_fingerprint(G), "resolution": R,
              "machine": f"{platform.machine()} {os.cpu_count()} cores", "sequences": args.sequences,
              "frames": args.frames, "iterations": args.iterations, "job_seed": args.seed,
              "hole_fraction": float(np.mean([((~np.stack([f["keep"] for f in s]))).mean() for s in seqs])),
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
