"""`datagen bench translucency`: what render.translucency (light through thin tissue) costs.

For each resolution, Workers render `--samples` samples of the manifest (default the quickstart
without hair and neural completion, nothing written) with the term off and on. The first sample
is cold (scene build, kernels) and left out. Per warm sample: the render stage's wall time, the
term's own time and how many skin pixels were thin enough to get light samples (the rest cost
one ray each); off, the term costs nothing (no ray, no draw).
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time

from .common import add_common_arguments, bench_manifest, resolutions


def add_parser(sub) -> None:
    p = sub.add_parser("translucency", help="cost of the thin-tissue translucency term per sample")
    add_common_arguments(p)
    p.set_defaults(func=run)


def _manifest(base, res: int, n: int, on: bool):
    return bench_manifest(base, res, n, hair={"enabled": False}, render={"translucency": on})


def bench_config(m, n: int) -> dict:
    from ..pipeline import Worker
    from ..sampling import plan_sample

    out = {"render_s": [], "translucency_s": [], "thin_pixels": [], "skin_pixels": []}
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(n):
            t0 = time.perf_counter()
            rs = w.render(plan_sample(m, i), complete=False)
            if i == 0:
                continue  # cold
            out["render_s"].append(time.perf_counter() - t0 - rs.timings.get("identity", 0.0))
            out["translucency_s"].append(rs.timings.get("translucency", 0.0))
            out["thin_pixels"].append(rs.timings.get("translucency_thin_pixels", 0))
            out["skin_pixels"].append(rs.timings.get("translucency_skin_pixels", 0))
    return out


def run(args) -> int:
    from ..manifest import load_manifest

    base = load_manifest(args.manifest)
    figures = {}
    for res in resolutions(args):
        for on in (False, True):
            f = bench_config(_manifest(base, res, args.samples, on), args.samples)
            figures[f"{res}_{'on' if on else 'off'}"] = f
            mean = lambda k: statistics.fmean(f[k]) if f[k] else 0.0  # noqa: E731
            term = (f"term {mean('translucency_s'):.3f} s, thin pixels {mean('thin_pixels'):.0f} of {mean('skin_pixels'):.0f} skin"
                    if on else "term not run")
            print(f"{res}x{res} translucency {'on ' if on else 'off'}: render stage {mean('render_s'):.2f} s/sample, {term} "
                  f"(warm mean of {len(f['render_s'])})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=1)
    return 0
