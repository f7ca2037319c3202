"""`datagen bench alpha`: the cost and accuracy of the `alpha` pass's strand coverage.

For each resolution, renders the manifest's samples (complete=False) and then, on the warm
scene of each, times render/passes.coverage_alpha with the 4 x 4 grid alone (16 positions per
pixel, the alpha before render.alpha_edge_grid) and with the 8 x 8 edge grid (64 positions on
the pixels within 1 px of a strand or edge; the fastest of 3), and reads both against a
32 x 32 edge grid (1024 positions) as the reference: mean and max |alpha - reference| on the
strand pixels (centre on hair, brows, lashes, beard) and on all refined (edge) pixels. Also the
time of the edge-pixel selection and of its strand centre lines alone, and the Python heap's
peak (tracemalloc) during the 8 x 8 coverage_alpha.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time
import tracemalloc

import numpy as np

from .common import add_common_arguments


def add_parser(sub) -> None:
    p = sub.add_parser("alpha", help="alpha pass: strand-coverage cost per sample and error vs 1024 sub-samples")
    add_common_arguments(p, samples=None, json_help="write the rows here as JSON")
    p.add_argument("--samples", default="4,5", help="comma-separated sample indices (hair in view)")
    p.add_argument("--reference-grid", type=int, default=32, help="n of the n x n reference grid")
    p.add_argument("--figure", help="write a PNG of the first resolution's samples here: alpha with 16 | 64 on "
                   "edges | the reference, and 8 x |64 - reference|, each with a 4x crop of the most fractional "
                   "strand region")
    p.set_defaults(func=run)


def _best_of(n: int, fn):
    best, out = float("inf"), None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _peak_mb(fn) -> float:
    """Peak of the Python heap (numpy arrays included) while fn() runs, MB."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _errors(a: np.ndarray, ref: np.ndarray, on: np.ndarray) -> dict:
    d = np.abs(a[on].astype(np.float64) - ref[on])
    return {"mean": float(d.mean()) if d.size else 0.0, "max": float(d.max()) if d.size else 0.0}


def figure_row(a16: np.ndarray, a64: np.ndarray, ref: np.ndarray, strand: np.ndarray, crop: int = 48,
               zoom: int = 4) -> np.ndarray:
    """(2 rows: whole images, crops) uint8 grey panel of one sample (module docstring)."""
    h, w = ref.shape
    frac = (((ref > 0) & (ref < 1)) & strand).astype(np.float64)
    c = np.cumsum(np.cumsum(np.pad(frac, ((1, 0), (1, 0))), 0), 1)  # summed-area table
    k = min(crop, h, w)
    box = c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]
    y, x = np.unravel_index(int(np.argmax(box)), box.shape)
    panels = [a16, a64, ref, np.clip(8 * np.abs(a64 - ref), 0, 1)]
    whole = np.concatenate([np.pad(p, ((0, 0), (0, 4)), constant_values=0.5) for p in panels], axis=1)
    crops = [np.kron(p[y:y + k, x:x + k], np.ones((zoom, zoom))) for p in panels]
    crops = np.concatenate([np.pad(p, ((0, 0), (0, 4 + w - k * zoom if w > k * zoom else 4)), constant_values=0.5)
                            for p in crops], axis=1)
    width = max(whole.shape[1], crops.shape[1])
    rows = [np.pad(r, ((0, 4), (0, width - r.shape[1])), constant_values=0.5) for r in (whole, crops)]
    return np.round(np.clip(np.concatenate(rows, axis=0), 0, 1) * 255).astype(np.uint8)


