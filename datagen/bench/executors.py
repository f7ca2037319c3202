"""`datagen bench executors`: throughput of the local pool (1, 2 workers) and Ray on one machine.

For each configuration a fresh dataset of the same small manifest is generated end to end
(cold worker start-up included, as a user sees it) and timed; samples per hour, scaling
efficiency (rate_N / (N * rate_1)), peak RSS per worker and, for Ray, the session start-up are
reported. Worker cold start is measured apart, in a fresh spawned process: import + warm-state
construction, and the first shard against a warm one. Figures only, never assertions; the
machine's load is printed with them (other jobs running at the same time skew everything).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

SMALL = {
    "job": {"seed": 11, "samples": 8, "shard_size": 1, "name": "bench-executors"},
    "identity": {"count": 2},
    "camera": {"resolution": [128, 128]},
    "appearance": {"texture_resolution": 256},
    "render": {"spp": 4},
}


def add_parser(sub) -> None:
    p = sub.add_parser("executors", help="samples/hour: local 1 and 2 workers, Ray; cold start; RSS")
    p.add_argument("--manifest", help="TOML/JSON manifest (default: a small built-in 128x128 one)")
    p.add_argument("--samples", type=int, help="override job.samples")
    p.add_argument("--configs", default="local1,local2,ray2",
                   help="comma-separated: localN (N pool workers) and rayN (N actors)")
    p.add_argument("--json", help="write the figures here as JSON")
    p.add_argument("--keep", help="keep the generated datasets under this directory")
    p.set_defaults(func=run)


def _manifest(args):
    from ..facemodel import locate_face_model
    from ..manifest import load_manifest, parse_manifest

    if args.manifest:
        m = load_manifest(args.manifest)
        d = m.to_dict()
    else:
        d = json.loads(json.dumps(SMALL))
        d["face_model"] = {"path": str(locate_face_model())}
    if args.samples:
        d["job"]["samples"] = args.samples
    return parse_manifest(d)


def _cold_probe(manifest, root: str, threads: int, q) -> None:
    """In a fresh process: start-up, first (cold) and second (warm) shard, peak RSS."""
    t0 = time.perf_counter()
    from datagen.executors.common import init_worker, run_shard_here

    init_worker(manifest, root, threads)
    t1 = time.perf_counter()
    run_shard_here(0)
    t2 = time.perf_counter()
    run_shard_here(1)
    t3 = time.perf_counter()
    q.put({"init_s": t1 - t0, "first_shard_s": t2 - t1, "warm_shard_s": t3 - t2,
           "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def cold_start(manifest, scratch: Path) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    t0 = time.perf_counter()
    p = ctx.Process(target=_cold_probe, args=(manifest, str(scratch / "cold"), os.cpu_count() or 1, q))
    p.start()
    out = q.get()
    p.join()
    out["wall_incl_spawn_s"] = time.perf_counter() - t0  # process spawn + init + two shards
    shard_size = manifest.job.shard_size
    out["cold_cost_s"] = out["init_s"] + out["first_shard_s"] - out["warm_shard_s"]
    out["warm_s_per_sample"] = out["warm_shard_s"] / shard_size
    return out


def run_config(manifest, name: str, scratch: Path) -> dict:
    from ..executors.local import run_job

    kind, n = ("ray", int(name[3:])) if name.startswith("ray") else ("local", int(name[5:]))
    root = scratch / name
    fig: dict = {"config": name, "executor": kind, "workers": n}
    if kind == "ray":
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        fig["ray_init_s"] = time.perf_counter() - t0
        try:
            s = run_job(manifest, root, workers=n, executor="ray")
        finally:
            ray.shutdown()
        rf = getattr(s, "ray_figures", {})
        fig["actor_init_s"] = rf.get("actor_init_s")
        fig["peak_rss_mib_per_worker"] = sorted(round(v / 1024, 1) for v in rf.get("maxrss_kib", {}).values())
    else:
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        s = run_job(manifest, root, workers=n)
        if n <= 1:  # in-process: the driver's own peak (driver + worker)
            fig["peak_rss_mib_per_worker"] = [round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)]
            fig["rss_note"] = "in-process worker: driver + worker peak"
        else:
            after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            fig["peak_rss_mib_per_worker"] = [round(after / 1024, 1)]
            fig["rss_note"] = "largest pool child (RUSAGE_CHILDREN)" + ("" if after > before else ", may include earlier children")
    fig.update({"wall_s": round(s.wall_s, 2), "samples": s.samples_ok + s.samples_quarantined,
                "samples_per_hour": round(3600 * (s.samples_ok + s.samples_quarantined) / s.wall_s, 1)})
    if "ray_init_s" in fig:
        fig["samples_per_hour_incl_ray_init"] = round(3600 * fig["samples"] / (s.wall_s + fig["ray_init_s"]), 1)
    fig["tree_sha256"] = _tree_digest(root)
    return fig


def _tree_digest(root: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "timings.json" and not p.name.startswith("."):
            h.update(str(p.relative_to(root)).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()[:16]


def run(args) -> int:
    m = _manifest(args)
    keep = Path(args.keep) if args.keep else None
    scratch = Path(tempfile.mkdtemp(prefix="datagen-bench-exec-", dir=keep))
    machine = f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"
    load0 = os.getloadavg()
    print(f"machine: {machine}; load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    print(f"manifest: {m.job.samples} samples, shard_size {m.job.shard_size}, "
          f"{m.camera.resolution[0]}x{m.camera.resolution[1]}, spp {m.render.spp}")
    out = {"machine": machine, "load_avg_start": load0, "configs": []}
    try:
        for name in [c.strip() for c in args.configs.split(",") if c.strip()]:
            fig = run_config(m, name, scratch)
            out["configs"].append(fig)
            print(json.dumps(fig))
        base = next((c for c in out["configs"] if c["config"] == "local1"), None)
        if base:
            for c in out["configs"]:
                c["scaling_efficiency_vs_local1"] = round(c["samples_per_hour"] / (c["workers"] * base["samples_per_hour"]), 3)
        print(f"{'config':8} {'wall s':>8} {'samples/h':>10} {'efficiency':>10} {'peak RSS MiB/worker':>20}")
        for c in out["configs"]:
            print(f"{c['config']:8} {c['wall_s']:8.1f} {c['samples_per_hour']:10.0f} "
                  f"{c.get('scaling_efficiency_vs_local1', float('nan')):10.2f} {str(c['peak_rss_mib_per_worker']):>20}")
        # Last, so that its child does not count in the pool's RUSAGE_CHILDREN peak.
        cold = cold_start(m, scratch)
        out["cold_start"] = cold
        print(f"worker cold start: import+init {cold['init_s']:.2f} s, first shard {cold['first_shard_s']:.2f} s, "
              f"warm shard {cold['warm_shard_s']:.2f} s -> cold cost {cold['cold_cost_s']:.2f} s; "
              f"peak RSS {cold['maxrss_mib']:.0f} MiB (wall incl. spawn {cold['wall_incl_spawn_s']:.2f} s)")
        out["load_avg_end"] = os.getloadavg()
        print(f"load average at end {out['load_avg_end'][0]:.2f}; identical trees: "
              f"{len({c['tree_sha256'] for c in out['configs']}) == 1}")
    finally:
        if keep is None:
            shutil.rmtree(scratch, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":  # python -m datagen.bench.executors (until registered under `datagen bench`)
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m datagen.bench.executors")
    add_parser(ap.add_subparsers(dest="bench_command", required=True))
    ns = ap.parse_args(["executors"] + sys.argv[1:])
    sys.exit(ns.func(ns))
