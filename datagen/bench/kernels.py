"""`datagen bench kernels MANIFEST`: Dr.Jit kernels a job compiles, per shard.

Runs the job in this process (one worker, so the renderer and the staged-shard validator
share it, as in `datagen run`) with Dr.Jit's kernel history on, and prints per shard how many
kernels were launched, how many were compiled (neither in memory nor in Dr.Jit's disk cache),
how many came from the disk cache, and the compile time. A kernel whose IR changes from one
sample to the next is compiled again each time: that is what this bench exists to catch (see
datagen/render/jit_arrays.py and `_Caster.release`). For the cold-cache figures CI sees, run
it with HOME at an empty folder (Dr.Jit keeps its disk cache in ~/.drjit).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("kernels", help="Dr.Jit kernels a job compiles, per shard")
    p.add_argument("manifest", help="a job manifest (TOML/JSON)")
    p.add_argument("--out", help="dataset folder (default: a temporary one, removed)")
    p.add_argument("--big-ops", type=int, default=3000,
                   help="kernels above this many IR ops count as big (path tracer, eye, irradiance)")
    p.add_argument("--json", help="write the per-shard rows here")
    p.set_defaults(func=run)


def _row(shard: int, launches: list, big_ops: int, seconds: float) -> dict:
    built = [h for h in launches if not h["cache_hit"] and not h["cache_disk"]]
    return {
        "shard": shard,
        "seconds": round(seconds, 2),
        "launches": len(launches),
        "compiled": len(built),
        "from_disk": sum(1 for h in launches if h["cache_disk"]),
        "compile_s": round(sum(h["codegen_time"] + h["backend_time"] for h in built) / 1000.0, 2),
        "compiled_big": sum(1 for h in built if h["operation_count"] > big_ops),
    }


def run(args) -> int:
    import drjit as dr

    from ..executors.local import run_job
    from ..manifest import load_manifest
    from ..render.mitsuba_env import mitsuba

    m = load_manifest(args.manifest)
    mitsuba(m.render.device)
    rows, t0 = [], [time.perf_counter()]

    def on_shard(shard, index):
        launches = [h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
        now = time.perf_counter()
        rows.append(_row(shard, launches, args.big_ops, now - t0[0]))
        t0[0] = now
        r = rows[-1]
        print(f"shard {shard}: {r['seconds']:.1f} s, {r['launches']} launches, {r['compiled']} compiled "
              f"({r['compiled_big']} big) in {r['compile_s']:.1f} s, {r['from_disk']} from the disk cache",
              flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "dataset"
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()
            run_job(m, out, workers=1, on_shard=on_shard)
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            dr.kernel_history()
    tot = {k: sum(r[k] for r in rows) for k in ("seconds", "launches", "compiled", "compiled_big", "compile_s",
                                                 "from_disk")}
    print(f"job: {tot['seconds']:.1f} s, {tot['compiled']} kernels compiled ({tot['compiled_big']} big) in "
          f"{tot['compile_s']:.1f} s, {tot['from_disk']} from the disk cache, {tot['launches']} launches")
    if args.json:
        Path(args.json).write_text(json.dumps({"shards": rows, "total": tot}, indent=1))
    return 0
