"""`datagen bench portrait`: what a portrait video costs, from a short measured run.

Runs `--frames` frames of manifests/portrait.toml (handheld capture, the performance model) at
`--resolution` with one worker into a scratch directory, exports it (`datagen export nerf`) and
writes its preview, then extrapolates to `--target-frames`: the first frame's extra cost (scene
build, kernels, identity maps) once, plus the warm per-frame render, export and preview times.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

PORTRAIT = Path(__file__).resolve().parents[2] / "manifests" / "portrait.toml"


def add_parser(sub) -> None:
    p = sub.add_parser("portrait", help="cost of a portrait video (render + nerf export + preview), extrapolated")
    p.add_argument("--manifest", default=str(PORTRAIT))
    p.add_argument("--frames", type=int, default=4, help="frames actually rendered (first is cold)")
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--target-frames", type=int, default=300)
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..executors.local import run_job
    from ..export.nerf import export_nerf
    from ..export.preview import write_preview
    from ..manifest import load_manifest

    base = load_manifest(args.manifest)
    n = max(2, args.frames)
    m = dataclasses.replace(base, job=dataclasses.replace(base.job, samples=n, shard_size=n),
                            identity=dataclasses.replace(base.identity, count=1),
                            sequence=dataclasses.replace(base.sequence, frames=n),
                            camera=dataclasses.replace(base.camera, resolution=[args.resolution] * 2))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_job(m, Path(tmp) / "ds", workers=1, progress=False)
        run_s = time.perf_counter() - t0
        per = json.loads(next((Path(tmp) / "ds" / "shards").glob("*/timings.json")).read_text())
        frame_s = [sum(v for k, v in r.items() if k != "index") for r in per]
        t0 = time.perf_counter()
        s = export_nerf(Path(tmp) / "ds", Path(tmp) / "x")
        export_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for info in s["sequences"].values():
            write_preview(info["dir"])
        preview_s = time.perf_counter() - t0
        sizes = sum(p.stat().st_size for p in (Path(tmp) / "x").rglob("*") if p.is_file())
        ds_bytes = sum(p.stat().st_size for p in (Path(tmp) / "ds" / "shards").rglob("*") if p.is_file())
    warm = statistics.mean(frame_s[1:])
    overhead = run_s - sum(frame_s[1:]) - warm  # the first frame's extra cost and the job's setup
    N = args.target_frames
    est = {"render_s": overhead + N * warm, "export_s": N * export_s / n, "preview_s": N * preview_s / n}
    out = {"machine": f"{platform.machine()}, {platform.node()}", "resolution": args.resolution, "frames": n,
           "run_wall_s": run_s, "first_frame_stages_s": frame_s[0], "warm_frame_s": warm,
           "export_s_per_frame": export_s / n, "preview_s_per_frame": preview_s / n,
           "dataset_bytes_per_frame": ds_bytes / n, "export_bytes_per_frame": sizes / n,
           "estimate_for": N, "estimate_s": est, "estimate_total_s": sum(est.values())}
    print(f"{n} frames at {args.resolution}²: run {run_s:.1f} s (warm {warm:.2f} s/frame, setup + cold "
          f"{overhead:.1f} s), export {export_s / n:.3f} s/frame, preview {preview_s / n:.3f} s/frame; "
          f"{ds_bytes / n / 1e6:.1f} MB dataset + {sizes / n / 1e6:.2f} MB export per frame")
    print(f"estimate for {N} frames: render {est['render_s'] / 60:.1f} min, export {est['export_s']:.0f} s, "
          f"preview {est['preview_s']:.0f} s; total {sum(est.values()) / 60:.1f} min on one worker")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0
