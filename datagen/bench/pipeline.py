"""`datagen bench pipeline` and `datagen bench soak`.

pipeline: one `run_job` of the manifest into a scratch folder; reports samples per hour, the
time split per stage (from each shard's timings.json), cold (first sample) against warm, and
the peak resident memory of the process.

soak: one worker renders `--samples` samples in one process (shards of the manifest's size, not
committed) and records per-sample time and resident memory; reports the least-squares slope of
both against the sample count (a flat worker has slopes near zero). Long Blender-style runs
that leak show up here as a positive memory slope.
"""

from __future__ import annotations

import dataclasses
import json
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from .spine import DEFAULT_MANIFEST, _machine


def add_parsers(sub) -> None:
    p = sub.add_parser("pipeline", help="end-to-end samples/hour, per-stage split, cold vs warm, peak RSS")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--samples", type=int, default=0, help="override job.samples")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--json")
    p.set_defaults(func=run_pipeline)
    s = sub.add_parser("soak", help="one worker, many samples: per-sample time and RSS slopes")
    s.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    s.add_argument("--samples", type=int, default=200)
    s.add_argument("--resolution", type=int, default=64)
    s.add_argument("--spp", type=int, default=2)
    s.add_argument("--projection", action="store_true", help="keep the manifest's neural stage on (slow)")
    s.add_argument("--json")
    s.set_defaults(func=run_soak)


def _rss_mb() -> float:
    from ..memory import resident_mb

    return resident_mb()


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_pipeline(args) -> int:
    from ..executors.local import run_job
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    if args.samples:
        m = dataclasses.replace(m, job=dataclasses.replace(m.job, samples=args.samples))
    tmp = Path(tempfile.mkdtemp(prefix="datagen-bench-pipeline-"))
    try:
        t0 = time.perf_counter()
        summary = run_job(m, tmp / "ds", workers=args.workers)
        wall = time.perf_counter() - t0
        rows = []
        for t in sorted((tmp / "ds" / "shards").glob("*/timings.json")):
            rows += json.loads(t.read_text())
        rows.sort(key=lambda r: r["index"])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    stages = sorted({k for r in rows for k in r if k != "index"})
    warm = rows[1:] or rows
    split = {k: statistics.mean(r.get(k, 0.0) for r in warm) for k in stages}
    total = sum(split.values())
    result = {"machine": _machine(), "manifest": str(args.manifest), "samples": m.job.samples,
              "workers": args.workers, "wall_s": wall, "samples_per_hour": m.job.samples / wall * 3600,
              "cold_first_sample_s": sum(v for k, v in rows[0].items() if k != "index"),
              "warm_sample_s": total, "warm_stage_s": split, "peak_rss_mb_driver": _peak_rss_mb(),
              "samples_ok": summary.samples_ok}
    print(f"{m.job.samples} samples, {args.workers} worker(s): {wall:.1f} s wall, "
          f"{result['samples_per_hour']:.0f} samples/hour; cold first sample {result['cold_first_sample_s']:.2f} s, "
          f"warm {total:.2f} s; peak RSS {result['peak_rss_mb_driver']:.0f} MB")
    for k, v in sorted(split.items(), key=lambda kv: -kv[1]):
        print(f"    {k:<14} {v * 1000:8.1f} ms  {100 * v / total:5.1f} %")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


def run_soak(args) -> int:
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample

    m = load_manifest(args.manifest)
    m = dataclasses.replace(
        m, job=dataclasses.replace(m.job, samples=args.samples, shard_size=min(args.samples, 50)),
        identity=dataclasses.replace(m.identity, count=max(1, args.samples // 50)),
        camera=dataclasses.replace(m.camera, resolution=[args.resolution] * 2),
        render=dataclasses.replace(m.render, spp=args.spp),
        projection=dataclasses.replace(m.projection, enabled=m.projection.enabled and args.projection))
    tmp = Path(tempfile.mkdtemp(prefix="datagen-soak-"))
    times, rss = [], []
    try:
        w = Worker(m, tmp)
        w.ensure_dataset_files()
        staging = None
        for i in range(args.samples):
            if i % m.job.shard_size == 0:  # a fresh staging dir per shard, dropped after: disk stays flat
                if staging is not None:
                    shutil.rmtree(staging, ignore_errors=True)
                staging = w.layout.new_staging(i // m.job.shard_size)
            t0 = time.perf_counter()
            w.run_group(staging, [plan_sample(m, i)])
            times.append(time.perf_counter() - t0)
            rss.append(_rss_mb())
            if (i + 1) % 50 == 0:
                print(f"  {i + 1:6d} samples: {np.mean(times[-50:]) * 1000:.0f} ms/sample, RSS {rss[-1]:.0f} MB",
                      flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    x = np.arange(len(times))
    skip = min(10, len(times) // 5)  # warm-up (kernel compilation, first identity) excluded
    t_slope = float(np.polyfit(x[skip:], np.asarray(times[skip:]) * 1000, 1)[0])
    r_slope = float(np.polyfit(x[skip:], rss[skip:], 1)[0])
    half = len(times) // 2  # steady state: the second half, long after warm-up and first identities
    r_slope_2 = float(np.polyfit(x[half:], rss[half:], 1)[0]) if len(times) - half >= 2 else float("nan")
    result = {"machine": _machine(), "samples": args.samples, "resolution": args.resolution, "spp": args.spp,
              "ms_per_sample_first_last_50": [float(np.mean(times[skip:skip + 50]) * 1000),
                                              float(np.mean(times[-50:]) * 1000)],
              "rss_mb_first_last": [rss[skip], rss[-1]],
              "time_slope_ms_per_1000_samples": t_slope * 1000, "rss_slope_mb_per_1000_samples": r_slope * 1000,
              "rss_slope_second_half_mb_per_1000_samples": r_slope_2 * 1000,
              "identities": m.identity.count, "peak_rss_mb": _peak_rss_mb()}
    print(f"soak: {args.samples} samples at {args.resolution}^2, {args.spp} spp: time slope "
          f"{t_slope * 1000:+.1f} ms per 1000 samples, RSS slope {r_slope * 1000:+.1f} MB per 1000 samples "
          f"(RSS {rss[skip]:.0f} -> {rss[-1]:.0f} MB; second half {r_slope_2 * 1000:+.1f} MB per 1000 samples; "
          f"{m.identity.count} identities, one per {m.job.shard_size} samples)")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0
