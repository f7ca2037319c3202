"""`datagen bench backgrounds`: what a backplate or the procedural set adds to a sample.

For each resolution, a Worker per background kind ("off" = the default environment, no
contributor; "backplate"; "set") renders `--samples` samples of the manifest (default the
quickstart, neural completion off, nothing written) with [background] switched to that kind.
Backplates come from `datagen backgrounds plates` rendered into a temporary folder first (not
timed). The first sample is cold (scene build, kernels, identity) and left out; the warm ones
give the mean seconds per render-stage step; "background" is the contributor's own per-sample
time (plate decode, crop, exposure; or the set's geometry). For backplates the last sample's
beauty is also timed with and without its plate in the same process (fastest of 4): the
composite's own cost, which a loaded machine's noise between configurations can hide. A fresh
machine compiles a kernel variant at the second sample too (Dr.Jit caches kernels on disk):
run twice for warm figures.
"""

from __future__ import annotations

import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

from .common import add_common_arguments, bench_manifest, resolutions


def add_parser(sub) -> None:
    p = sub.add_parser("backgrounds", help="added per-sample cost of backplates and the procedural set")
    add_common_arguments(p)
    p.add_argument("--kinds", default="off,backplate,set")
    p.add_argument("--spp", type=int, default=0, help="override render.spp (0: the manifest's)")
    p.add_argument("--no-hair", action="store_true", help="switch hair off (isolates the background's cost)")
    p.set_defaults(func=run)


def bench_one(manifest, res: int, kind: str, n: int, spp: int, plate_dir: str, hair: bool) -> dict:
    from ..pipeline import Worker
    from ..sampling import plan_sample

    m = bench_manifest(manifest, res, n, render={"spp": spp or manifest.render.spp},
                       hair={"enabled": manifest.hair.enabled and hair},
                       background={} if kind == "off" else {"kinds": {kind: 1.0}, "backplate_dir": plate_dir})
    per, stages, contrib = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(n):
            spec = plan_sample(m, i)
            w.geometry.identity(spec)  # identity maps and groom are not the background's cost
            before = dict(w.renderer.stats.contributor_s.get("background", {}))
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            per.append(time.perf_counter() - t0)
            stages.append(rs.timings)
            after = w.renderer.stats.contributor_s.get("background", {})
            contrib.append(after.get("sample", 0.0) - before.get("sample", 0.0))
        ab = _composite_ab(w, m) if kind == "backplate" else None
    warm = stages[1:] or stages
    keys = sorted({k for s in warm for k in s})
    return {"resolution": res, "kind": kind, "spp": m.render.spp, "samples": n, "hair": m.hair.enabled,
            "warm_render_stage_mean_s": statistics.mean(per[1:] or per),
            "warm_step_mean_s": {k: statistics.mean(s.get(k, 0.0) for s in warm) for k in keys},
            "background_contributor_s": statistics.mean(contrib[1:] or contrib),
            "composite_ab_min_of_4_s": ab}


def _composite_ab(w, m) -> dict:
    """The last sample's beauty again, fastest of 4, with the contributor's plate and without it
    (same scene, same seed, one process: the composite's own cost, whatever the machine's load)."""
    r = w.renderer
    bgc = next(c for c in w.render_stage.contributors if c.name == "background")
    plate, best = bgc.miss_radiance, {"with_plate": [], "without": []}
    try:
        for _ in range(4):
            for key in best:
                bgc.miss_radiance = plate if key == "with_plate" else None
                t0 = time.perf_counter()
                r.render_beauty(m.render.spp, 1)
                best[key].append(time.perf_counter() - t0)
    finally:
        bgc.miss_radiance = plate
    return {k: min(v) for k, v in best.items()}


def run(args) -> int:
    from ..manifest import load_manifest
    from ..render.plates import render_plates

    m = load_manifest(args.manifest)
    rows = []
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}")
    with tempfile.TemporaryDirectory() as plates:
        kinds = args.kinds.split(",")
        if "backplate" in kinds:
            render_plates(plates, count=2, width=640, height=480, spp=16)
        for res in resolutions(args):
            base = None
            for kind in kinds:
                r = bench_one(m, res, kind, args.samples, args.spp, plates, not args.no_hair)
                if kind == "off":
                    base = r["warm_render_stage_mean_s"]
                r["added_vs_off_s"] = None if base is None else r["warm_render_stage_mean_s"] - base
                rows.append(r)
                st = r["warm_step_mean_s"]
                added = "" if r["added_vs_off_s"] is None else f"  added {r['added_vs_off_s']:+.3f} s"
                print(f"{res:5d}^2 {kind:9s} spp {r['spp']}: render stage {r['warm_render_stage_mean_s']:.3f} s/sample"
                      f"{added} (update {st.get('scene_update', 0):.3f} of which background "
                      f"{r['background_contributor_s']:.3f}, gt {st.get('ground_truth', 0):.3f}, "
                      f"beauty {st.get('render', 0):.3f}, sss {st.get('subsurface', 0):.3f}, "
                      f"denoise {st.get('denoise', 0):.3f})", flush=True)
                if r["composite_ab_min_of_4_s"]:
                    ab = r["composite_ab_min_of_4_s"]
                    print(f"        beauty, same sample, fastest of 4: {ab['with_plate']:.3f} s with the plate, "
                          f"{ab['without']:.3f} s without", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0
