"""`datagen bench render`: render error against run time, across spp, sampler and denoising.

One sample of the manifest (default the quickstart) is rendered at a very high spp as the
reference, then at every (sampler, spp, denoise) setting. Errors are measured inside the skin
mask, where the composite keeps the render, and, when the sample has strands (scalp hair,
brows, lashes, beard), again on the strand pixels (`hair_*` columns; their own Pareto front):

  rel_rmse   sqrt(mean(((x - ref) / (ref + 0.01))^2)) on the linear HDR image
  psnr_db    PSNR of the display-encoded image (datagen.display: exposure metered on the
             reference's skin, clip, sRGB), peak 1
  detail     correlation of the high-pass (image minus its Gaussian blur, sigma 1.5 px) of the
             image with that of the reference: 1 keeps every pore and wrinkle, a denoiser that
             erases fine detail scores low even when its PSNR is high

Strand pixels are sub-pixel fibres: their error is mostly the coverage noise the denoiser must
not rebuild into speckle (`datagen bench hair` measures that speckle). Times are warm
wall-clock seconds per frame (median of `--repeats`), render plus denoise. The table is printed
and written as JSON; a PNG plots PSNR against time with the Pareto front (a second panel for
the strand pixels).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from .spine import DEFAULT_MANIFEST, _machine


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="error vs time over spp, sampler and denoising (Pareto front)")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--sample", type=int, default=0, help="sample index to render")
    p.add_argument("--resolution", type=int, default=0, help="override the manifest's (square) resolution")
    p.add_argument("--spp", default="1,2,4,8,16,32,64,128,256", help="comma-separated spp values")
    p.add_argument("--samplers", default="independent,multijitter")
    p.add_argument("--reference-spp", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", default="bench_render", help="folder for the JSON table and the PNG plot")
    p.set_defaults(func=run)


def display(img, exposure):
    from ..display import to_display

    return to_display(img, exposure)


def metrics(img: np.ndarray, ref: np.ndarray, mask: np.ndarray, exposure: float) -> dict:
    m = mask > 0.5
    rel = (img[m] - ref[m]) / (ref[m] + 0.01)
    d_img, d_ref = display(img, exposure), display(ref, exposure)
    mse = float(np.mean((d_img[m] - d_ref[m]) ** 2))
    lum_i, lum_r = d_img.mean(axis=-1), d_ref.mean(axis=-1)
    hp_i = lum_i - gaussian_filter(lum_i, 1.5)
    hp_r = lum_r - gaussian_filter(lum_r, 1.5)
    a, b = hp_i[m] - hp_i[m].mean(), hp_r[m] - hp_r[m].mean()
    detail = float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-30))
    return {"rel_rmse": float(np.sqrt(np.mean(rel**2))), "psnr_db": float(10 * np.log10(1.0 / max(mse, 1e-12))),
            "detail": detail}


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of (time, error) points that no other point beats on both."""
    front = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            front.append(i)
    return sorted(front, key=lambda i: points[i][0])


def _prepare(manifest, sample: int, resolution: int):
    """A warm worker with the sample's scene loaded; returns (worker, spec, gt)."""
    import tempfile

    from ..pipeline import Worker
    from ..render.passes import cast_ground_truth
    from ..sampling import plan_sample

    if resolution:
        manifest = dataclasses.replace(manifest, camera=dataclasses.replace(manifest.camera, resolution=[resolution] * 2))
    tmp = tempfile.mkdtemp(prefix="datagen-bench-")
    w = Worker(manifest, tmp)
    w.ensure_dataset_files()  # identity assets reference the topology layer
    spec = plan_sample(manifest, sample)
    ident = w.geometry.identity(spec)
    w.render_stage.load(spec, ident, w.geometry.pose(spec, ident))  # the stages' own calls
    gt = cast_ground_truth(w.renderer, w.model.topology, w.render_stage.keep_triangles)
    return w, spec, gt, tmp


