"""`datagen bench completion`: what the completion stage costs per sample and what it keeps.

The quickstart's first samples are rendered once (one worker, the pipeline's render stage);
then the pipeline's CompletionStage runs on copies of them in three settings, in one process:

* skipped: the bundled prior with ``projection.keep = "auto"`` (a prior keeps every rendered
  pixel: nothing to complete);
* bundled prior, ``keep = "skin"`` (the paper's mode, manifests/paper.toml);
* an FFHQ-256-shaped generator (the official 256² network's architecture: 8-layer mapping,
  channel_base 16384, channel_max 512, 4 fp16 resolutions, conv_clamp 256) with random weights,
  ``keep = "skin"``: the cost a user's photoreal pickle of that size has on this machine
  (its images are noise; only the time is meant).

Per setting: seconds per sample, and per sample the seam ratio at the crop's edge, the largest
|composite − render| where alpha = 1 (0 by construction), and whether composite_segmentation
agrees with the render's labels there. It prints a table and writes JSON; it asserts nothing.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .spine import DEFAULT_MANIFEST, _machine

FFHQ256 = dict(z_dim=512, c_dim=0, w_dim=512, img_resolution=256, img_channels=3,
               mapping_kwargs={"num_layers": 8},
               synthesis_kwargs={"channel_base": 16384, "channel_max": 512, "num_fp16_res": 4, "conv_clamp": 256})


def add_parser(sub) -> None:
    p = sub.add_parser("completion", help="completion stage: skipped vs bundled prior vs FFHQ-256-shaped, per sample")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--samples", type=int, default=2)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--no-ffhq256", action="store_true", help="leave out the FFHQ-256-shaped generator")
    p.add_argument("--json", default="bench_completion.json")
    p.set_defaults(func=run)


def _copy(rs):
    return dataclasses.replace(rs, passes=dict(rs.passes), timings={}, neural=None, status="ok", reason="")


def _measure(m, rendered, **projection) -> dict:
    from ..composite import seam_ratio
    from ..display import to_display
    from ..registry import INPAINTED_LABEL
    from ..stages.completion import CompletionStage

    m = dataclasses.replace(m, projection=dataclasses.replace(m.projection, enabled=True, **projection))
    stage = CompletionStage(m)
    samples = [_copy(r) for r in rendered]
    t0 = time.perf_counter()
    for group in stage.groups([s.spec for s in samples]):
        idx = {s.index for s in group}
        stage.process([s for s in samples if s.spec.index in idx])
    per = (time.perf_counter() - t0) / len(samples)
    rows = []
    for s in samples:
        if "composite" not in s.passes:
            rows.append({"skipped": True, "reason": s.neural.get("reason", "")})
            continue
        e, a = s.neural["exposure"], s.passes["neural_alpha"]
        kept = a >= 1.0
        seg_ok = bool(np.array_equal(s.passes["composite_segmentation"],
                                     np.where(kept, s.passes["segmentation"], INPAINTED_LABEL)))
        rows.append({"skipped": False, "status": s.status,
                     "seam_ratio": seam_ratio(to_display(s.passes["composite"], e), s.passes["neural_valid"] > 0.5,
                                              to_display(s.passes["beauty"], e)),
                     "kept_fraction": float(kept.mean()),
                     "kept_max_abs_diff": float(np.abs(s.passes["composite"][kept] - s.passes["beauty"][kept]).max())
                     if kept.any() else 0.0,
                     "labels_consistent": seg_ok})
    return {"per_sample_s": per, "samples": rows}


def run(args) -> int:
    import torch

    from ..manifest import load_manifest
    from ..neural.checkpoints import save_generator
    from ..neural.networks import Generator
    from ..pipeline import Worker
    from ..sampling import plan_sample

    m = load_manifest(args.manifest)
    m = dataclasses.replace(m, job=dataclasses.replace(m.job, samples=max(args.samples, m.identity.count)),
                            projection=dataclasses.replace(m.projection, iterations=args.iterations,
                                                           max_skin_fit=1.0, max_seam=1.0))
    tmp = Path(tempfile.mkdtemp(prefix="datagen-bench-completion-"))
    try:
        w = Worker(m, tmp)
        w.ensure_dataset_files()
        rendered = [w.render(plan_sample(m, i), complete=False) for i in range(args.samples)]
        settings = [("skipped (prior, keep = auto)", {"keep": "auto"}),
                    ("bundled prior, keep = skin", {"keep": "skin"})]
        if not args.no_ffhq256:
            torch.manual_seed(0)
            G = Generator(**FFHQ256)
            path = tmp / "ffhq256_shaped_random.safetensors"
            save_generator(G, path, {"licence": "MIT (random weights)", "source": "datagen bench completion"})
            settings.append(("FFHQ-256-shaped, keep = skin",
                             {"keep": "skin", "generator": str(path), "generator_kind": "photoreal"}))
        torch.set_num_threads(1)  # as the pipeline runs it
        results = {"machine": _machine(), "manifest": str(args.manifest), "iterations": args.iterations,
                   "resolution": m.camera.resolution, "settings": {}}
        print(f"# bench completion: {args.samples} samples of {args.manifest} at {m.camera.resolution}, "
              f"{args.iterations} iterations, 1 torch thread")
        print(f"{'':>30}  {'s/sample':>8}  {'seam ratio':>10}  {'kept max |Δ|':>12}  labels")
        for name, over in settings:
            r = _measure(m, rendered, **over)
            results["settings"][name] = r
            done = [s for s in r["samples"] if not s["skipped"]]
            seam = max((s["seam_ratio"] for s in done), default=float("nan"))
            diff = max((s["kept_max_abs_diff"] for s in done), default=float("nan"))
            labels = all(s["labels_consistent"] for s in done) if done else "n/a (skipped)"
            print(f"{name:>30}  {r['per_sample_s']:8.3f}  {seam:10.2f}  {diff:12.2e}  {labels}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    return 0
