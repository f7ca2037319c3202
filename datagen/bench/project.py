"""`datagen bench project`: inpainting accuracy of the projection where the truth is known.

Held-out identities (the 'test' split of a dataset rendered with every ICT part on, e.g.
``manifests/prior_training.toml``; the bundled prior never saw them): the full render is the
truth, its ``skin_mask`` the kept mask. Each sample is display-encoded (exposure metered on the
skin), warped to the generator's FFHQ crop from its 68 landmarks, and the pixels outside the
kept mask are blanked before anything sees them. Then

* the projection (seeded basis, fallback energy: multi-scale masked L1 + SSIM, one frame per
  solve) fills them; and
* OpenCV's Telea inpainting (``cv2.inpaint``, radius 3) fills them, as the classical baseline.

All figures are in the crop (G.img_resolution², display-referred values in [0, 1]):
kept-region mean absolute error (the fit, where the render is kept), inpainted-region PSNR
(over the hole pixels inside the crop) and SSIM (11-tap Gaussian SSIM map of the whole crop,
averaged over the hole pixels). Per-frame wall time against iterations, and ablations of the
basis size N and segments per layer at a fixed iteration count. It prints tables and writes
JSON; it asserts nothing.

``--levers`` (issue 20): energy against iterations with and without each lever that cuts the
iterations, on the same held-out crops: the basis-mean start (today's), the encoder start
(``datagen prior encoder train``), early stopping on a plateau, bf16 autocast. Energy is the
full projection energy of one frame with the anchor off (λ_rend·d(I, P; M) + λ_mean·0), so one
run of ``--lever-iters`` steps gives the whole curve (no learning-rate schedule: the first k
steps of a long run are a k-step run); figures are E(k) / E_base(lever-iters) per sample,
averaged, so 1.05 is "within 5 % of the reference energy".

Levers with a step-size schedule (``lr_schedule`` "cosine"/"step") stretch it over the solve's
budget, so a k-step solve is not the first k steps of a longer one: they run once per reported
budget k > 0 and E(k) is the fp32 energy of that k-step solve's final image (k generator
forward+backward passes, plus the final forward every solve makes; the first k steps of the
constant-rate curve cost the same). ``--budget-levers`` adds the measured combinations.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser("project", help="projection inpainting accuracy vs Telea on held-out identities")
    p.add_argument("--data", default="/tmp/prior_data", help="dataset with every part rendered and a 'test' split")
    p.add_argument("--generator", default=None, help="generator (default: the bundled prior)")
    p.add_argument("--split", default="test")
    p.add_argument("--samples", type=int, default=12, help="at most this many held-out samples")
    p.add_argument("--iters", default="0,10,30,100")
    p.add_argument("--ablation-iters", type=int, default=30)
    p.add_argument("--basis-sizes", default="4,16,64")
    p.add_argument("--segments", default="1,8,64")
    p.add_argument("--basis", type=int, default=64, help="N for the iterations table")
    p.add_argument("--spl", type=int, default=64, help="segments per layer for the iterations table")
    p.add_argument("--psi", type=float, default=0.7)
    p.add_argument("--grouping", default="style_vector", choices=("style_vector", "w_index"),
                   help="segment grouping for the other tables (projection.grouping; the ablation runs both)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", default="bench_project.json")
    p.add_argument("--levers", action="store_true",
                   help="also: energy vs iterations with and without each speed lever (issue 20)")
    p.add_argument("--only-levers", action="store_true", help="run the levers table only")
    p.add_argument("--lever-iters", type=int, default=200, help="reference iteration count of the levers table")
    p.add_argument("--lever-checkpoints", default="0,5,10,20,50,100", help="iterations the levers table reports")
    p.add_argument("--no-budget-levers", action="store_true",
                   help="levers table without the scheduled (budget-stretched) combinations")
    p.add_argument("--lever-names", default="",
                   help="comma-separated substrings: run only the levers whose name contains one (the basis mean always runs)")
    p.add_argument("--encoder", default=None,
                   help="logit encoder for the encoder lever (default: the one cached for the generator)")
    p.set_defaults(func=run)


def _ssim_map(a, b):
    """(B, C, H, W) in [0, 1] -> SSIM map (B, 1, H, W), 11-tap Gaussian σ 1.5."""
    import torch

    from ..neural.energies import _blur, _gauss_kernel

    g = _gauss_kernel(1.5, 11)
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ones = torch.ones_like(a[:, :1])
    norm = _blur(ones, g).clamp_min(1e-6)  # zero padding: renormalise at the borders

    def loc(x):
        return _blur(x, g) / norm

    ma, mb = loc(a), loc(b)
    saa, sbb, sab = loc(a * a) - ma * ma, loc(b * b) - mb * mb, loc(a * b) - ma * mb
    s = ((2 * ma * mb + c1) * (2 * sab + c2)) / ((ma * ma + mb * mb + c1) * (saa + sbb + c2))
    return s.mean(1, keepdim=True)


def metrics(pred, truth, keep, hole) -> dict:
    """pred, truth (1, 3, R, R) in [0, 1]; keep, hole (1, 1, R, R) bool."""
    err = (pred - truth).abs().mean(1, keepdim=True)
    se = (pred - truth).square().mean(1, keepdim=True)
    mse = float(se[hole].mean()) if hole.any() else float("nan")
    ssim = _ssim_map(pred, truth)
    return {"kept_mae": float(err[keep].mean()) if keep.any() else float("nan"),
            "hole_psnr": 10 * math.log10(1.0 / max(mse, 1e-12)),
            "hole_ssim": float(ssim[hole].mean()) if hole.any() else float("nan"),
            "hole_mae": float(err[hole].mean()) if hole.any() else float("nan")}


def load_heldout(data, split, R, limit):
    from ..display import meter_exposure, to_display
    from ..io.dataset import Dataset
    from ..neural.align import ffhq_crop_quad, warp_to_crop

    ds = Dataset(data, layers=["beauty", "skin_mask"])
    out = []
    for pos in range(len(ds)):
        s = ds[pos]
        if s["params"].get("split") != split:
            continue
        if float(np.max(s["beauty"])) <= 0 or float(np.mean(s["skin_mask"] > 0.5)) > 0.9:
            continue  # degenerate render (empty beauty): no truth to measure against
        exp = meter_exposure(s["beauty"], s["skin_mask"])
        q = ffhq_crop_quad(s["landmarks68_xy"])
        crop, valid = warp_to_crop(to_display(s["beauty"], exp), q, R)
        m, _ = warp_to_crop(np.asarray(s["skin_mask"], np.float32), q, R)
        out.append({"index": s["index"], "identity": s["params"].get("identity_index"),
                    "truth": crop, "keep": (m > 0.5) & valid, "valid": valid})
        if len(out) >= limit:
            break
    return out


def telea(truth, keep, valid):
    import cv2

    u8 = np.clip(np.round(truth * 255), 0, 255).astype(np.uint8)
    hole = (~keep).astype(np.uint8)
    u8 = u8 * keep[..., None]  # the baseline sees the kept pixels only
    t = time.perf_counter()
    res = cv2.inpaint(np.ascontiguousarray(u8[..., ::-1]), hole, 3, cv2.INPAINT_TELEA)[..., ::-1]
    return res.astype(np.float32) / 255.0, time.perf_counter() - t


def run(args) -> int:
    import torch

    from ..neural.basis import SeededBasis
    from ..neural.checkpoints import generator_fingerprint, open_generator
    from ..neural.prior import BUNDLED_PRIOR
    from ..neural.project import ProjectionOptions, project

    if args.threads:
        torch.set_num_threads(args.threads)
    gpath = Path(args.generator) if args.generator else BUNDLED_PRIOR
    G = open_generator(gpath)
    G.eval()
    R = G.img_resolution
    samples = load_heldout(args.data, args.split, R, args.samples)
    if not samples:
        print(f"no samples of split {args.split!r} in {args.data}")
        return 1
    idents = sorted({s["identity"] for s in samples})
    print(f"# bench project: {gpath.name} ({R}², fingerprint {generator_fingerprint(G)[:12]}), "
          f"{len(samples)} held-out samples of {len(idents)} identities (split {args.split!r}), "
          f"torch threads {torch.get_num_threads()}, energy fallback (no VGG)")

    def tens(s):
        t = torch.from_numpy(s["truth"]).permute(2, 0, 1)[None]
        k = torch.from_numpy(s["keep"])[None, None]
        v = torch.from_numpy(s["valid"])[None, None]
        return t, k, v

    bases: dict = {}

    slot = {"style_vector": "slot", "w_index": "w_index"}

    def basis(n, spl, seed, grouping=args.grouping):
        key = (n, spl, seed, grouping)
        if key not in bases:
            bases.clear()
            bases[key] = SeededBasis(G, n, seed=seed, psi=args.psi, segments_per_layer=spl, grouping=slot[grouping])
        return bases[key]

    def solve(n, spl, iters, grouping=args.grouping):
        rows = []
        for s in samples:
            t, k, v = tens(s)
            hole = (~k) & v
            target = (t * k) * 2 - 1  # the projection never sees the hole's truth
            b = basis(n, spl, 1000 + int(s["identity"] or 0), grouping)
            r = project(G, target, k.float(), b, ProjectionOptions(iterations=iters, energy="fallback"), valid=v.float(),
                        noise_seed=int(s["index"]))
            pred = ((r.images.clamp(-1, 1) + 1) / 2).detach()
            m = metrics(pred, t, k & v, hole)
            m["per_frame_s"] = r.timings.get("per_frame_s", float("nan"))
            m["steps"] = r.iterations_run.get("total", 0) if r.iterations_run else 0
            rows.append(m)
        return {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}

    # Classical baseline.
    tel = []
    for s in samples:
        t, k, v = tens(s)
        pred, dt = telea(s["truth"], s["keep"], s["valid"])
        m = metrics(torch.from_numpy(pred).permute(2, 0, 1)[None], t, k & v, (~k) & v)
        m["per_frame_s"] = dt
        tel.append(m)
    telea_row = {k: float(np.mean([r[k] for r in tel])) for k in tel[0]}
    hole_frac = float(np.mean([((~s["keep"]) & s["valid"]).mean() for s in samples]))
    solve(4, 1, 2)  # warm-up

    if args.only_levers:
        results = {"generator": str(gpath), "fingerprint": generator_fingerprint(G), "resolution": R,
                   "samples": len(samples), "identities": idents,
                   "machine": f"{platform.machine()} {os.cpu_count()} cores, torch threads {torch.get_num_threads()}",
                   "levers": levers_table(args, G, samples, tens, gpath)}
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1))
            print(f"\nwrote {args.json}")
        return 0

    results = {"generator": str(gpath), "fingerprint": generator_fingerprint(G), "resolution": R,
               "samples": len(samples), "identities": idents, "hole_fraction": hole_frac,
               "machine": f"{platform.machine()} {os.cpu_count()} cores, torch threads {torch.get_num_threads()}",
               "telea": telea_row, "iterations": [], "basis_size": [], "segments": [], "grouping": []}
    hdr = f"{'':>22}  {'kept MAE':>8}  {'hole PSNR':>9}  {'hole SSIM':>9}  {'hole MAE':>8}  {'s/frame':>8}"

    def line(name, r):
        return (f"{name:>22}  {r['kept_mae']:8.4f}  {r['hole_psnr']:9.2f}  {r['hole_ssim']:9.4f}  "
                f"{r['hole_mae']:8.4f}  {r['per_frame_s']:8.3f}")

    print(f"\n## iterations (N={args.basis}, segments/layer={args.spl}, {args.grouping}, ψ={args.psi}); hole = "
          f"{100 * hole_frac:.0f}% of the crop")
    print(hdr)
    print(line("OpenCV Telea", telea_row))
    for it in [int(x) for x in args.iters.split(",")]:
        r = solve(args.basis, args.spl, it)
        r["iterations"] = it
        results["iterations"].append(r)
        print(line(f"projection {it} it", r), flush=True)

    A = args.ablation_iters
    print(f"\n## basis size N (segments/layer={args.spl}, {A} iterations)")
    print(hdr)
    for n in [int(x) for x in args.basis_sizes.split(",")]:
        r = solve(n, args.spl, A)
        r["N"] = n
        results["basis_size"].append(r)
        print(line(f"N={n}", r), flush=True)

    print(f"\n## segments per layer (N={args.basis}, {A} iterations)")
    print(hdr)
    for spl in [int(x) for x in args.segments.split(",")]:
        r = solve(args.basis, spl, A)
        r["segments_per_layer"] = spl
        r["C"] = basis(args.basis, spl, 0).C
        results["segments"].append(r)
        print(line(f"{spl}/layer (C={r['C']})", r), flush=True)

    print(f"\n## segment grouping (N={args.basis}, segments/layer={args.spl}, {A} iterations)")
    print(hdr)
    for grouping in ("style_vector", "w_index"):
        r = solve(args.basis, args.spl, A, grouping)
        r["grouping"], r["C"] = grouping, basis(args.basis, args.spl, 0, grouping).C
        results["grouping"].append(r)
        print(line(f"{grouping} (C={r['C']})", r), flush=True)

    if args.json:
        if args.levers:
            results["levers"] = levers_table(args, G, samples, tens, gpath)
        Path(args.json).write_text(json.dumps(results, indent=1))
        print(f"\nwrote {args.json}")
    return 0


def levers_table(args, G, samples, tens, gpath) -> dict:
    """Energy vs iterations per lever (see the module docstring); prints a table, returns rows."""
    from dataclasses import replace

    import torch

    from ..neural.basis import SeededBasis
    from ..neural.checkpoints import generator_fingerprint
    from ..neural.encoder import encoder_path_for, load_encoder
    from ..neural.project import ProjectionOptions, project

    n_it = int(args.lever_iters)
    marks = sorted({int(x) for x in args.lever_checkpoints.split(",") if int(x) < n_it} | {n_it})
    fp = generator_fingerprint(G)
    epath = Path(args.encoder) if args.encoder else encoder_path_for(gpath, fp)
    enc = load_encoder(epath, fp) if epath.is_file() else None
    base = ProjectionOptions(iterations=n_it, energy="fallback", anchor=False)
    levers = {"basis_mean (today)": base}
    if enc is not None:
        levers["encoder"] = replace(base, initialiser="encoder", encoder=enc)
    levers["early stop 1e-3/10"] = replace(base, early_stop_tol=1e-3, early_stop_patience=10)
    levers["bf16 autocast"] = replace(base, bf16=True)
    levers["lr 0.3 (3x)"] = replace(base, lr=0.3)
    if not getattr(args, "no_budget_levers", False):
        levers.update(budget_levers(base, enc))
    if getattr(args, "lever_names", ""):
        keep = [w.strip() for w in args.lever_names.split(",") if w.strip()]
        levers = {k: o for i, (k, o) in enumerate(levers.items()) if i == 0 or any(w in k for w in keep)}
    rows: dict = {}
    print(f"\n## levers: E(k) / E_basis_mean({n_it}) (fallback energy, anchor off, one frame, N={args.basis}, "
          f"{args.spl}/layer, {args.grouping}); encoder: {epath if enc is not None else 'none (skipped: ' + str(epath) + ')'}")
    curves: dict = {k: [] for k in levers}
    meta: dict = {k: {"steps": [], "per_step_s": [], "init_s": []} for k in levers}
    slot = {"style_vector": "slot", "w_index": "w_index"}
    for s in samples:
        t, k, v = tens(s)
        target = (t * k) * 2 - 1
        b = SeededBasis(G, args.basis, seed=1000 + int(s["identity"] or 0), psi=args.psi,
                        segments_per_layer=args.spl, grouping=slot[args.grouping])
        for name, o in levers.items():
            if o.lr_schedule != "constant":  # one solve per budget (see the module docstring)
                curve, steps, per_step = [], 0, []
                for m in marks:
                    r = project(G, target, k.float(), b, replace(o, iterations=m), valid=v.float(),
                                noise_seed=int(s["index"]))
                    curve.append(_final_energy(r, target, k, v))
                    steps += r.iterations_run.get("total", 0)
                    per_step.append(r.timings.get("per_step_s", float("nan")))
                full = np.interp(np.arange(n_it + 1), marks, curve)  # only the marks are measured
                curves[name].append(list(full))
                meta[name]["steps"].append(steps)
                meta[name]["per_step_s"].append(float(np.nanmean(per_step)))
                meta[name]["init_s"].append(r.timings.get("init_s", 0.0))
                meta[name]["marks_only"] = True
                continue
            r = project(G, target, k.float(), b, o, valid=v.float(), noise_seed=int(s["index"]))
            e = [x["total"] for x in r.losses]
            if o.bf16:  # the curve is bf16-evaluated; the final fit is re-measured in fp32
                r32 = project(G, target, k.float(), b, replace(o, bf16=False, iterations=0, initialiser="basis_mean"),
                              valid=v.float(), noise_seed=int(s["index"]), init_logits=r.logits)
                meta[name].setdefault("final_fp32_over_bf16", []).append(
                    _final_energy(r32, target, k, v) / max(_final_energy(r, target, k, v), 1e-12))
            curves[name].append(e + [e[-1]] * (n_it + 1 - len(e)))  # stopped early: the energy stays
            meta[name]["steps"].append(r.iterations_run.get("total", 0))
            meta[name]["per_step_s"].append(r.timings.get("per_step_s", float("nan")))
            meta[name]["init_s"].append(r.timings.get("init_s", 0.0))
        ref_s = curves["basis_mean (today)"][-1][n_it - 1]
        print(f"  sample {s['index']}: E(20)/E_base({n_it}) " + ", ".join(
            f"{name} {curves[name][-1][min(20, n_it - 1)] / ref_s:.3f}" for name in levers), flush=True)
        rows = _lever_rows(levers, curves, meta, marks, n_it, f"after {len(curves['basis_mean (today)'])} sample(s):")
    return {"iterations": n_it, "marks": marks, "samples": len(curves["basis_mean (today)"]),
            "encoder": str(epath) if enc is not None else None, "rows": rows}


def _lever_rows(levers, curves, meta, marks, n_it, title) -> dict:
    """The table so far (printed after every sample, so a run cut short still reports)."""
    ref = np.array([c[n_it - 1] for c in curves["basis_mean (today)"]])
    print(title)
    print(f"{'':>22}  " + "  ".join(f"{m:>6d}" for m in marks) + "   steps  s/step  init s")
    rows = {}
    for name in levers:
        arr = np.array(curves[name])  # (samples, n_it + 1)
        scheduled = meta[name].get("marks_only", False)  # E(k) of a k-step solve, at the marks only
        rel = [float(np.mean(arr[:, m if scheduled else min(m, n_it - 1)] / ref)) for m in marks]
        first20 = next((m for m in (marks if scheduled else range(n_it))
                        if np.mean(arr[:, m] / ref) <= 1.05), None)
        row = {"relative_energy": dict(zip(map(str, marks), rel)), "iterations_to_5pct": first20,
               "steps_mean": float(np.mean(meta[name]["steps"])),
               "per_step_s": float(np.nanmean(meta[name]["per_step_s"])),
               "init_s": float(np.mean(meta[name]["init_s"]))}
        if "final_fp32_over_bf16" in meta[name]:
            row["final_fp32_over_bf16"] = float(np.mean(meta[name]["final_fp32_over_bf16"]))
        rows[name] = row
        print(f"{name:>22}  " + "  ".join(f"{x:6.3f}" for x in rel)
              + f"  {row['steps_mean']:6.0f}  {row['per_step_s']:6.3f}  {row['init_s']:6.3f}"
              + (f"   (≤1.05 from it {first20})" if first20 is not None else "   (never ≤1.05)")
              + (f"  fp32/bf16 final {row['final_fp32_over_bf16']:.3f}" if "final_fp32_over_bf16" in row else ""),
              flush=True)
    return rows


def budget_levers(base, enc) -> dict:
    """The scheduled combinations measured for issue 20 (see README "Measured")."""
    from dataclasses import replace

    fast = replace(base, lr=0.5, lr_schedule="cosine", lr_final=0.01, adam_beta1=0.5)
    out = {"cosine lr 0.5, β1 0.5": fast}
    if enc is not None:
        out["cosine + encoder"] = replace(fast, initialiser="encoder", encoder=enc)
    return out


def _final_energy(r, target, k, v) -> float:
    """The fp32 energy of a result's final image (fallback distance, kept pixels)."""
    from ..neural.energies import FallbackDistance

    return float(FallbackDistance()(target, r.images, (k & v.bool()).float()).sum())