def run(args) -> int:
    import shutil

    from ..display import meter_exposure
    from ..manifest import load_manifest
    from ..render.denoise import denoise

    m = load_manifest(args.manifest)
    w, spec, gt, tmp = _prepare(m, args.sample, args.resolution)
    r = w.renderer
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"reference: {args.reference_spp} spp multijitter at {r.width}x{r.height} ...", flush=True)
    t0 = time.perf_counter()
    ref = _render_with_sampler(r, "multijitter", args.reference_spp, seed=987654321)
    t_ref = time.perf_counter() - t0
    exposure = meter_exposure(ref, gt["skin_mask"])
    rows = []
    strands = w.render_stage.strand_part_ids
    hair = np.isin(gt["segmentation"], strands).astype(np.float32) if strands else None
    if hair is not None and not hair.any():
        hair = None
    guides = None  # as the render stage guides the denoiser
    if m.render.denoise_guide_grid > 1:
        from ..render.passes import denoise_guides

        guides = denoise_guides(r, gt, m.render.denoise_guide_grid, strands)

    def measure(img):
        out = metrics(img, ref, gt["skin_mask"], exposure)
        if hair is not None:
            out.update({f"hair_{k}": v for k, v in metrics(img, ref, hair, exposure).items()})
        return out

    for sampler in args.samplers.split(","):
        for spp in [int(x) for x in args.spp.split(",")]:
            img, times = None, []
            for rep in range(args.repeats + 1):  # first call warms the kernel cache
                t0 = time.perf_counter()
                img = _render_with_sampler(r, sampler, spp, seed=12345)
                times.append(time.perf_counter() - t0)
            t_render = statistics.median(times[1:])
            rows.append({"sampler": sampler, "spp": spp, "denoise": False, "time_s": t_render, **measure(img)})
            t0 = time.perf_counter()
            den = denoise(img, *guides) if guides else denoise(img, gt["albedo"], gt["normal"], gt["hit"])
            t_den = time.perf_counter() - t0
            rows.append({"sampler": sampler, "spp": spp, "denoise": True, "time_s": t_render + t_den, **measure(den)})
            last = rows[-2:]
            hair_txt = (f" | hair raw {last[0]['hair_psnr_db']:6.2f} dB denoised {last[1]['hair_psnr_db']:6.2f} dB"
                        if hair is not None else "")
            print(f"{sampler:>12} {spp:5d} spp  raw {last[0]['psnr_db']:6.2f} dB relRMSE {last[0]['rel_rmse']:.4f} "
                  f"detail {last[0]['detail']:.3f} {last[0]['time_s']:.3f} s | denoised {last[1]['psnr_db']:6.2f} dB "
                  f"relRMSE {last[1]['rel_rmse']:.4f} detail {last[1]['detail']:.3f} {last[1]['time_s']:.3f} s{hair_txt}",
                  flush=True)
    front = pareto([(row["time_s"], -row["psnr_db"]) for row in rows])
    for i in front:
        rows[i]["pareto"] = True
    hair_front = pareto([(row["time_s"], -row["hair_psnr_db"]) for row in rows]) if hair is not None else []
    for i in hair_front:
        rows[i]["hair_pareto"] = True
    result = {"machine": _machine(), "manifest": str(args.manifest), "sample": args.sample,
              "resolution": [r.width, r.height], "reference_spp": args.reference_spp, "reference_time_s": t_ref,
              "hair_pixels": int(hair.sum()) if hair is not None else 0,
              "display_encoding": "exposure metered on reference skin (median luminance -> 0.3), clip, sRGB",
              "rows": rows}
    (out / "bench_render.json").write_text(json.dumps(result, indent=1))
    _plot(rows, front, hair_front, out / "bench_render.png", f"{r.width}x{r.height}, ref {args.reference_spp} spp")
    for name, key, fr in (("skin", "", front), ("hair", "hair_", hair_front)):
        if not fr:
            continue
        print(f"Pareto front on the {name} pixels (time, PSNR):")
        for i in fr:
            row = rows[i]
            print(f"  {row['sampler']:>12} {row['spp']:5d} spp denoise={row['denoise']!s:5} {row['time_s']:.3f} s "
                  f"{row[key + 'psnr_db']:.2f} dB detail {row[key + 'detail']:.3f}")
    print(f"wrote {out / 'bench_render.json'} and {out / 'bench_render.png'}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _render_with_sampler(r, sampler: str, spp: int, seed: int) -> np.ndarray:
    if r.sampler != sampler:
        r.set_sampler(sampler)
    return r.render_beauty(spp, seed)


def _plot(rows, front, hair_front, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("", front, "skin mask", "Skin")] + ([("hair_", hair_front, "strand pixels", "Hair")] if hair_front else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), dpi=110, squeeze=False)
    for ax, (key, fr, where, what) in zip(axes[0], panels):
        for sampler in sorted({r["sampler"] for r in rows}):
            for den, marker in ((False, "o"), (True, "s")):
                sel = [r for r in rows if r["sampler"] == sampler and r["denoise"] == den]
                ax.plot([r["time_s"] for r in sel], [r[key + "psnr_db"] for r in sel], marker=marker, linestyle="-",
                        label=f"{sampler}{' + OIDN' if den else ''}")
                for r in sel:
                    ax.annotate(str(r["spp"]), (r["time_s"], r[key + "psnr_db"]), fontsize=6, xytext=(2, 2),
                                textcoords="offset points")
        ax.plot([rows[i]["time_s"] for i in fr], [rows[i][key + "psnr_db"] for i in fr], "k--", lw=1,
                label="Pareto front")
        ax.set_xscale("log")
        ax.set_xlabel("warm time per frame (s)")
        ax.set_ylabel(f"PSNR in the {where} (dB, sRGB display)")
        ax.set_title(f"{what} render error vs time ({title})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