def bench_resolution(manifest, res: int, samples: list[int], ref_grid: int, figure: list | None = None) -> list[dict]:
    from scipy.ndimage import binary_dilation

    from ..pipeline import Worker
    from ..render.passes import ALPHA_EDGE_GRID, cast_ground_truth, coverage_alpha, edge_pixels, strand_line_pixels
    from ..sampling import plan_sample

    m = dataclasses.replace(manifest, camera=dataclasses.replace(manifest.camera, resolution=[res, res]),
                            job=dataclasses.replace(manifest.job, samples=max(max(samples) + 1, manifest.job.samples)),
                            projection=dataclasses.replace(manifest.projection, enabled=False),
                            # the scene is what is measured: 1 spp, no denoiser for the beauty it also renders
                            render=dataclasses.replace(manifest.render, spp=1, denoise=False))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        strands = [i for c in w.render_stage.contributors for i in getattr(c, "strand_part_ids", ())]
        for k in samples:
            spec = plan_sample(m, k)
            w.render(spec, complete=False)  # leaves the sample's scene in the renderer
            r = w.renderer
            gt = cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles)
            t16, a16 = _best_of(3, lambda: coverage_alpha(r))
            t64, a64 = _best_of(3, lambda: coverage_alpha(r, gt=gt, strand_parts=strands, edge_grid=ALPHA_EDGE_GRID))
            t_edge, edge = _best_of(3, lambda: edge_pixels(r, gt, strands, a16))
            open_ = binary_dilation((a16 < 1) | ~gt["hit"], iterations=1)  # as edge_pixels gives it
            t_line, _ = _best_of(3, lambda: strand_line_pixels(r, strands, within=open_))
            peak = _peak_mb(lambda: coverage_alpha(r, gt=gt, strand_parts=strands, edge_grid=ALPHA_EDGE_GRID))
            ref = coverage_alpha(r, gt=gt, strand_parts=strands, edge_grid=ref_grid)
            strand = np.isin(gt["segmentation"], strands)
            if figure is not None:
                figure.append(figure_row(a16, a64, ref, strand))
            rows.append({"resolution": res, "sample": k, "strand_pixels": int(strand.sum()),
                         "edge_pixels": int(edge.sum()), "alpha_16_s": t16, "alpha_64_edges_s": t64,
                         "edge_selection_s": t_edge, "strand_lines_s": t_line, "alpha_64_peak_mb": peak,
                         "added_s": t64 - t16,
                         "strand_err_16": _errors(a16, ref, strand), "strand_err_64": _errors(a64, ref, strand),
                         "edge_err_16": _errors(a16, ref, edge), "edge_err_64": _errors(a64, ref, edge),
                         "strand_fractional_share_64": float(((a64 > 0) & (a64 < 1))[strand].mean()) if strand.any() else 0.0})
    return rows


def run(args) -> int:
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    samples = [int(x) for x in args.samples.split(",")]
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}, "
          f"reference {args.reference_grid}x{args.reference_grid}")
    rows, fig = [], []
    for i, res in enumerate(int(x) for x in args.resolutions.split(",")):
        for row in bench_resolution(m, res, samples, args.reference_grid, fig if args.figure and i == 0 else None):
            rows.append(row)
            print(f"{res}^2 sample {row['sample']}: {row['strand_pixels']} strand px, {row['edge_pixels']} edge px; "
                  f"alpha 16: {row['alpha_16_s']:.3f} s, with 64 on edges: {row['alpha_64_edges_s']:.3f} s "
                  f"(+{row['added_s']:.3f} s, selection {row['edge_selection_s']:.3f} s, of it strand lines "
                  f"{row['strand_lines_s']:.3f} s; heap peak {row['alpha_64_peak_mb']:.0f} MB); strand |err| vs "
                  f"{args.reference_grid}^2: 16 mean {row['strand_err_16']['mean']:.4f} max {row['strand_err_16']['max']:.4f}, "
                  f"64 mean {row['strand_err_64']['mean']:.4f} max {row['strand_err_64']['max']:.4f}; edge px: "
                  f"16 mean {row['edge_err_16']['mean']:.4f} max {row['edge_err_16']['max']:.4f}, "
                  f"64 mean {row['edge_err_64']['mean']:.4f} max {row['edge_err_64']['max']:.4f}")
    for res in sorted({r["resolution"] for r in rows}):
        sel = [r for r in rows if r["resolution"] == res]
        print(f"{res}^2 mean over {len(sel)} samples: +{statistics.mean(r['added_s'] for r in sel):.3f} s per sample "
              f"for the 64-position edges")
    if args.figure and fig:
        from ..display import write_png

        width = max(f.shape[1] for f in fig)
        img = np.concatenate([np.pad(f, ((0, 0), (0, width - f.shape[1])), constant_values=128) for f in fig], axis=0)
        write_png(args.figure, np.repeat(img[..., None], 3, axis=2))
        print(f"figure: {args.figure}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0
