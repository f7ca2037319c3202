"""`datagen bench spine`: cold and warm per-sample time of the ray-traced half, and where it goes.

For each resolution: a fresh Worker renders `--samples` samples of the manifest (default the
quickstart) into a scratch directory. The first sample is the cold one (scene build, kernel
compilation, identity maps); the rest are warm. It also measures what rebuilding the Mitsuba
scene would cost per sample, against updating it in place.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

from .common import DEFAULT_MANIFEST, add_common_arguments, resolutions  # noqa: F401  (DEFAULT_MANIFEST: other benches import it here)


def add_parser(sub) -> None:
    p = sub.add_parser("spine", help="cold/warm per-sample time of render + ground truth + write")
    add_common_arguments(p, samples=5)
    p.set_defaults(func=run)


def _machine() -> str:
    import os

    return f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"


def bench_resolution(manifest, res: int, n: int) -> dict:
    from ..pipeline import Worker
    from ..render.contributors import build_contributors
    from ..render.scene import SceneRenderer
    from ..sampling import plan_sample

    cam = dataclasses.replace(manifest.camera, resolution=[res, res])
    job = dataclasses.replace(manifest.job, samples=max(n, manifest.job.samples), shard_size=max(n, manifest.job.samples))
    m = dataclasses.replace(manifest, camera=cam, job=job)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        w = Worker(m, tmp)
        w.ensure_dataset_files()
        t_setup = time.perf_counter() - t0
        staging = w.layout.new_staging(0)
        per, stages = [], []
        for i in range(n):
            t0 = time.perf_counter()
            spec = plan_sample(m, i)
            (rec, rs), = w.run_group(staging, [spec])
            per.append(time.perf_counter() - t0)
            stages.append(rs.timings)
        bytes_per = {k: v["bytes"] for k, v in rec["files"].items()}
        # Rebuild cost: a fresh scene per sample instead of the in-place update.
        r = w.renderer
        t0 = time.perf_counter()
        SceneRenderer(w.model.topology, build_contributors(m, w.model.topology), width=res, height=res,
                      max_depth=m.render.max_depth, sampler=m.render.sampler, deterministic=m.render.deterministic)
        t_build = time.perf_counter() - t0
    warm = per[1:] or per
    keys = sorted({k for s in stages[1:] for k in s})
    return {
        "resolution": res, "samples": n, "setup_s (model+topology+rig files)": t_setup,
        "cold_first_sample_s": per[0], "warm_mean_s": statistics.mean(warm),
        "warm_median_s": statistics.median(warm),
        "warm_stage_mean_s": {k: statistics.mean(s.get(k, 0.0) for s in stages[1:] or stages) for k in keys},
        "scene_build_s": t_build, "bytes_per_sample": bytes_per, "spp": m.render.spp,
        "deterministic": m.render.deterministic, "renderer_stats": dataclasses.asdict(r.stats),
    }


def run(args) -> int:
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    results = {"machine": _machine(), "manifest": str(args.manifest), "runs": []}
    for res in resolutions(args):
        r = bench_resolution(m, res, args.samples)
        results["runs"].append(r)
        print(f"{res}x{res}: cold {r['cold_first_sample_s']:.2f} s, warm {r['warm_mean_s']:.2f} s/sample "
              f"(median {r['warm_median_s']:.2f}), scene build {r['scene_build_s']:.2f} s, "
              f"bytes/sample {r['bytes_per_sample']}")
        for k, v in sorted(r["warm_stage_mean_s"].items(), key=lambda kv: -kv[1]):
            print(f"    {k:<14} {v * 1000:8.1f} ms")
        n = r["samples"]
        print("  scene contributors, per sample (identity hooks: per identity switch, summed / samples):")
        for name, phases in r["renderer_stats"]["contributor_s"].items():
            print("    " + f"{name:<14}" + ", ".join(f"{ph} {t / n * 1000:.2f} ms" for ph, t in phases.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0
